"""B worlds of a scene family in one NumPy step: the batched environment for training.

==================  ==================================================================
Import              ``vo_env.batched_env("circle", num_worlds=256, n_agents=12)``
Worlds x agents     B worlds x N agent slots (N: the most agents a world's scene can have)
Actions             ``(B, N, 2)`` float accelerations in m/s^2, clipped to ``+-accel_limit``
Observations        ``(B, N, 11 + 6 K)`` float32, the layout of :mod:`vo_env.env`; zero in
                    absent slots
Rewards             ``(B, N)`` float, zero for slots that did not act this step
Auto-reset          per world, in the same step (``info["final_observation"]``)
==================  ==================================================================

Description
    The same world as :class:`vo_env.env.VOParallelEnv`, B at a time: the physics is one
    :class:`vo_env.simulator.BatchedWorld`, sensing one batched nearest-neighbour search,
    measurements and observations :mod:`vo_env.observation`, collisions
    :func:`vo_env.metrics.batched_contacts`, rewards :meth:`RewardSpec.step_rewards`, so the
    PettingZoo env and this one share every line of the model. Every option of the PettingZoo
    env applies (checked by it: each distinct set of scene options builds one template env),
    except ``render_mode``, ``record`` and ``compact_infos``. ``max_neighbors`` defaults to
    ``n_neighbors`` here (the batched env returns no neighbour lists, so measuring more
    neighbours would only cost time).

Worlds and seeds
    One generator drives the batch, seeded by ``reset(seed)``. World ``j`` first plays the scene
    the PettingZoo env would play at ``reset(seed + j)`` for a family with its own scene stream
    (``stress``); the other seeded families draw every world's scene from the batch generator.
    With B = 1 and the same options (``max_neighbors`` included) the batch is the PettingZoo env
    bit for bit, step for step (tested). ``world_options`` gives each world scene options of its
    own (``[{"n_agents": 4}, {"n_agents": 12}, ...]``), fixed for the world's later scenes too:
    a stress world keeps its team size, so it never needs padding slots.

Episode end, per agent slot (as in the PettingZoo env)
    * goal reached (**termination**, with ``terminate_on_goal``), a collision with
      ``on_collision="terminate"``/``"end"`` (**termination**), the step limit (**truncation**).
    * A finished agent holds its position and stays an obstacle to the others; its slot does
      not act until its world ends (``info["live"]`` False, reward 0, not terminated again).
    * A world ends when none of its agents is live; it is reset in the same ``step`` call, its
      last observations in ``info["final_observation"]`` and the new scene's first ones in the
      returned observations.

Info (arrays; ``step`` returns all of them, ``reset`` the first three)
    ``present`` (B, N) slots that hold an agent; ``live`` (B, N) agents that act next step;
    ``collision`` (B, N) agents in collision now; ``acted`` (B, N) slots whose reward and end
    flags are real this step; ``goal_reached`` (B, N) at the goal while acting;
    ``world_done`` (B,) worlds that ended (and were reset) in this step;
    ``final_observation`` (B, N, D) the observations before those resets (a copy of the
    returned observations in worlds that did not end); ``final_present`` (B, N) the slots of
    the scenes that ended; ``episode_collided`` (B, N) agents that collided at least once in
    the episode just ended (rows of ended worlds only).
    With ``measurements=True`` both also return ``measured``: the noisy measurements behind the
    returned observations, as arrays (a copy per call): ``own`` (B, N, 4) each agent's measured
    state; per neighbour slot (B, N, K) ``ids`` (entity slot, agents ``0..N-1`` then obstacles
    ``N..N+M-1``; -1 empty), ``states`` (B, N, K, 4), ``radii``, ``is_agent`` and ``active``
    (an agent that acts next step): what the PettingZoo env's ``infos[a]["neighbors"]`` holds,
    for a safety filter in the loop (:class:`agents.batched_vec_env.BatchedVecEnv`'s ``shield``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils import seeding

from vo_env import validation as check
from vo_env.env import VOParallelEnv
from vo_env.metrics import batched_contacts
from vo_env.observation import build_observations, measure, observation_size
from vo_env.scenarios import Scenario, straight_line_reference
from vo_env.sensing import (
    BRUTE_FORCE_MAX,
    nearest_from_distances,
    nearest_neighbors_batched,
    observer_distances,
)
from vo_env.simulator import BatchedWorld

#: Most worlds in one batch.
MAX_WORLDS = 1 << 20
#: PettingZoo env options that have no meaning for a batch of worlds.
UNSUPPORTED_OPTIONS = ("render_mode", "record", "compact_infos")


@dataclass(frozen=True)
class SlotCounts:
    """A world's entity slots: ``n_agents`` agent slots (N) and ``n_obstacles`` obstacle slots (M)."""

    n_agents: int
    n_obstacles: int


