"""PaddingFreePPO: the rollout keeps every slot-step, the minibatches hold the real ones only."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from stable_baselines3 import PPO

import vo_env
from agents.batched_vec_env import BatchedVecEnv
from agents.padding_free import PaddingFreePPO, RealTransitionBuffer
from agents.vec_env import MultiAgentVecEnv
from agents.wrappers import ScaleActions, ScaleObservations, observation_scale


class _Acted:
    last_acted: np.ndarray | None = None


def _filled_buffer(acted_per_step: list[list[bool]]) -> RealTransitionBuffer:
    """A buffer of len(acted_per_step) steps x 3 slots; observation = 10 * step + slot."""
    obs_space = gymnasium.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    act_space = gymnasium.spaces.Box(-1, 1, (2,), np.float32)
    import torch

    buf = RealTransitionBuffer(len(acted_per_step), obs_space, act_space, device="cpu", n_envs=3)
    buf.source = _Acted()
    for t, acted in enumerate(acted_per_step):
        buf.source.last_acted = np.array(acted)
        obs = (10 * t + np.arange(3, dtype=np.float32))[:, None]
        buf.add(obs, np.zeros((3, 2)), np.zeros(3), np.zeros(3, dtype=bool), torch.zeros(3), torch.zeros(3))
    buf.compute_returns_and_advantage(torch.zeros(3), np.zeros(3, dtype=bool))
    return buf


def test_minibatches_hold_exactly_the_real_slot_steps():
    acted = [[True, True, False], [True, False, False], [True, True, True], [False, True, True]]
    buf = _filled_buffer(acted)
    assert buf.n_real == 8
    expected = sorted(10 * t + s for t, row in enumerate(acted) for s, a in enumerate(row) if a)
    for batch_size in (None, 3, 8, 100):
        seen = [float(v) for b in buf.get(batch_size) for v in b.observations[:, 0]]
        assert sorted(seen) == expected, batch_size
        if batch_size == 3:
            assert [len(b.observations) for b in buf.get(3)] == [3, 3, 2]


def test_a_buffer_without_a_source_is_sb3s_buffer():
    buf = _filled_buffer([[True, False, True]] * 2)
    buf.reset()
    buf.source = None
    import torch

    for _ in range(2):
        buf.add(np.zeros((3, 1)), np.zeros((3, 2)), np.zeros(3), np.zeros(3, dtype=bool), torch.zeros(3),
                torch.zeros(3))  # fmt: skip
    assert buf.n_real == 6 and sum(len(b.observations) for b in buf.get(4)) == 6


def test_a_mask_of_the_wrong_shape_is_named():
    with pytest.raises(ValueError, match=r"last_acted must have shape \(3,\)"):
        _filled_buffer([[True, False]])


def _batched_with_padding() -> BatchedVecEnv:
    # agents that collide end while their worlds go on: padding in every rollout
    batch = vo_env.batched_env(
        "circle", 3, n_agents=6, circle_radius=0.7, max_steps=60, on_collision="terminate"
    )
    return BatchedVecEnv(batch, observation_scale(batch.n_neighbors), batch.accel_limit)


def test_ppo_on_the_batched_env_trains_on_real_transitions_only():
    venv = _batched_with_padding()
    model = PaddingFreePPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=64 * venv.num_envs)
    buf = model.rollout_buffer
    assert isinstance(buf, RealTransitionBuffer) and buf.source is model.env
    assert venv.padding_steps > 0  # the test means something only with padding
    assert buf.n_real == venv.real_steps  # one rollout: the buffer's mask is the env's count
    assert sum(len(b.observations) for b in buf.get(None)) == venv.real_steps
    assert all(b.observations[:, 10].min() > 0 for b in buf.get(64))  # no zero (padding) observation


def test_the_parallel_slots_report_who_acted():
    def make():
        options = {"n_agents": 6, "circle_radius": 0.7, "on_collision": "terminate", "max_steps": 60}
        env = vo_env.parallel_env("circle", **options)
        return ScaleObservations(ScaleActions(env))

    venv = MultiAgentVecEnv([make, make])
    model = PaddingFreePPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=64 * venv.num_envs)
    buf = model.rollout_buffer
    padding = 64 * venv.num_envs - buf.n_real
    assert padding > 0 and all(b.observations[:, 10].min() > 0 for b in buf.get(None))


def test_saved_model_loads_as_plain_ppo(tmp_path):
    venv = _batched_with_padding()
    model = PaddingFreePPO("MlpPolicy", venv, n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=16 * venv.num_envs)
    model.save(tmp_path / "m.zip")
    loaded = PPO.load(tmp_path / "m.zip", device="cpu")
    obs = venv.reset()
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0],
                                  model.predict(obs, deterministic=True)[0])  # fmt: skip


def test_no_warning_about_the_rollout_size(recwarn):
    """SB3's 'rollout size not a multiple of batch_size' warning does not apply to real-only
    minibatches and is not shown; plain PPO still shows it (the filter is local)."""
    venv = _batched_with_padding()
    PaddingFreePPO("MlpPolicy", venv, n_steps=7, batch_size=16, n_epochs=1, seed=0, device="cpu")
    assert not [w for w in recwarn if "mini-batch size" in str(w.message)]
    with pytest.warns(UserWarning, match="mini-batch size"):
        PPO("MlpPolicy", venv, n_steps=7, batch_size=16, n_epochs=1, seed=0, device="cpu")
