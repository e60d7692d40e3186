"""Small single-purpose PettingZoo parallel wrappers for reinforcement learning.

=====================  ===================================================================
wrapper                what it does
=====================  ===================================================================
``ScaleActions``       exposes ``Box(-1, 1, (2,))`` actions, multiplied by ``a_max`` (m/s^2)
``ScaleObservations``  encodes observations: each entry by a fixed physical scale (or
                       ``agents.features``' ``"ego"`` encoding)
=====================  ===================================================================

Both keep every other attribute of the wrapped env (``agents``, ``accel_limit``, ``scenario``
...) reachable through PettingZoo's ``BaseParallelWrapper`` forwarding, so they stack on top
of other wrappers (for example a safety shield, which must see physical actions and therefore
sits *below* ``ScaleActions``).

Observation scales (:func:`observation_scale`, defaults of :class:`ObsScales`): lengths
(positions, offsets) by 4 m, velocities by 1 m/s, radii by 0.1 m, the neighbour "valid"
flag unscaled. With them the circle and paper scenarios give entries of order one.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from agents.features import ObservationEncoder, ObsScales, observation_scale

__all__ = ["ObsScales", "ScaleActions", "ScaleObservations", "checked_scale", "observation_scale"]


def checked_scale(name: str, scale: np.ndarray, dim: int) -> np.ndarray:
    """``scale`` as float32 after checking it is a positive (dim,) divisor (ValueError naming ``name``)."""
    out = np.asarray(scale, dtype=np.float32)
    if out.shape != (dim,) or not np.all(out > 0):
        raise ValueError(f"{name} must be positive with shape ({dim},), got shape {out.shape}")
    return out


class ScaleObservations(BaseParallelWrapper):
    """Encode every observation (reset and step, including final ones) for a network.

    Args:
        env: the parallel env (or a wrapper of it) with the vo-env observation layout.
        scale: per-entry divisor; default :func:`observation_scale` for the env's
            ``n_neighbors`` and :class:`ObsScales` defaults.
        encoder: instead of ``scale``, any :class:`~agents.features.ObservationEncoder` (for
            example ``features="ego"``).
    """

    def __init__(
        self, env: ParallelEnv, scale: np.ndarray | None = None, encoder: ObservationEncoder | None = None
    ) -> None:
        super().__init__(env)
        dim = env.observation_space(env.possible_agents[0]).shape[0]
        if encoder is None:
            encoder = ObservationEncoder(
                dim, scale=None if scale is None else checked_scale("scale", scale, dim)
            )
        elif scale is not None:
            raise ValueError("give ScaleObservations a scale or an encoder, not both")
        if encoder.dim != dim:
            raise ValueError(f"the encoder is for observations of size {encoder.dim}, the env gives {dim}")
        self.encoder = encoder
        #: the per-entry divisor applied, if the encoding is the fixed division (else None)
        self.scale = encoder.scale if encoder.features == "scaled" else None
        self._space = gymnasium.spaces.Box(-np.inf, np.inf, (dim,), np.float32)

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._space

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        return self._scale(obs), infos

    def step(self, actions: dict[str, Any]):
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        return self._scale(obs), rewards, terms, truncs, infos

    def _scale(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {a: self.encoder(o) for a, o in obs.items()}


class ScaleActions(BaseParallelWrapper):
    """Expose normalised actions in ``[-1, 1]^2``; the env receives ``a * high`` (m/s^2).

    Out-of-range normalised actions are clipped to ``[-1, 1]`` first. The wrapped env's action
    space must be a symmetric ``Box(-high, high)``.
    """

    def __init__(self, env: ParallelEnv) -> None:
        super().__init__(env)
        space = env.action_space(env.possible_agents[0])
        if not isinstance(space, gymnasium.spaces.Box) or not np.allclose(space.low, -space.high):
            raise ValueError(f"ScaleActions needs a symmetric Box action space, got {space}")
        self.high = np.asarray(space.high, dtype=np.float64)
        self._space = gymnasium.spaces.Box(-1.0, 1.0, space.shape, np.float32)

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._space

    def step(self, actions: dict[str, Any]):
        scaled = {a: np.clip(np.asarray(u, dtype=np.float64), -1.0, 1.0) * self.high
                  for a, u in actions.items()}  # fmt: skip
        return self.env.step(scaled)
