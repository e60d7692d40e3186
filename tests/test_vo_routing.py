"""Routes around static discs (baselines.vo.routing) and the VO-MPC's ``route`` option."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import vo_env
from baselines.lab.episodes import run_episode
from baselines.vo.routing import StaticRouter, route_window, segments_clear, shortest_route
from baselines.vo_mpc import VOMPC


def path_length(path: np.ndarray) -> float:
    return float(np.hypot(*np.diff(path, axis=0).T).sum())


def test_clear_segment_is_the_route():
    path = shortest_route(np.zeros(2), np.array([4.0, 0.0]), np.array([[2.0, 1.5]]), np.array([1.0]))
    np.testing.assert_array_equal(path, [[0.0, 0.0], [4.0, 0.0]])


def test_one_disc_on_the_line_gives_the_tangent_arc_tangent_length():
    # start and goal 4 m apart, a disc of radius 1 m centred between them: the shortest way is
    # tangent (sqrt(2^2 - 1) each side) plus the arc between the tangent points (pi - 2 acos(1/2))
    start, goal = np.array([-2.0, 0.0]), np.array([2.0, 0.0])
    path = shortest_route(start, goal, np.zeros((1, 2)), np.ones(1), samples=16)
    exact = 2 * math.sqrt(3.0) + (math.pi - 2 * math.acos(0.5))
    assert exact <= path_length(path) <= exact * (1 / math.cos(math.pi / 16))
    assert segments_clear(path[:-1], path[1:], np.zeros((1, 2)), np.ones(1)).all()
    np.testing.assert_array_equal(path[0], start)
    np.testing.assert_array_equal(path[-1], goal)


def test_walled_goal_has_no_route():
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    ring = 2.0 * np.stack([np.cos(angles), np.sin(angles)], axis=1)  # 12 discs of 0.8 m on a 2 m ring
    assert shortest_route(np.array([5.0, 0.0]), np.zeros(2), ring, np.full(12, 0.8)) is None


def test_start_inside_a_disc_still_leaves_it():
    # the host stands at 0.5 m from a disc inflated to 0.8 m, the goal behind the disc
    path = shortest_route(np.array([-0.5, 0.0]), np.array([3.0, 0.0]), np.zeros((1, 2)), np.array([0.8]))
    assert path is not None and len(path) > 2
    # every segment after the first keeps the full radius; the first leaves the disc outward
    assert segments_clear(path[1:-1], path[2:], np.zeros((1, 2)), np.array([0.8])).all()
    assert np.hypot(*path[1]) > 0.8


@settings(max_examples=150, deadline=None)
@given(
    centres=st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=1, max_size=5),
    radii=st.lists(st.floats(0.1, 1.0), min_size=5, max_size=5),
    start=st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
    goal=st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
)
def test_routes_keep_outside_every_disc(centres, radii, start, goal):
    c = np.array(centres)
    r = np.array(radii[: len(c)])
    s, g = np.array(start), np.array(goal)
    if (np.hypot(*(c - s).T) <= r).any() or (np.hypot(*(c - g).T) <= r).any():
        return  # endpoints inside a disc: covered by test_start_inside_a_disc_still_leaves_it
    path = shortest_route(s, g, c, r)
    if path is None:
        return
    np.testing.assert_array_equal(path[0], s)
    np.testing.assert_array_equal(path[-1], g)
    assert segments_clear(path[:-1], path[1:], c, r).all()
    assert path_length(path) >= float(np.hypot(*(g - s))) - 1e-9


def test_route_window_walks_the_path_at_the_speed_and_stops_at_the_end():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    w = route_window(path, speed=2.0, horizon=25, dt=0.05)  # 0.1 m per step, 2 m of path
    assert w.shape == (26, 4)
    np.testing.assert_allclose(w[5, :2], [0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(w[15, :2], [1.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(w[15, 2:], [0.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(w[20:, :2], np.tile([1.0, 1.0], (6, 1)), atol=1e-12)
    np.testing.assert_array_equal(w[20:, 2:], 0.0)


def test_router_takes_confidently_slow_obstacles_only():
    router = StaticRouter()
    router.reset(2)  # entity ids 0-1 are agents, 2- obstacles
    ids = np.array([[1, 2, 3, 4, -1]])
    valid = np.array([[True, True, True, True, False]])
    states = np.zeros((1, 5, 4))
    states[0, :4, :2] = [[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]]
    states[0, 2, 2] = 0.5  # obstacle 3 moves at 0.5 m/s
    vel_cov = np.tile(np.eye(2) * 0.01**2, (1, 5, 1, 1))
    vel_cov[0, 3] = np.eye(2) * 0.3**2  # obstacle 4: slow estimate, but unsure (sigma 0.3 m/s)
    radii = np.full((1, 5), 0.2)
    router.observe(np.array([0]), ids, valid, states, vel_cov, radii)
    assert router.discs[0] == {2: (2.0, 0.0, 0.2)}  # agent 1 (at rest) is the VO rows' business
    assert router.discs[1] == {}
    states[0, 1, 2] = 0.5  # obstacle 2 starts moving: dropped
    router.observe(np.array([0]), ids, valid, states, vel_cov, radii)
    assert router.discs[0] == {}


def straight_window(start, goal, speed, horizon=25, dt=0.05):
    return route_window(np.array([start, goal], dtype=float), speed, horizon, dt)


def two_hosts_and_a_disc(router: StaticRouter, x0: np.ndarray):
    """Host 0's straight way runs through a disc (r = 0.4 m, at rest, sure of it) at the origin;
    host 1's passes 3 m from it. Returns (hosts, goals, radius, reference windows)."""
    router.reset(2)
    hosts = np.array([0, 1])
    goals, radius = np.array([[2.0, 0.0], [2.0, 3.0]]), np.array([0.2, 0.2])
    ref = np.stack([straight_window(x0[0, :2], goals[0], 1.0), straight_window(x0[1, :2], goals[1], 1.0)])
    ids, valid = np.full((2, 1), 2), np.ones((2, 1), dtype=bool)
    vel_cov = np.tile(np.eye(2) * 1e-4, (2, 1, 1, 1))
    router.observe(hosts, ids, valid, np.zeros((2, 1, 4)), vel_cov, np.full((2, 1), 0.4))
    return hosts, goals, radius, ref


