"""BatchedVecEnv: SB3 slots over the batched env's agents; padding, terminal observations, PPO smoke."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3 import PPO

import vo_env
from agents.batched_vec_env import BatchedVecEnv
from agents.wrappers import observation_scale


def test_worlds_of_fixed_sizes_holding_goals_have_no_padding():
    batch = vo_env.batched_env("circle", 3, world_options=[{"n_agents": 2}, {"n_agents": 4}, {"n_agents": 3}],
                               terminate_on_goal=False, max_steps=8)  # fmt: skip
    venv = BatchedVecEnv(batch)
    assert venv.num_envs == 9
    assert venv.slot_world.tolist() == [0, 0, 1, 1, 1, 1, 2, 2, 2]
    obs = venv.reset()
    assert obs.shape == (9, 35) and (obs[:, 10] > 0).all()  # every slot a real agent (own radius)
    for step in range(1, 9):
        obs, rewards, dones, infos = venv.step(np.zeros((9, 2)))
        assert dones.all() == (step == 8) and not any(i.get("padding") for i in infos)
    # the step limit: every slot truncated, its last observation kept, the new episode shown
    assert all(i["TimeLimit.truncated"] and i["episode"]["l"] == 8 for i in infos)
    assert not np.array_equal(infos[0]["terminal_observation"], obs[0]) and (obs[:, 10] > 0).all()
    assert venv.real_steps == 8 * 9 and venv.padding_steps == 0


def test_an_agent_at_its_goal_ends_then_pads_until_its_world_ends():
    batch = vo_env.batched_env("circle", 2, n_agents=4, noise_scale=0.0)
    venv = BatchedVecEnv(batch)
    venv.reset()
    batch.world.x[1, 2, :2] = batch.goals[1, 2]  # slot 6 = world 1, agent 2, on its goal
    batch.world.x[1, 0, :2] += [0.0, 2.0]  # agent 0 off that spot (a swap)
    obs, rewards, dones, infos = venv.step(np.zeros((8, 2)))
    assert dones.tolist() == [False] * 6 + [True, False]
    assert infos[6]["is_success"] and not infos[6]["TimeLimit.truncated"]
    assert infos[6]["terminal_observation"][10] > 0 and not obs[6].any()
    obs, rewards, dones, infos = venv.step(np.full((8, 2), 0.5))
    assert infos[6] == {"padding": True} and dones[6] and rewards[6] == 0.0 and not obs[6].any()
    assert venv.real_steps == 8 + 7 and venv.padding_steps == 1


def test_slots_see_what_a_wrapped_parallel_env_shows_its_agents():
    """One world: the slots' observations are ScaleObservations(ScaleActions(ParallelEnv))'s,
    bit for bit, and the same policy actions move both worlds alike (noise on)."""
    from agents.wrappers import ScaleActions, ScaleObservations

    env = ScaleObservations(ScaleActions(vo_env.parallel_env("movers", n_agents=4, max_neighbors=4)))
    batch = vo_env.batched_env("movers", 1, n_agents=4)
    venv = BatchedVecEnv(batch, observation_scale(4), batch.accel_limit)
    np.testing.assert_array_equal(venv.obs_scale, env.scale)
    venv.seed(9)
    obs = venv.reset()
    wrapped, _ = env.reset(seed=9)
    rng = np.random.default_rng(0)
    for _ in range(40):
        for a, o in wrapped.items():
            np.testing.assert_array_equal(obs[env.unwrapped.agent_name_mapping[a]], o)
        actions = rng.uniform(-1.2, 1.2, (4, 2)).astype(np.float32)
        obs, rewards, _, _ = venv.step(actions)
        wrapped, env_rewards, _, _, _ = env.step({a: actions[i] for i, a in enumerate(env.agents)})
        np.testing.assert_allclose(rewards, [env_rewards[a] for a in env.possible_agents], rtol=1e-6)


def test_a_shielded_world_is_the_shield_wrapped_parallel_env_bit_for_bit():
    """One world with a shield: observations, penalised rewards and the shield's decisions are
    ScaleActions(ShieldWrapper(ParallelEnv))'s, step for step, with noise on and random
    proposals that the shield corrects (the same filter fed the same measurements)."""
    from agents.wrappers import ScaleActions
    from baselines.shield import ShieldWrapper, VOShield

    env = ScaleActions(
        ShieldWrapper(vo_env.parallel_env("movers", n_agents=4), VOShield(), intervention_penalty=0.5)
    )
    batch = vo_env.batched_env("movers", 1, n_agents=4, max_neighbors=10, measurements=True)
    venv = BatchedVecEnv(batch, action_scale=batch.accel_limit, shield=VOShield(), intervention_penalty=0.5)
    venv.seed(9)
    obs = venv.reset()
    wrapped, _ = env.reset(seed=9)
    index = env.unwrapped.agent_name_mapping
    rng = np.random.default_rng(0)
    changed = 0
    for _ in range(60):
        for a, o in wrapped.items():
            np.testing.assert_array_equal(obs[index[a]], o)
        actions = rng.uniform(-1.2, 1.2, (4, 2)).astype(np.float32)
        live = list(env.agents)
        obs, rewards, _, infos = venv.step(actions)
        wrapped, env_rewards, _, _, env_infos = env.step({a: actions[index[a]] for a in live})
        for a in live:
            assert rewards[index[a]] == np.float32(env_rewards[a])
            timeless = {key: v for key, v in infos[index[a]]["shield"].items() if not key.endswith("_ms")}
            assert timeless == {
                key: v for key, v in env_infos[a]["shield"].items() if not key.endswith("_ms")
            }
            changed += env_infos[a]["shield"]["intervened"]
        if not env.agents:
            break
    assert changed > 0 and venv.shield_interventions == changed


def test_every_world_resets_its_shield_with_its_scenes():
    """Stress worlds of 2 and 3 agents and different episode ends: each world's own shield is
    reset once at the start and once per scene that ends in that world (never another world's),
    and a constant push across the scene is corrected."""
    from baselines.shield import VOShield

    class CountingShield(VOShield):
        resets = 0

        def reset(self, env, seed=None):
            self.resets += 1
            super().reset(env, seed)

    worlds = [{"n_agents": 2, "max_steps": 20}, {"n_agents": 3, "max_steps": 30}]
    batch = vo_env.batched_env(
        "stress", 2, world_options=worlds, difficulty=0.3, max_neighbors=10, measurements=True
    )
    venv = BatchedVecEnv(batch, action_scale=batch.accel_limit, shield=CountingShield())
    ended = np.zeros(2, dtype=int)
    step = batch.step

    def counting_step(actions):
        out = step(actions)
        ended[:] += out[4]["world_done"]
        return out

    batch.step = counting_step
    venv.seed(3)
    venv.reset()
    for _ in range(120):
        _, _, _, infos = venv.step(np.tile([1.0, 0.3], (venv.num_envs, 1)))
        assert all("shield" in i for i in infos if not i.get("padding"))
    assert [shield.resets for shield in venv.shields] == (1 + ended).tolist()
    assert ended.tolist() == [6, 4] and venv.shield_interventions > 0


def test_a_shield_needs_measurements_and_a_penalty_needs_a_shield():
    from baselines.shield import VOShield

    with pytest.raises(ValueError, match="measurements=True"):
        BatchedVecEnv(vo_env.batched_env("circle", 1, n_agents=2), shield=VOShield())
    with pytest.raises(ValueError, match="intervention_penalty needs a shield"):
        BatchedVecEnv(vo_env.batched_env("circle", 1, n_agents=2), intervention_penalty=0.1)
    with pytest.raises(ValueError, match="intervention_penalty must be"):
        BatchedVecEnv(vo_env.batched_env("circle", 1, n_agents=2, measurements=True), shield=VOShield(),
                      intervention_penalty=-1.0)  # fmt: skip
    with pytest.raises(ValueError, match="measurements must be True or False"):
        vo_env.batched_env("circle", 1, n_agents=2, measurements="yes")


def test_actions_are_scaled_to_accelerations():
    batch = vo_env.batched_env("circle", 1, n_agents=2, noise_scale=0.0)
    venv = BatchedVecEnv(batch, action_scale=batch.accel_limit)
    assert venv.action_space.high.tolist() == [1.0, 1.0]
    venv.reset()
    venv.step(np.array([[1.0, 0.0], [0.0, -0.5]]))
    np.testing.assert_allclose(batch.world.x[0, :, 2:], [[5.0 * batch.dt, 0.0], [0.0, -2.5 * batch.dt]])


def test_bad_scales_are_named():
    batch = vo_env.batched_env("circle", 1, n_agents=2)
    with pytest.raises(ValueError, match="obs_scale"):
        BatchedVecEnv(batch, obs_scale=np.ones(3))
    with pytest.raises(ValueError, match="obs_scale must be positive"):
        BatchedVecEnv(batch, obs_scale=np.zeros(35))
    with pytest.raises(ValueError, match="action_scale"):
        BatchedVecEnv(batch, action_scale=0.0)


def test_ppo_trains_on_the_batched_env_repeatably():
    def train() -> np.ndarray:
        batch = vo_env.batched_env(
            "stress", 4, world_options=[{"n_agents": 2}, {"n_agents": 3}] * 2, difficulty=0.2
        )
        venv = BatchedVecEnv(batch, observation_scale(batch.n_neighbors), batch.accel_limit)
        venv.seed(5)
        model = PPO("MlpPolicy", venv, n_steps=32, batch_size=80, n_epochs=1, seed=0, device="cpu")
        model.learn(total_timesteps=2 * 32 * venv.num_envs)
        assert venv.real_steps + venv.padding_steps == model.num_timesteps
        return model.policy.parameters_to_vector()

    a, b = train(), train()
    np.testing.assert_array_equal(a, b)
