"""The ORCA baseline (pyrvo / RVO2): avoidance, obstacles, action contract, honesty, robustness."""

from __future__ import annotations

import numpy as np
import pyrvo
import pytest

import vo_env
from baselines.goal import GoalTracking
from baselines.lab.evaluation import run_episode
from baselines.lab.registry import make_policy
from baselines.orca import ORCAPolicy, orca_u
from vo_env import Scenario

R = 0.1


def _head_on() -> Scenario:
    return Scenario("head-on", starts=[[-2.0, 0.0], [2.0, 0.0]], goals=[[2.0, 0.0], [-2.0, 0.0]],
                    radii=[R, R], reference_duration=4.0)  # fmt: skip


def _crossing_obstacle() -> Scenario:
    # the obstacle (radius 0.2, 1 m/s upward) reaches the origin when the agent's reference does
    return Scenario("crossing-obstacle", starts=[[-2.0, 0.0]], goals=[[2.0, 0.0]], radii=[R],
                    reference_duration=4.0, obstacle_starts=[[0.0, -2.0]], obstacle_velocities=[[0.0, 1.0]],
                    obstacle_radii=[0.2])  # fmt: skip


def test_head_on_swap_is_collision_free_and_reaches_goals_while_goal_tracking_collides():
    env = vo_env.parallel_env(_head_on(), noise_scale=0.0)
    orca = run_episode(env, ORCAPolicy(), seed=0)
    assert orca["success"] and orca["goal_reached"]
    assert orca["min_distance"] >= 2 * R
    goal = run_episode(env, GoalTracking(), seed=0)
    assert not goal["success"] and goal["min_distance"] < 2 * R  # the test scenario is meaningful


def test_crossing_obstacle_is_avoided():
    env = vo_env.parallel_env(_crossing_obstacle(), noise_scale=0.0)
    orca = run_episode(env, ORCAPolicy(), seed=0)
    assert orca["success"] and orca["goal_reached"]
    assert orca["min_distance"] >= R + 0.2
    assert not run_episode(env, GoalTracking(), seed=0)["success"]


def test_symmetric_circle_swap_does_not_deadlock():
    env = vo_env.parallel_env("circle", n_agents=8, noise_scale=0.0, max_steps=220)
    row = run_episode(env, ORCAPolicy(), seed=0)
    assert row["success"] and row["goal_reached"]
    # plain ORCA (no pass-on-the-right bias) jams in the middle of a perfectly symmetric swap
    assert not run_episode(env, ORCAPolicy(pref_rotation=0.0), seed=0)["goal_reached"]


class _HiddenWorld:
    """The env, except that reading ``world`` (the true state) raises."""

    def __init__(self, env) -> None:
        object.__setattr__(self, "_env", env)

    def __getattr__(self, name):
        if name == "world":
            raise AssertionError("the policy read env.world (the true state)")
        return getattr(self._env, name)


def test_actions_are_finite_clipped_and_complete_without_reading_the_true_state():
    env = vo_env.parallel_env("paper4", noise_scale=4.0, max_steps=40)
    hidden = _HiddenWorld(env)
    policy = ORCAPolicy(radius_margin=0.02)
    obs, infos = hidden.reset(seed=3)
    policy.reset(hidden, seed=3)
    clipped = False
    while hidden.agents:
        actions = policy.act(obs, infos)
        assert set(actions) == set(obs) == set(policy.last_info)
        for a, u in actions.items():
            assert u.shape == (2,) and np.all(np.isfinite(u))
            assert np.all(np.abs(u) <= env.accel_limit)
            clipped |= bool(np.any(np.abs(u) == env.accel_limit))
            tele = policy.last_info[a]
            assert tele["solve_ms"] >= 0 and not tele["fallback"]
        obs, _, _, _, infos = hidden.step(actions)
        obs = {a: obs[a] for a in hidden.agents}
    assert clipped  # start from rest toward a 1.2 m/s reference saturates the action box


