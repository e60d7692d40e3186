"""The VO safety shield: exactness, minimality, robustness, and both ways of using it."""

from __future__ import annotations

import pickle
from types import SimpleNamespace

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pettingzoo.test import parallel_api_test
from scipy.optimize import linprog

import vo_env
from baselines.estimation.kalman import cv_horizon, cv_process_noise, measurement_noise
from baselines.goal import GoalTracking
from baselines.lab.evaluation import run_episode
from baselines.lab.registry import make_policy
from baselines.policy import Policy
from baselines.shield import ShieldedPolicy, ShieldWrapper, VOShield, project_2d
from baselines.vo.geometry import choose_side, kappa, truncated_half_plane
from baselines.vo.settings import SHIELD_BRAKING_SHARE
from vo_env import Scenario
from vo_env.dynamics import DoubleIntegrator
from vo_env.noise import NoiseSpec

DT, A_MAX, R = 0.05, 5.0, 0.1


# ------------------------------------------------------------------------------ helpers
def fake_env(n: int, noise: NoiseSpec) -> SimpleNamespace:
    """The attributes ``VOShield.reset`` reads from an env, for hand-made scenes."""
    return SimpleNamespace(dt=DT, dynamics=DoubleIntegrator(DT), accel_limit=A_MAX, noise=noise,
                           scenario=SimpleNamespace(n_agents=n, n_obstacles=0),
                           agent_name_mapping={f"agent_{i}": i for i in range(n)})  # fmt: skip


def scene_infos(states, radii=None, rng=None, noise: NoiseSpec | None = None, sensing=3.0):
    """Env-like infos of agents at ``states`` (n, 4); every other agent within ``sensing`` is measured."""
    states = np.asarray(states, dtype=float)
    n = len(states)
    radii = np.full(n, R) if radii is None else np.asarray(radii, dtype=float)
    infos = {}
    for i in range(n):
        ids = [j for j in range(n) if j != i and np.linalg.norm(states[j, :2] - states[i, :2]) <= sensing]
        meas = states[ids].copy()
        if rng is not None and noise is not None and len(ids):
            meas += rng.multivariate_normal(np.zeros(4), noise.measurement_covariance(), size=len(ids))
        infos[f"agent_{i}"] = {
            "state": states[i].copy(), "radius": float(radii[i]),
            "neighbors": {"ids": np.array(ids, dtype=int), "states": meas.reshape(-1, 4),
                          "radii": radii[ids], "is_agent": np.ones(len(ids), bool),
                          "active": np.ones(len(ids), bool)},
        }  # fmt: skip
    return infos


def reference_row(shield: VOShield, noise: NoiseSpec, host, nb, u_prop, r_host=R, r_nb=R):
    """The shield's row for one host/neighbour pair on the first call, from the geometry alone.

    Noise-free measurements: the neighbour's Kalman track starts at its true state with
    covariance R (estimation model), is predicted one step with constant velocity, and the row
    is the one-sided truncated half-plane tightened by kappa (docs/design.md s.3), of which the host
    takes its share measured from its current velocity. Returns the row on the input,
    ``g . u >= h``.
    """
    host, nb = np.asarray(host, float), np.asarray(nb, float)
    P = measurement_noise(noise)
    Fk, Qk = cv_horizon(DT, cv_process_noise(DT, noise, shield.prediction_accel_psd), 1)
    nb1, cov1 = Fk[1] @ nb, Fk[1] @ P @ Fk[1].T + Qk[1]
    p1 = host[:2] + DT * host[2:] + 0.5 * DT**2 * u_prop
    v1 = host[2:] + DT * u_prop
    p_ij = nb1[:2] - p1
    opts = shield._builder_options
    r = r_host + r_nb + opts["safety_margin"]
    pos_cov = noise.self_measurement_covariance()[:2, :2] + P[:2, :2]
    r += kappa(p_ij / np.linalg.norm(p_ij), pos_cov, opts["delta"])
    S = noise.self_measurement_covariance()[2:, 2:] + noise.step_covariance(DT)[2:, 2:] + cov1[2:, 2:]
    v_rel = v1 - nb1[2:]
    side = choose_side(v_rel, p_ij, r)
    normal, offset = truncated_half_plane(p_ij, r, v_rel, side, opts["time_horizon"])
    rhs = normal @ nb1[2:] + offset + kappa(normal, S, opts["delta"])
    if opts["responsibility"] < 1:  # reciprocal share of the deficit of the current velocity
        rhs = normal @ host[2:] + opts["responsibility"] * (rhs - normal @ host[2:])
    return DT * normal, rhs - normal @ host[2:]


