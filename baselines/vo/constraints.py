"""The chance-constrained VO rows, built for a whole team at once (shared by VO-MPC and shield).

Given each host's predicted trajectory and its neighbours' Kalman predictions, every row says::

    normal . v_i^k >= rhs          (host velocity at step k, m/s)

where, for neighbour j at step k, ``normal`` is the outward normal of the (optionally
time-truncated) collision cone of ``p_ij^k`` with the inflated radius, and
``rhs = normal . v_j^k + offset + kappa`` (docs/design.md s.3; :mod:`baselines.vo.geometry`).

Everything is vectorised over (hosts A, neighbour slots K, steps N); neighbour slots are padded
and masked, so the cost per agent does not grow with the team size.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from baselines.vo.geometry import (
    Cone,
    choose_side,
    clip_range,
    closest_approach,
    collision_cone,
    kappa,
    planar_norm,
    side_normal,
    time_to_collision,
    truncated_half_plane,
)
from vo_env.noise import NoiseSpec
from vo_env.validation import flag, number

MODES = ("one-sided", "paper")
KAPPA_COVS = ("relative", "paper")
_FAR = 1e6  # padding slots sit this far away (never constraining)

#: The settings the VO-MPC and the shield default to, in one place, so the shield filters with
#: the planner's constraints (the shield sets its own cone truncation and braking share:
#: settings.SHIELD_TIME_HORIZON, settings.SHIELD_BRAKING_SHARE). The measurements behind each value
#: are in docs/results.md s.14.
#: The VO-MPC's cone truncation, s. Shorter than the shield's 1 s: with 1 s, kappa (about
#: 0.5 m/s at noise 4) exceeds the truncation's (d - r) / tau between agents resting 0.8 m
#: apart, so they cannot stand still at their goals.
DEFAULT_TIME_HORIZON = 0.5  # s
DEFAULT_SAFETY_MARGIN = 0.05  # m
DEFAULT_RESPONSIBILITY = 0.5
DEFAULT_SENSING_RADIUS = 2.0  # m
DEFAULT_MAX_NEIGHBORS = 8
DEFAULT_HEAD_ON_BAND = 1.0  # fraction of r_i + r_j
#: The braking barrier's deceleration as a share of the input bound (below 1, so that one pair's
#: barrier can always be kept: :func:`braking_barrier`) and the risk level of its quantiles.
DEFAULT_BARRIER_BRAKING = 0.8
DEFAULT_BARRIER_DELTA = 0.01
#: Speed-and-separation cap of the VO-MPC and the shield: braking at this share of the input
#: bound must stop short of the nearest neighbour ahead (separation_speed_cap), so an agent
#: behind schedule cannot sprint into a crowd whose rows it then cannot all meet.
DEFAULT_BRAKING_SHARE = 0.5
#: The speed-and-separation cap never goes below this, m/s per axis (default: no floor).
CAP_FLOOR = 0.0
#: Softened rows are weighted by clip(SLACK_URGENCY / gap, 1, 20) (gap: estimated surface
#: distance, m), so a problem that cannot meet every row gives up far neighbours' rows first.
DEFAULT_SLACK_URGENCY = 0.3  # m
#: ... and by at least clip(URGENCY_TIME / ttc, 1, 20) (ttc: time to collision at the estimated
#: velocities, s), so a neighbour closing fast from afar is not the first to give way (the
#: VO-MPC's; the shield's is 0, by distance only).
DEFAULT_URGENCY_TIME = 2.0  # s
#: The VO-MPC constrains the K neighbours that come closest within this look-ahead (s) at their
#: current estimated velocities, not the K nearest now: in a crowd, a fast neighbour can enter
#: the K nearest too late to be avoided while nearer, slower ones fill the slots.
DEFAULT_NEIGHBOR_LOOKAHEAD = 0.5  # s
#: The VO-MPC's position inflation toward neighbours that do not avoid (movers, finished agents)
#: uses this risk level instead of delta. The estimation error of a track is correlated over an
#: encounter, so the per-step quantile is in effect a per-encounter one, and toward these the
#: host alone must make the clearance.
DEFAULT_PASSIVE_POSITION_DELTA = 0.003
#: A neighbour is "ahead" when its centre lies within 60 degrees of the host's velocity.
AHEAD_COS = 0.5


@dataclass
class NeighborSet:
    """Padded neighbour predictions of A hosts, K slots each, steps 0..N.

    Attributes:
        ids: (A, K) entity ids, -1 for empty slots. valid: (A, K) bool.
        mean: (A, K, N+1, 4) predicted [p, v] (m, m/s).
        pos_cov: (A, K, 2, 2) covariance of the position estimate now (step 0), m^2.
        vel_cov: (A, K, N, 2, 2) covariance of the predicted velocity at steps 1..N, m^2/s^2.
            (Only the blocks the VO rows use: the full (N+1, 4, 4) prediction cost a third of
            the neighbour gathering of a 100-agent team.)
        radii: (A, K) m. active: (A, K) bool, neighbour is an agent that also avoids.
    """

    ids: np.ndarray
    valid: np.ndarray
    mean: np.ndarray
    pos_cov: np.ndarray
    vel_cov: np.ndarray
    radii: np.ndarray
    active: np.ndarray

    def take(self, rows: np.ndarray) -> NeighborSet:
        """The neighbour sets of the hosts in ``rows`` (an index array into A)."""
        return NeighborSet(self.ids[rows], self.valid[rows], self.mean[rows], self.pos_cov[rows],
                           self.vel_cov[rows], self.radii[rows], self.active[rows])  # fmt: skip

    def slots(self, columns: np.ndarray) -> NeighborSet:
        """The same hosts with only the neighbour slots in ``columns`` (an index array into K)."""
        return NeighborSet(self.ids[:, columns], self.valid[:, columns], self.mean[:, columns],
                           self.pos_cov[:, columns], self.vel_cov[:, columns], self.radii[:, columns],
                           self.active[:, columns])  # fmt: skip

    @property
    def counts(self) -> np.ndarray:
        return self.valid.sum(axis=1)


def gather_neighbors(
    estimates: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    hosts: np.ndarray,
    host_pos: np.ndarray,
    sensing_radius: float,
    k_max: int,
    Fk: np.ndarray,
    Qk: np.ndarray,
    radii: np.ndarray,
    active: np.ndarray,
    host_vel: np.ndarray | None = None,
    lookahead: float = 0.0,
) -> NeighborSet:
    """The ``k_max`` most pressing tracked neighbours of each host within ``sensing_radius``.

    Neighbours are ranked by the closest centre distance they come to within ``lookahead``
    seconds, both moving at their current (estimated) velocities
    (:func:`baselines.vo.geometry.closest_approach`); ``lookahead = 0`` ranks by distance now (the K nearest).

    Args:
        estimates: the tracker's ``all_estimates()``: observers (T,), targets (T,), means (T, 4),
            covs (T, 4, 4), sorted by (observer, target).
        hosts: (A,) agent ids of the hosts; host_pos: (A, 2) their positions (m).
        Fk, Qk: (N+1, 4, 4) constant-velocity transition powers and accumulated noise.
        radii, active: per entity id lookups (E,) of radius (m) and "also avoids".
        host_vel: (A, 2) the hosts' velocities (m/s); needed when ``lookahead > 0``.
        lookahead: s, >= 0.
    """
    obs, tgt, means, covs = estimates
    A, N1 = len(hosts), Fk.shape[0]
    row_of = np.full(max(int(hosts.max(initial=-1)), int(obs.max(initial=-1))) + 1, -1)
    row_of[hosts] = np.arange(A)
    rows = row_of[obs] if len(obs) else np.zeros(0, dtype=int)
    keep = rows >= 0
    d = np.full(len(obs), np.inf)
    d[keep] = planar_norm(means[keep, :2] - host_pos[rows[keep]])
    keep &= d <= sensing_radius
    sel = np.flatnonzero(keep)
    key = d[sel]
    if lookahead > 0:
        if host_vel is None:
            raise ValueError("gather_neighbors: lookahead > 0 needs host_vel")
        r = rows[sel]
        key = closest_approach(means[sel, :2] - host_pos[r], host_vel[r] - means[sel, 2:], lookahead)
    order = sel[np.lexsort((key, rows[sel]))]  # by host row, then rank key
    r_sorted = rows[order]
    starts = np.searchsorted(r_sorted, np.arange(A))
    rank = np.arange(len(order)) - starts[r_sorted]
    take = rank < k_max
    order, r_sorted, rank = order[take], r_sorted[take], rank[take]

    ids = np.full((A, k_max), -1)
    ids[r_sorted, rank] = tgt[order]
    valid = ids >= 0
    mean = np.zeros((A, k_max, N1, 4))
    pos_cov = np.empty((A, k_max, 2, 2))  # every valid slot is written below
    vel_cov = np.empty((A, k_max, N1 - 1, 2, 2))
    pos_cov[~valid] = np.eye(2)
    vel_cov[~valid] = np.eye(2)
    if len(order):
        m0, c0 = means[order], covs[order]
        slot = r_sorted * k_max + rank  # one flat index: cheaper scatters than (row, rank) pairs
        mean.reshape(A * k_max, N1, 4)[slot] = np.einsum("kab,jb->jka", Fk, m0)
        # F c F' + Q, only the blocks the rows use, as one matrix product on vec(c): the
        # velocity block at steps 1..N, (M, 16) @ (16, N 4), and the position block now
        fv = Fk[1:, 2:]  # (N, 2, 4)
        kron = np.einsum("kia,kjb->kijab", fv, fv).reshape(-1, 16)
        vel = c0.reshape(-1, 16) @ kron.T
        vel += Qk[1:, 2:, 2:].reshape(-1)
        vel_cov.reshape(A * k_max, N1 - 1, 2, 2)[slot] = vel.reshape(-1, N1 - 1, 2, 2)
        pos_cov.reshape(A * k_max, 2, 2)[slot] = c0[:, :2, :2] + Qk[0, :2, :2]  # F^0 = I
    # park empty slots far away so the geometry stays finite and never binds
    np.copyto(mean[..., 0], (host_pos[:, 0] + _FAR)[:, None, None], where=~valid[..., None])
    safe = np.where(valid, ids, 0)
    return NeighborSet(
        ids=ids,
        valid=valid,
        mean=mean,
        pos_cov=pos_cov,
        vel_cov=vel_cov,
        radii=np.where(valid, radii[safe], 0.0),
        active=valid & active[safe],
    )


def check_lookahead(value: float) -> float:
    """The neighbour-ranking look-ahead in s (finite, >= 0); ValueError naming it otherwise."""
    return number("neighbor_lookahead", value, minimum=0, unit="s")


def take_over_from(nb: NeighborSet, softened: np.ndarray) -> None:
    """Count the neighbours flagged in ``softened`` as not avoiding (in place on ``nb.active``).

    ``softened`` (E,) bool per entity id: agents whose own action was softened (no input met all
    their rows) on the previous step. They are not doing their reciprocal share, so the host
    takes the full correction toward them (:meth:`VOConstraintBuilder.rows` shares only with
    ``nb.active``), as toward obstacles and finished agents. Shared by the VO-MPC and the shield.
    """
    nb.active &= ~softened[np.where(nb.valid, nb.ids, 0)]


def check_flag(name: str, value: Any) -> bool:
    """A True/False option of the VO-MPC or the shield (``ValueError`` naming it otherwise)."""
    return flag(name, value)


def check_braking_share(value: float) -> float:
    """``braking_share`` of the VO-MPC and the shield: a number in [0, 1] (0: no speed cap)."""
    return number("braking_share", value, minimum=0, maximum=1)


def check_slack_urgency(value: float) -> float:
    """``slack_urgency`` of the VO-MPC and the shield: a number of metres >= 0 (0: equal weights)."""
    return number("slack_urgency", value, minimum=0, unit="m")


def urgency_weights(
    host_pos: np.ndarray,
    radius: np.ndarray,
    nb: NeighborSet,
    urgency: float,
    host_vel: np.ndarray | None = None,
    urgency_time: float = 0.0,
) -> np.ndarray:
    """Slack weight of each neighbour's rows (A, K), in [1, 20].

    ``clip(urgency / gap, 1, 20)``, where ``gap`` is the estimated surface distance (m, floored at
    1 mm) from each host (A, 2 positions; (A,) radii) to each neighbour slot now. With
    ``urgency_time`` > 0 (s) and the hosts' velocities ``host_vel`` (A, 2), each weight is at least
    ``clip(urgency_time / ttc, 1, 20)``, ``ttc`` the time to collision at the current estimated
    velocities (:func:`~baselines.vo.geometry.time_to_collision`), so a neighbour closing fast
    from afar counts as urgent as a near one. Shared by the VO-MPC and the shield: when the rows
    cannot all be met, violating an urgent neighbour's row costs up to 20 times more.
    """
    rel = nb.mean[:, :, 0, :2] - host_pos[:, None, :]
    reach = radius[:, None] + nb.radii
    gap = np.maximum(planar_norm(rel) - reach, 1e-3)
    w = clip_range(urgency / gap, 1.0, 20.0)
    if urgency_time > 0.0 and host_vel is not None:
        ttc = time_to_collision(host_vel[:, None, :] - nb.mean[:, :, 0, 2:], rel, reach)
        w = np.maximum(w, clip_range(urgency_time / np.maximum(ttc, 1e-3), 1.0, 20.0))
    return w


def speed_caps(
    x0: np.ndarray,
    radius: np.ndarray,
    nb: NeighborSet,
    braking_share: float,
    accel_limit: float,
    sight: float | None = None,
) -> np.ndarray | None:
    """(A,) per-axis speed caps (m/s) of hosts in states ``x0`` (A, 4): :func:`separation_speed_cap`
    braking at ``braking_share * accel_limit``, or None when ``braking_share`` is 0 (no cap).
    Shared by the VO-MPC and the shield; ``sight`` as there."""
    if not braking_share:
        return None
    return separation_speed_cap(x0[:, :2], x0[:, 2:], radius, nb, braking_share * accel_limit, sight=sight)


def separation_speed_cap(
    host_pos: np.ndarray,
    host_vel: np.ndarray,
    radius: np.ndarray,
    nb: NeighborSet,
    braking: float,
    floor: float = CAP_FLOOR,
    ahead_cos: float = AHEAD_COS,
    sight: float | None = None,
) -> np.ndarray:
    """Speed-and-separation cap of each host, m/s per axis: ``max(floor, sqrt(2 braking g))``.

    ``g`` is the estimated surface gap (m) to the nearest neighbour *ahead*: its estimated
    centre lies within ``arccos(ahead_cos)`` (default 60 degrees) of the host's velocity. At that
    speed the host can stop, braking at ``braking`` m/s^2, before reaching where the neighbour is
    now (the speed-and-separation rule of collaborative robots, ISO/TS 15066). A host with no
    neighbour ahead, or standing still, gets ``inf``; so a host stopped by the cap next to a
    neighbour is free again to move away.

    Args:
        host_pos, host_vel: (A, 2) measured positions (m) and velocities (m/s).
        radius: (A,) host radii, m. nb: the hosts' neighbour set. braking: m/s^2 (> 0).
        floor: smallest cap, m/s (default 0).
        sight: sensing radius, m, or None. When given, space beyond it counts as occupied by a
            neighbour of the host's own radius: every host, whatever it sees, is capped at the
            speed that stops it within ``sight - 2 r`` (no outrunning the sensor).

    Returns:
        (A,) caps in m/s (``inf`` where nothing is ahead and ``sight`` is None).
    """
    offset = nb.mean[:, :, 0, :2] - host_pos[:, None, :]  # (A, K, 2)
    dist = planar_norm(offset)
    speed = planar_norm(host_vel)
    along = np.einsum("akd,ad->ak", offset, host_vel)
    ahead = nb.valid & (along > ahead_cos * dist * speed[:, None]) & (speed[:, None] > 0.0)
    gap = np.maximum(dist - radius[:, None] - nb.radii, 0.0)
    nearest = np.where(ahead, gap, np.inf).min(axis=1, initial=np.inf)
    if sight is not None:
        nearest = np.minimum(nearest, np.maximum(sight - 2.0 * radius, 0.0))
    return np.maximum(floor, np.sqrt(2.0 * braking * nearest))


def braking_barrier_rows(
    host_pos: np.ndarray,
    host_vel: np.ndarray,
    radius: np.ndarray,
    nb: NeighborSet,
    braking: float,
    dt: float,
    q: float,
    margin: float,
    responsibility: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Braking-distance barrier rows ``n . v_1 >= rhs`` on each host's next velocity (m/s).

    :func:`braking_barrier` one step ahead: host and neighbours advanced by ``dt`` at their
    current (estimated) velocities. Args: host_pos, host_vel (A, 2) m, m/s; radius (A,) m;
    the rest as in :func:`braking_barrier`. Returns ``(normals (A, K, 2), rhs (A, K))``.
    """
    mean = nb.mean[:, :, 0]
    return braking_barrier(host_pos[:, None] + dt * host_vel[:, None], host_vel[:, None], radius[:, None],
                           mean[..., :2] + dt * mean[..., 2:], mean[..., 2:], nb.radii, nb.pos_cov,
                           nb.vel_cov[:, :, 0], nb.active, nb.valid, braking, q, margin,
                           responsibility)  # fmt: skip


