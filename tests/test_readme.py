"""README.md: its Python examples run as printed (in order, in one namespace) and give what they say."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_examples_run():
    blocks = python_blocks()
    assert len(blocks) == 3, "the README's Python examples changed: update this test"
    ns: dict = {}

    def run(block: str) -> None:
        exec(compile(block, str(README), "exec"), ns)  # our own README

    run(blocks[0])  # quick start: the PD loop runs the episode to its end
    assert ns["env"].agents == [] and {"success", "min_distance"} <= set(ns["env"].episode_summary())
    run(blocks[1])  # the same through the policy interface, with the VO-MPC
    row = ns["row"]
    assert row["success"] in (True, False) and row["min_distance"] > 0 and np.isfinite(row["solve_ms_median"])
    run(blocks[2])  # the shield as a policy wrapper and as an environment wrapper
    from baselines.evaluation import run_episode
    from baselines.shield import ShieldedPolicy, ShieldWrapper

    env, policy = ns["env"], ns["policy"]
    assert isinstance(env, ShieldWrapper) and isinstance(policy, ShieldedPolicy)
    shielded = run_episode(ns["vo_env"].parallel_env("paper1", max_steps=20), policy, seed=0)
    assert shielded["agent_steps"] > 0
    observations, infos = env.reset(seed=0)
    for _ in range(5):
        observations, _, _, _, infos = env.step({a: np.zeros(2) for a in env.agents})
    assert set(observations) == set(env.agents)