def test_run_episode_on_the_hidden_world_env():
    row = run_episode(_HiddenWorld(vo_env.parallel_env("paper1", noise_scale=1.0, max_steps=30)),
                      make_policy("orca", radius_margin=0.05), seed=0)  # fmt: skip
    assert np.isfinite(row["solve_ms_median"]) and row["solve_ms_median"] >= 0 and row["fallbacks"] == 0


def _info(state, neighbors=(), radius=R, active=None, dt=0.05):
    nb = np.asarray(neighbors, dtype=float).reshape(-1, 4)
    state = np.asarray(state, dtype=float)
    ref = np.tile([2.0, 0.0, 1.0, 0.0], (26, 1))
    is_agent = np.ones(len(nb), dtype=bool)
    return {
        "state": state, "reference": ref, "radius": radius, "dt": dt,
        "neighbors": {"ids": np.arange(1, len(nb) + 1), "states": nb, "radii": np.full(len(nb), R),
                      "is_agent": is_agent, "active": is_agent if active is None else np.asarray(active)},
    }  # fmt: skip


def _act(policy, info):
    policy.accel_limit = 5.0
    return policy.act({"agent_0": None}, {"agent_0": info})["agent_0"]


@pytest.mark.parametrize(
    "state, neighbors, fallback",
    [
        ([0.0, 0.0, 1.0, 0.0], [[0.0, 0.0, 1.0, 0.0]], False),  # coincident, same velocity: 0/0 in RVO2
        ([0.0, 0.0, 1.0, 0.0], [[np.nan, 0.0, 0.0, 0.0]], False),  # a broken measurement is ignored
        ([np.nan, 0.0, 1.0, 0.0], [[0.5, 0.0, 0.0, 0.0]], True),
        ([0.0, 0.0, np.inf, 0.0], [[0.5, 0.0, 0.0, 0.0]], True),
    ],
)
def test_degenerate_inputs_never_give_nan(state, neighbors, fallback):
    policy = ORCAPolicy()
    u = _act(policy, _info(state, neighbors))
    tele = policy.last_info["agent_0"]
    assert u.shape == (2,) and np.all(np.isfinite(u)) and np.all(np.abs(u) <= 5.0)
    assert np.all(np.isfinite(tele["v_orca"])) and tele["fallback"] == fallback
    if fallback:  # brake against the measured velocity
        assert u[0] == -5.0


def test_decisions_do_not_depend_on_earlier_problems():
    """The reused RVO2 simulator keeps no state between decisions (slots are overwritten/parked)."""
    crowd = [[0.6, 0.1, -1.0, 0.0], [0.5, -0.4, 0.0, 1.0], [-0.5, 0.5, 0.2, -0.3], [1.0, 1.0, 0.0, 0.0]]
    lone = _info([0.0, 0.0, 1.0, 0.0], [[0.8, 0.05, -1.0, 0.0]])
    first = _act(ORCAPolicy(), lone)
    policy = ORCAPolicy()
    _act(policy, _info([0.0, 0.0, 1.0, 0.0], crowd))
    np.testing.assert_allclose(_act(policy, lone), first, atol=1e-6)
    free = _act(policy, _info([0.0, 0.0, 1.0, 0.0]))
    np.testing.assert_allclose(policy.last_info["agent_0"]["v_orca"], policy.last_info["agent_0"]["v_pref"],
                               atol=1e-5)  # fmt: skip
    assert np.all(np.isfinite(free))


def _rvo2_line(p, v_host, v_nb, radius_each, tau=2.0, dt=0.05):
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(dt)
    sim.add_agent((0.0, 0.0), 3.0, 10, tau, tau, radius_each, 5.0, tuple(v_host))
    sim.add_agent(tuple(p), 3.0, 0, tau, tau, radius_each, 5.0, tuple(v_nb))
    sim.do_step()
    if sim.get_agent_num_orca_lines(0) != 1:  # beyond neighbor_dist
        return None, None
    direction, point = sim.get_agent_orca_line(0, 0)
    return np.array(direction), np.array(point)


