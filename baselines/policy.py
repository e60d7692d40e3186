"""The policy interface shared by every planner, baseline and learned policy.

A policy acts for all live agents of a step at once (so batch planners pay their overhead
once), from the observations and infos that the environment returns; it never reads the true
state. Telemetry of the last call (solver time, fallbacks, shield interventions ...) goes in
``last_info``, one dict per agent.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from baselines.vo.geometry import clip_range

#: A step whose reported ``slack`` (m/s, the largest violated row) exceeds this, or that reports
#: ``fallback``, counts as softened: its constraints could not all be met (planner and shield alike).
SOFTENED_SLACK = 1e-6


def is_softened(telemetry: dict[str, Any]) -> bool:
    """Whether one agent's step telemetry reports softened constraints (status ``softened`` or
    ``brake``, ``fallback``, or ``slack`` above :data:`SOFTENED_SLACK`)."""
    return (telemetry.get("status") in ("softened", "brake") or bool(telemetry.get("fallback", False))
            or float(telemetry.get("slack", 0.0)) > SOFTENED_SLACK)  # fmt: skip


class Policy(ABC):
    """Base class: ``reset`` with the env at the start of each episode, then ``act`` each step."""

    #: Short name used in tables and on the command line.
    name: str = "policy"

    def __init__(self) -> None:
        self.last_info: dict[str, dict[str, Any]] = {}
        self.accel_limit = np.inf

    def reset(self, env, seed: int | None = None) -> None:
        """Prepare for a new episode of ``env`` (already reset). ``seed`` seeds any randomness."""
        self.accel_limit = float(env.accel_limit)
        self.last_info = {}

    @abstractmethod
    def act(self, observations: dict[str, np.ndarray], infos: dict[str, dict]) -> dict[str, np.ndarray]:
        """Accelerations (2,) in m/s^2 for every agent in ``observations``."""

    def settings(self) -> dict[str, Any]:
        """Every setting that changes what the policy does, defaults resolved, JSON-able.

        Saved experiment cells (:mod:`baselines.lab.experiments`) put it in their identity, so a
        changed default starts a new cell instead of silently mixing old and new results.
        Empty (the default) records nothing beyond the policy's name and options.
        """
        return {}

    def clip(self, u: np.ndarray) -> np.ndarray:
        """``u`` clipped to the input box ``+-accel_limit`` per axis (``np.clip``'s bits)."""
        return clip_range(u, -self.accel_limit, self.accel_limit)
