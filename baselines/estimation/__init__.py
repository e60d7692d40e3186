"""Estimation of neighbours from noisy measurements, shared by the planners and the shield.

* :mod:`baselines.estimation.kalman`: the constant-velocity Kalman filter per (observer, target)
  pair, batched (:class:`~baselines.estimation.kalman.BatchTeamTracker`) and as a filterpy
  reference, and the split into active and passive neighbours.
* :mod:`baselines.estimation.imm`: the interacting multiple model tracker (quiet and
  manoeuvring CV models), batched and as a filterpy reference.
* :mod:`baselines.estimation.tracking`: the tracker a planner's settings ask for, built in one
  place.
"""
