"""The vo-env PettingZoo parallel environment: noisy planar double integrators going to goals.

==================  ==================================================================
Import              ``vo_env.parallel_env(scenario="paper4")`` / ``vo_env.env(...)`` (AEC)
Actions             continuous, ``Box(-a_max, a_max, (2,))`` accelerations in m/s^2
Parallel API        yes
Agents              ``agent_0 .. agent_{n-1}`` in scenario order
Observation shape   ``(11 + 6 K,)`` with K = ``n_neighbors`` (default 4)
Observation values  ``(-inf, inf)``, float32
State shape         ``(6 n + 4 m,)`` true agent states, goals and obstacle states (zero-padded
                    to the family's largest n and m for ``stress``)
==================  ==================================================================

Description
    Each agent is a disc of radius r_i with state x = [px, py, vx, vy] (m, m/s) and input
    u = [ax, ay] (m/s^2), stepped with the exact zero-order-hold double integrator
    ``x' = A x + B u + w`` at sampling time ``dt`` (default 0.05 s), ``Cov(w) = dt^2 s W``
    (docs/design.md s.2). Non-cooperative obstacles move at constant velocity and avoid no one.
    Agents measure the others' positions and velocities with Gaussian noise ``s M``, and their
    own state with noise ``s S`` (zero by default). The true state is never in an observation;
    it is in ``state()`` and in the metrics.

Action space
    ``Box(-a_max, a_max, (2,), float32)``, a_max = ``accel_limit`` (default 5 m/s^2 per axis).
    Out-of-range values are clipped to the box. NaN or inf, a wrong shape, values that are not
    real numbers (booleans, complex numbers, strings: never converted), an unknown agent, an
    agent that has already finished, or a live agent left out of the dict raise ``ValueError``
    naming the agent and the problem. Numeric options are checked by :mod:`vo_env.validation`
    (finite, in range, integers not booleans, flags ``True``/``False`` only).

Observation space (per agent; all measured, never true, values)
    ===========  =====================================================  ======
    index        entry                                                   unit
    ===========  =====================================================  ======
    0, 1         own position px, py (measured)                          m
    2, 3         own velocity vx, vy (measured)                          m/s
    4, 5         goal minus own position                                 m
    6, 7         current reference position minus own position           m
    8, 9         current reference velocity                              m/s
    10           own radius                                              m
    11 + 6k + 0  neighbour k: measured position minus own position, x    m
    11 + 6k + 1  neighbour k: ... y                                      m
    11 + 6k + 2  neighbour k: measured velocity minus own velocity, x    m/s
    11 + 6k + 3  neighbour k: ... y                                      m/s
    11 + 6k + 4  neighbour k: radius                                     m
    11 + 6k + 5  neighbour k: valid (1) or empty slot (0)                -
    ===========  =====================================================  ======
    Neighbours are the K closest other entities (agents, done agents and obstacles) within
    ``sensing_radius`` (default 3 m), closest first; empty slots are all zero.

Rewards (weights from the scenario's ``RewardSpec``)
    ``progress * (d_goal[t-1] - d_goal[t]) + collision * [in collision] + effort * |u|^2
    + goal * [goal reached this step] + at_goal * [at the goal]``; defaults 1 per metre, -10 per
    step in collision, -0.001 per (m/s^2)^2, +10 once, 0 per step at the goal (the last one
    matters with ``terminate_on_goal=False``, for training a policy to stay there). The
    ``reward`` option overrides any of these weights by name.

Starting state
    Agents at the scenario's starts, at rest; obstacles at their starts. Generated scenarios
    (``random``, ``movers``) draw their layout from the reset seed.

Episode end
    * goal reached (**termination**, if ``terminate_on_goal``, default True): the agent's true
      centre is within the goal tolerance (default 0.1 m). It leaves ``agents`` and stays
      physically present, holding its position, so the others still see and avoid it.
    * collision (``on_collision``): ``"continue"`` (default) penalises and goes on;
      ``"terminate"`` ends the colliding agents (**termination**; they hold position);
      ``"end"`` ends every agent (**termination**).
    * step limit (**truncation**): ``max_steps`` (the scenario's, default 1.5 x the reference
      duration / dt; 300 steps for the paper's scenarios).

Infos (``infos[agent]``): everything a planner needs, from measurements only
    ``state`` (4,) own measured state; ``goal`` (2,); ``radius``; ``reference`` (H+1, 4) the
    reference states for steps t..t+H (H = ``reference_horizon``, default 25); ``step``,
    ``time`` (s), ``dt`` (s); ``neighbors``: ``ids`` (M,) entity ids (agents ``0..n-1``, obstacles
    ``n..``), ``states`` (M, 4) measured [p, v], ``radii`` (M,), ``is_agent`` (M,) for the
    up-to ``max_neighbors`` (default 10) closest entities within ``sensing_radius``, and ``active``
    (M,), True for agents still acting (False for obstacles and finished agents); and the
    per-step safety facts from the true state: ``collision`` (bool), ``clearance`` (m, to the
    nearest entity, capped at 1 m), ``goal_reached`` (bool). When the last agent finishes,
    ``episode`` holds the episode's metrics (see ``vo_env.metrics``).

Options (keyword arguments of ``vo_env.parallel_env`` / :class:`VOParallelEnv`; the ones not
listed here are described above: ``noise_scale``, ``max_steps``, ``n_neighbors``, ...)
    noise_truncation (float or None, default None)
        Bounded noise: every process and measurement draw is a Gaussian truncated at this many
        standard deviations per whitened component (:class:`vo_env.noise.NoiseSpec`). None:
        the untruncated Gaussian of the paper.
    compact_infos (bool, default False)
        Keep only the info entries whose shape and keys are the same for every agent at every
        step, so that array-based frameworks (TorchRL's ``PettingZooWrapper``, which turns each
        info entry into a fixed-shape tensor spec) can wrap the env: ``state`` (4,), ``goal``
        (2,), ``reference`` (H+1, 4) (arrays); ``radius`` (m), ``time`` (s), ``dt`` (s),
        ``clearance`` (m) (floats); ``step`` (int); ``collision``, ``goal_reached`` (bools). The
        arrays are writable (``goal`` is a copy of the scenario's read-only goals).
        Dropped: ``neighbors`` (variable length, nested) and ``episode`` (a nested dict present
        only on the last step; use ``episode_summary()``). Planners and the safety shield read
        ``neighbors``, so they need the default (False), which keeps the full infos unchanged.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from vo_env import validation as check
from vo_env.catalogue import make_scenario, scenario_limits, scenario_uses_rng, scene_generator
from vo_env.dynamics import DoubleIntegrator, Dynamics
from vo_env.metrics import EpisodeStats
from vo_env.noise import NoiseSpec, cholesky_psd
from vo_env.observation import NEIGHBOR_FEATURES, SELF_FEATURES, build_observations, measure
from vo_env.recording import EpisodeLog
from vo_env.scenario_file import load_scenario_file
from vo_env.scenarios import (
    REWARD_WEIGHTS,
    RewardSpec,
    Scenario,
)
from vo_env.sensing import nearest_neighbors
from vo_env.simulator import World

COLLISION_MODES = ("continue", "terminate", "end")
#: Steps of reference states computed at once and sliced per step (bounded memory for long runs).
REFERENCE_BLOCK = 64


#: Entities measured per agent (``max_neighbors``) unless told otherwise.
DEFAULT_MAX_NEIGHBORS = 10


class VOParallelEnv(ParallelEnv):
    """PettingZoo ParallelEnv of noisy double-integrator agents (see the module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {
        "name": "vo_env_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 20,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str | Scenario = "paper4",
        *,
        scenario_file: str | None = None,
        n_agents: int | None = None,
        noise_scale: float = 1.0,
        noise: NoiseSpec | None = None,
        noise_truncation: float | None = None,
        max_steps: int | None = None,
        render_mode: str | None = None,
        n_neighbors: int = 4,
        max_neighbors: int = DEFAULT_MAX_NEIGHBORS,
        sensing_radius: float = 3.0,
        accel_limit: float = 5.0,
        reference_horizon: int = 25,
        goal_tolerance: float | None = None,
        reward: dict[str, float] | None = None,
        terminate_on_goal: bool = True,
        on_collision: str = "continue",
        dynamics: Dynamics | None = None,
        record: bool = False,
        compact_infos: bool = False,
        **scenario_options: Any,
    ) -> None:
        check.choice("render_mode", render_mode, (*self.metadata["render_modes"], None))
        check.choice("on_collision", on_collision, COLLISION_MODES)
        check.positive("accel_limit", accel_limit, unit="m/s^2")
        check.positive("sensing_radius", sensing_radius, unit="m")
        check.number("noise_scale", noise_scale, minimum=0.0, maximum=check.MAX_NOISE_SCALE)
        for name, value, most in (("n_neighbors", n_neighbors, check.MAX_NEIGHBORS),
                                  ("max_neighbors", max_neighbors, check.MAX_NEIGHBORS),
                                  ("reference_horizon", reference_horizon, check.MAX_HORIZON)):  # fmt: skip
            check.integer(name, value, minimum=0, maximum=most)
        for name, value in (("terminate_on_goal", terminate_on_goal), ("record", record),
                            ("compact_infos", compact_infos)):  # fmt: skip
            check.flag(name, value)
        if n_agents is not None:
            scenario_options["n_agents"] = n_agents
        self._scenario_name: str | None = None
        if scenario_file is not None:
            if scenario_options:
                raise ValueError(
                    f"scenario options {sorted(scenario_options)} cannot be combined with scenario_file"
                )
            base = load_scenario_file(scenario_file)
        elif isinstance(scenario, Scenario):
            base = scenario
        else:
            self._scenario_name = scenario
            base = make_scenario(scenario, np.random.default_rng(0), **scenario_options)
        self._scenario_options = scenario_options
        self._overrides: dict[str, Any] = {}
        if max_steps is not None:
            max_steps = check.integer("max_steps", max_steps, minimum=1, maximum=check.MAX_STEPS)
            self._overrides["max_steps"] = int(max_steps)
        if goal_tolerance is not None:
            goal_tolerance = check.positive("goal_tolerance", goal_tolerance, unit="m")
            self._overrides["goal_tolerance"] = float(goal_tolerance)
        if reward is not None:
            self._overrides["reward"] = _reward_override(base.reward, reward)
        self.scenario = base.with_options(**self._overrides) if self._overrides else base

        self.noise = noise if noise is not None else NoiseSpec.paper(noise_scale)
        if noise is not None and noise_scale != 1.0:
            self.noise = noise.with_scale(noise_scale)
        if noise_truncation is not None:
            self.noise = self.noise.with_truncation(noise_truncation)
        self.dynamics = dynamics if dynamics is not None else DoubleIntegrator(self.scenario.dt)
        if abs(self.dynamics.dt - self.scenario.dt) > 1e-12:
            raise ValueError(f"dynamics dt {self.dynamics.dt} differs from the scenario's {self.scenario.dt}")
        self.dt = self.scenario.dt
        self.render_mode = render_mode
        self.n_neighbors = int(n_neighbors)
        self.max_neighbors = max(int(max_neighbors), self.n_neighbors)
        self.sensing_radius = float(sensing_radius)
        self.accel_limit = float(accel_limit)
        self.reference_horizon = int(reference_horizon)
        self.terminate_on_goal = bool(terminate_on_goal)
        self.on_collision = on_collision
        self.record = bool(record)
        self.compact_infos = bool(compact_infos)

        n = self.scenario.n_agents
        self._all_rows = list(range(n))
        # a family whose team changes with the seed (stress) names every agent it can have
        limits = scenario_limits(self._scenario_name, **scenario_options) if self._scenario_name else None
        max_agents, max_obstacles = limits if limits else (n, self.scenario.n_obstacles)
        self.possible_agents = [f"agent_{i}" for i in range(max(n, max_agents))]
        self.agent_name_mapping = {a: i for i, a in enumerate(self.possible_agents)}
        obs_dim = SELF_FEATURES + NEIGHBOR_FEATURES * self.n_neighbors
        self._observation_spaces = {
            a: gymnasium.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32) for a in self.possible_agents
        }
        self._action_spaces = {
            a: gymnasium.spaces.Box(-self.accel_limit, self.accel_limit, (2,), np.float32)
            for a in self.possible_agents
        }
        m = max(self.scenario.n_obstacles, max_obstacles)
        self._state_slots = (len(self.possible_agents), m)  # (agents, obstacles) state() holds
        self.state_space = gymnasium.spaces.Box(
            -np.inf, np.inf, (6 * len(self.possible_agents) + 4 * m,), np.float32
        )
        self._factors_t = (
            np.ascontiguousarray(cholesky_psd(self.noise.measurement_covariance()).T),
            np.ascontiguousarray(cholesky_psd(self.noise.self_measurement_covariance()).T),
        )
        self.np_random, _ = seeding.np_random(None)
        self.agents: list[str] = []
        self._agent_set: frozenset[str] = frozenset()
        self._ref_block: np.ndarray | None = None
        self._ref_start = 0
        self.world: World | None = None
        self.episode_log: EpisodeLog | None = None
        self._renderer = None

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._action_spaces[agent]

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None or self.world is None:
            self.np_random, _ = seeding.np_random(seed)
        self.scenario = sc = self.scene_for_reset(seed, self.np_random)
        self.world = World(sc.starts, sc.radii, sc.obstacle_starts, sc.obstacle_velocities,
                           sc.obstacle_radii, dynamics=self.dynamics, noise=self.noise)  # fmt: skip
        if len(self._all_rows) != sc.n_agents:
            self._all_rows = list(range(sc.n_agents))
        self.agents = self.possible_agents[: sc.n_agents]
        self._agent_set = frozenset(self.agents)
        self._ref_block = None
        self._live = np.ones(sc.n_agents, dtype=bool)
        self._reached = np.zeros(sc.n_agents, dtype=bool)
        self.stats = EpisodeStats(
            sc.n_agents, self.world.radii, self.dt, sc.goal_tolerance, static_obstacles=sc.static_obstacles
        )
        self._goal_dist = _row_norm(self.world.x[:, :2] - sc.goals)
        collided, clearance = self.stats.update(self._positions(), sc.goals, goal_distance=self._goal_dist)
        self.episode_log = (
            EpisodeLog(sc.name, self.dt, sc.goals, sc.radii, sc.obstacle_radii) if self.record else None
        )
        reference = self._reference(0)
        if self.episode_log is not None:
            self.episode_log.record(self.world.x, self.world.obstacle_pos, reference[:, 0, :2])
        observations, infos = self._observe(reference, collided, clearance)
        if self.render_mode == "human":
            self.render()
        return observations, infos

    def scene_for_reset(self, seed: int | None, rng: np.random.Generator) -> Scenario:
        """The scene an episode reset with ``seed`` plays: drawn from ``rng`` for a seeded family."""
        if self._scenario_name is None or not scenario_uses_rng(self._scenario_name):
            return self.scenario
        built = make_scenario(self._scenario_name, scene_generator(self._scenario_name, seed, rng),
                              **self._scenario_options)  # fmt: skip
        return built.with_options(**self._overrides) if self._overrides else built

    def step(self, actions: dict[str, Any]):
        if self.world is None:
            raise RuntimeError("call reset() before step()")
        if not self.agents:
            raise RuntimeError("the episode is over (no live agents); call reset()")
        u, rows = self._validate_actions(actions)
        sc = self.scenario
        world = self.world
        world.step(u, self.np_random)
        stepping = self.agents
        u_sq = np.einsum("ij,ij->i", u, u)
        goal_dist = _row_norm(world.x[:, :2] - sc.goals)
        collided, clearance = self.stats.update(self._positions(), sc.goals, u, goal_distance=goal_dist,
                                                action_sq=u_sq, parked=world.frozen)  # fmt: skip
        live = self._live
        at_goal = goal_dist <= sc.goal_tolerance
        at_goal_live = at_goal & live
        newly = at_goal_live & ~self._reached
        self._reached |= at_goal_live
        rewards_all = sc.reward.step_rewards(self._goal_dist - goal_dist, collided, u_sq, newly, at_goal_live)
        self._goal_dist = goal_dist

        done = at_goal_live if self.terminate_on_goal else np.zeros(sc.n_agents, dtype=bool)
        if self.on_collision == "terminate":
            done = done | (collided & live)
        elif self.on_collision == "end" and collided.any():
            done = done | live
        any_done = bool(done.any())
        truncate = world.time_step >= sc.max_steps
        if any_done:
            world.freeze(done)

        reference = self._reference(world.time_step)
        if self.episode_log is not None:
            self.episode_log.record(world.x, world.obstacle_pos, reference[:, 0, :2], u)
        observations, infos = self._observe(reference, collided, clearance, stepping)
        every = rows is self._all_rows
        rewards = dict(zip(stepping, (rewards_all if every else rewards_all[rows]).tolist(), strict=True))
        if any_done:
            done_rows = (done if every else done[rows]).tolist()
            terminations = dict(zip(stepping, done_rows, strict=True))
            truncations = {a: truncate and not d for a, d in zip(stepping, done_rows, strict=True)}
            self._live &= ~done
        else:
            terminations = dict.fromkeys(stepping, False)
            truncations = dict.fromkeys(stepping, truncate)
        if truncate:
            self._live[:] = False
        if any_done or truncate:
            idx = self.agent_name_mapping
            self.agents = [a for a in stepping if self._live[idx[a]]]
            self._agent_set = frozenset(self.agents)
        else:
            self.agents = list(stepping)
        if not self.agents and not self.compact_infos:
            summary = self.episode_summary()
            for a in stepping:
                infos[a]["episode"] = summary
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _validate_actions(self, actions: dict[str, Any]) -> tuple[np.ndarray, list[int]]:
        """(n, 2) clipped inputs (zero for finished agents) and the rows of ``self.agents``."""
        if not isinstance(actions, dict):
            raise ValueError(
                f"actions must be a dict from agent name to a (2,) array, got {type(actions).__name__}"
            )
        idx = self.agent_name_mapping
        if actions.keys() != self._agent_set:  # something is wrong: find it and say what
            for a in actions:
                if a not in idx or idx[a] >= self.scenario.n_agents:
                    last = self.possible_agents[self.scenario.n_agents - 1]
                    raise ValueError(f"action for unknown agent {a!r}; this episode has agent_0..{last}")
                if not self._live[idx[a]]:
                    raise ValueError(f"action for agent {a!r}, which has already finished this episode")
            missing = [a for a in self.agents if a not in actions]
            raise ValueError(f"no action for live agent(s) {missing}")
        n = self.scenario.n_agents
        rows = list(map(idx.__getitem__, actions))
        values = list(actions.values())
        stacked = None
        # fast path: NumPy arrays of real numbers (booleans, complex, strings: checked one by one)
        dtypes = {getattr(v, "dtype", None) for v in values}
        if all(isinstance(d, np.dtype) and d.kind in "fiu" for d in dtypes):
            try:
                stacked = np.asarray(values, dtype=float)
            except ValueError:  # ragged shapes
                stacked = None
        if stacked is None or stacked.shape != (len(rows), 2) or not np.isfinite(stacked).all():
            # lists, other types or a bad action: each checked, the first bad one named
            checked = [check.real_array(f"action for {a!r}", v, (2,)) for a, v in actions.items()]
            stacked = np.array(checked).reshape(len(rows), 2)
        clipped = stacked.clip(-self.accel_limit, self.accel_limit)
        if rows == self._all_rows:  # every agent, in order (the usual case)
            return clipped, self._all_rows
        u = np.zeros((n, 2))
        u[rows] = clipped
        agent_rows = rows if list(actions) == self.agents else list(map(idx.__getitem__, self.agents))
        return u, agent_rows

    # ------------------------------------------------------------------ sensing
    def _observe(self, reference: np.ndarray, collided: np.ndarray, clearance: np.ndarray,
                 agents: list[str] | None = None):  # fmt: skip
        """Measurements, observations and infos for ``agents`` (default: the live ones)."""
        agents = self.agents if agents is None else agents
        world = self.world
        sc = self.scenario
        n = sc.n_agents
        rng = self.np_random
        entities = self._entity_states()
        idx, _ = nearest_neighbors(entities[:, :2], n, self.max_neighbors, self.sensing_radius)
        meas = measure(
            rng, self.noise, self._factors_t, world.x[None], entities[None], world.radii[None], idx[None]
        )
        obs = build_observations(
            meas, sc.goals[None], reference[None, :, 0], sc.radii[None], self.n_neighbors
        )[0]
        own, valid, safe_idx = meas.own[0], meas.valid[0], meas.safe_index[0]
        nb_states, nb_radii = meas.states[0], meas.radii[0]

        step = world.time_step
        t = step * self.dt
        dt = self.dt
        is_agent = idx < n
        active = is_agent & self._live[np.where(is_agent, safe_idx, 0)]
        # The valid slots come first (neighbours are sorted by distance), so an agent's neighbours
        # are a slice of its row: basic slicing, not a boolean index per agent.
        prefix = valid.shape[1] < 2 or not (valid[:, 1:] > valid[:, :-1]).any()
        counts = valid.sum(axis=1).tolist()
        radius_l = sc.radii.tolist()
        collided_l = collided.tolist()
        clearance_l = clearance.tolist()
        reached_l = self._reached.tolist()
        goals = sc.goals
        amap = self.agent_name_mapping
        observations, infos = {}, {}
        compact = self.compact_infos  # fixed-shape entries only (see "Options" in the module docstring)
        if compact:
            goals = goals.copy()  # writable rows (the scenario's are read-only), for torch.as_tensor
        for a in agents:
            i = amap[a]
            observations[a] = obs[i]
            info = {
                "state": own[i],
                "goal": goals[i],
                "radius": radius_l[i],
                "reference": reference[i],
                "step": step,
                "time": t,
                "dt": dt,
            }
            if not compact:
                m = slice(counts[i]) if prefix else valid[i]
                info["neighbors"] = {
                    "ids": idx[i, m],
                    "states": nb_states[i, m],
                    "radii": nb_radii[i, m],
                    "is_agent": is_agent[i, m],
                    "active": active[i, m],
                }
            info["collision"] = collided_l[i]
            info["clearance"] = clearance_l[i]
            info["goal_reached"] = reached_l[i]
            infos[a] = info
        return observations, infos

    def _entity_states(self) -> np.ndarray:
        """(n + m, 4) true [p, v] of all entities, agents first (``world.x`` itself if m = 0: read only)."""
        w = self.world
        if w.m == 0:
            return w.x
        return np.concatenate([w.x, np.concatenate([w.obstacle_pos, w.obstacle_vel], axis=1)])

    def _positions(self) -> np.ndarray:
        """(n + m, 2) true positions of all entities, agents first (a view if m = 0: read only)."""
        w = self.world
        return w.x[:, :2] if w.m == 0 else w.positions

    def _reference(self, step: int) -> np.ndarray:
        """``scenario.reference_states(step, reference_horizon)`` as a fresh array, from a cached block."""
        block, offset = self._ref_block, step - self._ref_start
        if block is None or not 0 <= offset <= REFERENCE_BLOCK:
            block = self.scenario.reference_states(step, self.reference_horizon + REFERENCE_BLOCK)
            self._ref_block, self._ref_start, offset = block, step, 0
        return block[:, offset : offset + self.reference_horizon + 1].copy()

    # ------------------------------------------------------------------ extras
    def state(self) -> np.ndarray:
        """True global state: agent states (N*4), goals (N*2), obstacle [p, v] (M*4); float32.

        N and M are the most agents and obstacles the scene family can have (the scene's own
        counts, except for ``stress``); each block is zero-padded on its own, so an entry keeps
        its meaning from episode to episode.
        """
        if self.world is None:
            raise RuntimeError("call reset() before state()")
        w = self.world
        n_slots, m_slots = self._state_slots

        def block(values: np.ndarray, slots: int) -> np.ndarray:
            out = np.zeros((slots, values.shape[1]), np.float32)
            out[: len(values)] = values
            return out.ravel()

        obstacles = np.hstack([w.obstacle_pos, w.obstacle_vel])
        blocks = [block(w.x, n_slots), block(self.scenario.goals, n_slots), block(obstacles, m_slots)]
        return np.concatenate(blocks)

    def episode_summary(self) -> dict:
        """Metrics of the episode so far (``vo_env.metrics.EpisodeStats.summary``)."""
        if self.world is None:
            raise RuntimeError("call reset() before episode_summary()")
        out = self.stats.summary()
        out["scenario"] = self.scenario.name
        out["n_agents"] = self.scenario.n_agents
        out["reference_duration"] = self.scenario.reference_duration
        return out

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if self.world is None:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            from vo_env.rendering import Renderer

            self._renderer = Renderer(self.scenario, human=self.render_mode == "human",
                                      fps=self.metadata["render_fps"])  # fmt: skip
        frame = self._renderer.draw(self.world, self.world.time_step * self.dt)
        return frame if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _row_norm(v: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(v, axis=1)`` of a real (n, d) array: the same operations, less overhead."""
    return np.sqrt(np.add.reduce(v * v, axis=1))


def _reward_override(base: RewardSpec, reward: Any) -> RewardSpec:
    """``base`` with the weights named in the mapping ``reward`` replaced (finite numbers)."""
    if not isinstance(reward, dict):
        raise ValueError(f"reward must be a mapping of RewardSpec weights, got {type(reward).__name__}")
    unknown = sorted(set(reward) - REWARD_WEIGHTS)
    if unknown:
        allowed = ", ".join(sorted(REWARD_WEIGHTS))
        raise ValueError(f"reward: unknown weight {unknown[0]!r}; allowed: {allowed}")
    for key, value in reward.items():
        check.number(f"reward.{key}", value, maximum=check.MAX_WEIGHT)
    return dataclasses.replace(base, **{k: float(v) for k, v in reward.items()})
