"""Scenarios: who starts where, where they go, how fast the reference moves, and when it ends.

A :class:`Scenario` is plain data. Generated scenarios (``circle``, ``random``, ``crossing``,
``movers`` ...) are built by functions that take a NumPy generator, so that ``reset(seed=...)``
of the environment reproduces them. The simulator does physics; the scenario decides starts,
goals, radii, the reference trajectory, the goal tolerance, the reward weights and the step limit.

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
=========  ======  ===========================================================================
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from functools import partial

import numpy as np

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
            a.setflags(write=False)
            object.__setattr__(self, name, a)
            return a

        starts = arr("starts", (2,))
        goals = arr("goals", (2,))
        radii = arr("radii", ())
        n = len(starts)
        if n == 0:
            raise ValueError(f"scenario {self.name!r}: needs at least one agent")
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
        for key in ("dt", "reference_duration", "goal_tolerance"):
            v = float(getattr(self, key))
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"scenario {self.name!r}: {key} must be positive, got {v}")
            object.__setattr__(self, key, v)
        steps = int(self.max_steps)
        if steps < 0:
            raise ValueError(f"scenario {self.name!r}: max_steps must be >= 1, got {steps}")
        if steps == 0:
            steps = math.ceil(1.5 * self.reference_duration / self.dt)
        object.__setattr__(self, "max_steps", steps)
        overlap = first_overlap(np.vstack([starts, ostarts]), np.concatenate([radii, orad]))
        if overlap is not None:
            i, j = overlap
            raise ValueError(f"scenario {self.name!r}: start positions of entities {i} and {j} overlap")
        overlap = first_overlap(goals, radii)
        if overlap is not None:
            raise ValueError(f"scenario {self.name!r}: goals of agents {overlap[0]} and {overlap[1]} overlap")

    @property
    def n_agents(self) -> int:
        return len(self.starts)

    @property
    def n_obstacles(self) -> int:
        return len(self.obstacle_starts)

    def reference_velocity(self) -> np.ndarray:
        """(n, 2) constant reference velocity while the reference moves, m/s."""
        return (self.goals - self.starts) / self.reference_duration

    def reference_states(self, step: int, horizon: int) -> np.ndarray:
        """Reference states for steps ``step .. step + horizon``, shape (n, horizon + 1, 4).

        The straight line from start to goal traversed at constant speed over the reference
        duration, then held at the goal (zero velocity).
        """
        t = (step + np.arange(horizon + 1)) * self.dt
        frac = np.clip(t / self.reference_duration, 0.0, 1.0)
        pos = self.starts[:, None, :] + (self.goals - self.starts)[:, None, :] * frac[None, :, None]
        moving = (t < self.reference_duration)[None, :, None]
        vel = np.where(moving, self.reference_velocity()[:, None, :], 0.0)
        return np.concatenate([pos, vel], axis=-1)

    def with_options(self, **changes) -> Scenario:
        return replace(self, **changes)


def first_overlap(positions: np.ndarray, radii: np.ndarray) -> tuple[int, int] | None:
    """First pair (i, j), i < j, of discs that overlap, or None."""
    if len(positions) < 2:
        return None
    d = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
    limit = radii[:, None] + radii[None, :]
    bad = np.triu(d < limit, k=1)
    if not bad.any():
        return None
    i, j = np.argwhere(bad)[0]
    return int(i), int(j)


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
    n = _positive_int("n_agents", n_agents, minimum=2)
    r = np.full(n, agent_radius, float) if radii is None else np.resize(np.asarray(radii, float), n)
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
    """Seeded random start/goal pairs in a square arena ``[-arena, arena]^2``.

    Starts are mutually at least ``clearance`` apart (centre to centre, default 5 radii), and
    so are goals; every goal is at least a quarter of the arena away from its start.
    """
    n = _positive_int("n_agents", n_agents, minimum=1)
    rng = np.random.default_rng() if rng is None else rng
    clearance = 5.0 * agent_radius if clearance is None else clearance
    arena = max(3.0, clearance * math.sqrt(n) * 1.2) if arena is None else arena
    starts = _poisson_points(rng, n, arena, clearance)
    goals = np.empty_like(starts)
    for _ in range(1000):
        goals = _poisson_points(rng, n, arena, clearance)
        if np.all(np.linalg.norm(goals - starts, axis=1) >= 0.5 * arena):
            break
        # reassign goals so that every agent travels: match far goals to starts greedily
        order = np.argsort(-np.linalg.norm(goals[:, None] - starts[None], axis=-1).sum(1))
        goals = goals[order]
        if np.all(np.linalg.norm(goals - starts, axis=1) >= 0.5 * arena):
            break
    return Scenario(f"random{n}", starts, goals, np.full(n, agent_radius), **kw)


def crossing(
    n_agents: int = 8, agent_radius: float = DEFAULT_RADIUS, spacing: float = 0.8, distance: float = 4.0, **kw
) -> Scenario:
    """Two perpendicular streams: half the agents go west to east, half south to north.

    Agents of a stream start side by side ``spacing`` apart, ``distance`` metres from the origin.
    """
    n = _positive_int("n_agents", n_agents, minimum=2)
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
    m = _positive_int("n_obstacles", n_obstacles, minimum=0)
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


def _poisson_points(rng: np.random.Generator, n: int, half: float, clearance: float) -> np.ndarray:
    pts: list[np.ndarray] = []
    for _ in range(200 * n + 1000):
        p = rng.uniform(-half, half, size=2)
        if all(np.hypot(*(p - q)) >= clearance for q in pts):
            pts.append(p)
            if len(pts) == n:
                return np.array(pts)
    raise ValueError(
        f"could not place {n} points {clearance} m apart in a {2 * half} m square; "
        "pass a larger arena or a smaller clearance"
    )


def _positive_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _paper_builder(name: str, rng: np.random.Generator, **options) -> Scenario:
    return paper(name, **options)


#: Builders take (rng, **options) and return a Scenario.
ScenarioBuilder = Callable[..., Scenario]

SCENARIOS: dict[str, tuple[ScenarioBuilder, bool]] = {
    # name: (builder(rng, **options), uses_rng)
    **{key: (partial(_paper_builder, key), False) for key in PAPER_LAYOUTS},
    "circle": (lambda rng, **o: circle(**o), False),
    "random": (lambda rng, **o: random_pairs(rng=rng, **o), True),
    "crossing": (lambda rng, **o: crossing(**o), False),
    "movers": (lambda rng, **o: movers(rng=rng, **o), True),
}


def make_scenario(name: str, rng: np.random.Generator | None = None, **options) -> Scenario:
    """Build the named scenario; ``options`` go to its builder (``n_agents``, ``dt`` ...)."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(sorted(SCENARIOS))}")
    builder, _ = SCENARIOS[name]
    try:
        return builder(rng if rng is not None else np.random.default_rng(0), **options)
    except TypeError as exc:
        raise ValueError(f"scenario {name!r}: bad option ({exc})") from None


def scenario_uses_rng(name: str) -> bool:
    return SCENARIOS[name][1]
