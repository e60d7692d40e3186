"""The batched env: B = 1 is the PettingZoo env bit for bit; worlds, padding, auto-reset, errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import vo_env
from vo_env.batched import BatchedEnv
from vo_env.metrics import EpisodeStats, batched_contacts
from vo_env.sensing import nearest_neighbors, nearest_neighbors_batched


@pytest.mark.parametrize(
    ("scenario", "options", "steps"),
    [
        ("paper4", {}, 310),  # to the step limit (truncation)
        ("movers", {"n_agents": 6}, 310),
        ("stress", {"n_agents": 9}, 400),  # agents finish at different steps (termination)
        ("circle", {"n_agents": 70}, 60),  # > 64 entities: the KD-tree paths
    ],
)
def test_one_world_is_the_parallel_env_bit_for_bit(scenario, options, steps):
    env = vo_env.parallel_env(scenario, max_neighbors=4, **options)
    batch = vo_env.batched_env(scenario, 1, **options)
    obs, _ = env.reset(seed=3)
    bobs, info = batch.reset(seed=3)
    n = env.scenario.n_agents
    assert batch.max_agents == n and info["present"].all()
    for a, o in obs.items():
        assert np.array_equal(o, bobs[0, env.agent_name_mapping[a]])
    rng = np.random.default_rng(3)
    ended = False
    for _ in range(steps):
        actions = rng.uniform(-6.0, 6.0, (n, 2))  # beyond the box: both clip
        live = list(env.agents)
        obs, rewards, term, trunc, _ = env.step({a: actions[env.agent_name_mapping[a]] for a in live})
        bobs, brew, bterm, btrunc, info = batch.step(actions[None])
        final = info["final_observation"][0]
        for a in live:
            i = env.agent_name_mapping[a]
            assert np.array_equal(obs[a], final[i])
            assert (rewards[a], term[a], trunc[a]) == (brew[0, i], bterm[0, i], btrunc[0, i])
            assert info["acted"][0, i]
        assert not info["acted"][
            0, [env.agent_name_mapping[a] for a in env.possible_agents[:n] if a not in live]
        ].any()
        if not env.agents:
            assert info["world_done"][0]
            ended = True
            break
        assert np.array_equal(env.world.x, batch.world.x[0])
        assert [env.agent_name_mapping[a] for a in env.agents] == np.flatnonzero(info["live"][0]).tolist()
    assert ended or steps < 300


def test_worlds_of_different_sizes_pad_and_reset_on_their_own():
    batch = BatchedEnv(
        "circle", 3, world_options=[{"n_agents": 2}, {"n_agents": 5}, {"n_agents": 3}], max_steps=4
    )
    obs, info = batch.reset(seed=0)
    assert obs.shape == (3, 5, 11 + 6 * 4)
    assert batch.world_capacity().tolist() == [2, 5, 3]
    assert info["present"].sum(axis=1).tolist() == [2, 5, 3]
    assert not obs[0, 2:].any() and obs[0, :2].any()  # padding slots are all zero
    start = batch.world.x.copy()
    for step in range(1, 5):
        obs, rewards, term, trunc, info = batch.step(np.ones((3, 5, 2)))
        assert not rewards[~info["acted"]].any()
        if step < 4:
            assert not info["world_done"].any()
    # the step limit truncates every agent; every world restarts at its starts, at rest
    assert info["world_done"].all() and trunc[info["final_present"]].all() and not term.any()
    assert np.array_equal(batch.world.x, start) and not batch.world.time_step.any()
    assert info["live"].sum(axis=1).tolist() == [2, 5, 3]
    assert not np.array_equal(info["final_observation"], obs)


def test_a_finished_agent_stops_acting_while_its_world_goes_on():
    batch = BatchedEnv("circle", 2, n_agents=4, noise_scale=0.0)
    batch.reset(seed=0)
    batch.world.x[1, 2, :2] = batch.goals[1, 2]  # world 1, agent 2 on its goal (a swap: agent 0's
    batch.world.x[1, 0, :2] += [0.0, 2.0]  # start, so agent 0 moves off it)
    _, rewards, term, _, info = batch.step(np.zeros((2, 4, 2)))
    assert term[1, 2] and term.sum() == 1 and rewards[1, 2] >= batch.reward.goal
    assert not info["live"][1, 2] and not info["world_done"].any()
    _, rewards, term, _, info = batch.step(np.where(info["live"][..., None], np.zeros((2, 4, 2)), np.nan))
    assert not info["acted"][1, 2] and rewards[1, 2] == 0.0 and not term[1, 2]  # its NaN is ignored


def test_stress_world_j_first_plays_the_scene_of_seed_plus_j():
    batch = BatchedEnv("stress", 3, difficulty=0.3)
    batch.reset(seed=40)
    for j in range(3):
        env = vo_env.parallel_env("stress", difficulty=0.3)
        env.reset(seed=40 + j)
        n = env.scenario.n_agents
        assert batch.n_agents[j] == n
        np.testing.assert_array_equal(batch.goals[j, :n], env.scenario.goals)
        np.testing.assert_array_equal(batch.world.x[j, :n, :2], env.scenario.starts)


def test_same_seed_same_batch_over_many_noisy_steps():
    def run(seed: int) -> list[np.ndarray]:
        batch = BatchedEnv("movers", 4, n_agents=5, noise_scale=2.0, max_steps=60)
        out = [batch.reset(seed=seed)[0]]
        rng = np.random.default_rng(0)
        for _ in range(150):  # through two auto-resets of every world
            out.append(batch.step(rng.uniform(-2, 2, (4, 5, 2)))[0])
        return out

    a, b, c = run(11), run(11), run(12)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[50], c[50])


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda b: b.step(np.zeros((2, 3, 3))), r"shape \(2, 3, 2\)"),
        (lambda b: b.step(np.zeros((2, 3, 2), dtype=bool)), "real numbers"),
        (
            lambda b: b.step(np.where(np.arange(3)[None, :, None] == 1, np.nan, np.zeros((2, 3, 2)))),
            "world 0 agent_1",
        ),
    ],
)
def test_bad_actions_are_named(call, message):
    batch = BatchedEnv("circle", 2, n_agents=3)
    batch.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        call(batch)


def test_bad_construction_is_named():
    with pytest.raises(RuntimeError, match="reset"):
        BatchedEnv("circle", 1, n_agents=2).step(np.zeros((1, 2, 2)))
    with pytest.raises(ValueError, match="num_worlds"):
        BatchedEnv("circle", 0)
    with pytest.raises(ValueError, match="world_options must be a list of 2"):
        BatchedEnv("circle", 2, world_options=[{}])
    with pytest.raises(ValueError, match="render_mode"):
        BatchedEnv("circle", 2, render_mode="rgb_array")
    with pytest.raises(ValueError, match="noise_scale"):
        BatchedEnv("circle", 2, noise_scale=-1.0)
    with pytest.raises(ValueError, match="set_world_options"):
        BatchedEnv("circle", 1, n_agents=2).reset(seed=0, options={"n_agents": 3})
    with pytest.raises(ValueError, match="unknown scenario"):
        BatchedEnv("circle", 2, world_options=[{}, {"scenario": "nowhere"}])


@st.composite
def scenes(draw):
    b = draw(st.integers(1, 3))
    n = draw(st.integers(1, 7))
    m = draw(st.integers(0, 4))
    e = n + m
    pos = np.array(draw(st.lists(st.floats(-1.5, 1.5), min_size=2 * b * e, max_size=2 * b * e))).reshape(
        b, e, 2
    )
    radii = np.array(draw(st.lists(st.floats(0.05, 0.4), min_size=b * e, max_size=b * e))).reshape(b, e)
    present = np.array(draw(st.lists(st.booleans(), min_size=b * e, max_size=b * e))).reshape(b, e)
    return pos, radii, present, n


@settings(max_examples=150, deadline=None)
@given(scenes())
def test_batched_contacts_and_neighbours_agree_with_one_world_code(scene):
    pos, radii, present, n = scene
    collided, nearest = batched_contacts(pos, radii, present, n)
    index, dist = nearest_neighbors_batched(pos, n, 3, 1.5, present)
    kd_index, kd_dist = nearest_neighbors_batched(pos, n, 3, 1.5, present, method="kdtree")
    assert np.array_equal(index, kd_index) and np.allclose(dist, kd_dist)
    for w in range(len(pos)):
        slots = np.flatnonzero(present[w])
        n_w = int((slots < n).sum())
        agents = slots[:n_w]
        stats = EpisodeStats(n_w, radii[w, slots], 0.05, 0.1)
        want, want_near = stats.update(pos[w, slots], np.zeros((n_w, 2)))
        assert np.array_equal(collided[w, agents], want)
        np.testing.assert_array_equal(nearest[w, agents], want_near)
        assert not collided[w, ~present[w, :n]].any()
        i, d = nearest_neighbors(pos[w, slots], n_w, 3, 1.5)
        np.testing.assert_array_equal(index[w, agents], np.where(i >= 0, slots[np.maximum(i, 0)], -1))
        np.testing.assert_array_equal(dist[w, agents], d)


def test_new_world_options_apply_from_each_world_s_next_scene():
    batch = BatchedEnv("stress", 2, world_options=[{"n_agents": 3, "difficulty": 1.0}] * 2, max_steps=3)
    batch.reset(seed=1)
    batch.set_world_options([{"n_agents": 3, "difficulty": 0.0}, {"n_agents": 2, "difficulty": 0.0}])
    assert all("m" in sc.name for sc in batch.scenarios)  # the running scenes are untouched
    for _ in range(3):  # the step limit ends both worlds; their next scenes use the new options
        _, _, _, _, info = batch.step(np.zeros((2, 3, 2)))
    assert info["world_done"].all() and batch.n_agents.tolist() == [3, 2]
    assert all(sc.n_obstacles == 0 for sc in batch.scenarios)  # difficulty 0: no movers, no statics
    with pytest.raises(ValueError, match="needs 5 agent"):
        batch.set_world_options([{"n_agents": 5}, {"n_agents": 2}])
    with pytest.raises(ValueError, match="dt"):
        batch.set_world_options([{"n_agents": 3, "dt": 0.1}, {"n_agents": 2}])