def test_router_reroutes_only_a_blocked_host():
    router = StaticRouter(stall_time=0.0)
    x0 = np.array([[-2.0, 0.0, 0.0, 0.0], [-2.0, 3.0, 0.0, 0.0]])
    hosts, goals, radius, ref = two_hosts_and_a_disc(router, x0)
    out = router.windows(hosts, x0, radius, goals, ref, 0.05)
    assert router.routed.tolist() == [True, False]
    np.testing.assert_array_equal(out[1], ref[1])
    steps = np.hypot(*np.diff(out[0, :, :2], axis=0).T)
    np.testing.assert_allclose(steps, 0.05, atol=1e-12)  # 1 m/s along the route, 25 steps of 0.05 s
    assert np.abs(out[0, 1:, 1]).max() > 0.1  # it bends away from the line through the disc
    path = router._cache[0][1]
    assert segments_clear(path[:-1], path[1:], np.zeros((1, 2)), np.array([0.4 + 0.2 + 0.25])).all()


def test_router_waits_for_a_stall_then_keeps_the_route():
    router = StaticRouter(stall_time=1.0, stall_speed=0.1)
    x0 = np.array([[-2.0, 0.0, 0.0, 0.0], [-2.0, 3.0, 0.0, 0.0]])
    hosts, goals, radius, ref = two_hosts_and_a_disc(router, x0)
    for _ in range(60):  # blocked, but 0.01 m closer every step (0.2 m/s): the rows may find a way
        x0[:, 0] += 0.01
        router.windows(hosts, x0, radius, goals, ref, 0.05)
        assert not router.routed.any()
    routed_at = []
    for step in range(1, 41):  # 0.004 m per step (0.08 m/s): routed when the next 1 s window closes
        x0[:, 0] += 0.004
        router.windows(hosts, x0, radius, goals, ref, 0.05)
        assert router.routed.tolist()[1] is False
        routed_at += [step] if router.routed[0] else []
    assert routed_at == list(range(20, 41))  # the window that began at step 60 ends at step 80; kept since
    x0[:, 0] += 0.05
    router.windows(hosts, x0, radius, goals, ref, 0.05)  # moving again along its route: kept
    assert router.routed.tolist() == [True, False]


