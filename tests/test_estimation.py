"""Neighbour estimation: constant-velocity Kalman tracks (batch and filterpy reference)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from baselines.estimation.kalman import (
    MEASUREMENT_FLOOR,
    ActivitySplitTracker,
    BatchTeamTracker,
    FilterpyTeamTracker,
    TeamTracker,
    cv_process_noise,
    cv_transition,
)
from vo_env.noise import NoiseSpec, cholesky_psd

DT = 0.05
TRACKERS = [BatchTeamTracker, FilterpyTeamTracker]


def correlated_noise() -> NoiseSpec:
    """Full 4x4 covariances with x/y cross terms: exercises the batch tracker's coupled path."""
    rng = np.random.default_rng(7)
    a = rng.standard_normal((4, 4))
    b = rng.standard_normal((4, 4))
    return NoiseSpec(process=0.02 * a @ a.T, measurement=0.01 * b @ b.T + 0.005 * np.eye(4))


def assert_same_tracks(a: TeamTracker, b: TeamTracker, tol: float = 1e-10) -> None:
    oa, ta, ma, ca = a.all_estimates()
    ob, tb, mb, cb = b.all_estimates()
    np.testing.assert_array_equal(oa, ob)
    np.testing.assert_array_equal(ta, tb)
    np.testing.assert_allclose(ma, mb, rtol=0, atol=tol)
    np.testing.assert_allclose(ca, cb, rtol=0, atol=tol)


# --------------------------------------------------------------------------------------------
# tracking quality
# --------------------------------------------------------------------------------------------


def _track_cv_target(tracker: TeamTracker, runs: int, seed: int, steps: int = 100):
    """``runs`` independent observers 0..runs-1 track target 5 moving at exactly constant velocity.

    Returns the final truth (runs, 4), the estimates (runs, 4) and covariances (runs, 4, 4).
    """
    rng = np.random.default_rng(seed)
    L = cholesky_psd(tracker.noise.measurement_covariance())
    x = np.tile([1.0, -2.0, 0.8, -0.5], (runs, 1))
    observers, targets = np.arange(runs), np.full(runs, 5)
    for _ in range(steps):
        x[:, :2] += DT * x[:, 2:]
        tracker.update(observers, targets, x + rng.standard_normal((runs, 4)) @ L.T)
    obs, tgt, means, covs = tracker.all_estimates()
    assert obs.tolist() == list(range(runs)) and set(tgt.tolist()) == {5}
    return x, means, covs


