"""README.md: its Python examples run as printed and give what they say.

Each test runs one part of the README (the quick start, the registry example, each of the four
recipes) in a fresh namespace, so every recipe is checked to be self-contained as a reader
would copy it. They run in a temporary working directory that links ``models/`` from the
repository (the README's paths are relative to the repository root), so the files the recipes
write (``runs/...``) stay out of the checkout. The README's shell blocks (``make``, ``vo-env``)
are tested elsewhere.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

#: What each Python block of the README is, in order, with a string that identifies it.
BLOCKS = {
    "quick start": "while env.agents:",
    "registry": 'pettingzoo.make("parallel", "vo_env/paper4-v0"',
    "recipe 1: run the planner": 'make_policy("vo-mpc")',
    "recipe 2: evaluate any policy": "summarize(evaluate(",
    "recipe 3: train a policy": "model.learn(",
    "recipe 4: ShieldWrapper": "ShieldWrapper(vo_env.parallel_env(",
    "recipe 4: ShieldedPolicy": "ShieldedPolicy(MyPolicy()",
}


def python_blocks() -> dict[str, str]:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) == len(BLOCKS), "the README's Python examples changed: update this test"
    for (name, marker), block in zip(BLOCKS.items(), blocks, strict=True):
        assert marker in block, f"README Python block {name!r} should contain {marker!r}"
    return dict(zip(BLOCKS, blocks, strict=True))


@pytest.fixture
def readme(tmp_path, monkeypatch):
    """Run README blocks by name in one fresh namespace, from a scratch 'repository root'."""
    (tmp_path / "models").symlink_to(ROOT / "models", target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    blocks = python_blocks()
    ns: dict = {"__name__": "readme"}

    def run(*names: str) -> dict:
        for name in names:
            exec(compile(blocks[name], f"{README} ({name})", "exec"), ns)  # our own README
        return ns

    return run


def _finite_nonnegative(x) -> bool:
    return isinstance(x, float) and math.isfinite(x) and x >= 0


def test_quick_start(readme, capsys):
    ns = readme("quick start")
    env = ns["env"]
    summary = env.episode_summary()
    assert env.agents == []  # the loop ran the episode to its end
    assert {"success", "goal_reached", "min_distance", "time_to_goal"} <= set(summary)
    assert summary["n_agents"] == 12 and 0 < summary["steps"] <= 300
    assert "'min_distance'" in capsys.readouterr().out


def test_registry(readme, capsys):
    import pettingzoo

    if not hasattr(pettingzoo, "make"):
        pytest.skip("this PettingZoo has no registry (PettingZoo >= 1.28 has)")
    ns = readme("registry")
    env = ns["env"]
    assert len(env.agents) == 12 and env.unwrapped.scenario.max_steps == 400
    assert capsys.readouterr().out.split() == ["12", "400"]
    from vo_env.catalogue import SCENARIOS

    for scene in SCENARIOS:  # "one id per built-in scene", in both registries
        assert f"vo_env/{scene}-v0" in pettingzoo.parallel_registry
        assert f"vo_env/{scene}-v0" in pettingzoo.aec_registry
    aec = pettingzoo.make("aec", "vo_env/paper1-v0", max_cycles=5)
    aec.reset(seed=0)
    assert len(aec.agents) == 6


def test_recipe_run_the_planner(readme, capsys):
    ns = readme("recipe 1: run the planner")
    row = ns["row"]
    # paper1, noise 1, seed 0: the VO-MPC passes at 0.37 m (contact at 0.2 m) and gets every agent home
    assert row["success"] is True and row["goal_reached"] is True
    assert row["min_distance"] > 0.2 and _finite_nonnegative(row["solve_ms_median"])
    assert Path("runs/paper1.png").stat().st_size > 0
    assert capsys.readouterr().out.startswith("True True ")


def test_recipe_evaluate_any_policy(readme, capsys):
    pytest.importorskip("stable_baselines3")
    ns = readme("recipe 2: evaluate any policy")
    summary = ns["summary"]
    assert set(summary) == {"goal", "goal+shield", "ppo:models/ppo_mix_hold.zip"}
    assert all(s["episodes"] == 2 and s["seeds"] == [0, 1] for s in summary.values())
    # the unsafe goal tracker collides in every circle6 episode; the shield makes it collision-free
    assert summary["goal"]["success_rate"] == 0.0 and summary["goal"]["goal_rate"] == 1.0
    assert summary["goal+shield"]["success_rate"] == 1.0 and summary["goal+shield"]["goal_rate"] == 1.0
    assert summary["goal+shield"]["intervention_rate"] > 0
    ppo = summary["ppo:models/ppo_mix_hold.zip"]
    assert ppo["success_rate"] == 1.0 and ppo["goal_rate"] == 1.0  # its own training scene
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 and "collision-free 0.00" in lines[0] and "collision-free 1.00" in lines[1]


def test_recipe_train_a_policy(readme, monkeypatch):
    pytest.importorskip("stable_baselines3")
    ns = readme("recipe 3: train a policy")
    assert ns["model"].num_timesteps >= 512
    path = Path("runs/ppo_demo.zip")
    assert path.stat().st_size > 0
    # "usable as --policy ppo+shield:runs/ppo_demo.zip --trust-model": the registry loads it with its
    # adapter once trusted (it is not a shipped model)
    from agents.sb3_policy import TRUSTED_HASHES_ENV, trust_model_file
    from baselines.lab.evaluation import run_episode
    from baselines.lab.registry import make_policy

    monkeypatch.setenv(TRUSTED_HASHES_ENV, "")  # trusted for this test only
    trust_model_file(path)
    policy = make_policy(f"ppo+shield:{path}")
    assert policy.policy.encoder is not None and policy.policy.action_scale == 5.0
    vo_env = ns["vo_env"]
    row = run_episode(vo_env.parallel_env("circle", n_agents=4, max_steps=40), policy, seed=0)
    assert row["agent_steps"] > 0 and "intervention_rate" in row


def test_recipe_shield_your_own_policy(readme, capsys):
    ns = readme("recipe 4: ShieldWrapper")
    from baselines.shield import ShieldWrapper

    env = ns["env"]
    assert isinstance(env, ShieldWrapper) and env.agents == []
    summary = env.unwrapped.episode_summary()
    assert summary["success"] is True and ns["interventions"] > 0
    assert capsys.readouterr().out.split() == ["True", str(ns["interventions"])]

    # "without the wrapper: collisions": the same policy alone, same seed
    vo_env, my_policy = ns["vo_env"], ns["my_policy"]
    bare = vo_env.parallel_env("circle", n_agents=6)
    observations, _ = bare.reset(seed=0)
    while bare.agents:
        observations, *_ = bare.step({a: my_policy(observations[a]) for a in bare.agents})
    assert bare.episode_summary()["success"] is False

    ns = readme("recipe 4: ShieldedPolicy")  # continues the namespace (my_policy, VOShield)
    from baselines.shield import ShieldedPolicy

    policy, row = ns["policy"], ns["row"]
    assert isinstance(policy, ShieldedPolicy) and policy.shield.horizon == 10
    assert row["success"] is True and row["goal_reached"] is True
    assert 0 < row["intervention_rate"] < 1 and np.isfinite(row["solve_ms_median"])
    assert capsys.readouterr().out.split()[0] == "True"
