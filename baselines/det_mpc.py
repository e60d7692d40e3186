"""Deterministic MPC: the paper's comparison (after Nageli et al. 2017).

The same cost, horizon, Kalman-filter estimator, solver and slack penalty as the VO-MPC; the
collision constraint is position-level and has no covariance term::

    a . (p_i^k - p_j^k) >= r_i + r_j - s        for every neighbour j and step k = 1..N

with ``a`` the unit vector from the neighbour's estimated position to the host's, fixed before
the solve for the whole horizon (a separating hyperplane, so the QP stays convex).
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
        # one hyperplane per neighbour, from the current positions: computed per step from the
        # predictions, it flips wherever the neighbour's constant-velocity prediction runs through
        # the host's plan (head-on), demanding the opposite side and making the QP infeasible
        diff = host[:, None, 0, :2] - nb.mean[:, :, 0, :2]  # (A, K, 2)
        dist = np.linalg.norm(diff, axis=-1, keepdims=True)
        a0 = np.where(dist > 1e-12, diff / np.maximum(dist, 1e-12), np.array([1.0, 0.0]))
        a = np.broadcast_to(a0[:, :, None, :], p_j.shape)
        G = np.zeros((*a.shape[:-1], 1, 4))
        G[..., 0, :2] = a
        h = np.einsum("aknd,aknd->akn", a, p_j) + (radius[:, None] + nb.radii)[:, :, None]
        return G, h[..., None], nb.valid