def cvxpy_projection(g, h, u_prop, rho=None):
    """Reference solution of the shield's 2-D QP (softened with an L1 penalty if ``rho``)."""
    u = cp.Variable(2)
    g, h = np.atleast_2d(g), np.atleast_1d(h)
    if rho is None:
        prob = cp.Problem(cp.Minimize(cp.sum_squares(u - u_prop)), [g @ u >= h, cp.abs(u) <= A_MAX])
    else:
        cost = 0.5 * cp.sum_squares(u - u_prop) + rho * cp.sum(cp.pos(h - g @ u))
        prob = cp.Problem(cp.Minimize(cost), [cp.abs(u) <= A_MAX])
    prob.solve(solver=cp.CLARABEL)
    return np.asarray(u.value), prob.status


def max_feasible_margin(g, h) -> float:
    """max t s.t. g u - h >= t, |u| <= a_max (t capped at 1): > 0 iff the rows are feasible."""
    g, h = np.atleast_2d(g), np.atleast_1d(h)
    res = linprog([0, 0, -1], A_ub=np.hstack([-g, np.ones((len(h), 1))]), b_ub=-h,
                  bounds=[(-A_MAX, A_MAX), (-A_MAX, A_MAX), (None, 1.0)], method="highs")  # fmt: skip
    assert res.status == 0
    return float(res.x[2])


HEAD_ON = Scenario("head-on", starts=[[-2.0, 0.0], [2.0, 0.0]], goals=[[2.0, 0.0], [-2.0, 0.0]],
                   radii=[R, R], reference_duration=4.0)  # fmt: skip


# ------------------------------------------------------------------------------ exactness
def test_a_safe_proposal_passes_unchanged():
    noise = NoiseSpec.paper(1.0)
    shield = VOShield()
    shield.reset(fake_env(1, noise))
    lone = np.array([1.3, -0.7])
    out = shield.filter({"agent_0": lone}, scene_infos([[0, 0, 0.5, 0.2]]))
    assert out["agent_0"] is lone and shield.last_info["agent_0"]["intervened"] is False
    # two agents 1.5 m apart (within the sensing radius: a row is built) moving apart
    shield.reset(fake_env(2, noise))
    props = {"agent_0": np.array([-1.0, 0.3]), "agent_1": np.array([2.0, -4.0])}
    out = shield.filter(props, scene_infos([[-0.75, 0, -1, 0], [0.75, 0, 1, 0]]))
    for a, u in props.items():
        assert out[a] is u
        info = shield.last_info[a]
        assert info["neighbors"] == 1 and not info["intervened"] and not info["fallback"]
        assert info["correction"] == 0.0 and info["qp_ms"] == 0.0 and info["shield_ms"] >= 0
    # float32 proposals (as SB3 hands them over) too
    props32 = {a: u.astype(np.float32) for a, u in props.items()}
    assert all(shield.filter(props32, scene_infos([[-0.75, 0, -1, 0], [0.75, 0, 1, 0]]))[a] is u
               for a, u in props32.items())  # fmt: skip


def test_an_unsafe_proposal_is_projected_onto_the_constraint_boundary():
    noise = NoiseSpec.noiseless()
    shield = VOShield()
    shield.reset(fake_env(2, noise))
    host, nb = np.array([0.0, 0.0, 0.5, 0.0]), np.array([1.0, 0.15, -0.5, 0.0])
    u_prop = np.array([2.0, 0.5])  # speeding toward the neighbour
    out = shield.filter({"agent_0": u_prop, "agent_1": np.zeros(2)}, scene_infos([host, nb]))
    info = shield.last_info["agent_0"]
    assert info["intervened"] and info["status"] == "projected" and not info["fallback"]
    assert info["shield_ms"] >= info["qp_ms"] > 0  # the projection, timed on its own
    g, h = reference_row(shield, noise, host, nb, u_prop)
    assert g @ u_prop < h - 1e-3  # the proposal was unsafe ...
    u = out["agent_0"]
    assert g @ u == pytest.approx(h, abs=1e-9)  # ... the result is on the boundary of the row
    ref, status = cvxpy_projection(g, h, u_prop)
    assert status == cp.OPTIMAL
    np.testing.assert_allclose(u, ref, atol=1e-6)  # and it is the closest safe input
    assert info["correction"] == pytest.approx(np.linalg.norm(u - u_prop))
    # the shield's own rows are the same row
    np.testing.assert_allclose(shield.last_rows["g"][0, 0], g, atol=1e-12)
    assert shield.last_rows["h"][0, 0] == pytest.approx(h, abs=1e-12)