@dataclass(frozen=True)
class WorldView:
    """One world as a policy's or the shield's ``reset(env)`` reads a PettingZoo env: its step
    (s), dynamics, input bound (m/s^2), noise, agent names and entity slots (``scenario``)."""

    dt: float
    dynamics: Any
    accel_limit: float
    noise: Any
    agent_name_mapping: dict[str, int]
    scenario: SlotCounts


class BatchedEnv:
    """B worlds of one scene family stepped together (see the module docstring).

    Args:
        scenario: a scene family name or a :class:`Scenario` (as for the PettingZoo env).
        num_worlds: B.
        world_options: optional B dicts of scene options, one per world (fixed for its scenes;
            ``"scenario"`` among them picks that world's family).
        max_neighbors: neighbour slots measured per agent (default ``n_neighbors``).
        measurements: also return the measurements (``info["measured"]``, see the module docstring).
        **env_options: every other option of :class:`vo_env.env.VOParallelEnv`.
    """

    render_mode = None

    def __init__(
        self,
        scenario: str | Scenario = "paper4",
        num_worlds: int = 64,
        *,
        world_options: Sequence[dict[str, Any]] | None = None,
        max_neighbors: int | None = None,
        measurements: bool = False,
        **env_options: Any,
    ) -> None:
        self.num_worlds = b = check.integer("num_worlds", num_worlds, minimum=1, maximum=MAX_WORLDS)
        if not isinstance(measurements, (bool, np.bool_)):
            raise ValueError(f"measurements must be True or False, got {measurements!r}")
        for name in UNSUPPORTED_OPTIONS:
            if env_options.get(name):
                raise ValueError(f"{name} is not supported by the batched env (use vo_env.parallel_env)")
        n_neighbors = env_options.get("n_neighbors", 4)
        env_options["max_neighbors"] = n_neighbors if max_neighbors is None else max_neighbors
        self._scenario, self._env_options = scenario, env_options
        self._templates: dict[str, VOParallelEnv] = {}
        self._world_template = self._templates_for(world_options)
        self._capacity = np.array([len(t.possible_agents) for t in self._world_template])
        first = self._world_template[0]
        self.template = first
        self.dt = first.dt
        self.noise = first.noise
        self.n_neighbors = first.n_neighbors
        self.max_neighbors = first.max_neighbors
        self.sensing_radius = first.sensing_radius
        self.accel_limit = first.accel_limit
        self.terminate_on_goal = first.terminate_on_goal
        self.on_collision = first.on_collision
        self.reward = first.scenario.reward
        n = max(len(t.possible_agents) for t in self._templates.values())
        m = max(t._state_slots[1] for t in self._templates.values())
        self.max_agents, self.max_obstacles = n, m
        self.world = BatchedWorld(b, n, m, first.dynamics, first.noise)
        self._factors_t = first._factors_t
        dim = observation_size(self.n_neighbors)
        self.single_observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        self.single_action_space = gymnasium.spaces.Box(-self.accel_limit, self.accel_limit, (2,), np.float32)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (b, n, dim), np.float32)
        self.action_space = gymnasium.spaces.Box(-self.accel_limit, self.accel_limit, (b, n, 2), np.float32)
        self.goals = np.zeros((b, n, 2))
        self.starts = np.zeros((b, n, 2))
        self.agent_radii = np.zeros((b, n))
        self._ref_velocity = np.zeros((b, n, 2))
        self._ref_duration = np.ones(b)
        self._goal_tolerance = np.zeros(b)
        self._max_steps = np.zeros(b, dtype=np.int64)
        self.n_agents = np.zeros(b, dtype=np.int64)
        self.live = np.zeros((b, n), dtype=bool)
        self._reached = np.zeros((b, n), dtype=bool)
        self._collided_ever = np.zeros((b, n), dtype=bool)
        self._goal_dist = np.zeros((b, n))
        self.scenarios: list[Scenario | None] = [None] * b
        self.np_random, _ = seeding.np_random(None)
        self._started = False
        k = self.max_neighbors
        self.measured: dict[str, np.ndarray] | None = None
        if measurements:
            self.measured = {"own": np.zeros((b, n, 4)), "ids": np.full((b, n, k), -1, dtype=np.int64),
                             "states": np.zeros((b, n, k, 4)), "radii": np.zeros((b, n, k)),
                             "is_agent": np.zeros((b, n, k), dtype=bool),
                             "active": np.zeros((b, n, k), dtype=bool)}  # fmt: skip

    def _templates_for(self, world_options: Sequence[dict[str, Any]] | None) -> list[VOParallelEnv]:
        """One template env per world (shared by worlds with equal options), all of one dt."""
        b = self.num_worlds
        if world_options is None:
            world_options = [{}] * b
        if isinstance(world_options, dict) or len(world_options) != b:
            raise ValueError(
                f"world_options must be a list of {b} dicts (one per world), got {world_options!r}"
            )
        out = []
        for j, options in enumerate(world_options):
            if not isinstance(options, dict):
                raise ValueError(f"world_options[{j}] must be a dict of scene options, got {options!r}")
            key = repr(sorted(options.items()))
            if key not in self._templates:
                self._templates[key] = VOParallelEnv(
                    **{"scenario": self._scenario, **self._env_options, **options}
                )
            out.append(self._templates[key])
        dts = sorted({t.dt for t in out})
        if len(dts) > 1:
            raise ValueError(f"world_options give scenes of different dt ({dts} s)")
        return out

    def set_world_options(self, world_options: Sequence[dict[str, Any]]) -> None:
        """New scene options per world, used from each world's next scene on (for a curriculum).

        A world's new options must fit its agent and obstacle slots (:meth:`world_capacity`,
        ``max_obstacles``) and keep the batch's dt and reward weights.
        """
        templates = self._templates_for(world_options)
        for j, tpl in enumerate(templates):
            agents, obstacles = len(tpl.possible_agents), tpl._state_slots[1]
            if agents > self._capacity[j] or obstacles > self.max_obstacles:
                raise ValueError(f"world_options[{j}] needs {agents} agent and {obstacles} obstacle slots; "
                                 f"world {j} has {self._capacity[j]} and {self.max_obstacles}")  # fmt: skip
            if tpl.dt != self.dt or tpl.scenario.reward != self.reward:
                raise ValueError(f"world_options[{j}] changes the dt or the reward weights of the batch")
        self._world_template = templates

    def world_view(self) -> WorldView:
        """What ``reset(env)`` of a policy or a shield needs to act in any one world (the same for
        every world: entity ids are slots, agents ``0..N-1`` named ``agent_i``, then obstacles)."""
        names = {f"agent_{i}": i for i in range(self.max_agents)}
        return WorldView(self.dt, self.world.dynamics, self.accel_limit, self.noise, names,
                         SlotCounts(self.max_agents, self.max_obstacles))  # fmt: skip

    def world_capacity(self) -> np.ndarray:
        """(B,) agent slots of each world (the largest team its first options can have)."""
        return self._capacity.copy()

    # ------------------------------------------------------------------ episodes
    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Start every world over; world ``j``'s first scene is seeded by ``seed + j`` (see above).

        ``options`` (Gymnasium's reset argument) takes no entries: scene options are set at
        construction or with :meth:`set_world_options`.
        """
        if options:
            raise ValueError(f"reset options {sorted(options)} are not supported; use set_world_options()")
        if seed is not None:
            seed = check.integer("seed", seed, minimum=0)
        self.np_random, _ = seeding.np_random(seed)
        for j in range(self.num_worlds):
            self._load(j, None if seed is None else seed + j)
        self._started = True
        distances = self._distances()
        collided = self._contacts(distances)
        obs = self._observe(distances)
        info = {"present": self.world.present.copy(), "live": self.live.copy(), "collision": collided}
        self._add_measurements(info)
        return obs, info

    def _load(self, j: int, seed: int | None) -> None:
        sc = self._world_template[j].scene_for_reset(seed, self.np_random)
        if sc.reward != self.reward:
            raise ValueError(
                f"world {j}: scene {sc.name!r} has reward weights {sc.reward}, the batch {self.reward}"
            )
        if sc.dt != self.dt:
            raise ValueError(f"world {j}: scene {sc.name!r} has dt {sc.dt} s, the batch {self.dt} s")
        n = sc.n_agents
        self.world.load(j, sc.starts, sc.radii, sc.obstacle_starts, sc.obstacle_velocities, sc.obstacle_radii)
        self.scenarios[j] = sc
        self.n_agents[j] = n
        for array, value in ((self.goals, sc.goals), (self.starts, sc.starts),
                             (self._ref_velocity, sc.reference_velocity())):  # fmt: skip
            array[j] = 0.0
            array[j, :n] = value
        self.agent_radii[j] = self.world.radii[j, : self.max_agents]
        self._ref_duration[j] = sc.reference_duration
        self._goal_tolerance[j] = sc.goal_tolerance
        self._max_steps[j] = sc.max_steps
        self.live[j] = self.world.present[j]
        self._reached[j] = False
        self._collided_ever[j] = False
        to_goal = self.world.x[j, :, :2] - self.goals[j]
        self._goal_dist[j] = np.sqrt(np.add.reduce(to_goal * to_goal, axis=1))

    def step(self, actions: np.ndarray):
        """Advance every world one step; returns (obs, rewards, terminated, truncated, info)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        u = self._validate_actions(actions)
        world = self.world
        acted = self.live.copy()
        world.step(u, self.np_random)
        u_sq = np.einsum("bij,bij->bi", u, u)
        to_goal = world.x[..., :2] - self.goals
        goal_dist = np.sqrt(np.add.reduce(to_goal * to_goal, axis=-1))
        distances = self._distances()
        collided = self._contacts(distances)
        self._collided_ever |= collided & world.present
        at_goal_live = (goal_dist <= self._goal_tolerance[:, None]) & acted
        reached_now = at_goal_live & ~self._reached
        self._reached |= at_goal_live
        rewards = self.reward.step_rewards(
            self._goal_dist - goal_dist, collided, u_sq, reached_now, at_goal_live
        )
        rewards = np.where(acted, rewards, 0.0)
        self._goal_dist = goal_dist

        done = at_goal_live if self.terminate_on_goal else np.zeros_like(acted)
        if self.on_collision == "terminate":
            done = done | (collided & acted)
        elif self.on_collision == "end":
            done = done | (acted & collided.any(axis=1, keepdims=True))
        truncate = world.time_step >= self._max_steps
        if done.any():
            world.freeze(done)
        terminated = done
        truncated = acted & ~done & truncate[:, None]
        self.live = acted & ~done & ~truncate[:, None]
        world_done = ~self.live.any(axis=1)

        obs = self._observe(distances)
        info: dict[str, np.ndarray] = {
            "acted": acted,
            "collision": collided,
            "goal_reached": at_goal_live,
            "world_done": world_done,
            "final_present": world.present.copy(),
            "episode_collided": self._collided_ever.copy(),
        }
        ended = np.flatnonzero(world_done)
        info["final_observation"] = obs.copy() if len(ended) else obs
        for j in ended.tolist():
            self._load(j, None)
        if len(ended):
            obs[ended] = self._observe(self._distances(ended), ended)
        info["present"] = world.present.copy()
        info["live"] = self.live.copy()
        self._add_measurements(info)
        return obs, rewards, terminated, truncated, info

    def _validate_actions(self, actions: Any) -> np.ndarray:
        """(B, N, 2) clipped inputs, zero in slots that do not act."""
        shape = (self.num_worlds, self.max_agents, 2)
        a = np.asarray(actions)
        if a.dtype.kind not in "fiu":
            raise ValueError(f"actions must be real numbers of shape {shape}, got dtype {a.dtype}")
        if a.shape != shape:
            raise ValueError(f"actions must have shape {shape} (worlds, agent slots, 2), got {a.shape}")
        bad = self.live & ~np.isfinite(a).all(axis=-1)
        if bad.any():
            j, i = np.argwhere(bad)[0]
            raise ValueError(f"action for world {j} agent_{i} is not finite: {a[j, i].tolist()}")
        return np.where(self.live[..., None], a.astype(float).clip(-self.accel_limit, self.accel_limit), 0.0)

    # ------------------------------------------------------------------ sensing
    def _entities(self, sel: slice | np.ndarray) -> np.ndarray:
        """(B', N + M, 4) true [p, v] of every entity slot of the selected worlds, agents first."""
        w = self.world
        obstacles = np.concatenate([w.obstacle_pos[sel], w.obstacle_vel[sel]], axis=-1)
        return np.concatenate([w.x[sel], obstacles], axis=1)

    def _distances(self, worlds: np.ndarray | None = None) -> np.ndarray | None:
        """(B', N, N + M) observer distances of the given worlds (default all), computed once per
        step for the contacts and the neighbour search; None beyond the brute-force size."""
        w = self.world
        sel = slice(None) if worlds is None else worlds
        if self.max_agents + self.max_obstacles > BRUTE_FORCE_MAX:
            return None
        positions = np.concatenate([w.x[sel, :, :2], w.obstacle_pos[sel]], axis=1)
        return observer_distances(positions, self.max_agents, w.entity_present[sel])

    def _contacts(self, distances: np.ndarray | None) -> np.ndarray:
        """(B, N) agents in collision now, from :meth:`_distances` (all worlds)."""
        w = self.world
        return batched_contacts(w.positions, w.radii, w.entity_present, self.max_agents, distances=distances)[
            0
        ]

    def _observe(self, distances: np.ndarray | None, worlds: np.ndarray | None = None) -> np.ndarray:
        """(B', N, D) observations of the given worlds (noise drawn for those only)."""
        w = self.world
        sel = slice(None) if worlds is None else worlds
        entities = self._entities(sel)
        present = w.entity_present[sel]
        k, radius = self.max_neighbors, self.sensing_radius
        if distances is None:
            idx, _ = nearest_neighbors_batched(entities[..., :2], self.max_agents, k, radius, present)
        else:
            idx, _ = nearest_from_distances(distances, k, radius)
        meas = measure(self.np_random, self.noise, self._factors_t, w.x[sel], entities, w.radii[sel], idx)
        if self.measured is not None:
            self._keep_measurements(sel, idx, meas)
        obs = build_observations(meas, self.goals[sel], self._reference_now(sel), self.agent_radii[sel],
                                 self.n_neighbors)  # fmt: skip
        obs[~w.present[sel]] = 0.0
        return obs

    def _add_measurements(self, info: dict[str, Any]) -> None:
        """With ``measurements``: a copy of :attr:`measured` in ``info["measured"]``."""
        if self.measured is not None:
            info["measured"] = {key: value.copy() for key, value in self.measured.items()}

    def _keep_measurements(self, sel: slice | np.ndarray, idx: np.ndarray, meas: Any) -> None:
        """Store the selected worlds' measurements in :attr:`measured` (as the env's infos hold them)."""
        m = self.measured
        is_agent = (idx >= 0) & (idx < self.max_agents)
        live = self.live[sel]
        rows = np.arange(live.shape[0])[:, None, None]
        m["own"][sel] = meas.own
        m["ids"][sel] = idx
        m["states"][sel] = meas.states
        m["radii"][sel] = meas.radii
        m["is_agent"][sel] = is_agent
        m["active"][sel] = is_agent & live[rows, np.where(is_agent, idx, 0)]

    def _reference_now(self, sel: slice | np.ndarray) -> np.ndarray:
        """(B', N, 4) each world's reference state at its current step (as ``Scenario.reference_states``)."""
        t = self.world.time_step[sel] * self.dt
        return straight_line_reference(self.starts[sel], self.goals[sel], self._ref_velocity[sel],
                                       self._ref_duration[sel][:, None], t[:, None])  # fmt: skip

    def close(self) -> None:
        for tpl in self._templates.values():
            tpl.close()


def batched_env(scenario: str | Scenario = "paper4", num_worlds: int = 64, **options: Any) -> BatchedEnv:
    """B worlds of ``scenario`` stepped together (:class:`BatchedEnv`); options as for the env."""
    return BatchedEnv(scenario, num_worlds, **options)
