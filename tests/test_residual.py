"""Residual actions: the base is the goal tracker, in the wrapper, the batched env and at inference."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3 import PPO

import vo_env
from agents.batched_vec_env import BatchedVecEnv
from agents.residual import GoalResidual, ResidualActions, make_residual
from agents.sb3_policy import ADAPTER_ATTR, SB3Policy
from agents.wrappers import ScaleActions, observation_scale
from baselines.goal import GoalTracking


def test_the_base_is_the_goal_trackers_law_on_the_observation():
    env = vo_env.parallel_env("circle", n_agents=5)
    obs, infos = env.reset(seed=3)
    tracker, residual = GoalTracking(), GoalResidual()
    tracker.reset(env, 3)
    for _ in range(40):
        expected = tracker.act(obs, infos)
        for a in obs:
            base = np.clip(residual.base(obs[a]), -env.accel_limit, env.accel_limit)
            np.testing.assert_allclose(base, expected[a], atol=1e-4)  # float32 observation
        obs, _, _, _, infos = env.step(expected)


def test_a_zero_residual_drives_the_agents_as_the_goal_tracker_does():
    wrapped = ScaleActions(ResidualActions(vo_env.parallel_env("circle", n_agents=4, noise_scale=0.0)))
    plain = vo_env.parallel_env("circle", n_agents=4, noise_scale=0.0)
    obs_w, _ = wrapped.reset(seed=1)
    obs_p, infos_p = plain.reset(seed=1)
    tracker = GoalTracking()
    tracker.reset(plain, 1)
    for _ in range(60):
        obs_w, *_ = wrapped.step({a: np.zeros(2) for a in wrapped.agents})
        obs_p, _, _, _, infos_p = plain.step(tracker.act(obs_p, infos_p))
    for a in plain.agents:
        np.testing.assert_allclose(obs_w[a][:4], obs_p[a][:4], atol=1e-3)
    assert np.linalg.norm(obs_w["agent_0"][:2] - plain.unwrapped.scenario.starts[0]) > 1.0  # it moved


def test_the_batched_slots_add_the_same_base():
    batch = vo_env.batched_env("circle", 2, n_agents=3, noise_scale=0.0)
    venv = BatchedVecEnv(batch, action_scale=batch.accel_limit, residual=GoalResidual())
    venv.reset()
    raw = venv._raw_obs.copy()
    policy = np.full((venv.num_envs, 2), 0.1)
    x_before = batch.world.x.copy()
    venv.step(policy)
    u = np.clip(0.1 * batch.accel_limit + GoalResidual().base(raw), -batch.accel_limit, batch.accel_limit)
    dyn = batch.world.dynamics
    expected = dyn.step(x_before.reshape(-1, 4), u.reshape(-1, 2)).reshape(x_before.shape)
    np.testing.assert_allclose(batch.world.x, expected, atol=1e-12)


def test_a_residual_model_acts_as_base_plus_its_action(tmp_path):
    env = vo_env.parallel_env("circle", n_agents=3)
    batch = vo_env.batched_env("circle", 1, n_agents=3)
    venv = BatchedVecEnv(batch, observation_scale(batch.n_neighbors), batch.accel_limit,
                         residual=GoalResidual(kp=2.0, kd=3.0))  # fmt: skip
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=8, seed=0, device="cpu")
    setattr(model, ADAPTER_ATTR, {"obs_scale": venv.obs_scale.tolist(), "action_scale": 5.0,
                                  **GoalResidual(kp=2.0, kd=3.0).settings()})  # fmt: skip
    model.save(tmp_path / "r.zip")
    policy = SB3Policy(tmp_path / "r.zip", trust=True)
    assert policy.residual == GoalResidual(kp=2.0, kd=3.0)
    obs, infos = env.reset(seed=0)
    policy.reset(env, 0)
    acts = policy.act(obs, infos)
    raw = np.stack([obs[a] for a in obs])
    net, _ = model.predict(raw / venv.obs_scale, deterministic=True)
    expected = np.clip(net * 5.0 + GoalResidual(kp=2.0, kd=3.0).base(raw), -5.0, 5.0)
    np.testing.assert_allclose(np.stack([acts[a] for a in obs]), expected, atol=1e-5)


def test_bad_residual_settings_are_named():
    with pytest.raises(ValueError, match="unknown residual base 'pd'"):
        make_residual("pd")
    with pytest.raises(ValueError, match="kp"):
        GoalResidual(kp=-1.0)
    wrapped = ResidualActions(vo_env.parallel_env("circle", n_agents=2))
    with pytest.raises(ValueError, match="call reset"):
        wrapped.step({"agent_0": np.zeros(2)})