def test_the_speed_cap_limits_closing_in_on_a_neighbour_ahead():
    """Host at 1.5 m/s behind a neighbour 0.8 m ahead moving away at 2 m/s: no VO row
    binds, but the separation cap sqrt(2 * 0.4 * 5 * 0.6) = 1.549 m/s does; braking_share 0 passes."""
    noise = NoiseSpec.noiseless()
    cap = np.sqrt(2 * SHIELD_BRAKING_SHARE * A_MAX * 0.6)
    host, nb = np.array([0.0, 0.0, 1.5, 0.0]), np.array([0.8, 0.0, 2.0, 0.0])
    u_prop = np.array([5.0, 0.0])
    free = VOShield(braking_share=0.0)
    free.reset(fake_env(2, noise))
    assert free.filter({"agent_0": u_prop}, scene_infos([host, nb]))["agent_0"] is u_prop
    shield = VOShield()
    shield.reset(fake_env(2, noise))
    u = shield.filter({"agent_0": u_prop}, scene_infos([host, nb]))["agent_0"]
    assert shield.last_info["agent_0"]["status"] == "projected"
    np.testing.assert_allclose(u, [(cap - 1.5) / DT, 0.0], atol=1e-9)
    # already faster than the cap: v_1 may not exceed v_0 - 0.9 * dt * a_max (braking, feasible)
    fast = np.array([0.0, 0.0, 3.0, 0.0])
    shield.reset(fake_env(2, noise))
    u = shield.filter({"agent_0": np.zeros(2)}, scene_infos([fast, [0.8, 0.0, 3.0, 0.0]]))["agent_0"]
    np.testing.assert_allclose(u, [-0.9 * A_MAX, 0.0], atol=1e-9)
    assert not shield.last_info["agent_0"]["fallback"]
    assert shield.settings()["braking_share"] == 0.4 and free.settings()["braking_share"] == 0.0
    for bad in (-0.5, 2.0, float("nan")):
        with pytest.raises(ValueError, match="braking_share"):
            VOShield(braking_share=bad)


def test_the_sight_limit_caps_an_agent_that_sees_nothing():
    """Alone, sensing radius 2 m, radius 0.1 m: the cap is sqrt(2 * 0.4 * 5 * 1.8) = 2.683 m/s
    per axis. Below it a proposal passes unchanged; above it the shield brakes at 90% of the
    bound; without the sight limit nothing binds."""
    noise = NoiseSpec.noiseless()
    cap = np.sqrt(2 * SHIELD_BRAKING_SHARE * A_MAX * (2.0 - 0.2))
    assert cap == pytest.approx(2.683, abs=1e-3)
    u_prop = np.array([5.0, 0.0])
    shield = VOShield()
    shield.reset(fake_env(1, noise))
    slow = np.array([0.0, 0.0, 1.0, 0.0])
    assert shield.filter({"agent_0": u_prop}, scene_infos([slow]))["agent_0"] is u_prop
    near = np.array([0.0, 0.0, cap - 0.1, 0.0])  # one step of 5 m/s^2 would pass the cap
    u = shield.filter({"agent_0": u_prop}, scene_infos([near]))["agent_0"]
    np.testing.assert_allclose(u, [0.1 / DT, 0.0], atol=1e-9)
    fast = np.array([0.0, 0.0, 4.0, -4.0])
    u = shield.filter({"agent_0": np.zeros(2)}, scene_infos([fast]))["agent_0"]
    np.testing.assert_allclose(u, [-0.9 * A_MAX, 0.9 * A_MAX], atol=1e-9)
    assert shield.last_info["agent_0"]["status"] == "projected"
    blind = VOShield(sight_limit=False)
    blind.reset(fake_env(1, noise))
    assert blind.filter({"agent_0": u_prop}, scene_infos([fast]))["agent_0"] is u_prop
    assert shield.settings()["sight_limit"] is True and blind.settings()["sight_limit"] is False
    with pytest.raises(ValueError, match="sight_limit"):
        VOShield(sight_limit="yes")


