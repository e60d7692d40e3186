"""Scenarios: who starts where, where they go, how fast the reference moves, and when it ends.

A :class:`Scenario` is plain data. Generated scenarios (``circle``, ``random``, ``crossing``,
``movers`` ...) are built by functions that take a NumPy generator, so that ``reset(seed=...)``
of the environment reproduces them. The simulator does physics; the scenario decides starts,
goals, radii, the reference trajectory, the goal tolerance, the reward weights and the step limit.

The catalogue of named families (``SCENARIOS``, ``make_scenario``) is :mod:`vo_env.catalogue`.

=========  ======  ===========================================================================
name       agents  layout
=========  ======  ===========================================================================
paper1     6       the paper's scenario 1: mirror along one axis
paper2     6       the paper's scenario 2: mirror through the origin
paper3     12      the paper's scenario 3: mirror along one axis
paper4     12      the paper's scenario 4: mirror through the origin (the paper's Table)
circle     n       antipodal swap on a circle sized so starts do not crowd (``n_agents``)
random     n       seeded start/goal pairs with a minimum clearance (``n_agents``)
crossing   n       two perpendicular streams crossing at the origin (``n_agents``)
movers     n       circle swap plus non-cooperative constant-velocity obstacles
stress     2-64    a whole scene drawn from each reset seed (:mod:`vo_env.stress`)
=========  ======  ===========================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np
from scipy.spatial import cKDTree

from vo_env.validation import MAX_AGENTS, MAX_MAGNITUDE, MAX_STEPS, integer, number, positive

DEFAULT_DT = 0.05
DEFAULT_REFERENCE_DURATION = 10.0
DEFAULT_RADIUS = 0.1
DEFAULT_GOAL_TOLERANCE = 0.1


@dataclass(frozen=True)
class RewardSpec:
    """Per-agent reward weights (see the environment's docstring for the formula)."""

    progress: float = 1.0  # per metre of distance-to-goal decrease
    collision: float = -10.0  # once per step in collision
    effort: float = -0.001  # times |u|^2 (m^2/s^4) per step
    goal: float = 10.0  # once, on reaching the goal
    at_goal: float = 0.0  # per step an agent still acting is at its goal (terminate_on_goal=False)

    def step_rewards(
        self,
        progress: np.ndarray,
        collided: np.ndarray,
        action_sq: np.ndarray,
        reached_now: np.ndarray,
        at_goal: np.ndarray,
    ) -> np.ndarray:
        """Per-agent rewards of one step; every argument has the agents' shape, (n,) or (B, N).

        ``progress``: decrease of the distance to goal (m); ``collided``: in collision now;
        ``action_sq``: |u|^2 (m^2/s^4); ``reached_now``: reached the goal this step;
        ``at_goal``: acting and at the goal.
        """
        return (
            self.progress * progress
            + self.collision * collided
            + self.effort * action_sq
            + self.goal * reached_now
            + self.at_goal * at_goal
        )


#: The names of the reward weights (scenario files and the env's ``reward`` option accept these).
REWARD_WEIGHTS = frozenset(f.name for f in fields(RewardSpec))


@dataclass(frozen=True)
class Scenario:
    """A multi-agent planning problem.

    Attributes:
        name: human-readable name.
        starts: (n, 2) start positions, m. Agents start at rest.
        goals: (n, 2) goal positions, m.
        radii: (n,) agent radii, m.
        dt: sampling time, s.
        reference_duration: time the straight-line reference takes from start to goal, s.
        max_steps: episode length limit (truncation), steps.
        goal_tolerance: an agent has reached its goal within this centre distance, m.
        obstacle_starts, obstacle_velocities, obstacle_radii: (m, 2), (m, 2), (m,) of
            non-cooperative movers that keep a constant velocity and avoid no one.
        reward: reward weights.
    """

    name: str
    starts: np.ndarray
    goals: np.ndarray
    radii: np.ndarray
    dt: float = DEFAULT_DT
    reference_duration: float = DEFAULT_REFERENCE_DURATION
    max_steps: int = 0  # 0: 1.5 x the reference duration
    goal_tolerance: float = DEFAULT_GOAL_TOLERANCE
    obstacle_starts: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    obstacle_velocities: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    obstacle_radii: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reward: RewardSpec = field(default_factory=RewardSpec)

    def __post_init__(self) -> None:
        def arr(name: str, shape_tail: tuple[int, ...]) -> np.ndarray:
            a = np.array(getattr(self, name), dtype=float)
            if a.ndim == 0 and not shape_tail:
                raise ValueError(f"scenario {self.name!r}: {name} must be an array")
            if a.shape[1:] != shape_tail or a.ndim != 1 + len(shape_tail):
                raise ValueError(
                    f"scenario {self.name!r}: {name} must have shape (n, {', '.join(map(str, shape_tail))})"
                    if shape_tail
                    else f"scenario {self.name!r}: {name} must have shape (n,), got {a.shape}"
                )
            if not np.all(np.isfinite(a)):
                raise ValueError(f"scenario {self.name!r}: {name} contains NaN or inf")
            if a.size and np.abs(a).max() > MAX_MAGNITUDE:
                raise ValueError(f"scenario {self.name!r}: {name} has a value beyond {MAX_MAGNITUDE:g} "
                                 f"(m, m/s): {np.abs(a).max():g}")  # fmt: skip
            a.setflags(write=False)
            object.__setattr__(self, name, a)
            return a

        starts = arr("starts", (2,))
        goals = arr("goals", (2,))
        radii = arr("radii", ())
        n = len(starts)
        if n == 0:
            raise ValueError(f"scenario {self.name!r}: needs at least one agent")
        if n > MAX_AGENTS:
            raise ValueError(f"scenario {self.name!r}: {n} agents; at most {MAX_AGENTS} are supported")
        if goals.shape != starts.shape or radii.shape != (n,):
            raise ValueError(
                f"scenario {self.name!r}: starts {starts.shape}, goals {goals.shape} and radii "
                f"{radii.shape} disagree on the number of agents"
            )
        if np.any(radii <= 0):
            raise ValueError(f"scenario {self.name!r}: radii must be positive, got {radii.min()}")
        ostarts = arr("obstacle_starts", (2,))
        ovel = arr("obstacle_velocities", (2,))
        orad = arr("obstacle_radii", ())
        if not (len(ostarts) == len(ovel) == len(orad)):
            raise ValueError(f"scenario {self.name!r}: obstacle arrays disagree in length")
        if np.any(orad <= 0):
            raise ValueError(f"scenario {self.name!r}: obstacle radii must be positive")
        for key, unit in (("dt", "s"), ("reference_duration", "s"), ("goal_tolerance", "m")):
            value = positive(f"scenario {self.name!r}: {key}", getattr(self, key), unit=unit)
            object.__setattr__(self, key, value)
        steps = integer(f"scenario {self.name!r}: max_steps", self.max_steps, minimum=0, maximum=MAX_STEPS)
        if steps == 0:
            derived = 1.5 * self.reference_duration / self.dt
            if derived > MAX_STEPS:
                raise ValueError(
                    f"scenario {self.name!r}: dt = {self.dt:g} s gives {derived:.3g} steps for a "
                    f"{self.reference_duration:g} s reference; at most {MAX_STEPS} are supported "
                    "(use a larger dt or set max_steps)"
                )
            steps = max(1, math.ceil(derived))
        object.__setattr__(self, "max_steps", steps)
        overlap = first_overlap(np.vstack([starts, ostarts]), np.concatenate([radii, orad]))
        if overlap is not None:
            i, j = overlap
            raise ValueError(f"scenario {self.name!r}: start positions of entities {i} and {j} overlap")
        overlap = first_overlap(goals, radii)
        if overlap is not None:
            raise ValueError(f"scenario {self.name!r}: goals of agents {overlap[0]} and {overlap[1]} overlap")
        static = static_obstacle_mask(ovel)
        blocked = first_contact(goals, radii, ostarts[static], orad[static])
        if blocked is not None:
            k = int(np.flatnonzero(static)[blocked[1]])
            raise ValueError(
                f"scenario {self.name!r}: the goal of agent {blocked[0]} lies on static obstacle {k}"
            )

    @property
    def n_agents(self) -> int:
        return len(self.starts)

    @property
    def n_obstacles(self) -> int:
        return len(self.obstacle_starts)

    @property
    def static_obstacles(self) -> np.ndarray:
        """(m,) bool: the obstacles that never move (zero velocity)."""
        return static_obstacle_mask(self.obstacle_velocities)

    def reference_velocity(self) -> np.ndarray:
        """(n, 2) constant reference velocity while the reference moves, m/s."""
        return (self.goals - self.starts) / self.reference_duration

    def reference_states(self, step: int, horizon: int) -> np.ndarray:
        """Reference states for steps ``step .. step + horizon``, shape (n, horizon + 1, 4).

        The straight line from start to goal traversed at constant speed over the reference
        duration, then held at the goal (zero velocity).
        """
        t = (step + np.arange(horizon + 1)) * self.dt
        return straight_line_reference(self.starts[:, None, :], self.goals[:, None, :],
                                       self.reference_velocity()[:, None, :], self.reference_duration,
                                       t[None, :])  # fmt: skip

    def with_options(self, **changes) -> Scenario:
        return replace(self, **changes)


def straight_line_reference(
    starts: np.ndarray, goals: np.ndarray, velocity: np.ndarray, duration: float | np.ndarray, t: np.ndarray
) -> np.ndarray:
    """Reference states [p, v] at times ``t`` (s) of the start-to-goal line traversed in ``duration``.

    ``starts``, ``goals``, ``velocity`` (m, m, m/s) have shape (..., 2); ``duration`` and ``t``
    broadcast against their leading axes. Held at the goal (zero velocity) from ``duration`` on.
    """
    frac = np.clip(t / duration, 0.0, 1.0)
    pos = starts + (goals - starts) * frac[..., None]
    vel = np.where((t < duration)[..., None], velocity, 0.0)
    return np.concatenate([pos, vel], axis=-1)


#: Discs handled per KD-tree ball query in :func:`first_overlap` (bounds its memory).
_QUERY_CHUNK = 4096


def static_obstacle_mask(velocities: np.ndarray) -> np.ndarray:
    """(m,) bool: which of the obstacles with (m, 2) ``velocities`` (m/s) are static (zero)."""
    return ~np.any(np.asarray(velocities) != 0.0, axis=1)


def first_overlap(positions: np.ndarray, radii: np.ndarray) -> tuple[int, int] | None:
    """A pair (i, j), i < j, of discs (centres (n, 2), radii (n,), m) that overlap, or None.

    O(n log n) with a KD-tree: the nearest neighbour of each disc decides for equal radii; with
    mixed radii every disc also looks within twice its own radius (an overlapping pair lies
    within ``2 max(r_i, r_j)`` of the larger disc). The pair reported is the first, in index
    order, among the nearest-neighbour overlaps if there are any, else among all overlaps.
    """
    n = len(positions)
    if n < 2:
        return None
    positions = np.asarray(positions, dtype=float)
    radii = np.asarray(radii, dtype=float)
    tree = cKDTree(positions)
    _, idx = tree.query(positions, k=2)
    is_self = idx[:, 0] == np.arange(n)  # coincident points may come in either order
    near = np.where(is_self, idx[:, 1], idx[:, 0])
    near_d = np.linalg.norm(positions - positions[near], axis=1)  # as the all-pairs check computed it
    bad = np.flatnonzero(near_d < radii + radii[near])
    if len(bad):
        i, j = int(bad[0]), int(near[bad[0]])
        return min(i, j), max(i, j)
    if radii.min() == radii.max():
        return None
    best: tuple[int, int] | None = None
    for start in range(0, n, _QUERY_CHUNK):
        rows = np.arange(start, min(start + _QUERY_CHUNK, n))
        found = tree.query_ball_point(positions[rows], r=2.0 * radii[rows], return_sorted=False)
        counts = np.fromiter(map(len, found), dtype=np.intp, count=len(rows))
        i = np.repeat(rows, counts)
        j = np.fromiter((k for ball in found for k in ball), dtype=np.intp, count=int(counts.sum()))
        d = np.linalg.norm(positions[i] - positions[j], axis=1)
        hit = (i != j) & (d < radii[i] + radii[j])
        if hit.any():
            a, b = np.minimum(i[hit], j[hit]), np.maximum(i[hit], j[hit])
            k = np.lexsort((b, a))[0]
            pair = (int(a[k]), int(b[k]))
            best = pair if best is None else min(best, pair)
    return best


def first_contact(a_pos: np.ndarray, a_rad: np.ndarray, b_pos: np.ndarray, b_rad: np.ndarray
                  ) -> tuple[int, int] | None:  # fmt: skip
    """A pair (i, k) of disc i of set a and disc k of set b that overlap, or None (KD-tree, m)."""
    if not len(a_pos) or not len(b_pos):
        return None
    b_pos, b_rad = np.asarray(b_pos, dtype=float), np.asarray(b_rad, dtype=float)
    found = cKDTree(np.asarray(a_pos, dtype=float)).query_ball_point(b_pos, r=b_rad + float(np.max(a_rad)))
    best: tuple[int, int] | None = None
    for k, ball in enumerate(found):
        for i in sorted(ball):
            if np.hypot(*(a_pos[i] - b_pos[k])) < a_rad[i] + b_rad[k]:
                best = (i, k) if best is None else min(best, (i, k))
                break
    return best


# ----------------------------------------------------------------------------------------
# The paper's four scenarios (coordinates from the authors' code, docs/design.md s.5)

_S12_STARTS = [(-4, 0), (-2, 2), (2, 2), (4, 0), (-2, -2), (2, -2)]
_S1_GOALS = [(4, 0), (-2, -2), (2, -2), (-4, 0), (-2, 2), (2, 2)]
_S2_GOALS = [(4, 0), (2, -2), (-2, -2), (-4, 0), (2, 2), (-2, 2)]
_S34_STARTS = [(-6, 0), (-4, 2), (-2, 4), (0, 6), (2, 4), (4, 2), (6, 0),
               (-4, -2), (-2, -4), (0, -6), (2, -4), (4, -2)]  # fmt: skip
_S3_GOALS = [(6, 0), (-4, -2), (-2, -4), (0, -6), (2, -4), (4, -2), (-6, 0),
             (-4, 2), (-2, 4), (0, 6), (2, 4), (4, 2)]  # fmt: skip
_S4_GOALS = [(6, 0), (4, -2), (2, -4), (0, -6), (-2, -4), (-4, -2), (-6, 0),
             (4, 2), (2, 4), (0, 6), (-2, 4), (-4, 2)]  # fmt: skip

PAPER_LAYOUTS: dict[str, tuple[list, list]] = {
    "paper1": (_S12_STARTS, _S1_GOALS),
    "paper2": (_S12_STARTS, _S2_GOALS),
    "paper3": (_S34_STARTS, _S3_GOALS),
    "paper4": (_S34_STARTS, _S4_GOALS),
}


def paper(name: str, radius: float = DEFAULT_RADIUS, **kw) -> Scenario:
    starts, goals = PAPER_LAYOUTS[name]
    radius = positive("radius", radius, unit="m")
    n = len(starts)
    return Scenario(name, np.array(starts, float), np.array(goals, float), np.full(n, radius), **kw)


def circle(
    n_agents: int = 6,
    agent_radius: float = DEFAULT_RADIUS,
    circle_radius: float | None = None,
    speed: float | None = None,
    radii: np.ndarray | list | None = None,
    **kw,
) -> Scenario:
    """``n_agents`` on a circle, each going to the antipodal point.

    The circle radius defaults to the larger of 4 m and the radius that puts neighbouring
    starts 2.5 diameters apart (centre to centre). ``speed`` (m/s) sets the reference duration
    to diameter / speed; by default the reference takes 10 s for circles up to 4 m and keeps
    0.8 m/s beyond. ``radii`` gives per-agent radii (mixed-radius swaps).
    """
    n = integer("n_agents", n_agents, minimum=2, maximum=MAX_AGENTS)
    agent_radius = positive("agent_radius", agent_radius, unit="m")
    r = np.full(n, agent_radius, float) if radii is None else np.resize(np.asarray(radii, float), n)
    if circle_radius is not None:
        circle_radius = positive("circle_radius", circle_radius, unit="m")
    if speed is not None:
        speed = positive("speed", speed, unit="m/s")
    if circle_radius is None:
        spacing = 5.0 * float(r.max())
        circle_radius = max(4.0, spacing / (2.0 * math.sin(math.pi / n)))
    theta = 2.0 * math.pi * np.arange(n) / n
    starts = circle_radius * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    goals = -starts
    if "reference_duration" not in kw:
        if speed is not None:
            kw["reference_duration"] = 2.0 * circle_radius / speed
        else:
            kw["reference_duration"] = max(DEFAULT_REFERENCE_DURATION, 2.0 * circle_radius / 0.8)
    return Scenario(f"circle{n}", starts, goals, r, **kw)


def random_pairs(
    n_agents: int = 6,
    rng: np.random.Generator | None = None,
    agent_radius: float = DEFAULT_RADIUS,
    arena: float | None = None,
    clearance: float | None = None,
    **kw,
) -> Scenario:
    """Seeded random start/goal pairs in a square arena ``[-arena, arena]^2`` (m).

    Starts are mutually at least ``clearance`` apart (centre to centre, default 5 radii), and
    so are goals; every goal is at least ``arena / 2`` from its start (a quarter of the
    square's side). ``ValueError`` if the draws cannot meet this rule.

    Teams up to :data:`LEGACY_MAX_AGENTS` agents first run the original search (1000 goal
    draws), so a seed gives the scene it always gave; larger teams, and the rare seeds where
    that search fails, get goals matched to starts by random swaps until the rule holds.
    """
    n = integer("n_agents", n_agents, minimum=1, maximum=MAX_AGENTS)
    agent_radius = positive("agent_radius", agent_radius, unit="m")
    rng = np.random.default_rng() if rng is None else rng
    clearance = 5.0 * agent_radius if clearance is None else positive("clearance", clearance, unit="m")
    arena = max(3.0, clearance * math.sqrt(n) * 1.2) if arena is None else positive("arena", arena, unit="m")
    travel = 0.5 * arena
    starts = _poisson_points(rng, n, arena, clearance, "starts")
    goals = _legacy_goals(rng, starts, arena, clearance) if n <= LEGACY_MAX_AGENTS else None
    if goals is None:
        goals = _matched_goals(rng, starts, arena, clearance)
    if goals is None:
        raise ValueError(
            f"random{n}: could not give every agent a goal at least {travel:g} m (arena / 2) from its "
            f"start in a {2 * arena:g} m square with goals {clearance:g} m apart; pass a larger arena"
        )
    return Scenario(f"random{n}", starts, goals, np.full(n, agent_radius), **kw)


#: Candidate-to-point distances screened at once by :func:`_poisson_points` (bounds its memory).
_SCREEN_ENTRIES = 1 << 20

#: Candidate-to-point distances screened at once by :func:`_poisson_points` (bounds its memory).
_SCREEN_ENTRIES = 1 << 20

#: Teams up to this size run the original goal search first (the same scene for the same seed).
#: That search breaks the rule for some seed at every team size tried from 32 agents on (32: seed
#: 76, 33: 571, 34: 426, 35: 38, 36-64, 70, ..., 300: a seed below 30), so larger teams skip it.
LEGACY_MAX_AGENTS = 31
_LEGACY_TRIES = 1000
_MATCH_TRIES = 20  # goal sets drawn by the swap matching before it gives up
_SWAP_CANDIDATES = 64  # partners tried per violating agent and sweep


def _legacy_goals(rng: np.random.Generator, starts: np.ndarray, arena: float, clearance: float
                  ) -> np.ndarray | None:  # fmt: skip
    """The original goal search, draw for draw: goals meeting the rule, or None after 1000 tries."""
    n = len(starts)
    for _ in range(_LEGACY_TRIES):
        goals = _poisson_points(rng, n, arena, clearance, "goals")
        if np.all(np.linalg.norm(goals - starts, axis=1) >= 0.5 * arena):
            return goals
        # reassign goals so that every agent travels: match far goals to starts greedily
        order = np.argsort(-np.linalg.norm(goals[:, None] - starts[None], axis=-1).sum(1))
        goals = goals[order]
        if np.all(np.linalg.norm(goals - starts, axis=1) >= 0.5 * arena):
            return goals
    return None


def _matched_goals(rng: np.random.Generator, starts: np.ndarray, arena: float, clearance: float
                   ) -> np.ndarray | None:  # fmt: skip
    """Goals meeting the rule: a drawn goal set in random order, repaired by swaps; None if stuck.

    A violating agent i swaps goals with a partner j when both then meet the rule, so every swap
    removes at least one violation.
    """
    n, travel = len(starts), 0.5 * arena
    for _ in range(_MATCH_TRIES):
        goals = _poisson_points(rng, n, arena, clearance, "goals")[rng.permutation(n)]
        for _sweep in range(8):
            bad = np.flatnonzero(np.linalg.norm(goals - starts, axis=1) < travel)
            if not len(bad):
                return goals
            for i in bad.tolist():
                if np.hypot(*(goals[i] - starts[i])) >= travel:
                    continue  # fixed by an earlier swap
                j = rng.integers(n, size=min(n, _SWAP_CANDIDATES))
                ok = (np.linalg.norm(goals[j] - starts[i], axis=1) >= travel) & (
                    np.linalg.norm(goals[i] - starts[j], axis=1) >= travel
                )
                if ok.any():
                    k = int(j[np.argmax(ok)])
                    goals[[i, k]] = goals[[k, i]]
    return None


def crossing(
    n_agents: int = 8, agent_radius: float = DEFAULT_RADIUS, spacing: float = 0.8, distance: float = 4.0, **kw
) -> Scenario:
    """Two perpendicular streams: half the agents go west to east, half south to north.

    Agents of a stream start side by side ``spacing`` apart, ``distance`` metres from the origin.
    """
    n = integer("n_agents", n_agents, minimum=2, maximum=MAX_AGENTS)
    agent_radius = positive("agent_radius", agent_radius, unit="m")
    spacing = positive("spacing", spacing, unit="m")
    distance = positive("distance", distance, unit="m")
    n_east = (n + 1) // 2
    n_north = n - n_east
    off_e = (np.arange(n_east) - (n_east - 1) / 2) * spacing
    off_n = (np.arange(n_north) - (n_north - 1) / 2) * spacing
    starts = np.vstack([np.stack([np.full(n_east, -distance), off_e], 1),
                        np.stack([off_n, np.full(n_north, -distance)], 1)])  # fmt: skip
    goals = np.vstack([np.stack([np.full(n_east, distance), off_e], 1),
                       np.stack([off_n, np.full(n_north, distance)], 1)])  # fmt: skip
    return Scenario(f"crossing{n}", starts, goals, np.full(n, agent_radius), **kw)


def movers(
    n_agents: int = 6,
    n_obstacles: int = 3,
    rng: np.random.Generator | None = None,
    agent_radius: float = DEFAULT_RADIUS,
    obstacle_radius: float = 0.2,
    obstacle_speed: float = 0.5,
    **kw,
) -> Scenario:
    """A circle swap crossed by non-cooperative obstacles moving at constant velocity.

    Obstacles start on a ring outside the agents' circle and head through a seeded point near
    the origin, so they cross the swap while it happens.
    """
    base = circle(n_agents, agent_radius=agent_radius, **kw)
    rng = np.random.default_rng() if rng is None else rng
    m = integer("n_obstacles", n_obstacles, minimum=0, maximum=MAX_AGENTS)
    obstacle_radius = positive("obstacle_radius", obstacle_radius, unit="m")
    obstacle_speed = number("obstacle_speed", obstacle_speed, minimum=0.0, unit="m/s")
    R = float(np.linalg.norm(base.starts[0]))
    ring = R + 1.0
    phase = rng.uniform(0, 2 * math.pi)
    theta = phase + 2 * math.pi * (np.arange(m) + 0.5) / max(m, 1) + (math.pi / max(n_agents, 1))
    ostarts = ring * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    aim = rng.uniform(-1.0, 1.0, size=(m, 2))
    direction = aim - ostarts
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-9)
    return replace(
        base,
        name=f"movers{n_agents}x{m}",
        obstacle_starts=ostarts,
        obstacle_velocities=obstacle_speed * direction,
        obstacle_radii=np.full(m, obstacle_radius),
    )


