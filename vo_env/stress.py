"""The ``stress`` scene family: every reset seed draws a whole scene from a wide distribution.

``vo_env.parallel_env("stress")`` draws a new scene at each ``reset(seed)``: the number of
agents, their radii, the layout, the reference speed, non-cooperative movers and static discs.
The same seed gives the same scene. Options narrow the distribution (for curricula and tests).

Distribution at difficulty ``d`` (option ``difficulty``, 0 to 1, default 1: the full range)
    ===============  ================================================================
    layout           uniform over ``circle`` (antipodal swap), ``crossing`` (streams
                     from 2-4 sides), ``random`` (random start/goal pairs), ``lanes``
                     (1-4 parallel lanes, traffic both ways)
    agents           2 to ``4 + 60 d`` (64 at d = 1), log-uniform
    radii            0.05-0.3 m: one radius per scene or one per agent (even odds)
    free gap         between neighbouring starts: ``0.6 - 0.4 d`` to ``1.6 - 0.4 d`` m
    reference speed  0.5 to ``0.8 + 2.2 d`` m/s (3 m/s at d = 1), capped by rule 3
    movers           0 to ``8 d``: radius 0.1-0.35 m, speed 0.3 to ``0.5 + d`` m/s,
                     each crossing the scene, head-on along an agent's path, ahead of an
                     agent in its direction and slower, or in a group of 2-4 aimed to
                     converge on one point at the same time (rules 4 and 5 may slow or
                     drop members one by one, so a group can arrive staggered or smaller)
    static discs     0 to ``4 d``, radius 0.2-0.5 m, between the starts and the goals
    ===============  ================================================================

Feasibility rule (a drawn scene that breaks it is redrawn from the same generator; after
``max_tries`` draws, ``ValueError``)
    1. Starts are pairwise at least ``r_i + r_j + 0.1`` m apart, and so are goals; every goal is
       at least 1 m from its start.
    2. Static discs keep ``r_s + r_i + 0.5`` m from every start and goal and 0.3 m from each other.
    3. Every agent can stop within sight: the reference speed ``v`` satisfies
       ``v^2 / (2 a_b) <= R_s - 2 r_max - 0.3`` with ``a_b = 0.45 a_max`` (``R_s`` = 3 m and
       ``a_max`` = 5 m/s^2, the env's default sensing radius and input bound).
    4. Every mover can be dodged within sight: the time to side-step its combined radius at
       ``a_e = 0.5 a_max``, ``t_e = sqrt(2 (r_i + r_m + 0.1) / a_e)``, at the closing speed
       ``v + v_m`` takes at most ``R_s - r_i - r_m`` metres; a mover is slowed to meet this
       (and dropped if that takes it below 0.3 m/s).
    5. No mover comes within ``r_i + r_m + 0.3`` m of a start during the first 2 s, nor of a
       goal from 1 s before the reference arrives there to the step limit (agents that have
       arrived hold their position and cannot dodge).

Rules 3 and 4 assume the env's default sensing radius and input bound; an env made with a
smaller ``sensing_radius`` or ``accel_limit`` (or a shorter ``max_steps``) voids them.

Every agent's reference runs from start to goal in ``T = max_i |g_i - s_i| / v``; the step limit
is ``(1.5 T + 4 s) / dt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vo_env.scenarios import DEFAULT_DT, Scenario
from vo_env.validation import integer, positive

__all__ = ["LAYOUTS", "STRESS_VERSION", "StressRanges", "stress", "stress_limits"]

#: Bumped whenever the same seed and options draw a different scene (saved results name it).
STRESS_VERSION = 1

#: The layouts a stress scene is drawn from.
LAYOUTS = ("circle", "crossing", "random", "lanes")

#: The env's defaults that the feasibility rule assumes: sensing radius (m), input bound (m/s^2).
SENSING_RADIUS = 3.0
ACCEL_LIMIT = 5.0
BRAKING_SHARE = 0.45  # of ACCEL_LIMIT, for rule 3
ESCAPE_SHARE = 0.5  # of ACCEL_LIMIT, for rule 4
START_GAP = 0.1  # m, rule 1
STATIC_CLEARANCE = 0.5  # m, rule 2
MOVER_CLEARANCE = 0.3  # m, rule 5
CLEAR_START_S = 2.0  # s, rule 5
ARRIVAL_LEAD_S = 1.0  # s, rule 5
MIN_MOVER_SPEED = 0.3  # m/s
DRAWS_PER_DESIGN = 20  # geometric redraws of one (layout, agents, movers, statics) before a new one
RADIUS_RANGE = (0.05, 0.3)


@dataclass(frozen=True)
class StressRanges:
    """The distribution's upper bounds at one difficulty ``d`` (see the module docstring)."""

    difficulty: float
    max_agents: int
    max_speed: float
    max_movers: int
    max_mover_speed: float
    max_statics: int
    min_gap: float

    @classmethod
    def at(cls, difficulty: float) -> StressRanges:
        d = float(difficulty)
        if not (math.isfinite(d) and 0.0 <= d <= 1.0):
            raise ValueError(f"stress: difficulty must be a number in [0, 1], got {difficulty!r}")
        return cls(d, round(4 + 60 * d), 0.8 + 2.2 * d, round(8 * d), 0.5 + d, round(4 * d), 0.6 - 0.4 * d)


