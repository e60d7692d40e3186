"""An SB3 ``VecEnv`` over the agent slots of a :class:`vo_env.batched.BatchedEnv`.

Slot ``s`` is agent ``slot_agent[s]`` of world ``slot_world[s]``: every agent slot that world's
scene options can fill (a world whose team size is fixed by its options gets exactly that many
slots, so a batch of worlds of different sizes has no empty slots). One shared policy acts for
all. Per slot, SB3's conventions, as :class:`agents.vec_env.MultiAgentVecEnv` follows them:

* an agent that acts reports its reward; when it terminates or is truncated its slot reports
  ``done=True`` with ``info["terminal_observation"]``, ``info["TimeLimit.truncated"]``,
  ``info["episode"] = {"r", "l", "t"}`` and ``info["is_success"]`` (at its goal at the end);
* a slot whose agent does not act (it finished while its world goes on, or its world's scene
  has fewer agents) is *padding*: observation zero, reward 0, ``done=True``,
  ``info["padding"] = True``, its action dropped. :attr:`real_steps` and
  :attr:`padding_steps` count both kinds; with ``terminate_on_goal=False`` and worlds of
  fixed team size there is no padding at all;
* a world whose agents are all done is reset in the same step (the batched env's auto-reset).

Observations are encoded (``encoder``, or divided by ``obs_scale`` per entry) and actions multiplied by
``action_scale`` (a policy that acts in [-1, 1] with ``action_scale = accel_limit``), as the
``ScaleObservations`` and ``ScaleActions`` wrappers do for PettingZoo envs (tested: the same
observations, bit for bit, as a wrapped ParallelEnv).

With ``shield`` (a :class:`baselines.shield.VOShield`; the batched env made with
``measurements=True``) every world has its own copy of the shield, reset with the world's
scenes, and the physical actions (after the residual, if any) pass through it as through
:class:`baselines.shield.ShieldWrapper`: the same filter on the same measurements (tested: one
world gives the wrapped ParallelEnv's observations and rewards, bit for bit). Its telemetry is
in the slot's ``info["shield"]``, and ``intervention_penalty = c`` takes ``c * correction``
(m/s^2) off the reward of an agent whose action it changed. :attr:`shield_interventions`
counts the agent-steps it changed.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from agents.features import ObservationEncoder
from agents.residual import GoalResidual
from agents.vec_env import AgentSlotVecEnv
from agents.wrappers import checked_scale
from vo_env.batched import BatchedEnv
from vo_env.validation import number

#: The entries of a PettingZoo info's ``"neighbors"`` that the shield reads, as the batched env measures them.
NEIGHBOR_KEYS = ("ids", "states", "radii", "is_agent", "active")


class BatchedVecEnv(AgentSlotVecEnv):
    """SB3 vector slots over the agents of a batched env (see the module docstring).

    Args:
        env: the batched env.
        obs_scale: optional (D,) positive divisor of every observation (physical scales, as
            :func:`agents.wrappers.observation_scale`).
        action_scale: physical action = ``action_scale`` * policy action (m/s^2 per unit).
        encoder: instead of ``obs_scale``, any :class:`~agents.features.ObservationEncoder`.
        residual: a base controller whose action (from the slot's last raw observation) is
            added to the policy's (:mod:`agents.residual`); None: the policy's action alone.
        shield: a safety filter with ``reset(env)``, ``filter(proposals, infos)`` and
            ``last_info`` (:class:`~baselines.shield.VOShield`), copied once per world; None: none.
        intervention_penalty: with ``shield``, reward minus this times the shield's correction.
    """

    def __init__(
        self,
        env: BatchedEnv,
        obs_scale: np.ndarray | None = None,
        action_scale: float = 1.0,
        encoder: ObservationEncoder | None = None,
        residual: GoalResidual | None = None,
        shield: Any = None,
        intervention_penalty: float = 0.0,
    ) -> None:
        self.env = env
        self.residual = residual
        intervention_penalty = number("intervention_penalty", intervention_penalty, minimum=0)
        if intervention_penalty and shield is None:
            raise ValueError("intervention_penalty needs a shield")
        if shield is not None and env.measured is None:
            raise ValueError("a shield needs the batched env's measurements: make it with measurements=True")
        self.intervention_penalty = intervention_penalty
        self.shields = None if shield is None else [copy.deepcopy(shield) for _ in range(env.num_worlds)]
        self._names = [f"agent_{i}" for i in range(env.max_agents)]
        self._measured: dict[str, np.ndarray] | None = None
        self._tele: dict[tuple[int, int], dict[str, Any]] = {}
        self.shield_interventions = 0
        self._raw_obs: np.ndarray | None = None  # (B, N, D) the last observations, unencoded
        dim = env.single_observation_space.shape[0]
        if encoder is not None and obs_scale is not None:
            raise ValueError("give BatchedVecEnv an obs_scale or an encoder, not both")
        if obs_scale is not None:
            encoder = ObservationEncoder(dim, scale=checked_scale("obs_scale", obs_scale, dim))
        if encoder is not None and encoder.dim != dim:
            raise ValueError(f"the encoder is for observations of size {encoder.dim}, the env gives {dim}")
        self.encoder = encoder
        #: the per-entry divisor applied, if the encoding is the fixed division (else None)
        self.obs_scale = encoder.scale if encoder is not None and encoder.features == "scaled" else None
        if not (np.isfinite(action_scale) and action_scale > 0):
            raise ValueError(f"action_scale must be a positive number, got {action_scale!r}")
        self.action_scale = float(action_scale)
        caps = env.world_capacity()
        self.slot_world = np.repeat(np.arange(env.num_worlds), caps)
        self.slot_agent = np.concatenate([np.arange(c) for c in caps])
        n_slots = len(self.slot_world)
        bound = env.accel_limit / self.action_scale
        act_space = gymnasium.spaces.Box(-bound, bound, (2,), np.float32)
        obs_space = gymnasium.spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        super().__init__(n_slots, obs_space, act_space)
        self._seed: int | None = None
        self._ep_return = np.zeros(n_slots)
        self._ep_length = np.zeros(n_slots, dtype=np.int64)
        self._t0 = time.perf_counter()
        self.real_steps = 0
        self.padding_steps = 0

    def _slots(self, array: np.ndarray) -> np.ndarray:
        """The (B, N, ...) array's entries in slot order, (S, ...)."""
        return array[self.slot_world, self.slot_agent]

    def _scaled(self, obs: np.ndarray) -> np.ndarray:
        return obs if self.encoder is None else self.encoder(obs)

    # ----------------------------------------------------------------- seeding / reset
    def seed(self, seed: int | None = None) -> list[int | None]:
        """Reset the batch with ``seed`` at the next :meth:`reset` (world ``j`` from ``seed + j``)."""
        self._seed = None if seed is None else int(seed)
        return [None if seed is None else int(seed) + int(j) for j in self.slot_world]

    def reset(self) -> VecEnvObs:
        obs, info = self.env.reset(seed=self._seed)
        self._raw_obs = obs
        if self.shields is not None:
            self._measured = info["measured"]
            view = self.env.world_view()
            for shield in self.shields:
                shield.reset(view)
        self._seed = None
        self._ep_return[:] = 0.0
        self._ep_length[:] = 0
        self._reset_seeds()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._scaled(self._slots(obs))

    # ----------------------------------------------------------------- stepping
    def step_wait(self) -> VecEnvStepReturn:
        actions = self._take_actions()
        env = self.env
        full = np.zeros((env.num_worlds, env.max_agents, 2))
        full[self.slot_world, self.slot_agent] = (
            np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 2) * self.action_scale
        )
        if self.residual is not None and self._raw_obs is not None:
            full += self.residual.base(self._raw_obs)  # slots that do not act are zeroed by the env
        correction = None
        if self.shields is not None:
            full, correction = self._shield(full)
        obs, rewards, terminated, truncated, info = env.step(full)
        self._raw_obs = obs
        if self.shields is not None:
            if self.intervention_penalty:
                rewards = rewards - self.intervention_penalty * correction
            self._measured = info["measured"]
            view = env.world_view()
            for j in np.flatnonzero(info["world_done"]).tolist():
                self.shields[j].reset(view)  # the world's next scene
        acted = self._slots(info["acted"])
        self.last_acted = acted
        ended = self._slots(terminated | truncated) & acted
        rewards_s = np.where(acted, self._slots(rewards), 0.0)
        self._ep_return += rewards_s
        self._ep_length += acted
        n_real = int(acted.sum())
        self.real_steps += n_real
        self.padding_steps += self.num_envs - n_real
        live_next = self._slots(info["live"])
        # a slot shows an observation if its agent acts next step (a reset world's first one);
        # padding shows zeros
        obs_s = np.where(live_next[:, None], self._slots(obs), np.float32(0.0))
        dones = ~acted | ended
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for s in np.flatnonzero(~acted).tolist():
            infos[s]["padding"] = True
        if self._tele:
            for s in np.flatnonzero(acted).tolist():
                infos[s]["shield"] = self._tele[int(self.slot_world[s]), int(self.slot_agent[s])]
        if ended.any():
            final = self._slots(info["final_observation"])
            truncated_s = self._slots(truncated)
            success = self._slots(info["goal_reached"])
            for s in np.flatnonzero(ended).tolist():
                infos[s]["terminal_observation"] = self._scaled(final[s]).astype(np.float32)
                infos[s]["TimeLimit.truncated"] = bool(truncated_s[s])
                infos[s]["episode"] = self._episode_info(s)
                infos[s]["is_success"] = bool(success[s])
            self._ep_return[ended] = 0.0  # (padding slots never count: they are zero already)
            self._ep_length[ended] = 0
        return self._scaled(obs_s), rewards_s.astype(np.float32), dones, infos

    def _shield(self, full: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The shields' actions (B, N, 2) for the live agents' proposals ``full``, and each agent's
        penalised correction (B, N; m/s^2, zero where the shield passed the proposal)."""
        m, env = self._measured, self.env
        safe, correction = full.copy(), np.zeros(full.shape[:2])
        self._tele = {}
        for j in np.flatnonzero(env.live.any(axis=1)).tolist():
            agents = np.flatnonzero(env.live[j]).tolist()
            names = [self._names[i] for i in agents]
            infos = {}
            for name, i in zip(names, agents, strict=True):
                valid = m["ids"][j, i] >= 0
                infos[name] = {
                    "state": m["own"][j, i],
                    "radius": float(env.agent_radii[j, i]),
                    "neighbors": {key: m[key][j, i, valid] for key in NEIGHBOR_KEYS},
                }
            shield = self.shields[j]
            actions = shield.filter({name: full[j, i] for name, i in zip(names, agents, strict=True)}, infos)
            for name, i in zip(names, agents, strict=True):
                tele = shield.last_info[name]
                safe[j, i] = actions[name]
                self._tele[j, i] = tele
                if tele["intervened"]:
                    correction[j, i] = tele["correction"]
                    self.shield_interventions += 1
        return safe, correction

    # ----------------------------------------------------------------- VecEnv plumbing
    def close(self) -> None:
        self.env.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The batched env's attribute, once per slot."""
        return [getattr(self.env, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.env, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        """Call the batched env's method once; the result is repeated for each slot."""
        result = getattr(self.env, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return []
