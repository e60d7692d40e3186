"""The VO-MPC and deterministic MPC as policies: safety, fallbacks, agreement of solver paths."""

from __future__ import annotations

import numpy as np
import pytest

import vo_env
from baselines.lab.evaluation import run_episode
from baselines.lab.registry import make_policy
from baselines.qp.mpc_qp import QPSolution
from vo_env.scenarios import circle


class NoPeeking:
    """An env proxy whose true state is off limits: planners must use infos only."""

    def __init__(self, env):
        self._env = env

    def __getattr__(self, name):
        if name == "world":
            raise AssertionError("a planner read the true state (env.world)")
        return getattr(self._env, name)


def _swap(speed: float, **kw):
    return vo_env.parallel_env(circle(2, speed=speed, circle_radius=3.0), **kw)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_head_on_swap_at_speed_never_collides(seed):
    # each agent's reference speed is 2.4 m/s: closing at 4.8 m/s, noise as in the paper
    env = _swap(2.4, noise_scale=1.0)
    row = run_episode(env, make_policy("vo-mpc"), seed)
    assert row["success"], row["min_distance"]
    assert row["goal_reached"]
    assert row["fallbacks"] == 0


def test_goal_tracker_collides_on_the_same_swap():
    row = run_episode(_swap(2.4, noise_scale=1.0), make_policy("goal"), 0)
    assert not row["success"]  # so the test above is meaningful


def test_crossing_obstacle_is_avoided():
    sc = vo_env.Scenario("dodge", np.array([[-3.0, 0.0]]), np.array([[3.0, 0.0]]), np.array([0.1]),
                         obstacle_starts=np.array([[0.0, -3.0]]), obstacle_velocities=np.array([[0.0, 1.2]]),
                         obstacle_radii=np.array([0.2]), reference_duration=5.0)  # fmt: skip
    assert not run_episode(vo_env.parallel_env(sc, noise_scale=1.0), make_policy("goal"), 0)["success"]
    row = run_episode(vo_env.parallel_env(sc, noise_scale=1.0), make_policy("vo-mpc"), 0)
    assert row["success"] and row["goal_reached"]


def test_planners_never_read_the_true_state():
    for name in ("vo-mpc", "vo-mpc-paper", "det-mpc"):
        env = NoPeeking(vo_env.parallel_env("paper1", max_steps=15))
        obs, infos = env.reset(seed=0)
        policy = make_policy(name)
        policy.reset(env, seed=0)
        for _ in range(15):
            actions = policy.act(obs, infos)
            assert set(actions) == set(env.agents)
            assert all(np.all(np.isfinite(u)) and np.all(np.abs(u) <= 5.0) for u in actions.values())
            obs, _, _, _, infos = env.step(actions)
            if not env.agents:
                break


def test_injected_solver_failure_gives_fallback_and_finite_actions():
    env = vo_env.parallel_env("paper1")
    obs, infos = env.reset(seed=0)
    policy = make_policy("vo-mpc")
    policy.reset(env, seed=0)
    actions = policy.act(obs, infos)  # one good step: a previous plan exists
    obs, _, _, _, infos = env.step(actions)
    N = policy.horizon

    def failing(batch):
        zeros_u, zeros_x = np.zeros((N, 2)), np.zeros((N + 1, 4))
        fail = QPSolution(zeros_u, zeros_x, np.zeros(1), "iteration_limit", False, 0.0, None)
        return [fail for _ in batch]

    policy._solver.solve_batch = failing
    for _ in range(3):
        actions = policy.act(obs, infos)
        assert all(policy.last_info[a]["fallback"] for a in actions)
        assert all(np.all(np.isfinite(u)) for u in actions.values())
        obs, _, _, _, infos = env.step(actions)