def stress_limits(difficulty: float = 1.0, n_agents: int | None = None, movers: int | None = None,
                  statics: int | None = None, **_: object) -> tuple[int, int]:  # fmt: skip
    """(most agents, most obstacles) a stress scene with these options can have.

    The env sizes its agent list and state space by these, since the scene changes per seed.
    """
    ranges = StressRanges.at(difficulty)
    agents = ranges.max_agents if n_agents is None else _count("n_agents", n_agents, 2)
    n_movers = ranges.max_movers if movers is None else _count("movers", movers, 0)
    n_statics = ranges.max_statics if statics is None else _count("statics", statics, 0)
    return agents, n_movers + n_statics


def stress(
    rng: np.random.Generator,
    difficulty: float = 1.0,
    n_agents: int | None = None,
    movers: int | None = None,
    statics: int | None = None,
    layout: str | None = None,
    speed: float | None = None,
    radius: float | None = None,
    max_tries: int = 200,
    dt: float = DEFAULT_DT,
    **kw,
) -> Scenario:
    """Draw one feasible stress scene from ``rng`` (options fix parts of it; module docstring).

    Args:
        rng: the generator (the env passes its reset-seeded one).
        difficulty: 0 (small, slow, sparse, no movers) to 1 (the full distribution).
        n_agents, movers, statics: fixed counts instead of drawn ones.
        layout: one of :data:`LAYOUTS` instead of a drawn one.
        speed: reference speed, m/s (still subject to rule 3).
        radius: one radius for every agent, m.
        max_tries: draws before giving up with ``ValueError``.
        dt, **kw: passed to :class:`Scenario` (``goal_tolerance``, ``reward``, ``max_steps``).
    """
    ranges = StressRanges.at(difficulty)
    if layout is not None and layout not in LAYOUTS:
        raise ValueError(f"stress: layout must be one of {LAYOUTS}, got {layout!r}")
    for name, value in (("speed", speed), ("radius", radius)):
        if value is not None:
            positive(f"stress: {name}", value)
    if radius is not None and SENSING_RADIUS - 2 * radius - 0.3 <= 0:
        raise ValueError(f"stress: radius {radius} m leaves no braking room within the {SENSING_RADIUS} m "
                         "sensing radius (rule 3); use a radius below 1.35 m")  # fmt: skip
    max_tries = _count("max_tries", max_tries, 1)
    reasons: dict[str, int] = {}
    design: tuple = ()
    for attempt in range(max_tries):
        if attempt % DRAWS_PER_DESIGN == 0:  # layout and counts first, so rejections do not bias them
            design = (
                layout or LAYOUTS[rng.integers(len(LAYOUTS))],
                n_agents if n_agents is not None else _log_uniform_int(rng, 2, ranges.max_agents),
                movers if movers is not None else int(rng.integers(ranges.max_movers + 1)),
                statics if statics is not None else int(rng.integers(ranges.max_statics + 1)),
            )
        scene, reason = _draw(rng, ranges, *design, speed, radius, dt, kw)
        if scene is not None:
            return scene
        reasons[reason] = reasons.get(reason, 0) + 1
    raise ValueError(
        f"stress: no feasible scene in {max_tries} draws (difficulty={ranges.difficulty}, "
        f"n_agents={n_agents}, movers={movers}, statics={statics}, layout={layout}); "
        f"rejections: {reasons}"
    )


