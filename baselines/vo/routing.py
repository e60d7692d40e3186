"""Routes around discs that never move: the reference a planner follows when its straight way is blocked.

A reactive planner that tracks a straight-line reference stops in front of a static disc (or a
wall of them) lying across it: the tracking cost pulls straight ahead, the velocity-obstacle
rows forbid it, and the two balance (a local minimum; docs/design.md s.4, "Routes around static
discs"). The router gives the planner a way around instead. It changes only the reference the
planner tracks, never a constraint, so every safety statement of the planner holds as before;
what it adds is a way out of that deadlock.

Per host and step, the static discs are the obstacles it tracks whose estimated speed plus one
standard deviation is below ``static_speed`` (:meth:`StaticRouter.observe`; agents, finished
or not, are left to the VO rows). When the straight segment from the host to its goal, or to
the end of the environment's reference window, passes closer than ``r_host + r_disc +
block_clearance`` to one of them, the host follows the shortest path to its goal in a
visibility graph of those discs inflated by ``r_host + clearance`` instead
(:func:`shortest_route`), at its nominal speed (:func:`route_window`).

The graph: the start, the goal and ``samples`` points per inflated disc on the polygon that
circumscribes it (so a chord between neighbouring points stays outside the disc), joined where
the segment keeps outside every inflated disc; Dijkstra on segment lengths. Its path is within
``1 / cos(pi / samples) - 1`` (2% at 16 samples) of the shortest among the discs, and
outside every one of them by construction, except that the first and last legs may pass a disc
that holds the host (or the goal) just inside that point, so a host standing in a disc's
margin can still leave it.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from baselines.vo.geometry import closest_approach, closest_approach_time

__all__ = [
    "DEFAULT_CLEARANCE",
    "STATIC_SPEED",
    "StaticRouter",
    "route_window",
    "segments_clear",
    "shortest_route",
]

#: m, added to r_host + r_disc around every static disc (the VO rows keep 0.05 m plus the
#: position-error quantile; a route that passes just outside those would graze them).
DEFAULT_CLEARANCE = 0.25
#: m, the same in the test of whether the straight way is blocked: a way that passes a disc by
#: more than this is left to the VO rows (which keep 0.05 m plus the position-error quantile).
DEFAULT_BLOCK_CLEARANCE = 0.1
#: s and m/s: a blocked host is routed once it has got closer to its goal at less than this
#: speed over this long (0 s: at once), and stays routed while its straight way stays blocked.
DEFAULT_STALL_TIME = 1.0
DEFAULT_STALL_SPEED = 0.1
#: m/s, an obstacle whose estimated speed plus one standard deviation is below this is static (the
#: filters' velocity deviation settles near 0.055 m/s at noise x1 and 0.11 m/s at x4; movers of
#: the stress family run at 0.3 m/s and more).
STATIC_SPEED = 0.25
#: points per disc in the visibility graph.
DEFAULT_SAMPLES = 16
#: shrink factor of a disc that holds the start or the goal (just inside the point).
_INSIDE = 0.999


def _just_inside(radii: np.ndarray, point: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """``radii`` (m,) with each disc that holds ``point`` (2,) shrunk to just inside it, m."""
    return np.minimum(radii, _INSIDE * np.hypot(*(point - centres).T))


def segments_clear(a: np.ndarray, b: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(S,) bool: whether each segment ``a[s] -> b[s]`` (S, 2), m, keeps at least ``radii`` (m,)
    from every centre (m, 2)."""
    if not len(radii):
        return np.ones(len(a), dtype=bool)
    gap = closest_approach(centres[None, :, :] - a[:, None, :], (b - a)[:, None, :], 1.0)  # (S, m)
    return (gap >= radii[None, :]).all(axis=1)


