"""Tests of the tracking QP (baselines/qp/mpc_qp.py): the dense DAQP path against the CVXPY reference.

Random problems are built around a known feasible trajectory (random bounded inputs), with rows
placed strictly between the unconstrained optimum and that trajectory, so every row family is
violated by the unconstrained solution (the rows matter) while the hard problem stays feasible.
"""

from __future__ import annotations

from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest

import baselines.qp.mpc_qp as mq
from baselines.qp.mpc_qp import (
    CvxpyTrackingQP,
    DenseTrackingQP,
    QPData,
    QPSolution,
    TrackingQP,
)
from vo_env.dynamics import DoubleIntegrator

N = 25
DT = 0.05
L = 8
C = N * L  # one row per neighbour and step
U_TOL = {"rtol": 1e-4, "atol": 1e-5}
OBJ_RTOL = 1e-6


@pytest.fixture(scope="module")
def dyn() -> DoubleIntegrator:
    return DoubleIntegrator(DT)


@pytest.fixture(scope="module")
def dense(dyn: DoubleIntegrator) -> DenseTrackingQP:
    return DenseTrackingQP(dyn, horizon=N, max_rows=C, max_slacks=L)


@pytest.fixture(scope="module")
def cvx(dyn: DoubleIntegrator) -> CvxpyTrackingQP:
    return CvxpyTrackingQP(dyn, horizon=N, max_rows=C, max_slacks=L)


# ---------------------------------------------------------------------------- problem builders
def empty(x0: np.ndarray, xref: np.ndarray, c: int = 0) -> QPData:
    return QPData(x0, xref, np.zeros((c, 4)), np.zeros(c), np.ones(c, int), np.zeros(c, int), 0)