def test_orca_u_matches_rvo2_in_every_case():
    rng = np.random.default_rng(0)
    cases = set()
    for _ in range(300):
        p = rng.normal(size=2) * rng.choice([0.1, 0.5, 2.0])
        va, vb = rng.normal(size=2), rng.normal(size=2)
        _, point = _rvo2_line(p, va, vb, R)
        if point is None:
            continue
        u = orca_u(p[None], (va - vb)[None], np.array([2 * R]), 2.0, 0.05)[0]
        np.testing.assert_allclose(point, va + 0.5 * u, atol=1e-4 * (1 + np.abs(u).max()))
        w, rr = va - vb - p / 2.0, (2 * R) ** 2
        cutoff = w @ p < 0 and (w @ p) ** 2 > rr * (w @ w)
        cases.add("collision" if p @ p <= rr else "cutoff" if cutoff else "leg")
    assert cases == {"collision", "cutoff", "leg"}


@pytest.mark.parametrize("rho", [0.75, 1.0])
def test_obstacle_responsibility_moves_rvo2s_half_plane(rho):
    policy = ORCAPolicy(obstacle_responsibility=rho)
    # relative velocity inside the velocity obstacle, nearer its right leg than its bisector
    p, va, vb = np.array([1.0, 0.15]), np.array([1.0, 0.0]), np.array([-0.5, 0.0])
    shift, reduced = policy._responsibility_shift(p[None], (va - vb)[None], np.array([2 * R]), 0.05)
    assert reduced == 0
    u = orca_u(p[None], (va - vb)[None], np.array([2 * R]), 2.0, 0.05)[0]
    _, point = _rvo2_line(p, va, vb + shift[0], R)
    np.testing.assert_allclose(point, va + rho * u, atol=1e-5)
    # and an inactive neighbour makes the host deviate more than a cooperative one does
    nb = [[*p, *vb]]
    coop = _act(ORCAPolicy(obstacle_responsibility=rho), _info([0.0, 0.0, *va], nb, active=[True]))
    obst = _act(ORCAPolicy(obstacle_responsibility=rho), _info([0.0, 0.0, *va], nb, active=[False]))
    assert abs(obst[1]) > abs(coop[1])


def test_radius_margin_widens_the_pass():
    env = vo_env.parallel_env(_head_on(), noise_scale=0.0)
    plain = run_episode(env, ORCAPolicy(), seed=0)["min_distance"]
    wide = run_episode(env, ORCAPolicy(radius_margin=0.05), seed=0)["min_distance"]
    assert wide >= 2 * (R + 0.05) > plain


@pytest.mark.parametrize(
    "kwargs",
    [{"time_horizon": 0}, {"neighbor_dist": -1}, {"max_neighbors": -1}, {"max_neighbors": 2.5},
     {"max_speed": 0}, {"radius_margin": -0.1}, {"k_p": np.nan}, {"obstacle_responsibility": 0.2},
     {"pref_rotation": 2.0}],
)  # fmt: skip
def test_bad_options_are_rejected(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        ORCAPolicy(**kwargs)


def test_copies_get_their_own_simulator():
    import copy
    import pickle

    policy = ORCAPolicy()
    info = _info([0.0, 0.0, 1.0, 0.0], [[0.8, 0.05, -1.0, 0.0]])
    u = _act(policy, info)
    for clone in (copy.deepcopy(policy), pickle.loads(pickle.dumps(policy))):
        assert clone._sim is not policy._sim
        np.testing.assert_allclose(_act(clone, info), u, atol=1e-6)


def test_registry_builds_it():
    policy = make_policy("orca", radius_margin=0.03, max_speed=2.0)
    assert isinstance(policy, ORCAPolicy) and policy.name == "orca"
    assert policy.radius_margin == 0.03 and policy.max_speed == 2.0
