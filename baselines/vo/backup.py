"""Backup plans and their certificate: the certified shield's geometry (docs/design.md s.8).

A *backup* is a manoeuvre that ends at rest within the acceleration box: brake at once, or
swerve along one of ``n_directions`` directions for ``flee_steps`` steps and then brake
(the escape family of :mod:`baselines.vo.escape`, made to end at rest). A candidate input is
*certified* when, from the state it leads to, at least one backup keeps every tracked neighbour
outside the chance-constrained contact distance over the whole backup::

    |p_i(t) - p_j(t)| >= r_i + r_j + margin + q sigma_ij(t) + e_j(t)      for t = dt, 2 dt, ..., T

against an explicit model of each neighbour's path (:func:`neighbor_paths`: constant velocity
for entities that do not avoid; one step at constant velocity and then braking for agents that
do, with ``e_j(t)`` from :func:`input_spread` bounding what any input of that step changes; the
certified shield replaces the latter by the paths those agents committed to).
``sigma_ij(t)`` is the standard deviation of the relative position (:func:`relative_sigma`);
``q`` is the Gaussian quantile of the per-pair risk. A pair already closer than that distance
passes at a time step where the backup keeps it no closer than it is now, or, toward an agent
that avoids (which certifies itself), where the gap has shrunk by no more than that agent's
own displacement: the host is not the one closing in.

Times: index ``t`` of a path is time ``(1 + t) dt`` from now (``t = 0`` is the state after
the step being certified). Shapes: A hosts, C candidates per host, B = ``n_directions + 1``
backups per candidate (brake first), K neighbour slots, S = ``steps``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.special import ndtr

from baselines.vo.constraints import NeighborSet
from baselines.vo.escape import candidate_inputs, escape_candidates, flee_directions
from baselines.vo.geometry import planar_norm
from vo_env.noise import NoiseSpec

#: s, how far ahead a backup is checked (it must end at rest before this).
BACKUP_TIME = 2.0
#: s, how long a swerving backup accelerates along its direction before it brakes.
FLEE_TIME = 0.4
#: Swerve directions of the backup family (plus braking at once).
N_BACKUP_DIRECTIONS = 8
#: m/s: a swerving backup accelerates for all of ``FLEE_TIME`` whatever its speed.
BACKUP_ESCAPE_SPEED = np.inf
#: m, the smallest relative-position spread used (noise-free models divide by it).
MIN_SIGMA = 1e-9


class BackupCheck(NamedTuple):
    """The certificate of C candidate inputs per host.

    Attributes:
        certified: (A, C) bool, some backup from the candidate's next state keeps every pair clear.
        backup: (A, C) int, the certified backup of least risk (index into the family, brake
            = 0), -1 where none is certified.
        risk: (A, C) that backup's risk, ``sum_j max_t Phi(-(d - r_i - r_j) / sigma)`` (the
            least over all backups where none is certified).
        clearance: (A, C) m, the largest over backups of the smallest ``d - r_i - r_j - margin -
            q sigma`` over neighbours and times (``inf`` with no neighbour).
    """

    certified: np.ndarray
    backup: np.ndarray
    risk: np.ndarray
    clearance: np.ndarray


def backup_plans(
    x1: np.ndarray, steps: int, dt: float, u_max: float, n_directions: int = N_BACKUP_DIRECTIONS,
    flee_steps: int = 8, escape_speed: float = BACKUP_ESCAPE_SPEED,
) -> np.ndarray:  # fmt: skip
    """(..., B, steps+1, 2) positions (m) of the backup family from states ``x1`` (..., 4).

    Step 0 is ``x1``. Exact double-integrator steps (ZOH) of :func:`~baselines.vo.escape.escape_candidates`
    with every swerve braking from step ``flee_steps`` on.
    """
    lead = x1.shape[:-1]
    x, _u = escape_candidates(x1.reshape(-1, 4), steps, dt, u_max, n_directions, escape_speed, flee_steps)
    return x[..., :2].reshape(*lead, n_directions + 1, steps + 1, 2)


def backup_input(
    v: np.ndarray, backup: int, step: int, dt: float, u_max: float, n_directions: int = N_BACKUP_DIRECTIONS,
    flee_steps: int = 8, escape_speed: float = BACKUP_ESCAPE_SPEED,
) -> np.ndarray:  # fmt: skip
    """(2,) input (m/s^2) of backup ``backup`` at its step ``step`` from the measured velocity ``v`` (2,).

    The same law as :func:`backup_plans`, applied in feedback: a backup being executed brakes
    against the velocity actually measured, so noise does not accumulate along it.
    """
    if not 0 <= backup <= n_directions:
        raise ValueError(f"backup must be in 0..{n_directions}, got {backup}")
    vs = np.broadcast_to(np.asarray(v, dtype=float).reshape(1, 1, 2), (1, n_directions + 1, 2))
    inputs = candidate_inputs(vs, step, flee_directions(n_directions), dt, u_max, escape_speed, flee_steps)
    return inputs[0, backup]


def follow_backups(
    x: np.ndarray, backup: np.ndarray, start: np.ndarray, steps: int, dt: float, u_max: float,
    n_directions: int = N_BACKUP_DIRECTIONS, flee_steps: int = 8, escape_speed: float = BACKUP_ESCAPE_SPEED,
) -> np.ndarray:  # fmt: skip
    """(M, steps+1, 2) positions (m) at times ``(1 + t) dt`` of M bodies executing their backups.

    Body ``m`` is at state ``x[m]`` (4,) now and executes backup ``backup[m]`` from its step
    ``start[m]`` on (the law of :func:`backup_input`, exact double-integrator steps).
    """
    dirs = flee_directions(n_directions)
    state = np.array(x, dtype=float)
    rows, b, start = np.arange(len(state)), np.asarray(backup), np.asarray(start)
    out = np.empty((len(state), steps + 1, 2))
    for t in range(steps + 1):
        v = state[:, 2:]
        vs = np.broadcast_to(v[:, None], (len(state), n_directions + 1, 2))
        u = candidate_inputs(vs, start + t, dirs, dt, u_max, escape_speed, flee_steps)[rows, b]
        state[:, :2] += dt * v + 0.5 * dt * dt * u
        state[:, 2:] += dt * u
        out[:, t] = state[:, :2]
    return out


def neighbor_paths(nb: NeighborSet, steps: int, dt: float, u_max: float) -> np.ndarray:
    """(A, K, steps+1, 2) assumed neighbour positions (m) at times ``(1 + t) dt``, t = 0..steps.

    Entities that do not avoid keep their estimated velocity; agents that avoid (``nb.active``)
    keep it for one step and then brake within the acceleration box.
    """
    p, v = nb.mean[:, :, 0, :2], nb.mean[:, :, 0, 2:]
    t = dt * np.arange(1, steps + 2)
    paths = p[:, :, None, :] + t[None, None, :, None] * v[:, :, None, :]
    if nb.active.any():
        first = np.concatenate([p + dt * v, v], axis=-1)  # (A, K, 4) after one step at constant velocity
        braking = backup_plans(first[nb.active], steps, dt, u_max, n_directions=0)[:, 0]
        paths[nb.active] = braking
    return paths


def input_spread(nb: NeighborSet, steps: int, dt: float, u_max: float) -> np.ndarray:
    """(A, K, steps+1) m: how far an avoiding neighbour can be from its modelled path at ``(1 + t) dt``.

    :func:`neighbor_paths` gives an agent that avoids constant velocity for the step being
    decided, but its own shield may apply any input ``u`` of the box in that step. That moves it
    by at most ``dt^2 a_max / 2`` per axis after the step and changes its velocity by at most
    ``dt a_max`` per axis, a difference that braking (the same per-axis law on both) carries
    until the faster of the two stops. Per axis the gap is at most ``dt^2 a_max / 2 + dt a_max
    min(t_s, t_stop)``, with ``t_stop = (|v|_inf + dt a_max) / a_max + dt``; times ``sqrt 2`` for
    the plane. 0 for entities that do not avoid (their model has no input).
    """
    v = np.abs(nb.mean[:, :, 0, 2:]).max(axis=-1)  # (A, K)
    t_stop = (v + dt * u_max) / u_max + dt
    ts = dt * np.arange(1, steps + 2)
    gap = 0.5 * dt * dt * u_max + dt * u_max * np.minimum(ts, t_stop[..., None])
    return np.where(nb.active[..., None], np.sqrt(2.0) * gap, 0.0)


def stop_steps(v: np.ndarray, dt: float, u_max: float) -> np.ndarray:
    """Steps (int) that braking at ``u_max`` per axis takes to stop from velocities ``v`` (..., 2),
    after one more step of any input (``|v|_inf + dt u_max``), plus one."""
    return np.ceil((np.abs(v).max(axis=-1) + dt * u_max) / (dt * u_max)).astype(int) + 1


def noise_tables(noise: NoiseSpec, dt: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Largest eigenvalue (m^2) of the position covariance that process noise builds up in
    ``1..steps+1`` steps: ``(open, closed)``, open loop (a double integrator coasting: velocity
    errors integrate) and closed loop (at rest under braking feedback: each step's velocity error
    is cancelled by the next input, so only one step of it reaches the position)."""
    a_open = np.eye(4)
    a_open[0, 2] = a_open[1, 3] = dt
    a_closed = a_open.copy()
    a_closed[2, 2] = a_closed[3, 3] = 0.0
    q_step = noise.step_covariance(dt)
    tables = []
    for a_mat in (a_open, a_closed):
        acc, out = np.zeros((4, 4)), np.empty(steps + 2)
        out[0] = 0.0
        for t in range(1, steps + 2):
            acc = a_mat @ acc @ a_mat.T + q_step
            out[t] = np.linalg.eigvalsh(acc[:2, :2])[-1]
        tables.append(out[1:])
    return tables[0], tables[1]


