"""Residual actions: a learned correction added to a fixed base controller.

Residual policy learning (Silver et al. 2018, Johannink et al. 2019): the env applies
``u = clip(base(obs) + a_max * a, -a_max, a_max)``, where ``a`` in ``[-1, 1]^2`` is the policy's
action. With ``base="goal"`` the base is the goal tracker of :class:`baselines.goal.GoalTracking`,
computed from the agent's own observation (the same law and gains), so an untrained policy, whose
actions start near zero, already drives every agent home and learning only has to add avoidance.

==================  ================================================================
piece               where
==================  ================================================================
``GoalResidual``    the base law on raw observations (..., D) -> (..., 2) m/s^2
``ResidualActions`` PettingZoo parallel wrapper (below ``ScaleActions``: physical units)
``BatchedVecEnv``   its ``residual`` argument, the same for the batched env
``SB3Policy``       adds the base back at inference (the model's adapter records it)
==================  ================================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from vo_env.validation import number

#: ``--residual`` choices: no base (the policy's action is the acceleration) or the goal tracker.
RESIDUAL_BASES = ("none", "goal")


@dataclass(frozen=True)
class GoalResidual:
    """The goal tracker's law on observations: ``kp (p_ref - p) + kd (v_ref - v)`` (m/s^2).

    It reads the observation's entries 6:8 (reference position minus own position, m), 8:10
    (reference velocity, m/s) and 2:4 (own velocity, m/s): the layout of :mod:`vo_env.env`.
    ``kp`` (1/s^2) and ``kd`` (1/s) are :class:`~baselines.goal.GoalTracking`'s defaults.
    """

    kp: float = 4.0
    kd: float = 4.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "kp", number("kp", self.kp, minimum=0))
        object.__setattr__(self, "kd", number("kd", self.kd, minimum=0))

    def base(self, obs: np.ndarray) -> np.ndarray:
        """(..., 2) base accelerations (m/s^2, not clipped) of raw observations (..., D)."""
        o = np.asarray(obs, dtype=np.float64)
        return self.kp * o[..., 6:8] + self.kd * (o[..., 8:10] - o[..., 2:4])

    def settings(self) -> dict[str, Any]:
        """What a saved model records (:meth:`from_settings` rebuilds it)."""
        return {"residual": "goal", "residual_kp": self.kp, "residual_kd": self.kd}

    @classmethod
    def from_settings(cls, settings: dict[str, Any]) -> GoalResidual | None:
        """The residual base a model's adapter settings describe (None: no base)."""
        kind = settings.get("residual", "none")
        if kind == "none":
            return None
        if kind != "goal":
            raise ValueError(f"unknown residual base {kind!r}; known: {', '.join(RESIDUAL_BASES)}")
        return cls(settings.get("residual_kp", 4.0), settings.get("residual_kd", 4.0))


def make_residual(kind: str) -> GoalResidual | None:
    """The base of ``--residual KIND`` (ValueError naming an unknown one)."""
    return GoalResidual.from_settings({"residual": kind})


class ResidualActions(BaseParallelWrapper):
    """Add ``residual.base(obs)`` (from each agent's last observation) to every action (m/s^2).

    Sits where actions are physical (below ``ScaleActions``, above a shield, which then filters
    the sum); the env clips the sum to its action box.
    """

    def __init__(self, env: ParallelEnv, residual: GoalResidual | None = None) -> None:
        super().__init__(env)
        self.residual = residual if residual is not None else GoalResidual()
        self._last_obs: dict[str, np.ndarray] = {}

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self._last_obs = dict(obs)
        return obs, infos

    def step(self, actions: dict[str, Any]):
        unknown = [a for a in actions if a not in self._last_obs]
        if unknown:
            raise ValueError(f"ResidualActions: no observation of agent(s) {unknown} (call reset() first)")
        total = {a: self.residual.base(self._last_obs[a]) + np.asarray(u, dtype=np.float64)
                 for a, u in actions.items()}  # fmt: skip
        obs, rewards, terms, truncs, infos = self.env.step(total)
        self._last_obs = dict(obs)
        return obs, rewards, terms, truncs, infos
