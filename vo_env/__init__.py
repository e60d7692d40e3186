"""vo-env: a PettingZoo environment of noisy double-integrator agents, for safe multi-agent
motion planning and learning. See :mod:`vo_env.env` for the environment's documentation.

Importing the package registers the PettingZoo ids ``vo_env/<scene>-v0``
(:mod:`vo_env.registration`)."""

from __future__ import annotations

from typing import Any

from vo_env.dynamics import DoubleIntegrator, Dynamics
from vo_env.env import VOParallelEnv
from vo_env.noise import PAPER_W, NoiseSpec
from vo_env.registration import env_id, register_envs
from vo_env.scenario_file import ScenarioFileError, load_scenario_file
from vo_env.scenarios import SCENARIOS, RewardSpec, Scenario, make_scenario
from vo_env.validation import real_array

__version__ = "0.1.0"


def parallel_env(scenario: str | Scenario = "paper4", **options: Any) -> VOParallelEnv:
    """The PettingZoo ParallelEnv. ``options``: see :class:`vo_env.env.VOParallelEnv`."""
    return VOParallelEnv(scenario, **options)


def env(scenario: str | Scenario = "paper4", **options: Any):
    """The AEC version of :func:`parallel_env` (PettingZoo's ``parallel_to_aec``).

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

    return OrderEnforcingWrapper(CheckedAEC(parallel_env(scenario, **options)))


register_envs()

__all__ = [
    "PAPER_W",
    "SCENARIOS",
    "DoubleIntegrator",
    "Dynamics",
    "NoiseSpec",
    "RewardSpec",
    "Scenario",
    "ScenarioFileError",
    "VOParallelEnv",
    "env",
    "env_id",
    "load_scenario_file",
    "make_scenario",
    "parallel_env",
]