def shortest_route(
    start: np.ndarray,
    goal: np.ndarray,
    centres: np.ndarray,
    radii: np.ndarray,
    samples: int = DEFAULT_SAMPLES,
) -> np.ndarray | None:
    """(P, 2) waypoints from ``start`` to ``goal`` (m) outside the discs; None if they wall the goal off.

    ``centres`` (m, 2) and ``radii`` (m,) are the inflated discs (m). The start itself is the
    first waypoint and the goal the last; a straight segment that is clear gives ``[start, goal]``.
    """
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    centres = np.asarray(centres, dtype=float).reshape(-1, 2)
    radii = np.asarray(radii, dtype=float).reshape(-1)
    # an edge at the start (the goal) may pass a disc that holds that point just inside it
    from_start, to_goal = _just_inside(radii, start, centres), _just_inside(radii, goal, centres)
    if segments_clear(start[None], goal[None], centres, np.minimum(from_start, to_goal))[0]:
        return np.stack([start, goal])
    angles = 2.0 * math.pi * np.arange(samples) / samples
    # the polygon circumscribing each disc, a hair larger so that its sides clear it in floating point
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1) * ((1.0 + 1e-9) / math.cos(math.pi / samples))
    points = (centres[:, None, :] + radii[:, None, None] * ring[None]).reshape(-1, 2)
    inside = (np.hypot(*(points[:, None, :] - centres[None]).transpose(2, 0, 1)) < radii[None]).any(axis=1)
    nodes = np.vstack([start, goal, points[~inside]])
    n = len(nodes)
    i, j = np.triu_indices(n, k=1)
    clear = np.zeros(len(i), dtype=bool)  # the start (0) and the goal (1) come first; 0-1 is not clear
    for which, limit in ((i == 0) & (j > 1), from_start), ((i == 1) & (j > 1), to_goal), ((i > 1), radii):
        clear[which] = segments_clear(nodes[i[which]], nodes[j[which]], centres, limit)
    i, j = i[clear], j[clear]
    length = np.hypot(*(nodes[j] - nodes[i]).T)
    adjacency: list[list[tuple[int, float]]] = [[] for _ in range(n)]
    for a, b, w in zip(i.tolist(), j.tolist(), length.tolist(), strict=True):
        adjacency[a].append((b, w))
        adjacency[b].append((a, w))
    best = np.full(n, np.inf)
    previous = np.full(n, -1)
    best[0] = 0.0
    heap = [(0.0, 0)]
    while heap:
        d, a = heapq.heappop(heap)
        if a == 1:
            break
        if d > best[a]:
            continue
        for b, w in adjacency[a]:
            if d + w < best[b]:
                best[b], previous[b] = d + w, a
                heapq.heappush(heap, (d + w, b))
    if not np.isfinite(best[1]):
        return None
    order = [1]
    while order[-1] != 0:
        order.append(int(previous[order[-1]]))
    return nodes[order[::-1]]