@pytest.mark.parametrize("cls", TRACKERS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tracks_constant_velocity_target(cls, seed):
    noise = NoiseSpec.paper(1.0)
    # the target is known to move at constant velocity: no manoeuvre term
    tracker = cls(DT, noise, accel_psd=0.0)
    x, means, covs = _track_cv_target(tracker, runs=1, seed=seed)
    err = means[0] - x[0]
    sigma = np.sqrt(np.diag(covs[0]))
    raw_sigma = np.sqrt(np.diag(noise.measurement_covariance()))  # 0.1 m, 0.22 m/s
    assert np.all(np.abs(err) < 3 * sigma)
    assert np.all(np.abs(err[2:]) < 0.1)
    assert np.all(sigma < 0.5 * raw_sigma)  # the filter is far more certain than one measurement


def test_tracking_error_much_smaller_than_measurement_noise():
    """Over 500 independent runs (one per observer): RMS error well below the raw noise."""
    noise = NoiseSpec.paper(1.0)
    tracker = BatchTeamTracker(DT, noise, accel_psd=0.0)
    x, means, covs = _track_cv_target(tracker, runs=500, seed=11)
    rms = np.sqrt(np.mean((means - x) ** 2, axis=0))
    raw_sigma = np.sqrt(np.diag(noise.measurement_covariance()))
    assert np.all(rms[:2] < 0.5 * raw_sigma[:2]), rms
    assert np.all(rms[2:] < 0.05), rms
    # the reported covariance matches the error (slightly conservative: the model allows for
    # the world's process noise, this target has none)
    reported = np.sqrt(np.mean(np.einsum("kii->ki", covs), axis=0))
    assert np.all(rms < 1.1 * reported) and np.all(rms > 0.4 * reported), (rms, reported)


def _nees_mean(tracker_noise: NoiseSpec, tracker_psd: float, runs: int = 300, steps: int = 60):
    """Mean NEES over ``runs`` independent truths (one observer each), steps 10..steps.

    Truth: x[k+1] = F x[k] + w, w ~ N(0, Q) with Q of the *paper-noise, accel_psd=1* model;
    measurements z = x + v, v ~ N(0, s W).
    """
    world = NoiseSpec.paper(1.0)
    Q_true = cv_process_noise(DT, world, 1.0)
    F = cv_transition(DT)
    LQ = cholesky_psd(Q_true)
    LR = cholesky_psd(world.measurement_covariance())
    rng = np.random.default_rng(12345)
    tracker = BatchTeamTracker(DT, tracker_noise, accel_psd=tracker_psd)
    observers = np.arange(runs)
    targets = np.full(runs, 1000)
    x = rng.standard_normal((runs, 4))
    nees = []
    for k in range(steps):
        x = x @ F.T + rng.standard_normal((runs, 4)) @ LQ.T
        z = x + rng.standard_normal((runs, 4)) @ LR.T
        tracker.update(observers, targets, z)
        if k >= 10:
            obs, _, means, covs = tracker.all_estimates()
            assert np.array_equal(obs, observers)
            e = means - x
            nees.append(np.einsum("ki,ki->k", e, np.linalg.solve(covs, e[:, :, None])[:, :, 0]))
    return float(np.mean(nees))


def test_nees_consistent_for_matching_model():
    mean = _nees_mean(NoiseSpec.paper(1.0), 1.0)
    assert 3.5 < mean < 4.5, mean  # expected 4 (state dimension); 15000 correlated samples


def test_nees_detects_mismatched_models():
    # the band above is discriminating: no manoeuvre term -> overconfident,
    # 4x the noise -> underconfident
    assert _nees_mean(NoiseSpec.paper(1.0), 0.0) > 6.0
    assert _nees_mean(NoiseSpec.paper(4.0), 4.0) < 2.5


# --------------------------------------------------------------------------------------------
# batch == filterpy reference
# --------------------------------------------------------------------------------------------


def _random_run(noise: NoiseSpec, seed: int, steps: int = 50, max_missed: int = 3):
    """Run both trackers on the same random appear/disappear pattern; yield after each step."""
    rng = np.random.default_rng(seed)
    observers, entities = np.arange(5), np.arange(9)
    pairs = np.array([(o, t) for o in observers for t in entities if o != t])
    visible = rng.random(len(pairs)) < 0.5
    truth = rng.standard_normal((len(entities), 4))
    L = cholesky_psd(noise.measurement_covariance())
    batch = BatchTeamTracker(DT, noise, max_missed=max_missed)
    ref = FilterpyTeamTracker(DT, noise, max_missed=max_missed)
    for k in range(steps):
        truth[:, :2] += DT * truth[:, 2:]
        truth[:, 2:] += 0.2 * rng.standard_normal((len(entities), 2))
        # two-state Markov visibility with long gaps (drops) and returns (re-creation)
        flip = rng.random(len(pairs)) < np.where(visible, 0.15, 0.25)
        visible ^= flip
        if 20 <= k < 24:
            visible[:] = True  # every pair measured: the batch tracker's fast path
        elif 30 <= k < 33:
            visible &= rng.random(len(pairs)) < 0.3  # few measured: its gather/scatter path
        sel = np.flatnonzero(visible)
        if k != 21:  # step 21: measurements in sorted order; otherwise shuffled
            sel = rng.permutation(sel)
        o, t = pairs[sel, 0], pairs[sel, 1]
        z = truth[t] + rng.standard_normal((len(sel), 4)) @ L.T
        batch.update(o, t, z)
        ref.update(o, t, z)
        yield batch, ref


@pytest.mark.parametrize(("noise", "decoupled"), [(NoiseSpec.paper(1.0), True), (correlated_noise(), False)])
def test_batch_matches_filterpy(noise, decoupled):
    created = dropped = 0
    previous: set[tuple[int, int]] = set()
    ever: set[tuple[int, int]] = set()
    recreated = 0
    for batch, ref in _random_run(noise, seed=3):
        assert batch.axis_decoupled is decoupled
        assert_same_tracks(batch, ref)
        for o in range(6):  # observer 5 tracks nothing
            for a, b in zip(batch.estimates(o), ref.estimates(o), strict=True):
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)
        obs, tgt, _, _ = ref.all_estimates()
        now = set(zip(obs.tolist(), tgt.tolist(), strict=True))
        created += len(now - previous)
        dropped += len(previous - now)
        recreated += len((now - previous) & ever)
        ever |= now
        previous = now
    # the run really exercised creation, dropping and re-creation
    assert created > 40 and dropped > 20 and recreated > 10, (created, dropped, recreated)