def reference(rng: np.random.Generator, dev: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Initial state and a constant-velocity reference line offset by up to ``dev`` m."""
    x0 = np.r_[rng.normal(0.0, 1.0, 2), rng.uniform(-1.5, 1.5, 2)]
    vel = rng.uniform(-1.5, 1.5, 2)
    t = DT * np.arange(N + 1)
    xref = np.zeros((N + 1, 4))
    xref[:, :2] = x0[:2] + rng.uniform(-dev, dev, 2) + t[:, None] * vel
    xref[:, 2:] = vel
    return x0, xref


def rollout(dyn: DoubleIntegrator, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    x = [x0]
    for k in range(u.shape[0]):
        x.append(dyn.step(x[-1][None], u[k][None])[0])
    return np.array(x)


def feasible_rows(
    rng: np.random.Generator,
    dyn: DoubleIntegrator,
    dense: DenseTrackingQP,
    kind: str,
    n_nb: int = 4,
    dev: float = 1.0,
) -> tuple[QPData, np.ndarray]:
    """A feasible problem with ``n_nb`` neighbours x one row per step, violated unconstrained.

    Returns the data and the unconstrained optimal states (to check that rows bite).
    """
    x0, xref = reference(rng, dev)
    xu = dense.solve(empty(x0, xref)).x
    uf = np.clip(np.cumsum(rng.normal(0.0, 1.0, (N, 2)), axis=0), -4.0, 4.0)
    xf = rollout(dyn, x0, uf)  # feasible: |u| <= 4 < 5 and |v| << 10
    sel = slice(2, 4) if kind == "vel" else slice(0, 2)
    base = (xf[1:, sel] - xu[1:, sel]).mean(axis=0)
    base /= np.linalg.norm(base)
    g_rows, h, step, slack = [], [], [], []
    for j in range(n_nb):
        a = rng.normal(0.0, 0.4)
        n = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) @ base
        g = np.zeros(4)
        g[sel] = n
        for k in range(1, N + 1):
            hf, hu = g @ xf[k], g @ xu[k]
            # strictly feasible for xf; between xu and xf where xu violates
            h.append(hu + rng.uniform(0.2, 0.9) * (hf - hu) if hf > hu else hf - 0.05)
            g_rows.append(g)
            step.append(k)
            slack.append(j)
    m = len(h)
    data = QPData(x0, xref, np.array(g_rows), np.array(h), np.array(step), np.array(slack), m)
    return data, xu


def row_values(data: QPData, x: np.ndarray) -> np.ndarray:
    """``g_c . x_{k_c} - h_c`` of the used rows."""
    m = data.n_rows
    return np.einsum("ci,ci->c", data.G[:m], x[data.step[:m]]) - data.h[:m]


def assert_agree(a: QPSolution, b: QPSolution) -> None:
    assert a.ok and b.ok, (a.status, b.status)
    np.testing.assert_allclose(a.u, b.u, **U_TOL)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(a.slack, b.slack, rtol=1e-5, atol=1e-6)
    assert a.objective == pytest.approx(b.objective, rel=OBJ_RTOL)


# ---------------------------------------------------------------------------- structure
def test_reference_problem_is_dpp_and_protocol(dense: DenseTrackingQP, cvx: CvxpyTrackingQP):
    assert cvx.problem.is_dpp()
    assert cvx.max_rows_per_step == L and cvx.n_slots == C
    assert isinstance(dense, TrackingQP) and isinstance(cvx, TrackingQP)


def test_unconstrained_closed_form(dyn: DoubleIntegrator, dense: DenseTrackingQP):
    """With only inactive bounds the dense solution is the condensed least-squares solution,
    built here independently from impulse responses of ``dyn.step``."""
    rng = np.random.default_rng(1)
    x0, xref = reference(rng, dev=0.5)
    sol = dense.solve(empty(x0, xref))
    assert sol.ok and sol.status == "optimal"
    assert np.abs(sol.u).max() < 0.9 * dense.u_max and np.abs(sol.x[1:, 2:]).max() < 10.0
    free = rollout(dyn, x0, np.zeros((N, 2)))[1:].reshape(-1)
    gam = np.empty((4 * N, 2 * N))
    for j in range(2 * N):
        e = np.zeros(2 * N)
        e[j] = 1.0
        gam[:, j] = rollout(dyn, np.zeros(4), e.reshape(N, 2))[1:].reshape(-1)
    wq = np.sqrt(np.tile([10.0, 10.0, 1.0, 1.0], N))
    lhs = np.vstack([wq[:, None] * gam, np.eye(2 * N)])
    rhs = np.concatenate([wq * (xref[1:].reshape(-1) - free), np.zeros(2 * N)])
    u_ls, *_ = np.linalg.lstsq(lhs, rhs, rcond=None)
    np.testing.assert_allclose(sol.u.reshape(-1), u_ls, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(sol.x, rollout(dyn, x0, sol.u), atol=1e-12)
    res = lhs @ u_ls - rhs
    assert sol.objective == pytest.approx(res @ res, rel=1e-9)


# ---------------------------------------------------------------------------- agreement
def test_agree_unconstrained_and_velocity_bound(dense: DenseTrackingQP, cvx: CvxpyTrackingQP):
    rng = np.random.default_rng(2)
    x0, xref = reference(rng)
    assert_agree(dense.solve(empty(x0, xref)), cvx.solve(empty(x0, xref)))
    # A reference at 12 m/s makes the velocity box bind.
    x0 = np.array([0.0, 0.0, 9.5, 0.0])
    xref = np.zeros((N + 1, 4))
    xref[:, 0] = 12.0 * DT * np.arange(N + 1) + 2.0
    xref[:, 2] = 12.0
    a, b = dense.solve(empty(x0, xref)), cvx.solve(empty(x0, xref))
    assert_agree(a, b)
    assert a.x[1:, 2].max() == pytest.approx(10.0, abs=1e-6)


@pytest.mark.parametrize("kind", ["vel", "pos"])
def test_agree_with_active_rows(
    kind: str, dyn: DoubleIntegrator, dense: DenseTrackingQP, cvx: CvxpyTrackingQP
):
    n_active = 0
    for seed in range(4):
        data, xu = feasible_rows(np.random.default_rng(100 + seed), dyn, dense, kind, n_nb=8)
        assert row_values(data, xu).min() < -1e-3  # the unconstrained optimum violates rows
        a, b = dense.solve(data), cvx.solve(data)
        assert_agree(a, b)
        assert a.slack.max() == 0.0 and b.slack.max() <= 1e-7
        assert row_values(data, a.x).min() >= -1e-6
        n_active += int(np.sum(np.abs(row_values(data, a.x)) < 1e-6))
    assert n_active >= 4


def test_agree_infeasible_positive_slack(dense: DenseTrackingQP, cvx: CvxpyTrackingQP):
    """Analytic slacks: ``v_1x >= v_0x + 0.5`` can reach at most ``v_0x + dt u_max``
    (slack 0.25); two opposite rows sharing one slack at step 10 need slack 1.0."""
    rng = np.random.default_rng(3)
    x0, xref = reference(rng)
    g = np.array([[0, 0, 1.0, 0], [0, 0, 0.6, 0.8], [0, 0, -0.6, -0.8], [1.0, 0, 0, 0]])
    h = np.array([x0[2] + 0.5, 1.0, 1.0, xref[20, 0] - 3.0])
    data = QPData(x0, xref, g, h, np.array([1, 10, 10, 20]), np.array([0, 3, 3, 5]), 4)
    a, b = dense.solve(data), cvx.solve(data)
    assert_agree(a, b)
    expect = np.zeros(L)
    expect[0], expect[3] = 0.5 - DT * dense.u_max, 1.0
    np.testing.assert_allclose(a.slack, expect, atol=1e-6)
    assert a.u[0, 0] == pytest.approx(dense.u_max, abs=1e-6)
    # A random infeasible family: every row asks 2 m/s more than the unconstrained optimum.
    data, xu = feasible_rows(np.random.default_rng(4), dense.dynamics, dense, "vel", n_nb=3)
    data.h[: data.n_rows] = np.einsum("ci,ci->c", data.G, xu[data.step]) + 2.0
    a, b = dense.solve(data), cvx.solve(data)
    assert_agree(a, b)
    assert np.all(a.slack[:3] > 0.1)


def test_exact_penalty_zero_slack(dyn: DoubleIntegrator, dense: DenseTrackingQP, cvx):
    """30 random feasible problems (both row kinds, tracking errors up to 3 m): no slack."""
    rng = np.random.default_rng(5)
    for i in range(30):
        kind = "vel" if i % 2 == 0 else "pos"
        data, xu = feasible_rows(rng, dyn, dense, kind, n_nb=int(rng.integers(1, 9)), dev=3.0)
        assert row_values(data, xu).min() < 0.0
        a, b = dense.solve(data), cvx.solve(data)
        assert a.ok and b.ok
        assert a.slack.max() <= 1e-7 and b.slack.max() <= 1e-7, (i, a.slack, b.slack)
        np.testing.assert_allclose(a.u, b.u, **U_TOL)


def test_small_rho_is_not_exact_and_paths_agree(dyn: DoubleIntegrator, dense: DenseTrackingQP):
    """Below the multipliers the L1 penalty is not exact: a positive slack on a feasible
    problem (the dense path must then leave its hard-first shortcut) and the paths still agree."""
    data, _ = feasible_rows(np.random.default_rng(14), dyn, dense, "pos", n_nb=4)
    assert dense.solve(data).slack.max() == 0.0
    kw = {"horizon": N, "max_rows": C, "max_slacks": L, "rho": 5.0}
    a = DenseTrackingQP(dyn, **kw).solve(data)
    b = CvxpyTrackingQP(dyn, **kw).solve(data)
    assert_agree(a, b)
    assert a.slack.max() > 1e-3
    assert np.isfinite(a.solve_time) and a.solve_time >= 0.0 and isinstance(a.iterations, int)


def test_clarabel_fallback_agrees(monkeypatch, dyn: DoubleIntegrator, dense: DenseTrackingQP):
    with monkeypatch.context() as mp:
        mp.setattr(mq, "daqp", None)  # as if daqp were not installed
        fallback = DenseTrackingQP(dyn, horizon=N, max_rows=C, max_slacks=L)
        with pytest.raises(ValueError, match="daqp"):
            DenseTrackingQP(dyn, backend="daqp")
    assert fallback.backend == "clarabel"
    data, xu = feasible_rows(np.random.default_rng(6), dyn, dense, "vel", n_nb=5)
    assert_agree(dense.solve(data), fallback.solve(data))
    data.h[: data.n_rows] = np.einsum("ci,ci->c", data.G, xu[data.step]) + 1.0
    a, b = dense.solve(data), fallback.solve(data)
    assert_agree(a, b)
    assert a.slack.max() > 0.1


# ---------------------------------------------------------------------------- padding, warm start
def test_padding_rows_have_no_effect(dyn, dense: DenseTrackingQP, cvx: CvxpyTrackingQP):
    data, _ = feasible_rows(np.random.default_rng(7), dyn, dense, "vel", n_nb=3)
    m = data.n_rows
    pad = C - m
    rng = np.random.default_rng(8)
    padded = QPData(
        data.x0,
        data.xref,
        np.vstack([data.G, rng.normal(size=(pad, 4))]),
        np.concatenate([data.h, np.full(pad, 1e3)]),  # would be violated if they were used
        np.concatenate([data.step, rng.integers(1, N + 1, pad)]),
        np.concatenate([data.slack, rng.integers(0, L, pad)]),
        m,
    )
    padded.G[m] = np.nan  # padding is not even validated
    for qp in (dense, cvx):
        a, b = qp.solve(data), qp.solve(padded)
        assert a.ok and b.ok
        np.testing.assert_allclose(a.u, b.u, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(a.slack, b.slack, atol=1e-10)


def test_warm_start_changes_only_speed(dyn, dense: DenseTrackingQP, cvx: CvxpyTrackingQP):
    data, _ = feasible_rows(np.random.default_rng(9), dyn, dense, "vel", n_nb=6)
    cold = dense.solve(data)
    shifted = np.vstack([cold.u[1:], cold.u[-1:]])
    for warm in (cold.u, shifted, np.full((N, 2), 7.0), -cold.u):
        data.u_warm = warm
        sol = dense.solve(data)
        assert sol.ok
        np.testing.assert_allclose(sol.u, cold.u, rtol=1e-9, atol=1e-9)
        assert sol.objective == pytest.approx(cold.objective, rel=1e-12)
    np.testing.assert_allclose(cvx.solve(data).u, cold.u, **U_TOL)


def test_batch_matches_single(dyn: DoubleIntegrator, dense: DenseTrackingQP):
    rng = np.random.default_rng(10)
    batch = [feasible_rows(rng, dyn, dense, k, n_nb=n)[0] for k, n in [("vel", 2), ("pos", 5)]]
    batch.append(empty(*reference(rng)))
    inf, xu = feasible_rows(rng, dyn, dense, "vel", n_nb=1)
    inf.h[: inf.n_rows] = np.einsum("ci,ci->c", inf.G, xu[inf.step]) + 1.0
    batch.append(inf)
    batch[0].u_warm = np.zeros((N, 2))
    out = dense.solve_batch(batch)
    assert len(out) == len(batch) and dense.solve_batch([]) == []
    for d, b in zip(batch, out, strict=True):
        a = dense.solve(d)
        assert b.ok and b.status == a.status
        # same maths; only the floating-point order of the batched products differs
        np.testing.assert_allclose(b.u, a.u, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(b.slack, a.slack, rtol=1e-9, atol=1e-9)
        assert b.objective == pytest.approx(a.objective, rel=1e-10)
    assert out[-1].slack.max() > 0.1


# ---------------------------------------------------------------------------- failures
def assert_failed(sol: QPSolution, data: QPData) -> None:
    assert not sol.ok and sol.status not in ("optimal", "optimal_inaccurate")
    assert np.all(sol.u == 0.0) and sol.u.shape == (N, 2)
    assert sol.x.shape == (N + 1, 4) and np.all(np.isfinite(sol.x))
    np.testing.assert_array_equal(sol.x[0], data.x0)
    assert np.all(np.isfinite(sol.slack)) and sol.slack.shape == (L,)


def test_injected_solver_failure(monkeypatch, dyn, dense: DenseTrackingQP, cvx):
    data, _ = feasible_rows(np.random.default_rng(11), dyn, dense, "vel", n_nb=3)

    def iter_limit(H, f, A, bupper, blower=None, sense=None, **kw):
        return np.full(f.shape[0], np.nan), np.nan, -4, {"iterations": 10_000}

    monkeypatch.setattr(mq.daqp, "solve", iter_limit)
    sol = dense.solve(data)
    assert_failed(sol, data)
    assert sol.status == "iteration_limit"

    def boom(*args, **kw):
        raise RuntimeError("solver crashed")

    monkeypatch.setattr(mq.daqp, "solve", boom)
    sol = dense.solve(data)
    assert_failed(sol, data)
    assert sol.status == "failed: RuntimeError"

    def cvx_boom(*args, **kw):
        raise cp.SolverError("clarabel crashed")

    monkeypatch.setattr(cvx.problem, "solve", cvx_boom)
    assert_failed(cvx.solve(data), data)


def test_speed_cap_binds_and_paths_agree(dyn: DoubleIntegrator, dense: DenseTrackingQP, cvx):
    """A 1 m/s cap on a reference at 2 m/s: every planned velocity axis within the cap, the
    same solution on both paths, and a cap above v_max changes nothing."""
    x0 = np.array([0.0, 0.0, 0.5, -0.5])
    xref = np.zeros((N + 1, 4))
    xref[:, 0] = 2.0 * DT * np.arange(N + 1)
    xref[:, 1] = -1.5 * DT * np.arange(N + 1)
    xref[:, 2:] = [2.0, -1.5]
    capped = empty(x0, xref)
    capped.v_cap = 1.0
    a, b = dense.solve(capped), cvx.solve(capped)
    assert_agree(a, b)
    assert np.abs(a.x[1:, 2:]).max() == pytest.approx(1.0, abs=1e-7)
    free = dense.solve(empty(x0, xref))
    assert np.abs(free.x[1:, 2:]).max() > 1.5  # the cap bites
    loose = empty(x0, xref)
    loose.v_cap = 20.0
    np.testing.assert_array_equal(dense.solve(loose).u, free.u)
    # batched: capped and uncapped instances side by side give their single solutions
    both = dense.solve_batch([capped, empty(x0, xref)])
    np.testing.assert_allclose(both[0].u, a.u, atol=1e-12)
    np.testing.assert_allclose(both[1].u, free.u, atol=1e-12)


def test_speed_cap_below_current_speed_relaxes_to_braking(dense: DenseTrackingQP, cvx):
    """At 3 m/s with a 0.5 m/s cap the problem stays feasible: the bound follows braking at
    90% of u_max (3 - 0.9 * 0.25 k m/s at step k) until it meets the cap."""
    x0 = np.array([0.0, 0.0, 3.0, 0.0])
    xref = np.zeros((N + 1, 4))
    xref[:, 0] = 3.0 * DT * np.arange(N + 1)
    xref[:, 2] = 3.0
    data = empty(x0, xref)
    data.v_cap = 0.5
    a, b = dense.solve(data), cvx.solve(data)
    assert_agree(a, b)
    bound = np.maximum(0.5, 3.0 - 0.9 * DT * dense.u_max * np.arange(1, N + 1))
    assert np.all(a.x[1:, 2] <= bound + 1e-7)
    assert a.x[1:, 2] == pytest.approx(bound, abs=1e-6)  # tracking presses against it
    assert a.x[-1, 2] == pytest.approx(0.5, abs=1e-6)


def test_a_stalled_soft_solve_is_retried_with_the_automatic_proximal_weight(
    monkeypatch, dyn: DoubleIntegrator
):
    """A softened problem captured from the VO-MPC (paper4, noise 0.25, seed 43, step 116: 8
    neighbours, 200 rows, a speed cap) on which DAQP's generic PyPI wheel stalled with the fixed
    proximal weight (a build for the CPU at hand solves it: the stall depends on rounding). The
    stall is injected here, so the test does not depend on how DAQP was compiled: the retry with
    the automatic weight solves the problem and agrees with the CVXPY reference."""
    from baselines.vo_mpc import SOFT_DAQP_OPTIONS

    raw = np.load(Path(__file__).parent / "data" / "stalled_soft_qp.npz")
    data = QPData(**{k: raw[k] for k in ("x0", "xref", "G", "h", "step", "slack", "u_warm")},
                  n_rows=int(raw["n_rows"]), v_cap=float(raw["v_cap"]))  # fmt: skip
    qp = DenseTrackingQP(dyn, max_slacks=72, max_rows=200, soft_solver_options=SOFT_DAQP_OPTIONS)
    calls: list[float] = []
    real_solve = mq.daqp.solve

    def stalling_solve(*args, **kwargs):
        calls.append(kwargs.get("eps_prox", -1.0))
        if kwargs.get("eps_prox") == SOFT_DAQP_OPTIONS["eps_prox"]:  # the fixed weight stalls
            z, fval, _flag, info = real_solve(*args, **{**kwargs, "iter_limit": 1})
            return z, fval, -4, info
        return real_solve(*args, **kwargs)

    monkeypatch.setattr(mq.daqp, "solve", stalling_solve)
    sol = qp.solve(data)
    assert calls[-2:] == [SOFT_DAQP_OPTIONS["eps_prox"], -1.0]  # stalled, then retried
    assert sol.ok and sol.status == "optimal"
    ref = CvxpyTrackingQP(dyn, max_slacks=72, max_rows=200, slack_layout=(9, 8)).solve(data)
    np.testing.assert_allclose(sol.u, ref.u, atol=1e-4)
    np.testing.assert_allclose(sol.slack, ref.slack, atol=1e-5)
    assert sol.slack.max() > 0.1  # softened indeed


def test_infeasible_velocity_box_reports_failure(dense: DenseTrackingQP, cvx: CvxpyTrackingQP):
    """|v_0| = 11 m/s cannot get below 10 m/s in one step at 5 m/s^2: the hard box fails."""
    x0 = np.array([0.0, 0.0, 11.0, 0.0])
    data = empty(x0, np.tile(x0, (N + 1, 1)))
    for qp in (dense, cvx):
        sol = qp.solve(data)
        assert_failed(sol, data)
        assert "infeasible" in sol.status


def _bad(data: QPData, **changes) -> QPData:
    fields = dict(vars(data))
    fields.update(changes)
    return QPData(**fields)


@pytest.mark.parametrize(
    ("field", "change"),
    [
        ("x0", {"x0": np.zeros(3)}),
        ("x0", {"x0": np.array([0.0, np.nan, 0.0, 0.0])}),
        ("xref", {"xref": np.zeros((N, 4))}),
        ("xref", {"xref": np.full((N + 1, 4), np.inf)}),
        ("G", {"G": np.zeros((C, 3))}),
        ("G", {"G": np.full((C, 4), np.nan)}),
        ("h", {"h": np.zeros(C - 1)}),
        ("h", {"h": np.full(C, np.nan)}),
        ("step", {"step": np.zeros(C, int)}),
        ("step", {"step": np.full(C, N + 1)}),
        ("step", {"step": np.full(C, 1.5)}),
        ("slack", {"slack": np.full(C, L)}),
        ("slack", {"slack": np.zeros(C - 1, int)}),
        ("n_rows", {"n_rows": C + 1}),
        ("n_rows", {"n_rows": -1}),
        ("n_rows", {"n_rows": 2.0}),
        ("u_warm", {"u_warm": np.zeros((N - 1, 2))}),
        ("u_warm", {"u_warm": np.full((N, 2), np.nan)}),
        ("v_cap", {"v_cap": -0.1}),
        ("v_cap", {"v_cap": np.nan}),
        ("v_cap", {"v_cap": "fast"}),
    ],
)
def test_bad_input_raises_value_error(field, change, dense: DenseTrackingQP, cvx):
    rng = np.random.default_rng(12)
    x0, xref = reference(rng)
    good = QPData(x0, xref, np.zeros((C, 4)), np.zeros(C), np.ones(C, int), np.zeros(C, int), 5)
    bad = _bad(good, **change)
    for qp in (dense, cvx):
        assert qp.solve(good).ok
        with pytest.raises(ValueError, match=field):
            qp.solve(bad)
    with pytest.raises(ValueError, match=field):
        dense.solve_batch([good, bad])


def test_too_many_rows_per_step_and_bad_config(dyn: DoubleIntegrator, cvx: CvxpyTrackingQP):
    x0, xref = reference(np.random.default_rng(13))
    data = QPData(x0, xref, np.zeros((9, 4)), -np.ones(9), np.full(9, 3), np.zeros(9, int), 9)
    with pytest.raises(ValueError, match="step"):
        cvx.solve(data)
    with pytest.raises(ValueError, match="R"):
        DenseTrackingQP(dyn, R=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="rho"):
        DenseTrackingQP(dyn, rho=-1.0)
    with pytest.raises(ValueError, match="backend"):
        DenseTrackingQP(dyn, backend="osqp")


# ---------------------------------------------------------------------------- slack layout
def test_slack_layout_agrees_with_the_generic_reference(dyn: DoubleIntegrator, dense: DenseTrackingQP, cvx):
    """The (group, step) slot layout is the same problem with a constant slot-to-slack map."""
    laid = CvxpyTrackingQP(dyn, horizon=N, max_rows=C, max_slacks=L, slack_layout=(1, 0))
    assert laid.problem.is_dpp() and not hasattr(laid, "S_par")
    rng = np.random.default_rng(11)
    for kind in ("vel", "pos"):
        data, _ = feasible_rows(rng, dyn, dense, kind)
        assert_agree(laid.solve(data), cvx.solve(data))
    data, xu = feasible_rows(rng, dyn, dense, "vel", n_nb=3)  # infeasible: positive slacks
    data.h[: data.n_rows] = np.einsum("ci,ci->c", data.G, xu[data.step]) + 2.0
    a, b = laid.solve(data), cvx.solve(data)
    assert_agree(a, b)
    assert np.all(a.slack[:3] > 0.1)
    # the planners' layout: 3 separate slacks per group, later steps share the fourth
    laid3 = CvxpyTrackingQP(dyn, horizon=N, max_rows=2 * N, max_slacks=8, slack_layout=(4, 3))
    steps = np.arange(1, N + 1)
    slack = np.concatenate([g * 4 + np.minimum(steps - 1, 3) for g in (0, 1)])
    x0, xref = reference(rng)
    g = np.tile([0.0, 0.0, 1.0, 0.0], (2 * N, 1))
    h = np.full(2 * N, x0[2] + 0.6)  # unreachable at steps 1-2: slack on the separate ones
    ok = QPData(x0, xref, g, h, np.tile(steps, 2), slack, 2 * N)
    generic = CvxpyTrackingQP(dyn, horizon=N, max_rows=2 * N, max_slacks=8)
    assert_agree(laid3.solve(ok), generic.solve(ok))
    broken = QPData(x0, xref, g, h, np.tile(steps, 2), np.zeros(2 * N, int), 2 * N)
    with pytest.raises(ValueError, match="slack_layout"):
        laid3.solve(broken)
    with pytest.raises(ValueError, match="slack_layout"):
        CvxpyTrackingQP(dyn, horizon=N, max_rows=C, max_slacks=L, slack_layout=(3, 0))  # 8 % 3
