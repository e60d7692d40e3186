"""PPO whose gradient steps see only real transitions of an agent-slot VecEnv.

The agent-slot VecEnvs (:class:`agents.vec_env.MultiAgentVecEnv`,
:class:`agents.batched_vec_env.BatchedVecEnv`) keep one slot per agent; a slot whose agent does
not act in a step (it finished while its world goes on) reports a *padding* transition: zero
observation, reward 0, ``done=True``. SB3's PPO stores every slot-step and trains on all of
them. :class:`PaddingFreePPO` stores them too (GAE needs the full (steps, slots) grid, and a
padding step is terminal, so it never leaks into a real transition's return) but draws its
minibatches from the real transitions only: no gradient step is spent on padding, and padding
is never experience. The slots that acted are read from the env's ``last_acted`` (S,) mask after
each step; an env without one counts every slot as real (plain PPO).
"""

from __future__ import annotations

import warnings
from collections.abc import Generator
from typing import Any

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.type_aliases import RolloutBufferSamples
from stable_baselines3.common.vec_env import VecEnv


class RealTransitionBuffer(RolloutBuffer):
    """A ``RolloutBuffer`` that remembers which slot-steps were real and yields only those.

    Attributes:
        source: the VecEnv (or a wrapper of it) whose ``last_acted`` marks the slots that acted
            in the step being added; None: every slot-step is real.
        real: (buffer_size, n_envs) bool, the slot-steps whose agent acted.
    """

    source: Any = None
    real: np.ndarray

    def reset(self) -> None:
        super().reset()
        self.real = np.ones((self.buffer_size, self.n_envs), dtype=bool)

    def add(self, *args: Any, **kwargs: Any) -> None:
        acted = None if self.source is None else getattr(self.source, "last_acted", None)
        if acted is not None:
            acted = np.asarray(acted, dtype=bool)
            if acted.shape != (self.n_envs,):
                raise ValueError(f"last_acted must have shape ({self.n_envs},), got {acted.shape}")
            self.real[self.pos] = acted
        super().add(*args, **kwargs)

    @property
    def n_real(self) -> int:
        """Real slot-steps held (all of them until the buffer is full)."""
        return int(self.real[: self.buffer_size if self.full else self.pos].sum())

    def get(self, batch_size: int | None = None) -> Generator[RolloutBufferSamples, None, None]:
        """Shuffled minibatches of ``batch_size`` real transitions (the last one may be smaller)."""
        assert self.full, "the rollout buffer is not full"
        # SB3 flattens (steps, envs) slot-major: row e * buffer_size + t is env e at step t
        real_rows = np.flatnonzero(self.real.swapaxes(0, 1).reshape(-1))
        indices = np.random.permutation(real_rows)  # noqa: NPY002 (SB3's global draw, seeded by the model)
        if not self.generator_ready:
            for name in ("observations", "actions", "values", "log_probs", "advantages", "returns"):
                self.__dict__[name] = self.swap_and_flatten(self.__dict__[name])
            self.generator_ready = True
        if batch_size is None:
            batch_size = len(indices)
        for start in range(0, len(indices), max(1, batch_size)):
            yield self._get_samples(indices[start : start + batch_size])


class PaddingFreePPO(PPO):
    """SB3's PPO with :class:`RealTransitionBuffer` tied to its env (same arguments as ``PPO``).

    Every real transition is still used ``n_epochs`` times; an epoch has ``ceil(real /
    batch_size)`` minibatches instead of ``ceil(slots * n_steps / batch_size)``. A model saved by
    it loads with ``PPO.load`` (for acting, the class makes no difference).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("rollout_buffer_class", RealTransitionBuffer)
        with warnings.catch_warnings():
            # SB3 warns when n_steps * n_envs is not a multiple of batch_size; the minibatches here
            # are cut from the real transitions, whose count changes every rollout, so the rollout
            # size says nothing about the last minibatch
            warnings.filterwarnings("ignore", "You have specified a mini-batch size", UserWarning)
            super().__init__(*args, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        self._tie_buffer()

    def set_env(self, env: Any, force_reset: bool = True) -> None:
        super().set_env(env, force_reset)
        self._tie_buffer()

    def _tie_buffer(self) -> None:
        if isinstance(self.rollout_buffer, RealTransitionBuffer):
            self.rollout_buffer.source = self.env if isinstance(self.env, VecEnv) else None

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "rollout_buffer_class"]