@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    max_missed=st.integers(0, 4),
    scale=st.sampled_from([0.0, 0.25, 1.0, 4.0]),
)
def test_batch_matches_filterpy_property(seed, max_missed, scale):
    for batch, ref in _random_run(NoiseSpec.paper(scale), seed, steps=12, max_missed=max_missed):
        assert_same_tracks(batch, ref, tol=1e-9)


# --------------------------------------------------------------------------------------------
# horizon prediction
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", TRACKERS)
def test_predict_horizon_constant_velocity(cls):
    tracker = cls(DT, NoiseSpec.paper(1.0))
    rng = np.random.default_rng(0)
    for _ in range(5):
        tracker.update(np.array([0, 0, 1]), np.array([1, 2, 0]), rng.standard_normal((3, 4)))
    _, _, means, covs = tracker.all_estimates()
    H = 25
    mh, ch = tracker.predict_horizon(means, covs, H)
    assert mh.shape == (3, H + 1, 4) and ch.shape == (3, H + 1, 4, 4)
    k = np.arange(H + 1)[None, :, None]
    np.testing.assert_allclose(mh[:, :, :2], means[:, None, :2] + k * DT * means[:, None, 2:])
    np.testing.assert_allclose(mh[:, :, 2:], np.broadcast_to(means[:, None, 2:], (3, H + 1, 2)))
    np.testing.assert_array_equal(ch[:, 0], covs)
    trace = np.trace(ch, axis1=2, axis2=3)
    assert np.all(np.diff(trace, axis=1) > 0)
    # each step is one more predict: P_k = F P_{k-1} F' + Q
    F, Q = tracker.F, tracker.Q
    np.testing.assert_allclose(ch[:, 1:], F @ ch[:, :-1] @ F.T + Q, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(ch, ch.swapaxes(2, 3), atol=1e-15)
    # horizon 0 is the estimate itself; bad arguments are rejected
    m0, c0 = tracker.predict_horizon(means, covs, 0)
    np.testing.assert_array_equal(m0[:, 0], means)
    with pytest.raises(ValueError):
        tracker.predict_horizon(means, covs, -1)
    with pytest.raises(ValueError):
        tracker.predict_horizon(means[:, :3], covs, 3)
    with pytest.raises(ValueError):
        tracker.predict_horizon(means, covs[:2], 3)


def test_process_noise_formula():
    noise = NoiseSpec.paper(1.0)
    q = 0.7
    Q = cv_process_noise(DT, noise, q)
    expected = noise.step_covariance(DT).copy()
    for a in (0, 1):
        expected[np.ix_([a, a + 2], [a, a + 2])] += q * np.array([[DT**3 / 3, DT**2 / 2], [DT**2 / 2, DT]])
    np.testing.assert_allclose(Q, expected, rtol=1e-15)
    tracker = BatchTeamTracker(DT, noise, accel_psd=q)
    np.testing.assert_array_equal(tracker.Q, Q)
    np.testing.assert_allclose(tracker.R, noise.measurement_covariance() + 1e-9 * np.eye(4))


# --------------------------------------------------------------------------------------------
# track life cycle
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", TRACKERS)
def test_track_dropped_after_max_missed_and_recreated(cls):
    noise = NoiseSpec.paper(1.0)
    tracker = cls(DT, noise, max_missed=3)
    z0 = np.array([[0.0, 0.0, 1.0, 2.0]])
    tracker.update(np.array([2]), np.array([7]), z0)
    ids, means, covs = tracker.estimates(2)
    np.testing.assert_array_equal(means, z0)
    # a new track starts at the measurement with the measurement's covariance
    np.testing.assert_array_equal(tracker.P0, tracker.R)
    np.testing.assert_allclose(
        covs[0], noise.measurement_covariance() + MEASUREMENT_FLOOR * np.eye(4), rtol=1e-15
    )
    traces = [np.trace(covs[0])]
    none = (np.array([], dtype=int), np.array([], dtype=int), np.empty((0, 4)))
    for missed in (1, 2, 3):  # coasting: predicted only
        tracker.update(*none)
        ids, means, covs = tracker.estimates(2)
        assert ids.tolist() == [7], missed
        np.testing.assert_allclose(means[0], [missed * DT, 2 * missed * DT, 1.0, 2.0])
        traces.append(np.trace(covs[0]))
    assert np.all(np.diff(traces) > 0)
    tracker.update(*none)  # 4th consecutive miss > max_missed: dropped
    ids, means, covs = tracker.estimates(2)
    assert ids.shape == (0,) and means.shape == (0, 4) and covs.shape == (0, 4, 4)
    assert tracker.n_tracks == 0
    z1 = np.array([[5.0, 5.0, 0.0, 0.0]])
    tracker.update(np.array([2]), np.array([7]), z1)  # reappears: a fresh track
    ids, means, covs = tracker.estimates(2)
    assert ids.tolist() == [7]
    np.testing.assert_array_equal(means, z1)
    np.testing.assert_array_equal(covs[0], tracker.P0)


@pytest.mark.parametrize("cls", TRACKERS)
def test_measurement_resets_miss_count(cls):
    tracker = cls(DT, NoiseSpec.paper(1.0), max_missed=1)
    one = (np.array([0]), np.array([1]), np.zeros((1, 4)))
    none = (np.array([], dtype=int), np.array([], dtype=int), np.empty((0, 4)))
    for _ in range(3):  # miss, measure, miss, measure, ...: never two misses in a row
        tracker.update(*one)
        tracker.update(*none)
        assert tracker.n_tracks == 1
    tracker.update(*none)
    assert tracker.n_tracks == 0


@pytest.mark.parametrize("cls", TRACKERS)
def test_max_missed_zero_drops_on_first_miss(cls):
    tracker = cls(DT, NoiseSpec.paper(1.0), max_missed=0)
    tracker.update(np.array([0, 0]), np.array([1, 2]), np.zeros((2, 4)))
    tracker.update(np.array([0]), np.array([2]), np.ones((1, 4)))
    assert tracker.estimates(0)[0].tolist() == [2]


@pytest.mark.parametrize("cls", TRACKERS)
def test_estimates_sorted_and_consistent(cls):
    tracker = cls(DT, NoiseSpec.paper(1.0))
    obs = np.array([4, 1, 4, 1, 9, 4])
    tgt = np.array([8, 3, 2, 0, 1, 5])
    z = np.arange(24, dtype=float).reshape(6, 4)
    tracker.update(obs, tgt, z)
    o, t, m, _ = tracker.all_estimates()
    assert list(zip(o.tolist(), t.tolist(), strict=True)) == sorted(
        zip(obs.tolist(), tgt.tolist(), strict=True)
    )
    ids, means, _ = tracker.estimates(4)
    assert ids.tolist() == [2, 5, 8]
    np.testing.assert_array_equal(means, z[[2, 5, 0]])
    assert tracker.estimates(3)[0].shape == (0,)
    # returned arrays are copies
    means[:] = np.nan
    assert np.isfinite(tracker.all_estimates()[2]).all()
    assert isinstance(tracker, TeamTracker)
    tracker.reset()
    assert tracker.n_tracks == 0 and tracker.all_estimates()[2].shape == (0, 4)


# --------------------------------------------------------------------------------------------
# degenerate noise and bad input
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", TRACKERS)
@pytest.mark.parametrize("accel_psd", [0.0, 1.0])
def test_noise_scale_zero(cls, accel_psd):
    tracker = cls(DT, NoiseSpec.noiseless(), accel_psd=accel_psd)
    np.testing.assert_array_equal(tracker.R, MEASUREMENT_FLOOR * np.eye(4))
    x = np.array([[0.0, 1.0, -1.0, 0.5], [2.0, 2.0, 0.0, 0.0]])
    with np.errstate(all="raise"):
        for k in range(40):
            x[:, :2] += DT * x[:, 2:]
            if 10 <= k < 13:  # a few misses, then exact measurements again
                tracker.update(np.array([], dtype=int), np.array([], dtype=int), np.empty((0, 4)))
            else:
                tracker.update(np.array([0, 0]), np.array([1, 2]), x)
        _, _, means, covs = tracker.all_estimates()
        mh, ch = tracker.predict_horizon(means, covs, 25)
    assert np.isfinite(means).all() and np.isfinite(covs).all()
    assert np.isfinite(mh).all() and np.isfinite(ch).all()
    np.testing.assert_allclose(means, x, atol=1e-6)
    assert np.linalg.eigvalsh(covs).min() > -1e-15


@pytest.mark.parametrize("cls", TRACKERS)
def test_bad_input_rejected_without_side_effects(cls):
    tracker = cls(DT, NoiseSpec.paper(1.0))
    tracker.update(np.array([0, 1]), np.array([1, 0]), np.zeros((2, 4)))
    before = tracker.all_estimates()
    z = np.zeros((3, 4))
    z[2, 1] = np.nan
    obs3, tgt3 = np.array([0, 1, 2]), np.array([1, 0, 0])
    with pytest.raises(ValueError, match=r"row 2 \(observer 2, target 0\)"):
        tracker.update(obs3, tgt3, z)
    z[2, 1] = np.inf
    with pytest.raises(ValueError, match="row 2"):
        tracker.update(obs3, tgt3, z)
    with pytest.raises(ValueError, match="shape"):
        tracker.update(obs3, tgt3, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="shape"):
        tracker.update(obs3, tgt3, np.zeros(4))
    with pytest.raises(ValueError, match="same length"):
        tracker.update(obs3, tgt3[:2], np.zeros((3, 4)))
    with pytest.raises(ValueError, match="1-d"):
        tracker.update(obs3[None], tgt3[None], np.zeros((3, 4)))
    with pytest.raises(ValueError, match="integer"):
        tracker.update(obs3 + 0.5, tgt3, np.zeros((3, 4)))
    with pytest.raises(ValueError, match=r"duplicate .* \(0, 1\)"):
        tracker.update(np.array([0, 1, 0]), np.array([1, 0, 1]), np.zeros((3, 4)))
    with pytest.raises(ValueError, match="int32"):
        tracker.update(np.array([2**40]), np.array([0]), np.zeros((1, 4)))
    after = tracker.all_estimates()
    for a, b in zip(before, after, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("cls", TRACKERS)
@pytest.mark.parametrize(
    "kwargs",
    [{"dt": 0.0}, {"dt": np.nan}, {"accel_psd": -1.0}, {"max_missed": -1}, {"max_missed": 1.5}],
)
def test_bad_parameters_rejected(cls, kwargs):
    args = {"dt": DT, "noise": NoiseSpec.paper(1.0)} | kwargs
    with pytest.raises(ValueError):
        cls(**args)


def test_activity_split_tracker_routes_and_reports_each_pair_once():
    """Inactive targets go to the passive (exact CV) filter; a pair in both is reported once."""
    noise = NoiseSpec(scale=1.0)
    split = ActivitySplitTracker(BatchTeamTracker(DT, noise, 25.0), BatchTeamTracker(DT, noise, 0.0))
    rng = np.random.default_rng(0)
    obs, tgt = np.array([0, 0, 1]), np.array([1, 2, 2])
    for _ in range(30):  # all three pairs manoeuvre
        split.update_split(obs, tgt, rng.normal(0, 0.1, (3, 4)), np.array([True, True, True]))
    for _ in range(3):  # target 2 finishes: its pairs move to the passive filter (old tracks coast)
        split.update_split(obs, tgt, rng.normal(0, 0.1, (3, 4)), np.array([True, False, False]))
    o, t, means, covs = split.all_estimates()
    assert sorted(zip(o.tolist(), t.tolist(), strict=True)) == [(0, 1), (0, 2), (1, 2)]  # no duplicates
    t_active, _, _ = split.active.estimates(0)
    t_passive, _, _ = split.passive.estimates(0)
    assert 2 in t_active and 2 in t_passive  # the coasting track exists but is not reported
    # the passive filter's velocity variance shrinks below the manoeuvring one's
    for _ in range(60):
        split.update_split(obs, tgt, rng.normal(0, 0.1, (3, 4)), np.array([True, False, False]))
    t_now, _, cov_now = split.passive.estimates(0)
    t_act, _, cov_act = split.active.estimates(0)
    assert 2 not in t_act  # dropped after max_missed
    assert cov_now[list(t_now).index(2)][2, 2] < 0.5 * cov_act[list(t_act).index(1)][2, 2]
