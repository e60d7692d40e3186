"""Deterministic MPC: the paper's comparison (after Nageli et al. 2017).

The same cost, horizon, Kalman-filter estimator, solver and slack penalty as the VO-MPC; the
collision constraint is position-level and has no covariance term::

    a_k . (p_i^k - p_j^k) >= r_i + r_j - s        for every neighbour j and step k = 1..N

with ``a_k`` the unit vector from the neighbour's predicted position to the host's position on
the previous plan (a separating hyperplane fixed before the solve, so the QP stays convex).
"""

from __future__ import annotations

import numpy as np

from baselines.vo_mpc import MPCBase


class DeterministicMPC(MPCBase):
    """Separating-hyperplane MPC without any chance constraint (see the module docstring).

    Args: those of :class:`baselines.vo_mpc.MPCBase`.
    """

    name = "det-mpc"

    def _rows(self, hosts, host, radius, nb):
        p_j = nb.mean[:, :, 1:, :2]  # (A, K, N, 2)
        diff = host[:, None, 1:, :2] - p_j
        dist = np.linalg.norm(diff, axis=-1, keepdims=True)
        a = np.where(dist > 1e-12, diff / np.maximum(dist, 1e-12), np.array([1.0, 0.0]))
        G = np.zeros((*a.shape[:-1], 1, 4))
        G[..., 0, :2] = a
        h = np.einsum("aknd,aknd->akn", a, p_j) + (radius[:, None] + nb.radii)[:, :, None]
        return G, h[..., None], nb.valid