def test_dense_and_cvxpy_paths_plan_the_same_actions():
    env_a = vo_env.parallel_env("paper1", noise_scale=1.0)
    env_b = vo_env.parallel_env("paper1", noise_scale=1.0)
    pa, pb = make_policy("vo-mpc", solver="dense"), make_policy("vo-mpc", solver="cvxpy")
    oa, ia = env_a.reset(seed=3)
    ob, ib = env_b.reset(seed=3)
    pa.reset(env_a, 3)
    pb.reset(env_b, 3)
    for _ in range(60):  # past the first encounters, so that VO rows are active
        ua, ub = pa.act(oa, ia), pb.act(ob, ib)
        for a in ua:
            np.testing.assert_allclose(ua[a], ub[a], atol=2e-3)
        # step both worlds with the same (dense) actions so they stay identical
        oa, _, _, _, ia = env_a.step(ua)
        ob, _, _, _, ib = env_b.step(ua)


def test_slack_urgency_changes_only_softened_steps():
    """Row weights leave a feasible problem's solution alone; they act once slack is needed."""
    env = vo_env.parallel_env("paper4", noise_scale=4.0)
    weighted, plain = make_policy("vo-mpc", slack_urgency=0.3), make_policy("vo-mpc", slack_urgency=0.0)
    obs, infos = env.reset(seed=5)
    weighted.reset(env, 5)
    plain.reset(env, 5)
    hard_steps = 0
    for _ in range(200):
        uw, up = weighted.act(obs, infos), plain.act(obs, infos)
        slack_w = [t["slack"] for t in weighted.last_info.values()]
        slack_p = [t["slack"] for t in plain.last_info.values()]
        if max(slack_w + slack_p) > 0:
            # the first softened step: violations are reported in m/s, finite, and both exist
            assert all(np.isfinite(slack_w)) and min(slack_w) >= 0
            break
        hard_steps += 1
        for a in uw:
            np.testing.assert_allclose(uw[a], up[a], atol=1e-6)
        obs, _, _, _, infos = env.step(uw)
    else:
        pytest.fail("no softened step in 200 steps at noise 4")
    assert hard_steps > 10  # the comparison covered real encounters, not just the start


def test_take_over_changes_nothing_until_a_plan_is_softened():
    """With nobody softened the option is inert (same actions); after the first softened step it
    records exactly the softened agents and changes the plans of their neighbours."""
    env = vo_env.parallel_env("paper4", noise_scale=4.0)
    on, off = make_policy("vo-mpc", take_over_softened=True), make_policy("vo-mpc")
    assert on.settings()["take_over_softened"] is True and off.settings()["take_over_softened"] is False
    obs, infos = env.reset(seed=5)
    on.reset(env, 5)
    off.reset(env, 5)
    softened_at = None
    for step in range(200):
        u_on, u_off = on.act(obs, infos), off.act(obs, infos)
        if softened_at is None:
            for a in u_on:  # inert so far: nobody was softened on an earlier step
                np.testing.assert_array_equal(u_on[a], u_off[a])
            flagged = {a for a, t in on.last_info.items() if t["fallback"] or t["slack"] > 1e-6}
            assert {a for a in u_on if on.neighbors.softened[env.agent_name_mapping[a]]} == flagged
            if flagged:
                softened_at = step
        elif any(not np.array_equal(u_on[a], u_off[a]) for a in u_on):
            break  # a neighbour of a softened agent took the full correction
        obs, _, _, _, infos = env.step(u_on)
    else:
        pytest.fail(f"no difference within 200 steps (first softened step {softened_at})")
    assert softened_at is not None and softened_at > 10
    with pytest.raises(ValueError, match="take_over_softened"):
        make_policy("vo-mpc", take_over_softened=1)


def test_paper_mode_and_det_mpc_run_and_report_slack():
    for name in ("vo-mpc-paper", "det-mpc"):
        row = run_episode(vo_env.parallel_env("paper1", max_steps=120), make_policy(name), 0)
        assert row["agent_steps"] > 0 and np.isfinite(row["max_slack"])