def test_the_predictive_filter_applies_the_speed_cap_too():
    """The sight-limit case of the one-step test, with M = 10: the proposal passes only below the
    cap (2.683 m/s per axis); above it the plan is held to the cap, so the first input reaches it
    exactly, or brakes at 90% of the bound when already faster; braking_share 0 passes."""
    noise = NoiseSpec.noiseless()
    cap = np.sqrt(2 * SHIELD_BRAKING_SHARE * A_MAX * (2.0 - 0.2))
    u_prop = np.array([5.0, 0.0])
    shield = VOShield(horizon=10)
    shield.reset(fake_env(1, noise))
    slow = np.array([0.0, 0.0, 1.0, 0.0])
    assert shield.filter({"agent_0": u_prop}, scene_infos([slow]))["agent_0"] is u_prop
    near = np.array([0.0, 0.0, cap - 0.1, 0.0])
    u = shield.filter({"agent_0": u_prop}, scene_infos([near]))["agent_0"]
    np.testing.assert_allclose(u, [0.1 / DT, 0.0], atol=1e-4)
    assert shield.last_info["agent_0"]["status"] == "projected"
    fast = np.array([0.0, 0.0, 4.0, -4.0])
    u = shield.filter({"agent_0": np.zeros(2)}, scene_infos([fast]))["agent_0"]
    np.testing.assert_allclose(u, [-0.9 * A_MAX, 0.9 * A_MAX], atol=1e-4)
    free = VOShield(horizon=10, braking_share=0.0)
    free.reset(fake_env(1, noise))
    assert free.filter({"agent_0": u_prop}, scene_infos([near]))["agent_0"] is u_prop


def test_the_cone_truncation_defaults_to_one_second_for_one_step_and_half_for_predictive():
    assert VOShield().settings()["time_horizon"] == 1.0
    assert VOShield(horizon=10).settings()["time_horizon"] == 0.5
    assert VOShield(horizon=10, time_horizon=2.0).settings()["time_horizon"] == 2.0
    with pytest.raises(ValueError, match="time_horizon"):
        VOShield(time_horizon=0.0)


def test_a_neighbour_softened_last_step_gets_the_full_correction():
    """agent_1 and agent_2 meet head-on 0.35 m apart at 4 m/s: no input saves them in one step,
    so both are softened. On the next call agent_0, on a collision course with agent_1 from
    1.1 m (relative velocity along the line of centres), takes the full
    correction toward both (its rows equal those of ``responsibility=1``), while agent_1 keeps
    the reciprocal share toward agent_0, which was not softened; ``take_over_softened=False``
    keeps the reciprocal share throughout."""
    noise = NoiseSpec.noiseless()
    states = [[0.5, 1.0, 1.5, -1.0], [0.0, 0.0, 2.0, 0.0], [0.35, 0.0, -2.0, 0.0]]
    props = {f"agent_{i}": np.zeros(2) for i in range(3)}
    shields = {"take_over": VOShield(), "reciprocal": VOShield(take_over_softened=False),
               "full": VOShield(responsibility=1.0)}  # fmt: skip
    for shield in shields.values():
        shield.reset(fake_env(3, noise))
        shield.filter(props, scene_infos(states))
    status = {a: info["status"] for a, info in shields["take_over"].last_info.items()}
    assert status == {"agent_0": "projected", "agent_1": "softened", "agent_2": "softened"}
    for shield in shields.values():
        shield.filter(props, scene_infos(states))
    h = {name: shield.last_rows["h"] for name, shield in shields.items()}
    # agent_0: both neighbours were softened -> every row as with full responsibility; toward
    # agent_1 (second nearest, a deficit) that is twice the reciprocal share's demand
    np.testing.assert_array_equal(h["take_over"][0], h["full"][0])
    assert h["take_over"][0, 1] > h["reciprocal"][0, 1] + 0.1
    # agent_1: nearest first, agent_2 (softened: full) then agent_0 (not softened: shared)
    assert h["take_over"][1, 0] == h["full"][1, 0] != h["reciprocal"][1, 0]
    assert h["take_over"][1, 1] == h["reciprocal"][1, 1] != h["full"][1, 1]
    assert shields["take_over"].settings()["take_over_softened"] is True
    assert shields["reciprocal"].settings()["take_over_softened"] is False
    with pytest.raises(ValueError, match="take_over_softened"):
        VOShield(take_over_softened="yes")


