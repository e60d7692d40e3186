"""The scripts in examples/ run in their tiny mode (``--tiny``) and print what they claim.

Each runs in a fresh interpreter (``sys.executable``) in a temporary directory, with this
checkout first on ``PYTHONPATH``; the TorchRL one is skipped when torchrl is not installed.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
#: Generous: each tiny run takes a few seconds; this only stops a hung one.
TIMEOUT_S = 180


def run_example(name: str, cwd: Path, *args: str) -> str:
    """Run ``examples/<name>`` with ``args`` in ``cwd``; its stdout (the run must exit 0)."""
    path = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    env = {**os.environ, "PYTHONPATH": path}
    proc = subprocess.run([sys.executable, str(EXAMPLES / name), *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=TIMEOUT_S, check=False)  # fmt: skip
    assert proc.returncode == 0, f"{name} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr[-3000:]}"
    return proc.stdout


def test_every_example_has_a_docstring_that_says_how_to_run_it():
    scripts = sorted(EXAMPLES.glob("*.py"))
    assert {p.name for p in scripts} >= {"env_loop.py", "train_sb3.py", "shield_custom_policy.py",
                                         "torchrl_rollout.py", "batched_loop.py"}  # fmt: skip
    for path in scripts:
        text = path.read_text(encoding="utf-8")
        assert text.startswith('"""'), path.name
        doc = text.split('"""')[1]
        assert f"python examples/{path.name}" in doc and "--tiny" in doc, path.name


def test_batched_loop_counts_the_episodes_its_worlds_finish(tmp_path):
    summary = json.loads(run_example("batched_loop.py", tmp_path, "--tiny").strip().splitlines()[-1])
    # 8 worlds of 12 agents, 40-step episodes: 60 steps end each world once, by truncation
    assert (summary["worlds"], summary["steps"], summary["episodes"]) == (8, 60, 8)
    assert summary["agent_steps_per_s"] > 0 and summary["all_home_rate"] == 0.0
    assert 0.0 <= summary["collision_rate"] <= 1.0


def test_env_loop_prints_the_episode_summary(tmp_path):
    out = run_example("env_loop.py", tmp_path, "--tiny").strip().splitlines()
    summary = json.loads(out[-1])
    assert {"steps", "success", "goal_reached", "agents_at_goal", "collisions", "min_distance",
            "time_to_goal", "path_length", "scenario", "n_agents"} <= set(summary)  # fmt: skip
    # paper1's agents are 8 m from their goals: 20 steps (1 s) end by truncation, nobody home
    assert summary["scenario"] == "paper1" and summary["n_agents"] == 6 and summary["steps"] == 20
    assert summary["agents_at_goal"] == 0 and len(summary["time_to_goal"]) == 6
    assert summary["min_distance"] > 0
    assert out[0].startswith("paper1: 20 steps, 0 of 6 agents at their goal")
    assert "ended by termination 0, by truncation 6" in out[0]


def test_train_sb3_saves_a_model_and_evaluates_it(tmp_path):
    out = run_example("train_sb3.py", tmp_path, "--tiny")
    assert (tmp_path / "ppo_circle4.zip").is_file()
    trained = int(re.search(r"trained (\d+) agent-steps", out).group(1))
    assert trained >= 256
    assert re.search(r"evaluated 2 episodes: success rate [01]\.\d\d, goal rate [01]\.\d\d", out), out
    assert "identical: True" in out  # run_episode alone reproduces episode 0 of evaluate


def _shield_rows(out: str) -> dict[str, tuple[int, float]]:
    """label -> (interventions, min distance m) from the example's report lines."""
    rows = re.findall(r"^\s*(\S.*?): interventions\s+(\d+)\s+min distance ([\d.]+) m", out, re.MULTILINE)
    return {label: (int(n), float(d)) for label, n, d in rows}


def test_shield_custom_policy_keeps_agents_further_apart(tmp_path):
    rows = _shield_rows(run_example("shield_custom_policy.py", tmp_path, "--tiny"))
    assert set(rows) == {"without shield", "with shield", "my-policy+shield", "goal+shield"}
    (_, d_free), (n_shield, d_shield) = rows["without shield"], rows["with shield"]
    assert d_shield >= d_free and n_shield > 0
    # ShieldWrapper and ShieldedPolicy are the same shield on the same episode
    assert rows["my-policy+shield"] == rows["with shield"]


def test_torchrl_rollout_checks_specs_and_runs_to_the_step_limit(tmp_path):
    pytest.importorskip("torchrl")
    out = run_example("torchrl_rollout.py", tmp_path, "--tiny")
    assert "check_env_specs: ok" in out
    assert "rollout: 20 steps (step limit 20), truncated at the end: True" in out
    keys = re.search(r"info keys: \[(.*)\]", out).group(1)
    assert {k.strip(" '") for k in keys.split(",")} == {"state", "goal", "radius", "reference", "step",
                                                        "time", "dt", "collision", "clearance",
                                                        "goal_reached"}  # fmt: skip