def test_neighbour_ranking_and_passive_risk_defaults(monkeypatch):
    """The VO-MPC ranks neighbours with a 0.5 s look-ahead from the hosts' measured velocities and
    uses 0.003 toward passive neighbours (both recorded in settings); the paper-literal variant
    and the deterministic MPC keep the K nearest and record that."""
    import baselines.vo.neighbors as neighbors

    settings = make_policy("vo-mpc").settings()
    assert settings["neighbor_lookahead"] == 0.5 and settings["passive_position_delta"] == 0.003
    for name in ("vo-mpc-paper", "det-mpc"):
        other = make_policy(name).settings()
        assert other["neighbor_lookahead"] == 0.0 and other.get("passive_position_delta") is None
    seen = []
    real = neighbors.gather_neighbors
    monkeypatch.setattr(neighbors, "gather_neighbors", lambda *a: seen.append(a) or real(*a))
    env = vo_env.parallel_env("paper1", noise_scale=1.0)
    obs, infos = env.reset(seed=0)
    policy = make_policy("vo-mpc")
    policy.reset(env, seed=0)
    policy.act(obs, infos)
    host_vel, lookahead = seen[0][-2:]
    assert lookahead == 0.5
    np.testing.assert_array_equal(host_vel, [infos[a]["state"][2:] for a in obs])


@pytest.mark.parametrize(
    "options, message",
    [
        ({"delta": 0.0}, "delta"),
        ({"mode": "both"}, "mode"),
        ({"kappa_cov": "host"}, "kappa_cov"),
        ({"horizon": 0}, "horizon"),
        ({"time_horizon": -1.0}, "time_horizon"),
        ({"responsibility": 0.0}, "responsibility"),
        ({"solver": "gurobi"}, "solver"),
        ({"slack_urgency": -0.1}, "slack_urgency"),
        ({"head_on_band": -1.0}, "head_on_band"),
        ({"position_delta": 1.5}, "position_delta"),
        ({"passive_position_delta": 0.0}, "passive_position_delta"),
        ({"neighbor_lookahead": -0.5}, "neighbor_lookahead"),
        ({"neighbor_lookahead": float("inf")}, "neighbor_lookahead"),
        ({"neighbor_lookahead": True}, "neighbor_lookahead"),
        ({"passive_accel_psd": -1.0}, "passive_accel_psd"),
    ],
)
def test_bad_options_are_rejected(options, message):
    with pytest.raises(ValueError, match=message):
        make_policy("vo-mpc", **options)


def test_det_mpc_keeps_its_hyperplane_on_a_head_on_swap():
    # regression: per-step hyperplanes from the predictions flipped mid-horizon (head-on), the QP
    # became infeasible and the agents collided even without noise
    row = run_episode(_swap(0.6, noise_scale=0.0), make_policy("det-mpc"), 0)
    assert row["min_distance"] >= 0.2 - 1e-4  # the buggy version reached 0.046 m
    row = run_episode(_swap(0.6, noise_scale=1.0), make_policy("det-mpc"), 0)
    assert row["success"]


def test_the_sight_limit_keeps_a_late_agent_from_outrunning_its_sensor():
    """A lone agent 40 m from its goal behind a reference at 8 m/s: the plain VO-MPC sprints far
    beyond what it could stop from within its 2 m sensing radius; with ``sight_limit`` its speed
    stays at the cap sqrt(2 * 0.5 a_max * (2 - 2 r)) = 3.0 m/s (noise off, r = 0.1 m)."""
    sc = vo_env.Scenario("late", np.array([[0.0, 0.0]]), np.array([[40.0, 0.0]]), np.array([0.1]),
                         reference_duration=5.0, max_steps=60)  # fmt: skip
    cap = np.sqrt(2 * 0.5 * 5.0 * (2.0 - 0.2))
    speeds = {}
    for sight in (False, True):
        env = vo_env.parallel_env(sc, noise_scale=0.0, record=True)
        run_episode(env, make_policy("vo-mpc", sight_limit=sight), 0)
        speeds[sight] = np.abs(env.episode_log.arrays()["velocities"][..., 0]).max()
    assert speeds[False] > 1.5 * cap
    assert speeds[True] == pytest.approx(cap, abs=0.05)