def test_neighbor_lookahead_option():
    """Off by default (the K nearest, no settings key, so recorded cells keep their identity); set,
    it is recorded and passed to the neighbour ranking; bad values are rejected by name."""
    assert VOShield().settings()["neighbor_lookahead"] == 0.0
    assert VOShield(neighbor_lookahead=1.0).settings()["neighbor_lookahead"] == 1.0
    for bad in (-1.0, float("nan"), "1"):
        with pytest.raises(ValueError, match="neighbor_lookahead"):
            VOShield(neighbor_lookahead=bad)


def test_softened_projection_meets_the_heavier_row_first():
    """Rows u_x >= 1 and -u_x >= 1 cannot both hold; every u_x in [-1, 1] violates them by 2 in
    total. Unweighted the tie goes to the proposal (u_x = 0.2); with the near neighbour's row
    weighted 20, it is met exactly and the far one takes the whole violation (2 m/s)."""
    g, h, u_prop = np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([1.0, 1.0]), np.array([0.2, 0.3])
    u, s, status = project_2d(g, h, u_prop, A_MAX)
    assert status == "softened" and u == pytest.approx([0.2, 0.3], abs=1e-5)
    assert s == pytest.approx(1.2, abs=1e-5)
    u, s, status = project_2d(g, h, u_prop, A_MAX, weights=np.array([20.0, 1.0]))
    assert status == "softened" and u == pytest.approx([1.0, 0.3], abs=1e-6) and s == pytest.approx(2.0)
    assert VOShield().settings()["slack_urgency"] == 0.3
    assert VOShield(slack_urgency=0.0).settings()["slack_urgency"] == 0.0
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match="slack_urgency"):
            VOShield(slack_urgency=bad)


def test_project_2d_matches_cvxpy_on_random_feasible_and_infeasible_problems():
    rng = np.random.default_rng(7)
    seen = {"projected": 0, "softened": 0}
    for _ in range(40):
        m = int(rng.integers(1, 7))
        n = rng.normal(size=(m, 2))
        g = DT * n / np.linalg.norm(n, axis=1, keepdims=True)
        h = rng.uniform(-0.3, 0.3, m)
        u_prop = rng.uniform(-A_MAX, A_MAX, 2)
        u, slack, status = project_2d(g, h, u_prop, A_MAX)
        seen[status] += 1
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= A_MAX)
        feasible = max_feasible_margin(g, h) > 1e-9
        assert feasible == (status == "projected")
        if feasible:
            ref, _ = cvxpy_projection(g, h, u_prop)
            np.testing.assert_allclose(u, ref, atol=1e-6)
            assert (g @ u - h).min() >= -1e-9 and slack == 0.0
        else:  # exact L1 penalty: the least total violation, then the closest
            ref, _ = cvxpy_projection(g, h, u_prop, rho=1e5)
            total = np.maximum(h - g @ u, 0).sum()
            assert total == pytest.approx(np.maximum(h - g @ ref, 0).sum(), abs=1e-6)
            np.testing.assert_allclose(u, ref, atol=1e-4)
            assert slack == pytest.approx(np.maximum(h - g @ u, 0).max())
    assert min(seen.values()) >= 5  # both branches were exercised


