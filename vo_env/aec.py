"""The AEC version of the environment (PettingZoo's ``parallel_to_aec``, actions checked per agent)."""

from __future__ import annotations

from typing import Any

from vo_env.env import VOParallelEnv
from vo_env.scenarios import Scenario
from vo_env.validation import real_array


def env(scenario: str | Scenario = "paper4", **options: Any):
    """The AEC version of :func:`vo_env.parallel_env` (PettingZoo's ``parallel_to_aec``).

    Each agent's action is checked when it is given, as the parallel env checks it: a bad one
    (NaN, a wrong shape, not real numbers) raises ``ValueError`` at once and is not kept, so the
    same agent may act again; it cannot poison the step of the whole team.
    """
    from pettingzoo.utils.conversions import parallel_to_aec_wrapper
    from pettingzoo.utils.wrappers import OrderEnforcingWrapper

    class CheckedAEC(parallel_to_aec_wrapper):
        def step(self, action):
            agent = self.agent_selection
            if action is not None or not (self.terminations[agent] or self.truncations[agent]):
                real_array(f"action for {agent!r}", action, (2,))
            super().step(action)

    return OrderEnforcingWrapper(CheckedAEC(VOParallelEnv(scenario, **options)))
