"""Small single-purpose PettingZoo parallel wrappers for reinforcement learning.

=====================  ===================================================================
wrapper                what it does
=====================  ===================================================================
``ScaleActions``       exposes ``Box(-1, 1, (2,))`` actions, multiplied by ``a_max`` (m/s^2)
``ScaleObservations``  divides each observation entry by a fixed physical scale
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

from dataclasses import asdict, dataclass
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from vo_env.env import NEIGHBOR_FEATURES, SELF_FEATURES


@dataclass(frozen=True)
class ObsScales:
    """Physical scales that observation entries are divided by."""

    length: float = 4.0  # m: positions, goal/reference/neighbour offsets
    velocity: float = 1.0  # m/s: own, reference and relative velocities
    radius: float = 0.1  # m: own and neighbour radii

    def __post_init__(self) -> None:
        for key, value in asdict(self).items():
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"ObsScales.{key} must be a positive number, got {value!r}")


def observation_scale(n_neighbors: int, scales: ObsScales = ObsScales()) -> np.ndarray:
    """Per-entry divisor (float32, shape ``(11 + 6 K,)``) for the env's observation layout."""
    L, V, R = scales.length, scales.velocity, scales.radius
    own = [L, L, V, V, L, L, L, L, V, V, R]
    neighbour = [L, L, V, V, R, 1.0]
    out = np.array(own + neighbour * int(n_neighbors), dtype=np.float32)
    assert len(out) == SELF_FEATURES + NEIGHBOR_FEATURES * int(n_neighbors)
    return out


def checked_scale(name: str, scale: np.ndarray, dim: int) -> np.ndarray:
    """``scale`` as float32 after checking it is a positive (dim,) divisor (ValueError naming ``name``)."""
    out = np.asarray(scale, dtype=np.float32)
    if out.shape != (dim,) or not np.all(out > 0):
        raise ValueError(f"{name} must be positive with shape ({dim},), got shape {out.shape}")
    return out


class ScaleObservations(BaseParallelWrapper):
    """Divide every observation (reset and step, including final ones) by a fixed scale vector.

    Args:
        env: the parallel env (or a wrapper of it) with the vo-env observation layout.
        scale: per-entry divisor; default :func:`observation_scale` for the env's
            ``n_neighbors`` and :class:`ObsScales` defaults.
    """

    def __init__(self, env: ParallelEnv, scale: np.ndarray | None = None) -> None:
        super().__init__(env)
        dim = env.observation_space(env.possible_agents[0]).shape[0]
        if scale is None:
            scale = observation_scale((dim - SELF_FEATURES) // NEIGHBOR_FEATURES)
        self.scale = checked_scale("scale", scale, dim)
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
        return {a: (np.asarray(o, dtype=np.float32) / self.scale) for a, o in obs.items()}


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