@settings(max_examples=60)
@given(n=st.integers(3, 6), seed=st.integers(0, 2**31 - 1), steps=st.integers(1, 3))
def test_random_noisy_scenes_satisfy_the_rows_when_feasible(n, seed, steps):
    rng = np.random.default_rng(seed)
    noise = NoiseSpec.paper(1.0)
    shield = VOShield()
    shield.reset(fake_env(n, noise))
    states = np.hstack([rng.uniform(-1.2, 1.2, (n, 2)), rng.uniform(-1.5, 1.5, (n, 2))])
    for _ in range(steps):  # repeated calls exercise the trackers and the remembered sides
        props = {f"agent_{i}": rng.uniform(-A_MAX, A_MAX, 2) for i in range(n)}
        out = shield.filter(props, scene_infos(states, rng=rng, noise=noise))
        g_all, h_all = shield.last_rows["g"], shield.last_rows["h"]
        for i, (a, u) in enumerate(out.items()):
            info = shield.last_info[a]
            assert u.shape == (2,) and np.all(np.isfinite(u)) and np.all(np.abs(u) <= A_MAX)
            used = np.isfinite(h_all[i])
            g, h = g_all[i, used], h_all[i, used]
            if not used.any():
                assert u is props[a]
                continue
            if info["status"] == "pass":
                assert u is props[a] and (g @ u - h).min() >= -1e-9
            elif info["status"] == "projected":
                assert (g @ u - h).min() >= -1e-7 and not info["fallback"]
                assert info["correction"] > 0
            else:  # softened only when no input within the bounds satisfies every row
                assert info["status"] == "softened" and info["fallback"]
                assert max_feasible_margin(g, h) < 1e-7
                assert info["slack"] == pytest.approx(max(0.0, (h - g @ u).max()), abs=1e-9)
        states[:, :2] += DT * states[:, 2:]


@pytest.mark.parametrize("horizon", [1, 10])
def test_no_nan_with_overlapping_agents_and_coincident_centres(horizon):
    rng = np.random.default_rng(0)
    for noise in (NoiseSpec.paper(1.0), NoiseSpec.noiseless()):
        shield = VOShield(horizon=horizon)
        shield.reset(fake_env(4, noise))
        states = np.array([[0, 0, 1, 0], [0, 0, -1, 0], [0.05, 0, 0, 0], [0.05, 0, 0, 0]], dtype=float)
        for _ in range(5):
            props = {f"agent_{i}": rng.uniform(-A_MAX, A_MAX, 2) for i in range(4)}
            out = shield.filter(props, scene_infos(states, rng=rng, noise=noise))
            for a, u in out.items():
                assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= A_MAX)
                assert all(np.isfinite(v) for v in shield.last_info[a].values() if isinstance(v, float))
    # a non-finite proposal is replaced by braking, never passed on
    out = shield.filter({f"agent_{i}": np.array([np.nan, 1.0]) for i in range(4)}, scene_infos(states))
    assert all(np.all(np.isfinite(u)) and shield.last_info[a]["fallback"] for a, u in out.items())


def test_predictive_filter_passes_safe_and_corrects_unsafe_proposals():
    noise = NoiseSpec.paper(1.0)
    shield = VOShield(horizon=10)
    shield.reset(fake_env(2, noise))
    props = {"agent_0": np.array([-1.0, 0.3]), "agent_1": np.array([2.0, -4.0])}
    out = shield.filter(props, scene_infos([[-0.75, 0, -1, 0], [0.75, 0, 1, 0]]))
    assert all(out[a] is u for a, u in props.items())
    shield.reset(fake_env(2, NoiseSpec.noiseless()))
    host, nb = np.array([0.0, 0.0, 0.5, 0.0]), np.array([1.0, 0.15, -0.5, 0.0])
    u_prop = np.array([2.0, 0.5])
    out = shield.filter({"agent_0": u_prop, "agent_1": np.zeros(2)}, scene_infos([host, nb]))
    info = shield.last_info["agent_0"]
    assert info["intervened"] and info["status"] == "projected" and info["slack"] == 0.0
    normals, rhs = shield.last_rows["normals"][0, 0, 0], shield.last_rows["rhs"][0, 0, 0]  # step 1
    v1 = host[2:] + DT * out["agent_0"]
    assert np.all(normals @ v1 >= rhs - 1e-6)


