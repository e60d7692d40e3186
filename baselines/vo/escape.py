"""Escape plans: when the VO rows cannot all be met, compare the softened plan with sampled escapes.

A softened VO-MPC plan is linearised around the previous plan, so toward a neighbour that will
not turn away (a mover) it can keep asking for the impossible while the neighbour arrives. The
escape check scores the softened plan and a small family of escape manoeuvres by one number,
the smallest predicted surface gap to any neighbour over the horizon (neighbours follow their
predicted means: movers and static discs their constant-velocity tracks). Only a plan predicted
to touch a neighbour (clearance < 0) is replaced (:func:`choose_escape` picks the candidate):
the QP is solved again with its rows linearised around that candidate, and the re-plan or the
candidate itself is followed (``VOMPC``; docs/design.md s.4). Rule: a softened plan predicted
to touch is followed only if neither a re-plan nor a candidate is predicted to do better.

Candidates (``n_directions`` + 1 of them), each from the measured state over the planner's N steps:

* brake: full braking along the velocity until stopped, then hold;
* flee toward direction ``theta_c = 2 pi c / n_directions``: full input along ``theta_c`` (the
  box's per-axis bound, scaled so the larger axis is at it) until the speed reaches
  ``escape_speed``, then hold that velocity.
"""

from __future__ import annotations

import numpy as np

from baselines.vo.constraints import NeighborSet

#: Escape directions sampled around the circle.
N_DIRECTIONS = 16
#: m/s, the speed a fleeing candidate stops accelerating at.
ESCAPE_SPEED = 2.0
#: Which predicted touch starts an escape (``VOSettings.escape_from``): a touch with any
#: neighbour; with a neighbour that does not avoid; with any neighbour, for a host that has one
#: that does not avoid among its neighbours.
ESCAPE_FROM = ("any", "passive", "with_passive")


def escape_candidates(
    x0: np.ndarray, horizon: int, dt: float, u_max: float, n_directions: int = N_DIRECTIONS,
    escape_speed: float = ESCAPE_SPEED, flee_steps: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Candidate trajectories and inputs of hosts in states ``x0`` (A, 4).

    ``flee_steps`` (None: flee to the end) makes every flee candidate brake from that step on,
    so that it ends at rest (the certified shield's backups, :mod:`baselines.vo.backup`).

    Returns:
        ``(x, u)``: (A, C, N+1, 4) states (step 0 = ``x0``) and (A, C, N, 2) inputs (m/s^2), with
        C = ``n_directions`` + 1 (brake first). Exact double-integrator steps with ZOH.
    """
    a_count = x0.shape[0]
    dirs = flee_directions(n_directions)
    c_count = n_directions + 1
    x = np.empty((a_count, c_count, horizon + 1, 4))
    u = np.empty((a_count, c_count, horizon, 2))
    x[:, :, 0] = x0[:, None, :]
    for k in range(horizon):
        v = x[:, :, k, 2:]
        step_u = candidate_inputs(v, k, dirs, dt, u_max, escape_speed, flee_steps)
        u[:, :, k] = step_u
        x[:, :, k + 1, 2:] = v + dt * step_u
        x[:, :, k + 1, :2] = x[:, :, k, :2] + dt * v + 0.5 * dt * dt * step_u
    return x, u


def flee_directions(n_directions: int) -> np.ndarray:
    """(n, 2) flee directions ``theta_c = 2 pi c / n``, scaled to the box's corner or side."""
    theta = 2.0 * np.pi * np.arange(n_directions) / n_directions
    dirs = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    return dirs / np.abs(dirs).max(axis=-1, keepdims=True) if n_directions else dirs


def candidate_inputs(
    v: np.ndarray, k: int | np.ndarray, dirs: np.ndarray, dt: float, u_max: float, escape_speed: float,
    flee_steps: int | None = None,
) -> np.ndarray:  # fmt: skip
    """Inputs (m/s^2) of the candidates at their step ``k`` (0-based) from velocities ``v``.

    Args:
        v: (A, 1 + n, 2) the candidates' velocities (m/s): brake first, then one per row of
            ``dirs`` (n, 2). k: the step, one for all or (A,) one per row. Returns (A, 1 + n, 2):
            the brake is the input that stops within this step if it can, else full braking
            per axis; a flee candidate applies ``u_max * dir`` until its speed reaches
            ``escape_speed`` (then 0), and brakes from step ``flee_steps`` on (if given).
    """
    brake = np.clip(-v / dt, -u_max, u_max)
    braking = None if flee_steps is None else np.asarray(k) >= flee_steps  # () or (A,)
    if braking is not None and braking.all():
        return brake
    flee = u_max * np.broadcast_to(dirs[None], (v.shape[0], len(dirs), 2))
    if np.isfinite(escape_speed):  # (an infinite one never stops a flee: no speeds needed)
        speed = np.linalg.norm(v[:, 1:], axis=-1, keepdims=True)
        flee = np.where(speed >= escape_speed, 0.0, flee)
    out = np.concatenate([brake[:, :1], flee], axis=1)
    if braking is None or not braking.any():
        return out
    return np.where(braking[:, None, None], brake, out)  # some rows (k per row) brake already


def predicted_clearance(
    positions: np.ndarray, radius: np.ndarray, nb: NeighborSet, among: np.ndarray | None = None
) -> np.ndarray:
    """Smallest predicted surface gap (m) of each host trajectory to any valid neighbour.

    Args:
        positions: (A, C, N+1, 2) host positions of C trajectories per host, steps 0..N.
        radius: (A,) host radii, m. nb: the hosts' neighbours, predicted over the same steps.
        among: optional (A, K) bool, count only these neighbour slots (with ``nb.valid``).

    Returns:
        (A, C) gaps in m (negative: a predicted overlap; ``inf`` with no neighbour).
    """
    offset = positions[:, :, None, :, :] - nb.mean[:, None, :, :, :2]  # (A, C, K, N+1, 2)
    dist = np.sqrt(np.einsum("ackni,ackni->ackn", offset, offset))
    gap = dist - (radius[:, None, None, None] + nb.radii[:, None, :, None])
    counted = nb.valid if among is None else nb.valid & among
    gap = np.where(counted[:, None, :, None], gap, np.inf)
    return gap.min(axis=(2, 3), initial=np.inf)


def choose_escape(
    plan: float, candidates: np.ndarray, first_inputs: np.ndarray, plan_input: np.ndarray
) -> int | None:
    """Index of the candidate to escape along instead of a plan of predicted clearance ``plan``, or None.

    Only a plan predicted to touch (``plan < 0``) is replaced: by the candidate predicted clear
    whose first input is nearest the plan's, or, if none is clear, by the clearest candidate when
    it beats the plan. Args: ``candidates`` (C,) clearances (m); ``first_inputs`` (C, 2) and
    ``plan_input`` (2,) m/s^2.
    """
    if not plan < 0.0:
        return None
    clear = np.flatnonzero(candidates >= 0.0)
    if clear.size:
        return int(clear[np.argmin(np.linalg.norm(first_inputs[clear] - plan_input, axis=1))])
    best = int(np.argmax(candidates))
    return best if candidates[best] > plan else None
