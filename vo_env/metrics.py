"""Episode metrics, computed from the true state (never from what agents measured).

A collision is a centre distance below r_i + r_j between two agents or between an agent and an
obstacle (docs/design.md s.6); obstacle-obstacle contacts do not count. An agent has reached its
goal when its centre is within the goal tolerance; its time to goal is the first such time.

Each collision (the onset of a contact between one pair) is also counted by kind
(:data:`COLLISION_KINDS`): two agents; an agent and a moving obstacle; an agent and a static one
(zero velocity); or a mover striking an agent that had already finished and holds its position.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.spatial import cKDTree

from vo_env.sensing import BRUTE_FORCE_MAX, center_distances, observer_distances

#: For teams larger than BRUTE_FORCE_MAX, clearances are computed exactly only for pairs
#: closer than this many metres beyond the sum of the two largest radii (larger ones are
#: irrelevant to safety); ``min_clearance`` saturates at this value.
CLEARANCE_HORIZON = 1.0

#: The kinds a collision is counted under (``summary()["collisions_by_kind"]``).
COLLISION_KINDS = ("agent-agent", "agent-mover", "agent-static", "mover-parked")


def pairwise_distances(positions: np.ndarray) -> np.ndarray:
    """Centre distances (m) between agents at ``positions`` (..., n, 2); (..., n, n), diag +inf."""
    pos = np.asarray(positions, dtype=float)
    if pos.shape[-1:] != (2,):
        raise ValueError(f"positions must have shape (..., n, 2), got {pos.shape}")
    dist = center_distances(pos, pos)
    n = pos.shape[-2]
    dist[..., np.arange(n), np.arange(n)] = np.inf
    return dist


def clearance(positions: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Surface gaps ``|p_i - p_j| - r_i - r_j`` (m), (..., n, n), diagonal +inf; < 0 = collision.

    ``positions`` (..., n, 2), ``radii`` (..., n) or scalar.
    """
    dist = pairwise_distances(positions)
    rad = np.broadcast_to(np.asarray(radii, dtype=float), dist.shape[:-1])
    return dist - rad[..., :, None] - rad[..., None, :]