# ------------------------------------------------------------------------------ closed loop
def test_goal_plus_shield_avoids_the_collisions_of_goal_tracking():
    head_on = vo_env.parallel_env(HEAD_ON, noise_scale=1.0)
    paper4 = vo_env.parallel_env("paper4", noise_scale=1.0)
    for env, seeds in ((head_on, range(3)), (paper4, range(3))):
        shielded = make_policy("goal+shield")
        assert shielded.name == "goal+shield"
        for seed in seeds:
            bare = run_episode(env, make_policy("goal"), seed=seed)
            assert bare["collisions"] > 0  # the scene is meaningful
            row = run_episode(env, shielded, seed=seed)
            assert row["collisions"] == 0 and row["success"], (env.scenario.name, seed, row["min_distance"])
            assert row["goal_reached"]
            assert 0 < row["intervention_rate"] < 1


def test_base_options_reach_the_policy_behind_the_shield():
    """``base.X`` options go to the inner policy, the rest to the shield; both named on error."""
    unrouted = make_policy("vo-mpc+certified", **{"base.route": False, "delta": 0.05})
    assert "route" not in unrouted.policy.settings()
    assert make_policy("vo-mpc+certified").policy.settings()["route"] is True
    assert unrouted.shield.settings()["delta"] == 0.05 and unrouted.policy.settings()["delta"] != 0.05
    assert unrouted.settings()["policy"] == make_policy("vo-mpc", route=False).settings()
    with pytest.raises(ValueError, match=r"policy 'goal\+shield': bad option.*bogus"):
        make_policy("goal+shield", **{"base.bogus": 1})
    with pytest.raises(ValueError, match="takes no options"):
        make_policy("ppo+shield:models/ppo_circle6.zip", **{"base.route": True})


def test_shielded_policy_merges_the_inner_policy_telemetry():
    class Inner(Policy):
        name = "inner"

        def act(self, observations, infos):
            self.last_info = {a: {"fallback": "inner value", "solve_ms": 1.0} for a in observations}
            return {a: np.zeros(2) for a in observations}

    env = vo_env.parallel_env("paper1", noise_scale=1.0)
    policy = ShieldedPolicy(Inner(), VOShield())
    assert policy.name == "inner+shield"
    obs, infos = env.reset(seed=0)
    policy.reset(env, seed=0)
    policy.act(obs, infos)
    tele = policy.last_info["agent_0"]
    assert tele["fallback"] is False and tele["inner_fallback"] == "inner value" and tele["solve_ms"] == 1.0
    assert {"intervened", "correction", "shield_ms", "qp_ms"} <= set(tele)


# ------------------------------------------------------------------------------ env wrapper
def test_shield_wrapper_passes_the_parallel_api_test():
    parallel_api_test(ShieldWrapper(vo_env.parallel_env("circle", n_agents=4, max_steps=60)), num_cycles=80)


def _run_wrapped(penalty: float, steps: int = 140):
    base = vo_env.parallel_env("circle", n_agents=4, noise_scale=1.0)
    env = ShieldWrapper(base, intervention_penalty=penalty)
    goal = GoalTracking()
    obs, infos = env.reset(seed=3)
    goal.reset(env, seed=3)
    out = []
    for _ in range(steps):
        if not env.agents:
            break
        actions = goal.act({a: obs[a] for a in env.agents}, {a: infos[a] for a in env.agents})
        obs, rewards, _, _, infos = env.step(actions)
        out.append({a: (rewards[a], infos[a]["shield"]) for a in rewards})
    return out, env


def test_shield_wrapper_penalty_changes_rewards_only_when_it_intervenes():
    plain, _ = _run_wrapped(0.0)
    penalised, env = _run_wrapped(0.5)
    assert len(plain) == len(penalised)
    interventions = 0
    for p_step, q_step in zip(plain, penalised, strict=True):
        for a, (reward, tele) in p_step.items():
            q_reward, q_tele = q_step[a]
            assert q_tele["correction"] == tele["correction"]  # same trajectory
            if tele["intervened"]:
                interventions += 1
                assert q_reward == pytest.approx(reward - 0.5 * tele["correction"], abs=1e-12)
            else:
                assert q_reward == reward
    assert interventions > 0
    # plain and picklable (SB3 / SuperSuit vectorisation)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.intervention_penalty == 0.5 and clone.agents == env.agents
    with pytest.raises(ValueError):
        ShieldWrapper(vo_env.parallel_env("paper1"), intervention_penalty=-1.0)