def route_window(path: np.ndarray, speed: float, horizon: int, dt: float) -> np.ndarray:
    """(horizon + 1, 4) reference states along ``path`` (P, 2) from its first point at ``speed`` m/s.

    Step ``k`` sits at arc length ``min(L, speed k dt)`` with velocity ``speed`` along the path;
    at the end (the goal) the velocity is zero.
    """
    seg = np.diff(path, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    keep = seg_len > 0.0
    seg, seg_len = seg[keep], seg_len[keep]
    out = np.zeros((horizon + 1, 4))
    if not len(seg_len):
        out[:, :2] = path[-1]
        return out
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    s = np.minimum(cum[-1], speed * dt * np.arange(horizon + 1))
    k = np.minimum(np.searchsorted(cum, s, side="right") - 1, len(seg_len) - 1)
    unit = seg / seg_len[:, None]
    out[:, :2] = path[:-1][keep][k] + (s - cum[k])[:, None] * unit[k]
    out[:, 2:] = np.where((s < cum[-1])[:, None], speed * unit[k], 0.0)
    return out


class StaticRouter:
    """Per-host static discs and the routed reference windows of a team.

    Args:
        clearance: m, added to r_host + r_disc around each static disc on a route.
        block_clearance: m, the same in the test of whether the straight way is blocked.
        static_speed: m/s, an obstacle whose estimated speed plus one standard deviation is
            below this is static.
        samples: points per disc in the visibility graph.
        stall_time, stall_speed: s and m/s; a blocked host is routed once it has come less than
            ``stall_speed x stall_time`` closer to its goal over ``stall_time`` (0 s: at once).
    """

    def __init__(self, clearance: float = DEFAULT_CLEARANCE, block_clearance: float = DEFAULT_BLOCK_CLEARANCE,
                 static_speed: float = STATIC_SPEED, samples: int = DEFAULT_SAMPLES,
                 stall_time: float = DEFAULT_STALL_TIME,
                 stall_speed: float = DEFAULT_STALL_SPEED) -> None:  # fmt: skip
        self.clearance, self.block_clearance = float(clearance), float(block_clearance)
        self.stall_time, self.stall_speed = float(stall_time), float(stall_speed)
        self.static_speed, self.samples = float(static_speed), int(samples)
        self.reset(0)

    def reset(self, n_agents: int) -> None:
        """New episode of ``n_agents`` agents (entity ids from ``n_agents`` on are obstacles)."""
        self.n_agents = int(n_agents)
        self.discs: list[dict[int, tuple[float, float, float]]] = [{} for _ in range(n_agents)]
        self.nominal_speed = np.zeros(n_agents)
        self._cache: dict[int, tuple[tuple[int, ...], np.ndarray]] = {}
        self.routed = np.zeros(n_agents, dtype=bool)
        self.stalled = np.zeros(n_agents, dtype=np.int64)  # steps blocked in the current window
        self.window_start = np.zeros(n_agents)  # m, distance to the goal when that window began

    def observe(self, hosts: np.ndarray, ids: np.ndarray, valid: np.ndarray, states: np.ndarray,
                vel_cov: np.ndarray, radii: np.ndarray) -> None:  # fmt: skip
        """Take the hosts' static discs from this step's neighbour estimates.

        A neighbour counts when it is an obstacle (entity id ``>= n_agents``) whose estimated
        speed plus one standard deviation is below ``static_speed``; a disc seen slow once
        but not now (out of view, or found moving) is dropped.

        Args:
            hosts: (A,) agent ids. ids, valid: (A, K) neighbour slots (entity ids, used).
            states: (A, K, 4) estimated [p, v] now. vel_cov: (A, K, 2, 2) their velocity
                covariance, m^2/s^2. radii: (A, K) m.
        """
        for i in hosts.tolist():
            self.discs[i] = {}
        obstacle = valid & (ids >= self.n_agents)
        if not obstacle.any():
            return
        rows, slots = np.nonzero(obstacle)
        sigma = np.sqrt(np.clip(np.linalg.eigvalsh(vel_cov[rows, slots])[:, -1], 0.0, None))  # the worst axis
        slow = np.hypot(states[rows, slots, 2], states[rows, slots, 3]) + sigma < self.static_speed
        for a, k in zip(rows[slow].tolist(), slots[slow].tolist(), strict=True):
            self.discs[int(hosts[a])][int(ids[a, k])] = (float(states[a, k, 0]), float(states[a, k, 1]),
                                                       float(radii[a, k]))  # fmt: skip

    def windows(self, hosts: np.ndarray, x0: np.ndarray, radius: np.ndarray, goals: np.ndarray,
                reference: np.ndarray, dt: float) -> np.ndarray:  # fmt: skip
        """(A, N+1, 4) the reference windows, routed where the straight way is blocked.

        ``x0`` (A, 4) measured states, ``radius`` (A,) m, ``goals`` (A, 2), ``reference`` (A, N+1, 4)
        the environment's windows (returned rows unchanged where nothing blocks).
        """
        speed = np.hypot(reference[..., 2], reference[..., 3]).max(axis=1)
        self.nominal_speed[hosts] = np.maximum(self.nominal_speed[hosts], speed)
        out = reference
        horizon = reference.shape[1] - 1
        window = max(1, round(self.stall_time / dt))  # steps over which progress is measured
        for row, i in enumerate(hosts.tolist()):
            seen = self.discs[i]
            was_routed, self.routed[i] = self.routed[i], False
            if not seen:
                self.stalled[i] = 0
                continue
            keys = tuple(sorted(seen))
            disc = np.array([seen[k] for k in keys])
            centres = disc[:, :2]
            radii = disc[:, 2] + radius[row] + self.clearance
            p = x0[row, :2]
            ends = np.stack([goals[row], reference[row, -1, :2]])
            shrunk = disc[:, 2] + radius[row] + self.block_clearance
            for q in (p, *ends):  # a disc holding the host or an end passes just inside it
                shrunk = _just_inside(shrunk, q, centres)
            if segments_clear(np.stack([p, p]), ends, centres, shrunk).all():
                self.stalled[i] = 0
                continue
            if not was_routed and self.stall_time > 0.0 and not self._stalled(i, p, goals[row], window, dt):
                continue  # blocked, but still getting closer (the rows may yet find a way)
            path = self._route(i, keys, p, goals[row], centres, radii)
            if path is None or self.nominal_speed[i] <= 0.0:
                continue
            if out is reference:
                out = reference.copy()
            out[row] = route_window(path, float(self.nominal_speed[i]), horizon, dt)
            self.routed[i] = True
        return out

    def _stalled(self, host: int, p: np.ndarray, goal: np.ndarray, window: int, dt: float) -> bool:
        """Count one more blocked step; True once the host, blocked for ``window`` steps, got
        less than ``stall_speed x window dt`` closer to its goal over them (else a new window)."""
        distance = float(np.hypot(*(goal - p)))
        if self.stalled[host] == 0:
            self.window_start[host] = distance
        self.stalled[host] += 1
        if self.stalled[host] < window:
            return False
        if self.window_start[host] - distance < self.stall_speed * window * dt:
            return True
        self.stalled[host] = 0
        return False

    def _route(self, host: int, keys: tuple[int, ...], p: np.ndarray, goal: np.ndarray, centres: np.ndarray,
               radii: np.ndarray) -> np.ndarray | None:  # fmt: skip
        """The host's route from ``p``: the cached one (from where ``p`` now projects on it) while
        it sees the same static discs, else a new one."""
        cached = self._cache.get(host)
        if cached is not None and cached[0] == keys:
            path = _from_nearest(cached[1], p)
            if path is not None:
                return path
        path = shortest_route(p, goal, centres, radii, self.samples)
        if path is None:
            self._cache.pop(host, None)
            return None
        self._cache[host] = (keys, path)
        return path


#: m, a host farther than this from its cached route plans a new one.
_OFF_ROUTE = 0.3


def _from_nearest(path: np.ndarray, p: np.ndarray) -> np.ndarray | None:
    """``path`` from the point nearest ``p`` on it (``p`` itself first); None if ``p`` is farther
    than ``_OFF_ROUTE`` from it."""
    a, d = path[:-1], np.diff(path, axis=0)
    foot = a + closest_approach_time(p - a, d, 1.0)[:, None] * d
    dist = np.hypot(*(foot - p).T)
    k = int(np.argmin(dist))
    if dist[k] > _OFF_ROUTE:
        return None
    return np.vstack([p, foot[k], path[k + 1 :]])