# ------------------------------------------------------------------------------ drawing
def _draw(rng, ranges: StressRanges, layout: str, n: int, n_movers: int, n_statics: int,
          speed, radius, dt, kw):  # fmt: skip
    """One draw of a design's geometry: (Scenario, "") if it meets the rule, else (None, why not)."""
    n = _count("n_agents", n, 2)
    if radius is not None:
        radii = np.full(n, float(radius))
    elif rng.random() < 0.5:
        radii = np.full(n, rng.uniform(*RADIUS_RANGE))
    else:
        radii = rng.uniform(*RADIUS_RANGE, size=n)
    gap = rng.uniform(ranges.min_gap, ranges.min_gap + 1.0)
    spacing = 2.0 * float(radii.max()) + gap
    starts, goals = _LAYOUT_FUNCS[layout](rng, n, spacing)
    order = rng.permutation(n)  # who gets which radius does not depend on the layout's order
    radii = radii[order]

    v_stop = math.sqrt(2 * BRAKING_SHARE * ACCEL_LIMIT * max(SENSING_RADIUS - 2 * radii.max() - 0.3, 0.0))
    v = float(speed) if speed is not None else rng.uniform(0.5, ranges.max_speed)
    v = min(v, v_stop)
    travel = np.linalg.norm(goals - starts, axis=1)
    if travel.min() < 1.0:
        return None, "goal within 1 m of its start"
    if not (_separated(starts, radii, START_GAP) and _separated(goals, radii, START_GAP)):
        return None, "starts or goals too close"
    duration = float(travel.max()) / v
    horizon = 1.5 * duration + 4.0
    extent = float(np.abs(np.vstack([starts, goals])).max())

    statics = _statics(rng, _count("statics", n_statics, 0), starts, goals, radii, extent)
    if statics is None:
        return None, "no room for the static discs"
    movers = _movers(rng, _count("movers", n_movers, 0), starts, goals, radii, v, ranges.max_mover_speed,
                     duration, horizon, extent)  # fmt: skip
    if movers is None:
        return None, "a mover breaks rule 4 or 5"
    m_pos, m_vel, m_rad = movers
    s_pos, s_rad = statics
    if not _separated(np.vstack([starts, m_pos, s_pos]), np.concatenate([radii, m_rad, s_rad]), 0.05):
        return None, "a mover starts on another entity"
    name = f"stress-{layout}{n}-m{len(m_rad)}-s{len(s_rad)}"
    options = {k: value for k, value in kw.items() if k != "max_steps"}
    scene = Scenario(
        name, starts, goals, radii, dt=dt, reference_duration=duration,
        max_steps=kw.get("max_steps") or math.ceil(horizon / dt),
        obstacle_starts=np.vstack([m_pos, s_pos]),
        obstacle_velocities=np.vstack([m_vel, np.zeros_like(s_pos)]),
        obstacle_radii=np.concatenate([m_rad, s_rad]), **options,
    )  # fmt: skip
    return scene, ""