def braking_barrier(
    host_pos: np.ndarray,
    host_vel: np.ndarray,
    host_radius: np.ndarray,
    nb_pos: np.ndarray,
    nb_vel: np.ndarray,
    nb_radius: np.ndarray,
    pos_cov: np.ndarray,
    vel_cov: np.ndarray,
    active: np.ndarray,
    valid: np.ndarray,
    braking: float,
    q: float,
    margin: float,
    responsibility: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Braking-distance barrier rows ``n . v_i >= rhs`` on a host velocity (m/s).

    The double-integrator safety barrier of Wang, Ames and Egerstedt (T-RO 2017): a pair whose
    closing speed ``c = n . (v_j - v_i)`` along the line of centres (``n`` unit, from the
    neighbour to the host) obeys ``c <= sqrt(2 alpha g)`` can still stop before contact by
    braking at ``alpha`` along that line, where ``g`` is the surface gap. Kept at every step, the
    set of such states is forward invariant for one pair whenever the input bound exceeds
    ``alpha`` (callers use a ``braking`` below the bound for that reason).

    * toward a neighbour that does not avoid (mover, static disc, finished agent, or an agent
      taken over): ``alpha = braking`` and the host takes all of it,
      ``n . v_i >= n . v_j - sqrt(2 braking g)``;
    * toward an agent that also avoids: ``alpha = 2 braking`` (both brake) and the host takes
      the ``responsibility`` share of the excess closing speed
      ``d = n . (v_j - v_ref) - sqrt(4 braking g)`` measured from its reference velocity
      ``v_ref`` (``host_vel``): ``n . v_i >= n . v_ref + responsibility d``.

    Chance constraint: ``g`` is the gap less ``q`` standard deviations of the neighbour's
    position estimate along ``n`` and ``margin``; ``v_j`` is taken ``q`` standard deviations of
    its velocity estimate toward the host. Empty slots get ``rhs = -inf``.

    All arrays broadcast over the same leading shape ``L`` (e.g. (A, K) or (A, K, N)):
    positions and velocities (..., 2) in m and m/s, radii (...) m, covariances (..., 2, 2),
    ``active`` and ``valid`` bool (...). braking: alpha, m/s^2 (> 0); q: standard deviations
    (>= 0); margin: m; responsibility: share in (0, 1].

    Returns:
        ``(normals (L, 2), rhs (L))``.
    """
    offset = host_pos - nb_pos  # neighbour -> host
    dist = planar_norm(offset)
    n = offset / np.maximum(dist, 1e-9)[..., None]
    sd_p = np.sqrt(np.maximum(np.einsum("...d,...de,...e->...", n, pos_cov, n), 0.0))
    sd_v = np.sqrt(np.maximum(np.einsum("...d,...de,...e->...", n, vel_cov, n), 0.0))
    gap = np.maximum(dist - host_radius - nb_radius - margin - q * sd_p, 0.0)
    v_j = np.einsum("...d,...d->...", n, nb_vel) + q * sd_v  # toward the host: the worst case
    v_ref = np.einsum("...d,...d->...", n, host_vel)
    passive = v_j - np.sqrt(2.0 * braking * gap)
    shared = v_ref + responsibility * (v_j - v_ref - np.sqrt(4.0 * braking * gap))
    rhs = np.where(active, shared, passive)
    return n, np.where(valid, rhs, -np.inf)


def feed_tracker(
    tracker, hosts: np.ndarray, neighbor_infos: list[dict], radii: np.ndarray, active: np.ndarray
) -> None:
    """Feed one step's measurements to a team tracker; refresh the radius/"also avoids" lookups.

    Shared by the VO-MPC (``MPCBase._track``) and the safety shield.

    Args:
        tracker: a :class:`baselines.estimation.TeamTracker`.
        hosts: (A,) observing agents' ids. neighbor_infos: their ``infos[agent]["neighbors"]``.
        radii, active: (E,) per entity id lookups, updated in place for the measured targets.
    """
    ids = [nb["ids"] for nb in neighbor_infos]
    counts = [len(x) for x in ids]
    observers = np.repeat(np.asarray(hosts, dtype=int), counts)
    targets = np.concatenate(ids).astype(int) if ids else np.zeros(0, int)
    z = np.concatenate([nb["states"] for nb in neighbor_infos]).reshape(-1, 4) if ids else np.zeros((0, 4))
    flags = [nb.get("active", nb["is_agent"]) for nb in neighbor_infos]
    is_active = np.concatenate(flags).astype(bool) if ids else np.zeros(0, bool)
    if hasattr(tracker, "update_split"):  # an ActivitySplitTracker routes by the flags
        tracker.update_split(observers, targets, z, is_active)
    else:
        tracker.update(observers, targets, z)
    if len(targets):
        radii[targets] = np.concatenate([nb["radii"] for nb in neighbor_infos])
        active[targets] = is_active


class VOConstraintBuilder:
    """Turns host predictions and neighbour predictions into chance-constrained VO rows.

    Args:
        noise: the planner's noise model (host covariance terms).
        dt: sampling time, s.
        delta: risk level per neighbour, step and half-plane, in (0, 1).
        mode: ``"one-sided"`` or ``"paper"`` (both half-planes).
        kappa_cov: ``"relative"`` (host + neighbour covariance, correction 3) or ``"paper"``
            (the host's ``s W_v`` only, the paper's literal kappa).
        time_horizon: the cones are truncated at this many seconds (``inf``: the paper's cone).
        safety_margin: added to r_i + r_j, m.
        position_uncertainty: inflate r_i + r_j by the (1 - position_delta) quantile of the
            relative position error along the line of centres.
        responsibility: share of the correction a host takes toward neighbours that also avoid
            (1: the paper's full responsibility; 0.5: reciprocal, as in RVO/ORCA).
        head_on_band: one-sided mode: collision courses whose miss distance is below this
            fraction of the combined radius pass on the right (:func:`choose_side`).
        position_delta: the risk level of the position inflation (default: ``delta``).
        passive_position_delta: the same toward neighbours that do not avoid (movers, finished
            agents; default: ``position_delta``).
        passive_time_horizon: s, the truncation of the cones toward neighbours that do not avoid
            (movers, static discs, finished agents; default: ``time_horizon``). A neighbour that
            will not turn away is a collision course until the host alone clears it, so its cone
            can be kept longer than a reciprocating agent's.
    """

    def __init__(
        self,
        noise: NoiseSpec,
        dt: float,
        delta: float = 0.1,
        mode: str = "one-sided",
        kappa_cov: str = "relative",
        time_horizon: float = np.inf,
        safety_margin: float = 0.0,
        position_uncertainty: bool = True,
        responsibility: float = 1.0,
        head_on_band: float = 0.0,
        position_delta: float | None = None,
        passive_position_delta: float | None = None,
        passive_time_horizon: float | None = None,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if kappa_cov not in KAPPA_COVS:
            raise ValueError(f"kappa_cov must be one of {KAPPA_COVS}, got {kappa_cov!r}")
        if not 0.0 < float(delta) < 1.0:
            raise ValueError(f"delta must be in (0, 1), got {delta!r}")
        if not time_horizon > 0:
            raise ValueError(f"time_horizon must be > 0 s (inf: the paper's cone), got {time_horizon!r}")
        if not np.isfinite(safety_margin) or safety_margin < 0:
            raise ValueError(f"safety_margin must be >= 0 m, got {safety_margin!r}")
        if not 0.0 < responsibility <= 1.0:
            raise ValueError(f"responsibility must be in (0, 1], got {responsibility!r}")
        self.noise, self.dt = noise, float(dt)
        self.delta, self.mode, self.kappa_cov = float(delta), mode, kappa_cov
        self.time_horizon = float(time_horizon)
        if passive_time_horizon is not None and not passive_time_horizon > 0:
            raise ValueError(f"passive_time_horizon must be > 0 s or None, got {passive_time_horizon!r}")
        self.passive_time_horizon = (self.time_horizon if passive_time_horizon is None
                                     else float(passive_time_horizon))  # fmt: skip
        self.safety_margin = float(safety_margin)
        self.position_uncertainty = bool(position_uncertainty)
        self.responsibility = float(responsibility)
        if not np.isfinite(head_on_band) or head_on_band < 0:
            raise ValueError(f"head_on_band must be a finite number >= 0, got {head_on_band!r}")
        self.head_on_band = float(head_on_band)
        if position_delta is not None and not 0.0 < float(position_delta) < 1.0:
            raise ValueError(f"position_delta must be in (0, 1) or None, got {position_delta!r}")
        self.position_delta = self.delta if position_delta is None else float(position_delta)
        if passive_position_delta is not None and not 0.0 < float(passive_position_delta) < 1.0:
            raise ValueError(
                f"passive_position_delta must be in (0, 1) or None, got {passive_position_delta!r}"
            )
        self.passive_position_delta = (self.position_delta if passive_position_delta is None
                                       else float(passive_position_delta))  # fmt: skip
        self.rows_per_neighbor = 2 if mode == "paper" else 1
        step_v = noise.step_covariance(self.dt)[2:, 2:]
        self._self_v = noise.self_measurement_covariance()[2:, 2:]
        self._step_v = step_v
        self._host_pos_cov = noise.self_measurement_covariance()[:2, :2]
        self._paper_cov = noise.scale * noise.process[2:, 2:]
        self.sides: np.ndarray = np.zeros((0, 0), dtype=np.int8)

    def reset(self, n_agents: int, n_entities: int) -> None:
        """Forget the remembered sides (one per host-neighbour pair)."""
        self.sides = np.zeros((n_agents, n_entities), dtype=np.int8)

    def rows(
        self,
        hosts: np.ndarray,
        host_pred: np.ndarray,
        radius: np.ndarray,
        nb: NeighborSet,
        share_from: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """VO rows for steps 1..N.

        Args:
            hosts: (A,) host agent ids. host_pred: (A, N+1, 4) the host's predicted nominal
                trajectory (previous plan shifted; step 0 = now). radius: (A,) host radii (m).
            nb: the hosts' neighbours (:func:`gather_neighbors`), predicted over the same N.
            share_from: (A, N, 2) host velocities (m/s) that the reciprocal share of the
                deficit (``responsibility < 1``) is measured from; default the velocities of
                ``host_pred`` at steps 1..N. The safety shield passes the measured current
                velocity, so that a proposal cannot move its own half-way target.

        Returns:
            ``(normals (A, K, N, S, 2), rhs (A, K, N, S))``; rows of empty slots never bind.
        """
        A, K, N1 = nb.mean.shape[:3]
        N = N1 - 1
        p_ij = nb.mean[:, :, 1:, :2] - host_pred[:, None, 1:, :2]  # (A, K, N, 2)
        v_j = nb.mean[:, :, 1:, 2:]
        r = radius[:, None] + nb.radii + self.safety_margin  # (A, K)
        if self.position_uncertainty:
            p0 = p_ij[:, :, 0]
            dirn = p0 / np.maximum(planar_norm(p0), 1e-12)[..., None]
            pos_delta = self.position_delta
            if self.passive_position_delta != self.position_delta:
                pos_delta = np.where(nb.active, self.position_delta, self.passive_position_delta)
            r = r + kappa(dirn, self._host_pos_cov + nb.pos_cov, pos_delta)
        r = np.broadcast_to(r[:, :, None], (A, K, N))
        if self.kappa_cov == "relative":
            host_v = self._self_v + np.arange(1, N + 1)[:, None, None] * self._step_v  # (N, 2, 2)
            S = host_v[None, None] + nb.vel_cov
        else:
            S = np.broadcast_to(self._paper_cov, (A, K, N, 2, 2))
        v_rel = host_pred[:, None, 1:, 2:] - v_j  # the previous plan's relative velocities
        cone = collision_cone(p_ij, r)  # (A, K, N), shared by the side rule and the rows
        if self.mode == "one-sided":
            side = self._sides(hosts, nb, v_rel[:, :, 0], p_ij[:, :, 0], r[:, :, 0], _first_step(cone))
            tau = self.time_horizon
            if self.passive_time_horizon != self.time_horizon:
                tau = np.where(nb.active, self.time_horizon, self.passive_time_horizon)[:, :, None]
            normal, offset = truncated_half_plane(p_ij, r, v_rel, np.broadcast_to(side[..., None], (A, K, N)),
                                                  tau, cone=cone)  # fmt: skip
            normals, offsets = normal[..., None, :], offset[..., None]
        else:
            normals, offsets = np.stack([cone.n1, cone.n2], axis=-2), 0.0
        kap = kappa(normals, S[..., None, :, :], self.delta)
        rhs = np.einsum("aknsd,aknd->akns", normals, v_j) + offsets + kap
        if self.responsibility < 1.0:
            # reciprocal sharing with neighbours that also avoid: the host moves its velocity by
            # its share of the deficit; full responsibility toward obstacles and finished agents
            base = host_pred[:, 1:, 2:] if share_from is None else np.asarray(share_from, dtype=float)
            current = np.einsum("aknsd,and->akns", normals, base)
            shared = current + self.responsibility * (rhs - current)
            rhs = np.where(nb.active[:, :, None, None], shared, rhs)
        rhs = np.where(nb.valid[:, :, None, None], rhs, -np.inf)
        return normals, rhs

    def _sides(self, hosts, nb: NeighborSet, v_rel, p_ij, r, cone: Cone) -> np.ndarray:
        """Side per (host, slot): ORCA's sign rule, kept while the previous plan is on it.

        ``v_rel``, ``p_ij``, ``r`` and ``cone`` (``collision_cone(p_ij, r)``) are those of step 1.
        """
        side = choose_side(v_rel, p_ij, r, head_on_band=self.head_on_band)
        ids = np.where(nb.valid, nb.ids, 0)
        prev = self.sides[hosts[:, None], ids]
        prev_normal = side_normal(cone, np.where(prev > 0, prev, 1))
        keep = (prev > 0) & ~cone.overlap & (np.einsum("akd,akd->ak", prev_normal, v_rel) >= 0)
        side = np.where(keep, prev, side)
        hv, sv = np.nonzero(nb.valid)
        self.sides[hosts[hv], nb.ids[hv, sv]] = side[hv, sv]
        return side


def _first_step(cone: Cone) -> Cone:
    """The step-1 slice ``[:, :, 0]`` of an (A, K, N) cone (views, no arithmetic)."""
    return Cone(n1=cone.n1[:, :, 0], n2=cone.n2[:, :, 0], t1=cone.t1[:, :, 0], t2=cone.t2[:, :, 0],
                distance=cone.distance[:, :, 0], overlap=cone.overlap[:, :, 0],
                direction=cone.direction[:, :, 0])  # fmt: skip
