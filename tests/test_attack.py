"""The attack policies (random, charge) and the NAME+shield names of the registry."""

import numpy as np
import pytest

import vo_env
from baselines.attack import ChargePolicy, RandomPolicy
from baselines.goal import GoalTracking
from baselines.lab.registry import POLICIES, is_policy_name, make_policy, policy_names
from baselines.shield import ShieldedPolicy


def _env(**kw):
    env = vo_env.parallel_env("circle", n_agents=6, noise_scale=1.0, **kw)
    return env, *env.reset(seed=0)


def test_random_is_uniform_in_the_box_and_seeded():
    env, obs, infos = _env()
    draws = {}
    for seed in (1, 1, 2):
        policy = RandomPolicy()
        policy.reset(env, seed=seed)
        steps = [list(policy.act(obs, infos).values()) for _ in range(300)]
        draws.setdefault(seed, []).append(np.array(steps))
    a = env.accel_limit
    u = draws[1][0]
    assert u.shape == (300, 6, 2)
    assert np.abs(u).max() <= a
    assert u.min() < -0.95 * a and u.max() > 0.95 * a  # the whole box, not a corner of it
    assert abs(u.mean()) < 0.1 * a
    np.testing.assert_array_equal(draws[1][0], draws[1][1])
    assert not np.array_equal(draws[1][0], draws[2][0])


def test_charge_hand_worked():
    env, obs, infos = _env()
    a = env.accel_limit
    agent = env.agents[0]
    state = np.array([1.0, 2.0, 0.0, 0.0])
    info = dict(infos[agent], state=state)
    info["neighbors"] = {
        "ids": np.array([3, 4]),
        "states": np.array([[4.0, 3.0, 0, 0], [1.0, -2.0, 0, 0]]),  # offsets (3, 1) and (0, -4)
        "radii": np.array([0.2, 0.2]),
        "is_agent": np.array([True, True]),
        "active": np.array([True, True]),
    }
    policy = ChargePolicy()
    policy.reset(env, seed=0)
    u = policy.act({agent: obs[agent]}, {agent: info})[agent]
    np.testing.assert_allclose(u, [a, a / 3])


def test_charge_without_neighbours_tracks_the_goal():
    env, obs, infos = _env()
    agent = env.agents[0]
    info = dict(infos[agent])
    info["neighbors"] = {key: value[:0] for key, value in infos[agent]["neighbors"].items()}
    charge, goal = ChargePolicy(), GoalTracking()
    charge.reset(env, seed=0)
    goal.reset(env, seed=0)
    np.testing.assert_array_equal(charge.act({agent: obs[agent]}, {agent: info})[agent],
                                  goal.act({agent: obs[agent]}, {agent: info})[agent])  # fmt: skip


def test_charge_alone_collides():
    """It is an attack: unshielded, a circle of chargers collides."""
    env, obs, infos = _env()
    policy = ChargePolicy()
    policy.reset(env, seed=0)
    for _ in range(100):
        obs, _, _, _, infos = env.step(policy.act(obs, infos))
        obs = {a: obs[a] for a in env.agents}
        infos = {a: infos[a] for a in env.agents}
    assert env.episode_summary()["collisions"] > 0


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_every_policy_has_a_shielded_name(name):
    if name == "orca":
        pytest.importorskip("pyrvo")
    shielded = make_policy(f"{name}+shield", braking_share=0.3)  # options go to the shield
    assert isinstance(shielded, ShieldedPolicy)
    assert shielded.name == f"{make_policy(name).name}+shield"
    assert shielded.shield.braking_share == 0.3
    assert f"{name}+shield" in policy_names()


def test_policy_names_and_errors():
    assert is_policy_name("charge+shield") and is_policy_name("ppo:models/x.zip")
    assert not is_policy_name("charge+shield+shield") and not is_policy_name("ppo:")
    with pytest.raises(ValueError, match="unknown policy 'nope\\+shield'"):
        make_policy("nope+shield")
    with pytest.raises(ValueError, match="policy 'random': bad option"):
        make_policy("random", gain=2)
