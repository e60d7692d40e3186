"""Learned-policy plumbing: wrappers, the multi-agent SB3 VecEnv, SB3Policy and scripts/train.py."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import vo_env
from agents.vec_env import MultiAgentVecEnv
from agents.wrappers import ScaleActions, ScaleObservations, observation_scale
from vo_env.scenarios import Scenario

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models" / "ppo_circle6.zip"
SHIPPED_SHIELD = ROOT / "models" / "ppo_shield_circle6.zip"  # trained with the shield in the loop
SHIPPED_MIX = ROOT / "models" / "ppo_shield_mix.zip"  # the same, on circle6 + crossing8 + movers6
SHIPPED_PEN = ROOT / "models" / "ppo_shield_mix_pen.zip"  # the same with the intervention penalty
SHIPPED_NO_SHIELD_MIX = ROOT / "models" / "ppo_mix.zip"
SHIPPED_NO_SHIELD_HOLD = ROOT / "models" / "ppo_mix_hold.zip"
SHIPPED_STRESS = ROOT / "models" / "ppo_stress_curriculum.zip"  # batched stress worlds, a curriculum
SHIPPED_EGO = ROOT / "models" / "ppo_stress_ego.zip"  # the same with the "ego" observation encoding
SHIPPED_CIRCLE_HOLD = ROOT / "models" / "ppo_circle6_hold.zip"


def load_train_script():
    from baselines.lab.commands import train

    return train


def early_finish_scenario(max_steps: int = 5) -> Scenario:
    """agent_0 starts on its goal (finishes at the first step); agent_1 cannot arrive in time."""
    starts = np.array([[0.0, 0.0], [2.0, 0.0]])
    goals = np.array([[0.0, 0.0], [-2.0, 3.0]])
    return Scenario("early", starts, goals, np.full(2, 0.1), max_steps=max_steps)


def wrapped(env):
    return ScaleObservations(ScaleActions(env))


# ------------------------------------------------------------------------------ wrappers
def test_wrappers_scale_actions_and_observations():
    raw = vo_env.parallel_env("circle", n_agents=3, noise_scale=0.0)
    env = wrapped(vo_env.parallel_env("circle", n_agents=3, noise_scale=0.0))
    assert env.action_space("agent_0").high.tolist() == [1.0, 1.0]
    raw_obs, _ = raw.reset(seed=1)
    obs, _ = env.reset(seed=1)
    scale = observation_scale(raw.n_neighbors)
    np.testing.assert_allclose(obs["agent_0"], raw_obs["agent_0"] / scale, rtol=1e-6)
    a = {ag: np.array([0.5, -2.0]) for ag in env.agents}  # -2 is clipped to -1
    raw_step = raw.step({ag: np.array([0.5, -1.0]) * raw.accel_limit for ag in raw.agents})
    step = env.step(a)
    np.testing.assert_allclose(step[0]["agent_1"], raw_step[0]["agent_1"] / scale, rtol=1e-6)
    assert env.accel_limit == raw.accel_limit  # attributes pass through


# ------------------------------------------------------------------------------ vec env
def test_vec_env_handles_an_agent_finishing_early_and_resets():
    venv = MultiAgentVecEnv([lambda: wrapped(vo_env.parallel_env(early_finish_scenario(5)))] * 2)
    assert venv.num_envs == 4 and venv.n_parallel_envs == 2
    venv.seed(3)
    first = venv.reset()
    assert first.shape == (4, 11 + 6 * 4) and np.all(first[:, 10] > 0)
    zeros = np.zeros((4, 2), dtype=np.float32)

    obs, rew, done, info = venv.step(zeros)  # step 1: agent_0 of both envs is at its goal
    for s in (0, 2):
        assert done[s] and info[s]["is_success"] and not info[s]["TimeLimit.truncated"]
        assert rew[s] > 5.0 and info[s]["episode"]["l"] == 1
        assert np.all(obs[s] == 0) and np.all(info[s]["terminal_observation"][10] > 0)
    assert not done[1] and not done[3] and np.all(obs[[1, 3], 10] > 0)

    for _ in range(3):  # steps 2..4: the finished slots are padding, their actions ignored
        obs, rew, done, info = venv.step(np.ones((4, 2), dtype=np.float32))
        assert done[0] and info[0]["padding"] and rew[0] == 0.0 and np.all(obs[0] == 0)
        assert not done[1] and "terminal_observation" not in info[1]

    obs, rew, done, info = venv.step(zeros)  # step 5: agent_1 truncated -> whole env resets
    assert done[1] and info[1]["TimeLimit.truncated"] and not info[1]["is_success"]
    assert info[1]["episode"]["l"] == 5
    np.testing.assert_allclose(obs[0, :11], first[0, :11], atol=1e-5)  # back at the start (own state exact)
    assert np.all(obs[:, 10] > 0)  # every slot holds a real first observation again

    obs, rew, done, info = venv.step(zeros)  # the new episode behaves like the first
    assert done[0] and info[0]["is_success"] and info[0]["episode"]["l"] == 1 and not done[1]
    venv.close()


def test_vec_env_is_repeatable_under_seed():
    def run(seed: int) -> np.ndarray:
        venv = MultiAgentVecEnv([lambda: wrapped(vo_env.parallel_env("circle", n_agents=3))])
        venv.seed(seed)
        out = [venv.reset()]
        for _ in range(3):
            out.append(venv.step(np.full((3, 2), 0.3, dtype=np.float32))[0])
        return np.array(out)

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))


# ------------------------------------------------------------------------------ train.py
def test_same_seed_same_first_rollout(tmp_path):
    train = load_train_script()

    def first_rollout(seed: int) -> tuple[np.ndarray, np.ndarray]:
        args = train.Args(seed=seed, n_agents=3, n_envs=1, n_steps=16, batch_size=48, n_epochs=1,
                          total_timesteps=48, eval_every=0, eval_episodes=0, checkpoint_every=0,
                          progress=False, out=str(tmp_path / f"s{seed}"))  # fmt: skip
        model = train.make_model(args, train.make_vec_env(args))
        model.learn(args.total_timesteps)
        buf = model.rollout_buffer
        return buf.actions.copy(), buf.observations.copy()

    a1, o1 = first_rollout(0)
    a2, o2 = first_rollout(0)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(o1, o2)
    a3, _ = first_rollout(1)
    assert not np.array_equal(a1, a3)


def test_shield_sits_in_the_training_loop():
    pytest.importorskip("baselines.shield")
    train = load_train_script()
    args = train.Args(n_agents=3, n_envs=1, progress=False, out="unused")
    venv = train.make_vec_env(args, train.shield_wrapper())
    venv.seed(0)
    venv.reset()
    _, _, done, info = venv.step(np.zeros((3, 2), dtype=np.float32))
    assert not done.any() and all("shield" in i for i in info)  # telemetry reaches SB3's infos
    assert train.training_wrapper(args) is None  # no --shield
    penalised = train.Args(n_agents=3, n_envs=1, shield=True, intervention_penalty=0.02, out="unused")
    wrapped = train.make_vec_env(penalised, train.training_wrapper(penalised)).envs[0]
    assert wrapped.env.env.intervention_penalty == 0.02  # ScaleObservations(ScaleActions(ShieldWrapper))
    with pytest.raises(ValueError, match="needs --shield"):
        train.Args(intervention_penalty=0.1, out="unused")


def test_hold_goal_keeps_agents_live_at_their_goals_in_training_only():
    train = load_train_script()
    args = train.Args(n_agents=2, n_envs=1, hold_goal=True, progress=False, out="unused")
    assert train.env_options(args, training=True)["terminate_on_goal"] is False
    assert "terminate_on_goal" not in train.env_options(args, training=False)
    assert "terminate_on_goal" not in train.env_options(train.Args(out="unused"), training=True)
    env = vo_env.parallel_env(**train.env_options(args, training=True))
    obs, infos = env.reset(seed=0)
    sc = env.unwrapped.scenario
    env.unwrapped.world.x[0, :2] = sc.goals[0]  # agent_0 placed on its goal, at rest (a swap:
    env.unwrapped.world.x[1, :2] = sc.goals[0] + np.array([0.0, 2.0])  # agent_1 moved off it)
    _, rewards, terms, truncs, infos = env.step({a: np.zeros(2) for a in env.agents})
    assert infos["agent_0"]["goal_reached"] and not terms["agent_0"] and "agent_0" in env.agents
    paid = train.Args(n_agents=2, n_envs=1, hold_goal=True, at_goal_reward=0.5, progress=False, out="unused")
    assert train.env_options(paid, training=True)["reward"] == {"at_goal": 0.5}
    assert "reward" not in train.env_options(paid, training=False)


def test_several_scenes_are_dealt_to_the_training_envs(tmp_path):
    """--scenes circle:3 crossing:4 with 3 envs: scenes round-robin (3 + 4 + 3 agent slots), one
    shared space, the evaluation covers every scene; malformed entries are rejected by name."""
    train = load_train_script()
    args = train.Args(scenes=("circle:3", "crossing:4"), n_envs=3, n_steps=8, batch_size=20, n_epochs=1,
                      total_timesteps=20, eval_every=0, eval_episodes=1, checkpoint_every=0, progress=False,
                      max_steps=20, out=str(tmp_path / "mix"))  # fmt: skip
    assert args.name == "ppo_circle3+crossing4_s0"
    venv = train.make_vec_env(args)
    assert [len(e.possible_agents) for e in venv.envs] == [3, 4, 3] and venv.num_envs == 10
    assert [e.unwrapped.scenario.name for e in venv.envs] == ["circle3", "crossing4", "circle3"]
    model = train.make_model(args, venv)
    summary = train.evaluate_model(model, tmp_path / "mix.zip", args)
    assert set(summary["per_scene"]) == {"circle:3", "crossing:4"}
    assert summary["episodes"] == 2 and all(s["episodes"] == 1 for s in summary["per_scene"].values())
    for bad, message in (("circle:x", "NAME or NAME:N_AGENTS"), (":3", "NAME or NAME:N_AGENTS")):
        with pytest.raises(ValueError, match=message):
            train.Args(scenes=(bad,), out="unused")
    with pytest.raises(ValueError, match="--n-envs"):
        train.Args(scenes=("circle:3", "crossing:4"), n_envs=1, out="unused")


def test_training_on_batched_worlds_deals_scenes_and_records_real_steps(tmp_path):
    """--batched-worlds 3 with two scenes: worlds round-robin (3 + 4 + 3 slots), one shared
    space, the same scaling as the ParallelEnv path; no --shield with it."""
    train = load_train_script()
    args = train.Args(scenes=("circle:3", "crossing:4"), batched_worlds=3, n_steps=8, batch_size=20,
                      n_epochs=1, total_timesteps=80, eval_every=0, eval_episodes=1, checkpoint_every=0,
                      progress=False, max_steps=20, out=str(tmp_path / "batched"))  # fmt: skip
    venv = train.make_vec_env(args)
    assert venv.num_envs == 10 and venv.env.world_capacity().tolist() == [3, 4, 3]
    parallel = train.make_vec_env(train.Args(scenes=args.scenes, n_envs=3, out="unused"))
    np.testing.assert_array_equal(venv.obs_scale, parallel.envs[0].scale)
    record = train.train(args)
    assert record["timesteps"] >= 80 and 0 < record["real_agent_steps"] <= record["timesteps"]
    assert set(record["final_eval"]["per_scene"]) == {"circle:3", "crossing:4"}


def test_training_on_batched_worlds_with_the_shield_in_the_loop(tmp_path):
    """--batched-worlds with --shield: one shield per world, measured as the PettingZoo env
    measures (10 entities), the penalty passed on; a tiny training runs end to end."""
    train = load_train_script()
    args = train.Args(scenario="stress", difficulty=(0.3,), batched_worlds=2, shield=True,
                      intervention_penalty=0.05, n_steps=8, batch_size=16, n_epochs=1, total_timesteps=64,
                      eval_every=0, eval_episodes=1, checkpoint_every=0, progress=False,
                      out=str(tmp_path / "shielded"))  # fmt: skip
    venv = train.make_vec_env(args)
    assert len(venv.shields) == 2 and venv.intervention_penalty == 0.05 and venv.env.max_neighbors == 10
    record = train.train(args)
    assert record["args"]["shield"] and "intervention_rate" in record["final_eval"]  # evaluated behind it
    logged = (tmp_path / "shielded" / "progress.csv").read_text().splitlines()
    header, first = logged[0].split(","), logged[1].split(",")
    rate = float(first[header.index("shield/intervention_rate")])
    assert 0.0 <= rate <= 1.0 and float(first[header.index("shield/correction")]) >= 0.0
    with pytest.raises(ValueError, match="takes no env wrapper"):
        train.make_vec_env(args, train.shield_wrapper())


def test_a_stress_curriculum_moves_the_worlds_through_its_difficulties(tmp_path, capsys):
    train = load_train_script()
    args = train.Args(scenes=("stress:3", "stress:5"), batched_worlds=2, difficulty=(0.0, 1.0), n_steps=8,
                      batch_size=16, n_epochs=1, total_timesteps=64, eval_every=0, eval_episodes=0,
                      checkpoint_every=0, progress=False, out=str(tmp_path / "curriculum"))  # fmt: skip
    venv = train.make_vec_env(args)
    assert venv.num_envs == 8
    assert {t.scenario.name.split("-")[-1] for t in venv.env._world_template} == {"s0"}  # no statics at 0
    assert venv.env.max_obstacles > 0  # the slots fit the hardest stage's movers and statics
    train.train(args)
    assert "[curriculum]         32 agent-steps: difficulty 1" in capsys.readouterr().out  # half way
    bad_args = [
        ({"difficulty": (0.5,)}, "needs --batched-worlds"),
        ({"difficulty": (0.5,), "batched_worlds": 2}, "needs stress scenes"),
        ({"difficulty": (1.5,), "batched_worlds": 2, "scenario": "stress"}, "--difficulty"),
    ]
    for bad, message in bad_args:
        with pytest.raises(ValueError, match=message):
            train.Args(out="unused", **bad)


def test_a_model_trained_on_ego_features_sees_them_again_when_it_acts(tmp_path, monkeypatch):
    """--features ego on batched worlds: the model records its encoding, and SB3Policy feeds it
    the same encoded observations the training slots gave it."""
    from agents.features import ego_features
    from agents.sb3_policy import TRUSTED_HASHES_ENV, SB3Policy, trust_model_file

    train = load_train_script()
    args = train.Args(scenes=("stress:3",), batched_worlds=2, features="ego", n_steps=8, batch_size=16,
                      n_epochs=1, total_timesteps=32, eval_every=0, eval_episodes=0, checkpoint_every=0,
                      progress=False, out=str(tmp_path / "ego"))  # fmt: skip
    venv = train.make_vec_env(args)
    assert venv.encoder.features == "ego"
    venv.seed(3)
    raw, _ = train.make_vec_env(args).env.reset(seed=3)
    np.testing.assert_array_equal(venv.reset()[0], ego_features(raw[0, 0]))  # slot 0: world 0, agent 0
    train.train(args)
    monkeypatch.setenv(TRUSTED_HASHES_ENV, "")
    trust_model_file(tmp_path / "ego" / "model.zip")
    policy = SB3Policy(tmp_path / "ego" / "model.zip")
    assert policy.encoder.features == "ego"
    env = vo_env.parallel_env("stress", n_agents=3)
    obs, infos = env.reset(seed=5)
    policy.reset(env, seed=5)
    actions = policy.act(obs, infos)
    expected, _ = policy.model.predict(ego_features(np.stack(list(obs.values()))), deterministic=True)
    np.testing.assert_allclose(np.stack(list(actions.values())), policy.clip(expected * env.accel_limit))


def test_train_script_end_to_end_then_evaluate(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "scripts" / "train.py"), "--total-timesteps", "256", "--n-envs", "1",
           "--n-steps", "64", "--batch-size", "64", "--n-epochs", "1", "--eval-every", "0",
           "--eval-episodes", "1", "--max-steps", "40", "--no-progress", "--out", str(out)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    record = json.loads((out / "train.json").read_text())
    assert record["timesteps"] >= 256 and record["args"]["seed"] == 0
    assert 0.0 <= record["final_eval"]["goal_rate"] <= 1.0

    result = tmp_path / "eval.json"
    cmd = [sys.executable, str(ROOT / "scripts" / "evaluate.py"), "--policy", f"ppo:{out / 'model.zip'}",
           "--scenario", "circle", "--n-agents", "6", "--episodes", "1", "--max-steps", "40", "--quiet",
           "--json", str(result), "--trust-model"]  # our own model file: not a shipped one  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(result.read_text())["summary"]
    assert summary["episodes"] == 1 and "goal_rate" in summary and "success_rate" in summary


# ------------------------------------------------------------------------------ SB3Policy
@pytest.mark.parametrize("path", [SHIPPED, SHIPPED_CIRCLE_HOLD, SHIPPED_NO_SHIELD_MIX, SHIPPED_NO_SHIELD_HOLD,
                                  SHIPPED_SHIELD, SHIPPED_MIX, SHIPPED_PEN, SHIPPED_STRESS, SHIPPED_EGO],
                         ids=["ppo", "ppo-hold-goal", "ppo-3-scenes", "ppo-3-scenes-hold-goal",
                              "ppo-shield-trained", "ppo-shield-trained-3-scenes",
                              "ppo-shield-trained-3-scenes-pen", "ppo-stress-curriculum",
                              "ppo-stress-ego"])  # fmt: skip
def test_shipped_model_loads_and_acts_in_one_batched_call(path):
    from agents.sb3_policy import SB3Policy

    policy = SB3Policy(path)
    env = vo_env.parallel_env("circle", n_agents=6)
    obs, infos = env.reset(seed=0)
    policy.reset(env, seed=0)
    calls = []
    predict = policy.model.predict
    policy.model.predict = lambda batch, **kw: (calls.append(batch.shape), predict(batch, **kw))[1]
    for _ in range(3):
        actions = policy.act(obs, infos)
        assert set(actions) == set(env.agents)
        for u in actions.values():
            assert u.shape == (2,) and np.all(np.isfinite(u)) and np.all(np.abs(u) <= env.accel_limit)
        obs, _, _, _, infos = env.step(actions)
    assert calls == [(6, obs["agent_0"].shape[0])] * 3
    assert policy.act({}, {}) == {}


def test_sb3_policy_rejects_a_missing_file(tmp_path):
    from agents.sb3_policy import SB3Policy

    with pytest.raises(ValueError, match="no SB3 model file"):
        SB3Policy(tmp_path / "missing.zip")