def close_pairs(
    positions: np.ndarray, radii: np.ndarray, n_agents: int, margin: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Pairs (i < j, i an agent) whose clearance is below ``margin``, and the smallest distance.

    Args:
        positions: (E, 2) entity positions, agents first (m). radii: (E,) m.
        n_agents: entities ``0..n_agents-1`` are agents, the rest obstacles.

    Returns:
        (i, j, centre_distance, min_distance): the pairs with d - r_i - r_j < margin, and the
        smallest centre distance over all agent-agent and agent-obstacle pairs (exact).
    """
    n_entities = len(positions)
    if n_entities <= BRUTE_FORCE_MAX:
        d = pairwise_distances(positions)
        d[n_agents:, n_agents:] = np.inf
        clear = d - radii[:, None] - radii[None, :]
        mask = (clear < margin) & _upper_triangle(n_entities)
        i, j = np.nonzero(mask)
        return i, j, d[i, j], float(d.min()) if n_entities > 1 else np.inf
    tree = cKDTree(positions)
    nearest, _ = tree.query(positions[:n_agents], k=2)
    min_distance = float(nearest[:, 1].min())
    pairs = tree.query_pairs(r=2.0 * float(radii.max()) + margin, output_type="ndarray")
    if len(pairs) == 0:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty, np.zeros(0), min_distance
    i, j = pairs.min(axis=1), pairs.max(axis=1)
    keep = i < n_agents
    i, j = i[keep], j[keep]
    d = np.linalg.norm(positions[i] - positions[j], axis=1)
    keep = d - radii[i] - radii[j] < margin
    return i[keep], j[keep], d[keep], min_distance


def batched_contacts(
    positions: np.ndarray,
    radii: np.ndarray,
    present: np.ndarray,
    n_agents: int,
    margin: float = CLEARANCE_HORIZON,
    distances: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Which agents touch another entity, in each of B worlds at once.

    Args:
        positions: (B, E, 2) entity slots, agents first (m); radii: (B, E) m; present: (B, E)
            bool (absent slots touch no one); n_agents: the agent slots per world.
        distances: optional (B, n_agents, E) :func:`vo_env.sensing.observer_distances` of
            ``positions`` if the caller has them (brute-force sizes only).

    Returns:
        (collided, nearest): (B, n_agents) bool, agents in collision now (with an agent or an
        obstacle; obstacle-obstacle contacts do not count), and each agent's smallest clearance
        to any other entity, capped at ``margin`` (m). Clearances subtract the lower slot's radius
        first, as :func:`close_pairs` does, so both give the same answers bit for bit.
    """
    b, n_entities = positions.shape[:2]
    if n_entities > BRUTE_FORCE_MAX:
        collided = np.zeros((b, n_agents), dtype=bool)
        nearest = np.full((b, n_agents), margin)
        for w in range(b):
            slots = np.flatnonzero(present[w])  # the present agents first, then the obstacles
            n_w = int(np.count_nonzero(slots < n_agents))
            pair_radii = radii[w, slots]
            i, j, d, _ = close_pairs(positions[w, slots], pair_radii, n_w, margin)
            agents = slots[:n_w]
            collided[w, agents], nearest[w, agents], _, _ = pair_contacts(i, j, d, pair_radii, n_w, margin)
        return collided, nearest
    if distances is None:
        distances = observer_distances(positions, n_agents, present)
    # (d - r_i) - r_j with i the lower slot: direct for j > i (every obstacle), and in the agent
    # block the mirror image of the j > i entry (distances are symmetric bit for bit)
    clear = distances - radii[:, :n_agents, None]
    clear -= radii[:, None, :]
    block = clear[:, :, :n_agents]
    np.copyto(block, block.swapaxes(1, 2).copy(), where=_lower_triangle(n_agents))
    agents_present = present[:, :n_agents]
    smallest = clear.min(axis=-1)  # one pass serves both answers (no NaN: absent slots are +inf)
    collided = (smallest < 0.0) & agents_present
    return collided, np.where(agents_present, np.minimum(smallest, margin), margin)


def pair_contacts(
    i: np.ndarray, j: np.ndarray, d: np.ndarray, radii: np.ndarray, n_agents: int, margin: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What the close pairs of :func:`close_pairs` say about each agent.

    Returns:
        (collided, nearest, clear, contact): (n_agents,) bool in contact with anyone,
        (n_agents,) smallest clearance capped at ``margin`` (m), and per pair its clearance
        ``(d - r_i) - r_j`` (m) and whether it is a contact.
    """
    nearest = np.full(n_agents, margin)
    collided = np.zeros(n_agents, dtype=bool)
    clear = d - radii[i] - radii[j]
    contact = clear < 0.0
    if len(d):
        np.minimum.at(nearest, i, clear)
        agent_j = j < n_agents
        np.minimum.at(nearest, j[agent_j], clear[agent_j])
        collided[i[contact]] = True
        collided[j[contact & agent_j]] = True
    return collided, nearest, clear, contact


@lru_cache(maxsize=16)
def _lower_triangle(n: int) -> np.ndarray:
    """(n, n) read-only bool mask of the pairs (i, j) with j < i."""
    mask = np.tril(np.ones((n, n), dtype=bool), k=-1)
    mask.flags.writeable = False
    return mask


@lru_cache(maxsize=16)
def _upper_triangle(n: int) -> np.ndarray:
    """(n, n) read-only bool mask of the pairs i < j."""
    mask = np.triu(np.ones((n, n), dtype=bool), k=1)
    mask.flags.writeable = False
    return mask


@dataclass
class EpisodeStats:
    """Accumulates the per-episode safety and performance metrics, step by step.

    Call :meth:`update` after every step (and once at reset) with the true state.
    """

    n_agents: int
    radii: np.ndarray
    dt: float
    goal_tolerance: float
    steps: int = 0
    collision_events: int = 0  # number of pair-collision onsets
    collision_steps: int = 0  # steps with at least one collision
    min_distance: float = np.inf  # smallest centre distance (m)
    min_clearance: float = np.inf  # smallest distance - r_i - r_j (m)
    time_to_goal: np.ndarray = field(default=None)  # type: ignore[assignment]
    path_length: np.ndarray = field(default=None)  # type: ignore[assignment]
    effort: np.ndarray = field(default=None)  # type: ignore[assignment]
    colliding_agents: np.ndarray = field(default=None)  # type: ignore[assignment]
    static_obstacles: np.ndarray | None = None  # (m,) bool: obstacles that never move
    collisions_by_kind: dict = field(default_factory=lambda: dict.fromkeys(COLLISION_KINDS, 0))
    #: every contact onset as (step, agent, other entity slot, kind); step 0 is the reset
    onset_log: list = field(default_factory=list)
    _in_contact: set = field(default_factory=set)
    _last_pos: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.radii = np.asarray(self.radii, float)
        self.time_to_goal = np.full(self.n_agents, np.nan)
        self.path_length = np.zeros(self.n_agents)
        self.effort = np.zeros(self.n_agents)
        self.colliding_agents = np.zeros(self.n_agents, dtype=bool)

    def update(
        self,
        positions: np.ndarray,
        goals: np.ndarray,
        actions: np.ndarray | None = None,
        *,
        goal_distance: np.ndarray | None = None,
        action_sq: np.ndarray | None = None,
        parked: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Record one time step.

        Args:
            positions: (E, 2) true positions of all entities, agents first (m).
            goals: (n, 2) goal positions (m).
            actions: (n, 2) applied accelerations of this step (m/s^2), None at reset.
            goal_distance: optional (n,) ``|p_i - goal_i|`` if the caller has it already (m).
            action_sq: optional (n,) ``|u_i|^2`` of ``actions`` if the caller has it already.
            parked: optional (n,) bool, agents that have finished and hold their position.

        Returns:
            (collided, nearest_clearance): (n,) bool, agents in collision now, and (n,) each
            agent's smallest clearance to any other entity (capped at CLEARANCE_HORIZON).
        """
        n = self.n_agents
        margin = CLEARANCE_HORIZON
        i, j, d, dmin = close_pairs(positions, self.radii, n, margin)
        collided, nearest, clear, contact = pair_contacts(i, j, d, self.radii, n, margin)
        if len(d):
            pairs_now = set(zip(i[contact].tolist(), j[contact].tolist(), strict=True))
            self.min_clearance = min(self.min_clearance, float(clear.min()))
        else:
            pairs_now = set()
            self.min_clearance = min(self.min_clearance, margin)
        if pairs_now or self._in_contact:
            onsets = pairs_now - self._in_contact
            self.collision_events += len(onsets)
            step = self.steps + (self._last_pos is not None)  # this update's step (counted below)
            for a, b in sorted(onsets):
                kind = self._kind(a, b, parked)
                self.collisions_by_kind[kind] += 1
                self.onset_log.append((step, a, b, kind))
            self._in_contact = pairs_now
            self.collision_steps += bool(pairs_now)
            self.colliding_agents |= collided
        self.min_distance = min(self.min_distance, dmin)
        agent_pos = positions[:n]
        if self._last_pos is not None:
            step = agent_pos - self._last_pos
            self.path_length += np.sqrt(np.add.reduce(step * step, axis=1))  # = norm(step, axis=1)
            self.steps += 1
        if actions is not None:
            if action_sq is None:
                action_sq = np.einsum("ij,ij->i", actions, actions)
            self.effort += action_sq * self.dt
        self._last_pos = agent_pos.copy()
        if goal_distance is None:
            to_goal = agent_pos - goals
            goal_distance = np.sqrt(np.add.reduce(to_goal * to_goal, axis=1))  # = norm(to_goal, axis=1)
        at_goal = goal_distance <= self.goal_tolerance
        first = at_goal & np.isnan(self.time_to_goal)
        if first.any():
            self.time_to_goal[first] = self.steps * self.dt
        self._at_goal = at_goal
        return collided, nearest

    def _kind(self, agent: int, other: int, parked: np.ndarray | None) -> str:
        """The kind of a contact between ``agent`` (an agent) and entity ``other``."""
        if other < self.n_agents:
            return "agent-agent"
        k = other - self.n_agents
        if self.static_obstacles is not None and self.static_obstacles[k]:
            return "agent-static"
        return "mover-parked" if parked is not None and parked[agent] else "agent-mover"

    def summary(self) -> dict:
        """Plain-JSON dict of this episode's metrics."""
        ttg = self.time_to_goal
        reached_ever = ~np.isnan(ttg)
        at_goal = getattr(self, "_at_goal", np.zeros(self.n_agents, bool))
        return {
            "steps": self.steps,
            "duration": self.steps * self.dt,
            "success": self.collision_events == 0,
            "goal_reached": bool(at_goal.all()),
            "agents_at_goal": int(at_goal.sum()),
            "collisions": self.collision_events,
            "collisions_by_kind": dict(self.collisions_by_kind),
            "collision_steps": self.collision_steps,
            "agents_in_collision": int(self.colliding_agents.sum()),
            "min_distance": _finite_or_none(self.min_distance),
            "min_clearance": _finite_or_none(self.min_clearance),
            "time_to_goal": [None if np.isnan(t) else float(t) for t in ttg],
            "mean_time_to_goal": float(ttg[reached_ever].mean()) if reached_ever.any() else None,
            "max_time_to_goal": float(ttg.max()) if reached_ever.all() else None,
            "path_length": [float(x) for x in self.path_length],
            "effort": [float(x) for x in self.effort],
        }


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None