def _circle(rng, n: int, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    radius = max(1.5, n * spacing / (2 * math.pi))
    theta = rng.uniform(0, 2 * math.pi) + 2 * math.pi * np.arange(n) / n
    starts = radius * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    return starts, -starts


def _crossing(rng, n: int, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    sides = int(rng.integers(2, 5))
    directions = rng.permutation(4)[:sides] * (math.pi / 2) + rng.uniform(0, 2 * math.pi)
    counts = np.bincount(np.arange(n) % sides, minlength=sides)
    width = (counts.max() - 1) * spacing
    distance = width / 2 + spacing + 2.0
    starts, goals = [], []
    for angle, k in zip(directions, counts, strict=True):
        heading = np.array([math.cos(angle), math.sin(angle)])
        across = np.array([-heading[1], heading[0]])
        offsets = (np.arange(k) - (k - 1) / 2) * spacing
        starts.append(-distance * heading + offsets[:, None] * across)
        goals.append(distance * heading + offsets[:, None] * across)
    return np.vstack(starts), np.vstack(goals)


def _random(rng, n: int, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    half = max(2.5, spacing * math.sqrt(n))
    starts = _scatter(rng, n, half, spacing)
    goals = _scatter(rng, n, half, spacing)
    best = goals
    for _ in range(20):  # a permutation in which every agent travels at least half the arena
        perm = goals[rng.permutation(n)]
        if np.linalg.norm(perm - starts, axis=1).min() >= half / 2:
            return starts, perm
        if np.linalg.norm(perm - starts, axis=1).min() > np.linalg.norm(best - starts, axis=1).min():
            best = perm
    return starts, best  # rule 1 (goal at least 1 m from its start) judges it


def _lanes(rng, n: int, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    n_lanes = int(rng.integers(1, min(4, n) + 1))
    lane_width = spacing + 0.4
    lane = np.arange(n) % n_lanes
    eastbound = rng.random(n) < 0.5
    length = max(6.0, 2.0 * spacing * math.ceil(n / n_lanes) + 2.0)
    starts, goals = np.zeros((n, 2)), np.zeros((n, 2))
    for j in range(n_lanes):
        y = (j - (n_lanes - 1) / 2) * lane_width
        for heading in (1.0, -1.0):
            members = np.flatnonzero((lane == j) & (eastbound == (heading > 0)))
            queue = np.arange(len(members)) * spacing  # first in the queue travels farthest
            starts[members] = np.stack([-heading * (length / 2 + queue), np.full(len(members), y)], 1)
            goals[members] = np.stack([heading * (length / 2 + queue[::-1]), np.full(len(members), y)], 1)
    return starts, goals


_LAYOUT_FUNCS = {"circle": _circle, "crossing": _crossing, "random": _random, "lanes": _lanes}


def _statics(rng, count: int, starts, goals, radii, extent: float):
    """(positions (k, 2), radii (k,)) of static discs placed by rule 2, or None if no room."""
    points = np.vstack([starts, goals])
    point_radii = np.concatenate([radii, radii])
    pos: list[np.ndarray] = []
    rad: list[float] = []
    for _ in range(count):
        for _try in range(200):
            r = rng.uniform(0.2, 0.5)
            p = rng.uniform(-0.6 * extent, 0.6 * extent, size=2)
            if np.all(np.linalg.norm(points - p, axis=1) >= point_radii + r + STATIC_CLEARANCE) and all(
                np.hypot(*(p - q)) >= r + s + 0.3 for q, s in zip(pos, rad, strict=True)
            ):
                pos.append(p)
                rad.append(r)
                break
        else:
            return None
    return np.array(pos).reshape(-1, 2), np.array(rad)


def _movers(rng, count: int, starts, goals, radii, v: float, max_speed: float, duration: float,
            horizon: float, extent: float):  # fmt: skip
    """(positions, velocities, radii) of ``count`` movers meeting rules 4 and 5, or None."""
    pos, vel, rad = [], [], []
    kinds = ("crossing", "head_on", "ahead", "converge")
    for _attempt in range(20 * count):
        if len(rad) == count:
            break
        kind = kinds[rng.integers(len(kinds))]
        group = min(int(rng.integers(2, 5)), count - len(rad)) if kind == "converge" else 1
        if kind == "converge" and group < 2:
            kind = "crossing"
        drawn = _draw_movers(rng, kind, group, starts, goals, v, max_speed, extent)
        for p, u, r in drawn:
            speed = float(np.hypot(*u))
            cap = _dodge_speed_cap(float(radii.max()), r) - v
            if cap < MIN_MOVER_SPEED:
                continue  # rule 4 leaves no admissible speed: no such mover
            if speed > cap:
                u = u * (cap / speed)
            if not _clear_of_starts_and_goals(p, u, r, starts, goals, radii, duration, horizon):
                continue  # rule 5: draw another
            pos.append(p)
            vel.append(u)
            rad.append(r)
    if len(rad) < count:
        return None  # no admissible mover in the attempts
    return np.array(pos).reshape(-1, 2), np.array(vel).reshape(-1, 2), np.array(rad)


def _draw_movers(rng, kind: str, group: int, starts, goals, v: float, max_speed: float, extent: float):
    """[(start (2,), velocity (2,), radius)] of one mover, or of a converging group."""
    radius = rng.uniform(0.1, 0.35)
    speed = rng.uniform(MIN_MOVER_SPEED, max_speed)
    if kind == "crossing":
        angle = rng.uniform(0, 2 * math.pi)
        p = (extent + 2.0) * np.array([math.cos(angle), math.sin(angle)])
        aim = rng.uniform(-0.5 * extent, 0.5 * extent, size=2)
        return [(p, speed * _unit(aim - p), radius)]
    i = int(rng.integers(len(starts)))
    heading = _unit(goals[i] - starts[i])
    if kind == "head_on":
        return [(goals[i] + (1.5 + radius) * heading, -speed * heading, radius)]
    if kind == "ahead":
        slower = min(speed, max(MIN_MOVER_SPEED, rng.uniform(0.3, 0.7) * v))
        return [(starts[i] + (v * CLEAR_START_S + 1.0) * heading, slower * heading, radius)]
    meet = rng.uniform(-extent / 3, extent / 3, size=2)  # converge: all arrive at once
    t_meet = rng.uniform(2.0, 6.0)
    angles = rng.uniform(0, 2 * math.pi) + 2 * math.pi * np.arange(group) / group
    out = []
    for a in angles:
        u = -speed * np.array([math.cos(a), math.sin(a)])
        out.append((meet - u * t_meet, u, rng.uniform(0.1, 0.35)))
    return out


def _dodge_speed_cap(r_agent: float, r_mover: float) -> float:
    """Largest closing speed at which a mover can be side-stepped within sight (rule 4), m/s."""
    combined = r_agent + r_mover
    t_escape = math.sqrt(2 * (combined + 0.1) / (ESCAPE_SHARE * ACCEL_LIMIT))
    return (SENSING_RADIUS - combined) / t_escape


def _clear_of_starts_and_goals(p, u, r, starts, goals, radii, duration: float, horizon: float) -> bool:
    """Rule 5 for one mover starting at ``p`` with velocity ``u``."""
    early = _closest(p, u, r, starts, 0.0, CLEAR_START_S)
    late = _closest(p, u, r, goals, max(duration - ARRIVAL_LEAD_S, 0.0), horizon)
    need = radii + r + MOVER_CLEARANCE
    return bool(np.all(early >= need) and np.all(late >= need))


def _closest(p, u, r, points, t0: float, t1: float) -> np.ndarray:
    """Closest distance of the mover to each point over t in [t0, t1], shape (len(points),)."""
    rel = points - p  # the point as seen from the mover at t = 0
    speed_sq = float(u @ u)
    t = np.clip(rel @ u / speed_sq, t0, t1) if speed_sq > 0 else np.full(len(points), t0)
    return np.linalg.norm(rel - t[:, None] * u, axis=1)


def _scatter(rng, n: int, half: float, spacing: float) -> np.ndarray:
    """``n`` points in ``[-half, half]^2``, pairwise at least ``spacing`` apart (grid-jittered)."""
    cells = math.ceil(math.sqrt(n * 1.6))
    step = 2 * half / cells
    while step < spacing and cells > 1:  # too crowded for the grid: fewer, larger cells
        cells -= 1
        step = 2 * half / cells
    slots = rng.choice(cells * cells, size=n, replace=cells * cells < n)
    jitter = max(step - spacing, 0.0) / 2
    centres = -half + step * (np.stack([slots % cells, slots // cells], 1) + 0.5)
    return centres + rng.uniform(-jitter, jitter, size=(n, 2))


def _separated(points: np.ndarray, radii: np.ndarray, gap: float) -> bool:
    """Whether discs of ``radii`` at ``points`` are pairwise at least ``gap`` apart (O(n log n))."""
    from scipy.spatial import cKDTree

    if len(points) < 2:
        return True
    reach = 2 * float(radii.max()) + gap
    pairs = cKDTree(points).query_pairs(reach, output_type="ndarray")
    if len(pairs) == 0:
        return True
    d = np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1)
    return bool(np.all(d >= radii[pairs[:, 0]] + radii[pairs[:, 1]] + gap))


def _log_uniform_int(rng, lo: int, hi: int) -> int:
    return int(min(hi, math.floor(math.exp(rng.uniform(math.log(lo), math.log(hi + 1))))))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.hypot(*v)), 1e-12)


def _count(name: str, value, minimum: int) -> int:
    return integer(f"stress: {name}", value, minimum=minimum)
