"""An SB3 ``VecEnv`` over the agents of PettingZoo parallel envs (parameter sharing).

Why not SuperSuit: ``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1`` assume every
agent lives for the whole episode, and ``black_death_v3`` up to SuperSuit 3.11 computed "env
done" as an AND over the agents that stepped, so with agents that finish early it never reported
an episode end (fixed upstream later). This class does not depend on either behaviour.

:class:`MultiAgentVecEnv` instead gives each agent of each env one vector slot
(env ``j``, agent ``k`` -> slot ``offset_j + k``; all agents share the observation and action
spaces, so one policy acts for all of them) and follows SB3's auto-reset convention per slot:

* a live agent steps normally;
* when an agent terminates or is truncated its slot reports ``done=True`` with
  ``info["terminal_observation"]`` (its real last observation), ``info["TimeLimit.truncated"]``
  (step limit without termination, so SB3 bootstraps from the terminal value),
  ``info["episode"] = {"r", "l", "t"}`` and ``info["is_success"]`` (goal reached);
* while the other agents of its env are still running, a finished agent's slot is *padding*:
  observation all zeros (never a real observation: the own-radius entry is always > 0),
  reward 0, ``done=True``, ``info["padding"] = True``; its action is dropped. For PPO each
  padding step is an isolated zero-reward terminal transition, so its value target is 0 and it
  does not leak into the returns of real transitions; the cost is wasted samples;
* when no agent of an env is left, the whole env is reset and all its slots get the new
  episode's first observations.

``seed(s)`` seeds *parallel env* ``j`` with ``s + j`` at the next ``reset()``; later automatic
resets continue each env's own generator (``reset(seed=None)``), so a run is repeatable.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

#: Per-step env info keys copied (when present) into the slot's SB3 info dict.
DEFAULT_INFO_KEYS: tuple[str, ...] = ("collision", "goal_reached", "shield")


class AgentSlotVecEnv(VecEnv):
    """The plumbing every VecEnv of agent slots shares (actions handed over, index lists, episode info).

    Subclasses keep ``_ep_return`` and ``_ep_length`` per slot and ``_t0`` (start time).
    """

    _actions: np.ndarray | None = None
    #: (S,) bool, the slots whose agent acted in the last step (None before the first step);
    #: :class:`agents.padding_free.PaddingFreePPO` trains on those only
    last_acted: np.ndarray | None = None
    _ep_return: np.ndarray
    _ep_length: np.ndarray
    _t0: float

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def _take_actions(self) -> np.ndarray:
        """The actions of the pending ``step_async`` call (RuntimeError if there is none)."""
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        actions, self._actions = self._actions, None
        return actions

    def _episode_info(self, slot: int) -> dict[str, float | int]:
        """SB3's ``info["episode"]`` of the slot's episode so far: return, length, wall time."""
        return {"r": float(self._ep_return[slot]), "l": int(self._ep_length[slot]),
                "t": round(time.perf_counter() - self._t0, 6)}  # fmt: skip

    def env_is_wrapped(
        self, wrapper_class: type[gymnasium.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        """Always False: the slots are agents, not gymnasium envs."""
        return [False for _ in self._get_indices(indices)]

    def _get_indices(self, indices: VecEnvIndices) -> Iterable[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices


class MultiAgentVecEnv(AgentSlotVecEnv):
    """Flatten the agents of one or more parallel envs into SB3 vector slots.

    Args:
        env_fns: callables, each building one PettingZoo ``ParallelEnv`` (already wrapped).
            Every agent of every env must have the same observation and action space.
        info_keys: per-agent info entries forwarded into the slot infos at every step.
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], ParallelEnv]],
        info_keys: Iterable[str] = DEFAULT_INFO_KEYS,
    ) -> None:
        if not env_fns:
            raise ValueError("MultiAgentVecEnv needs at least one env factory")
        self.envs: list[ParallelEnv] = [fn() for fn in env_fns]
        self.info_keys = tuple(info_keys)
        first = self.envs[0]
        obs_space = first.observation_space(first.possible_agents[0])
        act_space = first.action_space(first.possible_agents[0])
        for j, env in enumerate(self.envs):
            for a in env.possible_agents:
                if env.observation_space(a) != obs_space or env.action_space(a) != act_space:
                    raise ValueError(
                        f"env {j} agent {a!r}: spaces differ from {first.possible_agents[0]!r}'s; "
                        "parameter sharing needs identical spaces"
                    )
        if not isinstance(obs_space, gymnasium.spaces.Box):
            raise ValueError(f"MultiAgentVecEnv needs Box observations, got {obs_space}")
        self._names = [list(env.possible_agents) for env in self.envs]
        self._index = [{a: k for k, a in enumerate(names)} for names in self._names]
        self._offsets = np.cumsum([0] + [len(n) for n in self._names])[:-1].tolist()
        self._slot_env = [j for j, names in enumerate(self._names) for _ in names]
        n_slots = sum(len(n) for n in self._names)
        self._obs_shape = obs_space.shape
        self._obs_dtype = obs_space.dtype
        self._ep_return = np.zeros(n_slots)
        self._ep_length = np.zeros(n_slots, dtype=np.int64)
        self._t0 = time.perf_counter()
        #: slot-steps whose agent acted, and padding slot-steps, since construction
        self.real_steps = 0
        self.padding_steps = 0
        super().__init__(n_slots, obs_space, act_space)
        self._env_seeds: list[int | None] = [None] * len(self.envs)

    # ----------------------------------------------------------------- seeding / reset
    @property
    def n_parallel_envs(self) -> int:
        return len(self.envs)

    def seed(self, seed: int | None = None) -> list[int | None]:
        """Seed parallel env ``j`` with ``seed + j`` at the next :meth:`reset`; per-slot list."""
        if seed is None:
            seed = int(np.random.default_rng().integers(np.iinfo(np.uint32).max))
        self._env_seeds = [int(seed) + j for j in range(len(self.envs))]
        return [self._env_seeds[j] for j in self._slot_env]

    def reset(self) -> VecEnvObs:
        obs = np.zeros((self.num_envs, *self._obs_shape), dtype=self._obs_dtype)
        for j in range(len(self.envs)):
            self._reset_env(j, obs, self._env_seeds[j])
        self._env_seeds = [None] * len(self.envs)
        self._reset_seeds()
        return obs

    def _reset_env(self, j: int, obs: np.ndarray, seed: int | None) -> None:
        env, base = self.envs[j], self._offsets[j]
        first, _ = env.reset(seed=seed)
        idx = self._index[j]
        for a, o in first.items():
            obs[base + idx[a]] = o
        n = len(self._names[j])
        self._ep_return[base : base + n] = 0.0
        self._ep_length[base : base + n] = 0
        for k in range(n):
            self.reset_infos[base + k] = {}

    # ----------------------------------------------------------------- stepping
    def step_wait(self) -> VecEnvStepReturn:
        actions = self._take_actions()
        obs = np.zeros((self.num_envs, *self._obs_shape), dtype=self._obs_dtype)
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.ones(self.num_envs, dtype=bool)  # padding slots stay done
        infos: list[dict[str, Any]] = [{"padding": True} for _ in range(self.num_envs)]
        acted = np.zeros(self.num_envs, dtype=bool)
        for j, env in enumerate(self.envs):
            base, idx = self._offsets[j], self._index[j]
            live = list(env.agents)
            o, r, te, tr, inf = env.step({a: actions[base + idx[a]] for a in live})
            for a in live:
                s = base + idx[a]
                acted[s] = True
                info = {key: inf[a][key] for key in self.info_keys if key in inf.get(a, {})}
                rewards[s] = r[a]
                self._ep_return[s] += r[a]
                self._ep_length[s] += 1
                if te[a] or tr[a]:
                    info["terminal_observation"] = np.asarray(o[a], dtype=self._obs_dtype)
                    info["TimeLimit.truncated"] = bool(tr[a] and not te[a])
                    info["episode"] = self._episode_info(s)
                    info["is_success"] = bool(inf.get(a, {}).get("goal_reached", False))
                else:
                    obs[s] = o[a]
                    dones[s] = False
                infos[s] = info
            if not env.agents:
                self._reset_env(j, obs, None)
        self.last_acted = acted
        n_real = int(acted.sum())
        self.real_steps += n_real
        self.padding_steps += self.num_envs - n_real
        return obs, rewards, dones, infos

    # ----------------------------------------------------------------- VecEnv plumbing
    def close(self) -> None:
        for env in self.envs:
            env.close()

    def _envs_of(self, indices: VecEnvIndices) -> list[int]:
        return [self._slot_env[i] for i in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of the env owning each slot (an env with n agents appears n times)."""
        return [getattr(self.envs[j], attr_name) for j in self._envs_of(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for j in sorted(set(self._envs_of(indices))):
            setattr(self.envs[j], attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        """Call the method once per owning env; the result is repeated for each of its slots."""
        results: dict[int, Any] = {}
        out = []
        for j in self._envs_of(indices):
            if j not in results:
                results[j] = getattr(self.envs[j], method_name)(*method_args, **method_kwargs)
            out.append(results[j])
        return out

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [self.envs[j].render() for j in range(len(self.envs))]
