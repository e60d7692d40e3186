"""vo-env: a PettingZoo environment of noisy double-integrator agents, for safe multi-agent
motion planning and learning. See :mod:`vo_env.env` for the environment's documentation.

Importing the package registers the PettingZoo ids ``vo_env/<scene>-v0``
(:mod:`vo_env.registration`)."""

from __future__ import annotations

from typing import Any

from vo_env.aec import env
from vo_env.batched import BatchedEnv, batched_env
from vo_env.catalogue import SCENARIOS, make_scenario
from vo_env.dynamics import DoubleIntegrator, Dynamics
from vo_env.env import VOParallelEnv
from vo_env.noise import PAPER_W, NoiseSpec
from vo_env.registration import env_id, register_envs
from vo_env.scenario_file import ScenarioFileError, load_scenario_file
from vo_env.scenarios import RewardSpec, Scenario

__version__ = "0.1.0"


def parallel_env(scenario: str | Scenario = "paper4", **options: Any) -> VOParallelEnv:
    """The PettingZoo ParallelEnv. ``options``: see :class:`vo_env.env.VOParallelEnv`."""
    return VOParallelEnv(scenario, **options)


register_envs()

__all__ = [
    "PAPER_W",
    "SCENARIOS",
    "BatchedEnv",
    "DoubleIntegrator",
    "Dynamics",
    "NoiseSpec",
    "RewardSpec",
    "Scenario",
    "ScenarioFileError",
    "VOParallelEnv",
    "batched_env",
    "env",
    "env_id",
    "load_scenario_file",
    "make_scenario",
    "parallel_env",
]