def test_shield_refuses_route():
    from baselines.shield import VOShield

    with pytest.raises(ValueError, match="route=True is the VO-MPC's"):
        VOShield(route=True)


# one agent whose straight way runs into a wall of three touching discs, open at both ends: the
# planner alone stops at the wall (the VO rows forbid the way ahead, the tracking cost any other)
WALL = vo_env.Scenario(
    "wall", starts=[[-2.0, 0.0]], goals=[[2.0, 0.0]], radii=[0.2], reference_duration=4.0, max_steps=300,
    obstacle_starts=[[0.0, -0.8], [0.0, 0.0], [0.0, 0.8]], obstacle_velocities=np.zeros((3, 2)),
    obstacle_radii=[0.4, 0.4, 0.4],
)  # fmt: skip


@pytest.mark.parametrize("seed", [0, 1])
def test_vo_mpc_stuck_at_a_wall_gets_home_with_a_route(seed):
    env = vo_env.parallel_env(WALL, noise_scale=1.0)
    plain = run_episode(env, VOMPC(route=False), seed)
    routed = run_episode(env, VOMPC(), seed)  # routes are the VO-MPC's default
    assert plain["agents_at_goal"] == 0 and plain["steps"] == 300  # stopped at the wall to the step limit
    assert routed["agents_at_goal"] == 1 and routed["collisions"] == 0


def test_route_leaves_scenes_without_static_discs_alone():
    env = vo_env.parallel_env("paper4", noise_scale=1.0)
    actions = []
    for policy in (VOMPC(route=False), VOMPC()):
        obs, infos = env.reset(seed=3)
        policy.reset(env, seed=3)
        run = []
        while env.agents:
            act = policy.act(obs, infos)
            run.append(np.array([act[a] for a in sorted(act)]))
            obs, _, _, _, infos = env.step(act)
            obs = {a: obs[a] for a in env.agents}
            infos = {a: infos[a] for a in env.agents}
        actions.append(np.concatenate(run))
    np.testing.assert_array_equal(actions[0], actions[1])


def test_route_is_recorded_only_when_on():
    """Off, the record is the one of the planner before routes (so its stored cells keep their keys)."""
    assert "route" not in VOMPC(route=False).settings()
    assert VOMPC().settings()["route"] is True


def test_stress_scene_where_an_agent_stalls_at_the_static_discs():
    # tuning seed 102 (4 agents crossing, 2 movers, 4 static discs): without a route one agent
    # stops at the discs for good (also with a 3x longer step limit); with it every agent is home
    env = vo_env.parallel_env("stress", noise_scale=1.0)
    plain = run_episode(env, VOMPC(route=False), 102)
    routed = run_episode(env, VOMPC(), 102)
    assert plain["n_agents"] == 4 and plain["agents_at_goal"] == 3
    assert routed["agents_at_goal"] == 4 and routed["collisions"] == 0


def test_shortfall_tells_a_deadlock_from_slow_progress(tmp_path, capsys):
    from baselines.lab.commands import shortfall as module

    out = tmp_path / "shortfall.jsonl"
    args = ["--option", "route=false", "--seeds", "102", "103", "--out", str(out)]
    assert module.main(args) == 0
    (row,) = [json.loads(line) for line in out.read_text().splitlines()]
    # without routes, the agent that stalls at the discs of seed 102 is still 6 m out with a 3x
    # longer step limit
    assert row["n"] == 4 and row["home"] == 3 and row["home_longer"] == 3
    assert row["not_home_distance"][0] > 5.0
    assert "of the 1 others, 0 get every agent home" in capsys.readouterr().out
    assert module.main(args) == 0  # resumes: nothing to do
    assert len(out.read_text().splitlines()) == 1
