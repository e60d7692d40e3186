"""Velocity-obstacle machinery shared by the VO-MPC, the shield and the metrics of the planners.

* :mod:`baselines.vo.geometry`: cones, kappa, sides, truncated half-planes (pure NumPy).
* :mod:`baselines.vo.constraints`: the chance-constrained VO rows, the braking barrier, the
  speed cap and the neighbour selection, as arrays over hosts and neighbour slots.
* :mod:`baselines.vo.neighbors`: the Kalman tracking and neighbour pipeline of both users.
"""