def _poisson_points(rng: np.random.Generator, n: int, half: float, clearance: float,
                    what: str = "points") -> np.ndarray:  # fmt: skip
    """(n, 2) points in ``[-half, half]^2`` pairwise >= ``clearance`` apart (m), by random
    sequential addition of at most ``200 n + 1000`` uniform candidates.

    Candidates are drawn and screened against the points kept so far in batches; the generator
    is then left exactly where drawing them one at a time would leave it (the same points and
    the same stream as one-at-a-time sampling).
    """
    limit = 200 * n + 1000
    pts = np.empty((n, 2))
    kept = used = 0
    state = rng.bit_generator.state
    while used < limit and kept < n:
        size = min(limit - used, 2 * (n - kept) + 16, 2048, max(16, _SCREEN_ENTRIES // max(kept, 1)))
        batch = rng.uniform(-half, half, size=(size, 2))
        used += size
        ids = np.flatnonzero(np.all(_distances(batch, pts[:kept]) >= clearance, axis=1))
        # the survivors in drawing order: one is kept unless a survivor kept before it is too close
        close = _distances(batch[ids], batch[ids]) < clearance
        blocked = np.zeros(len(ids), dtype=bool)
        for row, c in enumerate(ids.tolist()):
            if blocked[row]:
                continue
            pts[kept] = batch[c]
            kept += 1
            if kept == n:
                used += c + 1 - size
                break
            blocked |= close[row]
    rng.bit_generator.state = state  # replay exactly the candidates used
    for done in range(0, used, 1 << 16):
        rng.uniform(-half, half, size=(min(1 << 16, used - done), 2))
    if kept < n:
        raise ValueError(
            f"could not place {n} {what} {clearance:g} m apart in a {2 * half:g} m square; "
            "pass a larger arena or a smaller clearance"
        )
    return pts


def _distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) centre distances ``hypot(a_i - b_j)``, m."""
    return np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
