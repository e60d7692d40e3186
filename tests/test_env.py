"""The PettingZoo environment: API conformance, determinism, validation, episode logic."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test

import vo_env
from vo_env.env import NEIGHBOR_FEATURES, SELF_FEATURES


@pytest.mark.parametrize(
    "kwargs",
    [
        {"scenario": "paper1"},
        {"scenario": "paper4", "noise_scale": 4.0},
        {"scenario": "circle", "n_agents": 5, "n_neighbors": 2},
        {"scenario": "random", "n_agents": 4},
        {"scenario": "movers", "n_agents": 4},
        {"scenario": "crossing", "n_agents": 4, "on_collision": "terminate"},
    ],
)
def test_parallel_api(kwargs):
    parallel_api_test(vo_env.parallel_env(**kwargs, max_steps=60), num_cycles=80)


def test_aec_api():
    api_test(vo_env.env("paper1", max_steps=40), num_cycles=50)


def _rollout(seed: int, steps: int = 300):
    env = vo_env.parallel_env("paper4", noise_scale=1.0, max_steps=steps, terminate_on_goal=False)
    obs, infos = env.reset(seed=seed)
    rng = np.random.default_rng(1234)  # same actions for both runs
    trace = [np.stack([obs[a] for a in env.possible_agents])]
    for _ in range(steps):
        acts = {a: rng.uniform(-5, 5, 2) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(acts)
        trace.append(np.stack([obs[a] for a in env.possible_agents]))
        trace.append(np.array([rew[a] for a in env.possible_agents])[:, None].repeat(2, 1))
        if not env.agents:
            break
    return np.concatenate([t.reshape(-1) for t in trace]), env.state()


def test_same_seed_is_identical_over_300_noisy_steps():
    a, sa = _rollout(7)
    b, sb = _rollout(7)
    assert len(a) == len(b)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(sa, sb)


def test_different_seeds_differ():
    a, _ = _rollout(7, steps=50)
    b, _ = _rollout(8, steps=50)
    assert not np.array_equal(a, b)


def test_reset_without_seed_continues_the_stream():
    env = vo_env.parallel_env("paper1")
    env.reset(seed=3)
    o1, _ = env.step({a: np.zeros(2) for a in env.agents})[:2][0], None
    env.reset()
    o2 = env.step({a: np.zeros(2) for a in env.agents})[0]
    assert not np.array_equal(o1["agent_0"], o2["agent_0"])


def test_spaces_are_cached_and_documented_shape():
    env = vo_env.parallel_env("paper4", n_neighbors=3)
    assert env.observation_space("agent_0") is env.observation_space("agent_0")
    assert env.observation_space("agent_0").shape == (SELF_FEATURES + 3 * NEIGHBOR_FEATURES,)
    assert env.action_space("agent_3").high.tolist() == [5.0, 5.0]
    assert env.possible_agents == [f"agent_{i}" for i in range(12)]


def test_observation_layout_matches_infos_without_noise():
    env = vo_env.parallel_env("paper4", noise_scale=0.0, n_neighbors=2)
    obs, infos = env.reset(seed=0)
    o, info = obs["agent_0"], infos["agent_0"]
    np.testing.assert_allclose(o[0:4], [-6, 0, 0, 0])
    np.testing.assert_allclose(o[4:6], [12, 0])
    np.testing.assert_allclose(o[8:10], [1.2, 0])  # 12 m in 10 s
    assert o[10] == pytest.approx(0.1)
    # nearest neighbours of (-6, 0): agents 1 (-4, 2) and 7 (-4, -2), both at 2.83 m
    assert info["neighbors"]["ids"][:2].tolist() == [1, 7]
    np.testing.assert_allclose(o[11:15], [2, 2, 0, 0], atol=1e-6)
    assert o[16] == 1.0
    assert info["reference"].shape == (26, 4)


def test_dynamics_of_the_env_follow_the_closed_form():
    env = vo_env.parallel_env("paper1", noise_scale=0.0, terminate_on_goal=False)
    env.reset(seed=0)
    u = np.array([1.0, -0.5])
    for _ in range(20):
        env.step({a: u for a in env.agents})
    t = 20 * env.dt
    x = env.world.x[0]
    np.testing.assert_allclose(x[:2], [-4 + 0.5 * u[0] * t**2, 0.5 * u[1] * t**2], atol=1e-12)
    np.testing.assert_allclose(x[2:], u * t, atol=1e-12)


@pytest.mark.parametrize(
    "bad, message",
    [
        ({"agent_0": [np.nan, 0.0]}, "NaN"),
        ({"agent_0": [1.0, 2.0, 3.0]}, "shape"),
        ({"agent_0": "fast"}, "numeric"),
        ({"agent_99": [0.0, 0.0]}, "unknown agent"),
    ],
)
def test_bad_actions_are_rejected_with_the_agent_named(bad, message):
    env = vo_env.parallel_env("paper1")
    env.reset(seed=0)
    actions = {a: np.zeros(2) for a in env.agents}
    actions.update(bad)
    with pytest.raises(ValueError, match=message) as exc:
        env.step(actions)
    assert next(iter(bad)) in str(exc.value)


def test_missing_and_finished_agents_are_rejected():
    env = vo_env.parallel_env("paper1")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="no action for live agent"):
        env.step({"agent_0": np.zeros(2)})
    # finish agent_0 by teleporting it onto its goal (test-only access to the true state)
    env.world.x[0, :2] = env.scenario.goals[0]
    _, _, term, _, _ = env.step({a: np.zeros(2) for a in env.agents})
    assert term["agent_0"] and "agent_0" not in env.agents
    with pytest.raises(ValueError, match="already finished"):
        env.step({a: np.zeros(2) for a in env.possible_agents})


def test_out_of_range_actions_are_clipped():
    env = vo_env.parallel_env("paper1", noise_scale=0.0)
    env.reset(seed=0)
    env.step({a: np.array([100.0, -100.0]) for a in env.agents})
    np.testing.assert_allclose(env.world.x[0, 2:], [5.0 * env.dt, -5.0 * env.dt])


def test_done_agents_hold_position_and_are_still_seen():
    env = vo_env.parallel_env("paper1", noise_scale=1.0)
    env.reset(seed=0)
    env.world.x[0, :2] = env.scenario.goals[0]
    env.step({a: np.zeros(2) for a in env.agents})
    held = env.world.x[0].copy()
    assert np.all(held[2:] == 0)
    for _ in range(5):
        _, _, _, _, infos = env.step({a: np.ones(2) for a in env.agents})
    np.testing.assert_array_equal(env.world.x[0], held)
    # agent_3 starts at (4, 0); agent_0 now holds at (4, 0)'s goal... whoever is near sees it
    seen = any(0 in infos[a]["neighbors"]["ids"] for a in env.agents)
    assert seen


def test_collision_modes():
    def collide(mode):
        sc = vo_env.Scenario("pair", np.array([[0.0, 0.0], [0.5, 0.0]]),
                             np.array([[3.0, 0.0], [-3.0, 0.0]]), np.array([0.1, 0.1]))  # fmt: skip
        env = vo_env.parallel_env(sc, noise_scale=0.0, on_collision=mode)
        env.reset(seed=0)
        for _ in range(40):
            _, rew, term, trunc, infos = env.step(
                {"agent_0": np.array([5.0, 0]), "agent_1": np.array([-5.0, 0])}
                if len(env.agents) == 2
                else {a: np.zeros(2) for a in env.agents}
            )
            if any(i["collision"] for i in infos.values()):
                return env, rew, term, infos
        raise AssertionError("no collision")

    env, rew, term, _ = collide("continue")
    assert env.agents == ["agent_0", "agent_1"] and rew["agent_0"] < -5
    env, _, term, _ = collide("terminate")
    assert term == {"agent_0": True, "agent_1": True} and env.agents == []
    assert env.episode_summary()["collisions"] == 1


def test_truncation_at_max_steps_and_episode_summary_in_infos():
    env = vo_env.parallel_env("paper1", max_steps=5)
    env.reset(seed=0)
    for _ in range(5):
        _, _, term, trunc, infos = env.step({a: np.zeros(2) for a in env.agents})
    assert all(trunc.values()) and not any(term.values()) and env.agents == []
    assert infos["agent_0"]["episode"]["steps"] == 5


def test_reward_terms():
    env = vo_env.parallel_env("paper1", noise_scale=0.0)
    env.reset(seed=0)
    u = np.array([2.0, 0.0])
    _, rew, _, _, _ = env.step({a: u for a in env.agents})
    # agent_0 goes from (-4,0) toward (4,0): progress = 0.5*2*dt^2 = 0.0025 m, effort = 4
    assert rew["agent_0"] == pytest.approx(1.0 * 0.0025 - 0.001 * 4.0)


def test_at_goal_reward_is_paid_every_step_an_agent_holds_its_goal():
    """reward={"at_goal": 0.5} with terminate_on_goal=False: agent_0 placed on its goal, at rest,
    gets +10 once and then 0.5 per step (no progress, no effort); the default pays nothing."""
    env = vo_env.parallel_env("paper1", noise_scale=0.0, reward={"at_goal": 0.5}, terminate_on_goal=False)
    assert env.scenario.reward.at_goal == 0.5 and env.scenario.reward.goal == 10.0
    env.reset(seed=0)
    env.world.x[0, :2] = env.scenario.goals[0]
    env.world.x[3, :2] = env.scenario.goals[0] + np.array([0.0, 2.0])  # agent_3 starts on that goal
    zero = {a: np.zeros(2) for a in env.agents}
    _, first, _, _, _ = env.step(zero)
    _, second, term, _, _ = env.step(zero)
    # first step: 8 m of progress (placed from its start 8 m away onto the goal), +10, +0.5
    assert first["agent_0"] == pytest.approx(8.0 + 10.0 + 0.5, abs=1e-9)
    assert second["agent_0"] == pytest.approx(0.5, abs=1e-12)
    assert not term["agent_0"] and first["agent_1"] == 0.0
    assert vo_env.parallel_env("paper1").scenario.reward.at_goal == 0.0


def test_render_rgb_array_shape():
    env = vo_env.parallel_env("movers", n_agents=4, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8
    assert frame.std() > 0  # something is drawn
    env.close()


def test_state_space_and_state():
    env = vo_env.parallel_env("movers", n_agents=4, n_obstacles=2)
    env.reset(seed=0)
    s = env.state()
    assert s.shape == env.state_space.shape == (6 * 4 + 4 * 2,)


def test_random_scenario_depends_on_the_seed():
    env = vo_env.parallel_env("random", n_agents=5)
    env.reset(seed=1)
    a = env.scenario.starts.copy()
    env.reset(seed=1)
    np.testing.assert_array_equal(a, env.scenario.starts)
    env.reset(seed=2)
    assert not np.array_equal(a, env.scenario.starts)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"scenario": "nope"}, "unknown scenario"),
        ({"render_mode": "ascii"}, "render_mode"),
        ({"on_collision": "explode"}, "on_collision"),
        ({"max_steps": 0}, "max_steps"),
        ({"noise_scale": -1}, "scale"),
        ({"accel_limit": float("nan")}, "accel_limit"),
        ({"scenario": "circle", "n_agents": 1}, "n_agents"),
        ({"scenario": "circle", "bogus_option": 3}, "bad option"),
        ({"reward": {"bonus": 1.0}}, "unknown weight 'bonus'"),
        ({"reward": {"goal": float("inf")}}, "reward.goal"),
        ({"reward": [1.0]}, "mapping"),
    ],
)
def test_bad_options_are_rejected(kwargs, message):
    with pytest.raises(ValueError, match=message):
        vo_env.parallel_env(**kwargs)


def test_compact_infos_are_fixed_shape_and_leave_observations_unchanged():
    """compact_infos=True: every info value is a NumPy array or a scalar whose shape never changes
    over 30 steps, with the same keys for every agent and step; observations and rewards are those
    of the default env (same seed, same actions), whose infos keep ``neighbors``."""
    options = {"scenario": "movers", "n_agents": 4, "n_obstacles": 2, "max_steps": 30,
               "terminate_on_goal": False}  # fmt: skip
    compact = vo_env.parallel_env(**options, compact_infos=True)
    full = vo_env.parallel_env(**options)
    obs_c, infos_c = compact.reset(seed=3)
    obs_f, infos_f = full.reset(seed=3)
    keys = set(infos_c["agent_0"])
    assert keys == {"state", "goal", "radius", "reference", "step", "time", "dt", "collision",
                    "clearance", "goal_reached"}  # fmt: skip
    assert "neighbors" in infos_f["agent_0"] and keys < set(infos_f["agent_0"])
    shapes = {k: np.shape(v) for k, v in infos_c["agent_0"].items()}
    assert shapes["state"] == (4,) and shapes["reference"] == (26, 4) and shapes["collision"] == ()
    assert infos_c["agent_0"]["goal"].flags.writeable  # torch.as_tensor warns on read-only arrays
    rng = np.random.default_rng(0)
    for step in range(31):
        assert len(infos_c) == 4
        for agent, info in infos_c.items():
            assert set(info) == keys, (step, agent)
            for key, value in info.items():
                assert isinstance(value, (np.ndarray, np.generic, bool, int, float)), (key, type(value))
                assert np.shape(value) == shapes[key], (step, agent, key)
                assert np.asarray(value).dtype != object
        for agent in obs_c:
            np.testing.assert_array_equal(obs_c[agent], obs_f[agent])
        if not compact.agents:
            break
        actions = {a: rng.uniform(-5, 5, 2) for a in compact.agents}
        obs_c, rew_c, _, _, infos_c = compact.step(actions)
        obs_f, rew_f, _, _, infos_f = full.step(actions)
        assert rew_c == rew_f
    assert step == 30 and not compact.agents and "episode" in infos_f["agent_0"]
    assert compact.episode_summary() == full.episode_summary()


def test_compact_infos_combine_with_a_scenario_file(tmp_path):
    path = tmp_path / "pair.json"
    path.write_text('{"agents": [{"start": [-2, 0], "goal": [2, 0]}, {"start": [2, 0], "goal": [-2, 0]}]}')
    env = vo_env.parallel_env(scenario_file=str(path), compact_infos=True)
    _, infos = env.reset(seed=0)
    assert env.compact_infos and "neighbors" not in infos["agent_0"] and "state" in infos["agent_1"]