def relative_sigma(
    x0: np.ndarray, nb: NeighborSet, noise: NoiseSpec, dt: float, steps: int, u_max: float,
    tables: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:  # fmt: skip
    """(A, K, steps+1) standard deviation (m) of the host-neighbour offset at times ``(1 + t) dt``.

    ``sigma^2 = P_i(t) + P_j(t) + lambda(S) + (s_p + s_v min(t, T_j))^2``:

    * ``P(t)``, each body's process noise (:func:`noise_tables`): open loop while it moves, then
      closed loop once its backup has stopped it (the host, and neighbours that avoid, after
      :func:`stop_steps` of their speed); open loop throughout for entities that do not avoid;
    * ``lambda(S)``, the host's own position measurement;
    * ``s_p`` and ``s_v``, the neighbour estimate's position and velocity errors now (square roots
      of the largest eigenvalues of ``nb.pos_cov`` and of the first ``nb.vel_cov``), carried
      until the neighbour stops (``T_j``; never, for one that does not avoid).

    ``lambda``: largest eigenvalue. Every ``sigma`` is at least :data:`MIN_SIGMA`. ``tables``:
    :func:`noise_tables` of the same ``noise``, ``dt`` and ``steps``, if already computed.
    """
    open_, closed = tables if tables is not None else noise_tables(noise, dt, steps)
    t = np.arange(steps + 1)
    never = steps + 1

    def body(stop: np.ndarray) -> np.ndarray:  # (..., ) stop steps -> (..., steps+1) variance
        moving = np.minimum(t, stop[..., None])
        still = t - moving
        return open_[moving] + np.where(still > 0, closed[np.maximum(still - 1, 0)], 0.0)

    host_stop = stop_steps(x0[:, 2:], dt, u_max)[:, None]  # (A, 1)
    nb_stop = np.where(nb.active, stop_steps(nb.mean[:, :, 0, 2:], dt, u_max), never)  # (A, K)
    own = float(np.linalg.eigvalsh(noise.self_measurement_covariance()[:2, :2])[-1])
    s_p = np.sqrt(np.clip(np.linalg.eigvalsh(nb.pos_cov)[..., -1], 0.0, None))
    s_v = np.sqrt(np.clip(np.linalg.eigvalsh(nb.vel_cov[:, :, 0])[..., -1], 0.0, None))
    spread = s_p[..., None] + s_v[..., None] * dt * (1 + np.minimum(t, nb_stop[..., None]))
    var = body(host_stop) + body(nb_stop) + own + spread * spread
    return np.maximum(np.sqrt(var), MIN_SIGMA)


def certify(
    x0: np.ndarray, x1: np.ndarray, radius: np.ndarray, nb: NeighborSet, paths: np.ndarray, sigma: np.ndarray,
    spread: np.ndarray, q: float, margin: float, dt: float, u_max: float,
    n_directions: int = N_BACKUP_DIRECTIONS, flee_steps: int = 8,
) -> BackupCheck:  # fmt: skip
    """Certify C candidates per host: does a backup from each next state ``x1`` (A, C, 4) stay clear?

    Args:
        x0: (A, 4) hosts' measured states now. radius: (A,) m. nb: the hosts' neighbours.
        paths: (A, K, S+1, 2) from :func:`neighbor_paths`; sigma: (A, K, S+1) from
            :func:`relative_sigma`; spread: (A, K, S+1) m from :func:`input_spread`, added to
            the distance needed. q: the Gaussian quantile per pair. margin: m, added to the
            contact distance.
    """
    steps = paths.shape[2] - 1
    host = backup_plans(x1, steps, dt, u_max, n_directions, flee_steps)  # (A, C, B, S+1, 2)
    return check_paths(host, x0, radius, nb, paths, sigma, spread, q, margin)


def check_paths(
    host: np.ndarray, x0: np.ndarray, radius: np.ndarray, nb: NeighborSet, paths: np.ndarray,
    sigma: np.ndarray, spread: np.ndarray, q: float, margin: float,
) -> BackupCheck:  # fmt: skip
    """:func:`certify` of given host paths ``host`` (A, C, B, S+1, 2) (m, times ``(1 + t) dt``):
    candidate ``c`` is certified if any of its B paths is clear (the other arguments as there)."""
    offset = host[:, :, :, None] - paths[:, None, None]  # (A, C, B, K, S+1, 2)
    dist = np.sqrt(np.einsum("acbkti,acbkti->acbkt", offset, offset))
    contact = (radius[:, None] + nb.radii)[:, None, None, :, None]  # (A, 1, 1, K, 1)
    need = contact + margin + (q * sigma + spread)[:, None, None]
    now = planar_norm(x0[:, None, :2] - nb.mean[:, :, 0, :2])[:, None, None, :, None]
    ok = (dist >= need) | (dist >= now)
    # toward an agent that avoids, a pair already too close passes while the host is not the one
    # closing in: the gap may shrink by no more than the neighbour's own displacement
    own = planar_norm(paths - nb.mean[:, :, :1, :2])[:, None, None]  # (A, 1, 1, K, S+1)
    ok |= nb.active[:, None, None, :, None] & (dist >= now - own)
    ok |= ~nb.valid[:, None, None, :, None]
    clear = ok.all(axis=(3, 4))  # (A, C, B)
    pair_risk = ndtr(-(dist - contact) / sigma[:, None, None]).max(axis=4)
    risk = np.where(nb.valid[:, None, None], pair_risk, 0.0).sum(axis=3)  # (A, C, B)
    slack = np.where(nb.valid[:, None, None, :, None], dist - need, np.inf).min(axis=(3, 4), initial=np.inf)
    scored = np.where(clear, risk, np.inf)
    best = scored.argmin(axis=2)
    certified = clear.any(axis=2)
    chosen = np.take_along_axis(risk, best[..., None], axis=2)[..., 0]
    return BackupCheck(
        certified=certified,
        backup=np.where(certified, best, -1),
        risk=np.where(certified, chosen, risk.min(axis=2)),
        clearance=slack.max(axis=2),
    )


def step_risk(
    x1: np.ndarray, radius: np.ndarray, nb: NeighborSet, paths: np.ndarray, sigma: np.ndarray
) -> np.ndarray:
    """(A,) union-bound contact probability of the next step: ``sum_j Phi(-(d - r_i - r_j) / sigma)``.

    ``x1``: (A, 4) the hosts' next states under the chosen inputs; ``paths``/``sigma`` as in
    :func:`certify` (their step 0 is the same time). Summed over an episode it bounds the
    probability of any contact of the host under the Gaussian model (Boole's inequality).
    """
    d = planar_norm(x1[:, None, :2] - paths[:, :, 0])
    p = ndtr(-(d - radius[:, None] - nb.radii) / sigma[:, :, 0])
    return np.where(nb.valid, p, 0.0).sum(axis=1)
