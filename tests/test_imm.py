"""IMM neighbour tracking: agreement with filterpy's IMMEstimator, mode switching, the factory."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_estimation import assert_same_tracks  # tests/ is on sys.path (pytest's rootdir import)

from baselines.estimation.imm import FilterpyIMMTeamTracker, IMMTeamTracker, switch_matrix
from baselines.estimation.kalman import ActivitySplitTracker, BatchTeamTracker, FilterpyTeamTracker
from baselines.estimation.tracking import make_team_tracker, optional_psd, tracker_settings
from vo_env.noise import NoiseSpec

DT = 0.05


def _run_pair(trackers, seed: int, steps: int, miss_prob: float, scale: float) -> None:
    """Feed the same measurements (with misses, drops and re-creations) to every tracker."""
    rng = np.random.default_rng(seed)
    obs_all, tgt_all = np.array([0, 0, 1, 1, 2]), np.array([1, 2, 0, 2, 0])
    truth = rng.normal(size=(5, 4))
    for t in range(steps):
        truth[:, :2] += DT * truth[:, 2:]
        if steps // 3 < t < steps // 2:  # a manoeuvre in the middle
            truth[:, 2:] += rng.normal(scale=0.25, size=(5, 2))
        seen = rng.random(5) >= miss_prob
        z = truth + rng.normal(scale=0.3 * np.sqrt(scale), size=(5, 4))
        for tr in trackers:
            tr.update(obs_all[seen], tgt_all[seen], z[seen])
        yield t


def _assert_same(a, b, tol=1e-9) -> None:
    assert_same_tracks(a, b, tol)
    np.testing.assert_allclose(a.mode_probabilities()[2], b.mode_probabilities()[2], rtol=0, atol=tol)


@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    miss=st.sampled_from([0.0, 0.2, 0.5]),
    scale=st.sampled_from([0.25, 1.0, 4.0]),
)
def test_batch_imm_matches_filterpy_imm_estimator(seed, miss, scale):
    """Every step, every track: means, covariances and mode probabilities agree to 1e-9."""
    noise = NoiseSpec(scale=scale)
    fast, ref = IMMTeamTracker(DT, noise), FilterpyIMMTeamTracker(DT, noise)
    for _ in _run_pair([fast, ref], seed, 60, miss, scale):
        _assert_same(fast, ref)


def test_imm_with_three_models_and_biased_prior_matches_reference():
    kw = dict(accel_psds=(0.1, 2.0, 25.0), switch_prob=0.1, initial_probs=(0.2, 0.3, 0.5), max_missed=2)
    fast, ref = IMMTeamTracker(DT, NoiseSpec(), **kw), FilterpyIMMTeamTracker(DT, NoiseSpec(), **kw)
    for _ in _run_pair([fast, ref], 3, 80, 0.3, 1.0):
        _assert_same(fast, ref)
    assert fast.mode_probabilities()[2].shape[1] == 3


def test_quiet_target_trusts_quiet_model_and_manoeuvre_switches_within_10_steps():
    """A cruising target: the quiet model wins and the velocity error bar shrinks well below the
    manoeuvring filter's; a 5 m/s^2 brake: the manoeuvring model takes over within 10 steps."""
    noise = NoiseSpec(scale=4.0)
    imm, single = IMMTeamTracker(DT, noise), BatchTeamTracker(DT, noise, 25.0)
    rng = np.random.default_rng(0)
    x = np.array([0.0, 0.0, 1.5, 0.0])
    L = np.linalg.cholesky(noise.measurement_covariance())
    obs, tgt = np.array([0]), np.array([1])
    for _ in range(200):
        x[:2] += DT * x[2:]
        for tr in (imm, single):
            tr.update(obs, tgt, (x + L @ rng.standard_normal(4))[None])
    mu_quiet = imm.mode_probabilities()[2][0, 0]
    assert mu_quiet > 0.8
    sd_imm = np.sqrt(imm.all_estimates()[3][0, 2, 2])
    sd_single = np.sqrt(single.all_estimates()[3][0, 2, 2])
    assert sd_imm < 0.8 * sd_single  # the reason for the IMM (at scale 4: 0.42 m/s for one filter)
    switched_at = None
    for k in range(40):  # brake at 5 m/s^2 along x
        x[2] = max(x[2] - 5.0 * DT, -1.5)
        x[:2] += DT * x[2:]
        imm.update(obs, tgt, (x + L @ rng.standard_normal(4))[None])
        if switched_at is None and imm.mode_probabilities()[2][0, 1] > 0.5:
            switched_at = k
    assert switched_at is not None and switched_at < 10


def test_switch_matrix_rows_are_distributions():
    T = switch_matrix(3, 0.3)
    np.testing.assert_allclose(T.sum(axis=1), 1.0)
    assert T[0, 0] == pytest.approx(0.7) and T[0, 1] == pytest.approx(0.15)
    for bad in (0.0, 1.0, np.nan, -0.1):
        with pytest.raises(ValueError, match="switch_prob"):
            switch_matrix(2, bad)


@pytest.mark.parametrize(
    "kwargs, match",
    [({"accel_psds": (1.0,)}, "at least two"), ({"accel_psds": (1.0, -2.0)}, "accel_psds"),
     ({"accel_psds": (1.0, np.inf)}, "accel_psds"), ({"initial_probs": (1.0, 0.0)}, "initial_probs"),
     ({"initial_probs": (1.0, 2.0, 3.0)}, "initial_probs"), ({"switch_prob": 2.0}, "switch_prob")],
)  # fmt: skip
@pytest.mark.parametrize("cls", [IMMTeamTracker, FilterpyIMMTeamTracker])
def test_bad_imm_parameters_rejected(cls, kwargs, match):
    with pytest.raises(ValueError, match=match):
        cls(DT, NoiseSpec(), **kwargs)


def test_bad_measurement_rejected_without_side_effects():
    imm = IMMTeamTracker(DT, NoiseSpec())
    imm.update(np.array([0]), np.array([1]), np.zeros((1, 4)))
    before = imm.all_estimates()
    with pytest.raises(ValueError, match="not finite"):
        imm.update(np.array([0]), np.array([1]), np.full((1, 4), np.nan))
    with pytest.raises(ValueError, match="duplicate"):
        imm.update(np.array([0, 0]), np.array([1, 1]), np.zeros((2, 4)))
    for a, b in zip(before, imm.all_estimates(), strict=True):
        np.testing.assert_array_equal(a, b)


def test_factory_builds_what_the_settings_ask_for():
    noise = NoiseSpec()
    assert isinstance(make_team_tracker("batch", DT, noise, 25.0), BatchTeamTracker)
    assert isinstance(make_team_tracker("filterpy", DT, noise, 25.0), FilterpyTeamTracker)
    assert isinstance(make_team_tracker("batch", DT, noise, 25.0, quiet_accel_psd=1.0), IMMTeamTracker)
    assert isinstance(make_team_tracker("filterpy", DT, noise, 25.0, 1.0), FilterpyIMMTeamTracker)
    split = make_team_tracker("batch", DT, noise, 25.0, 1.0, passive_accel_psd=0.0)
    assert isinstance(split, ActivitySplitTracker)
    assert isinstance(split.active, IMMTeamTracker) and split.passive.accel_psd == 0.0
    with pytest.raises(ValueError, match="tracker must be one of"):
        make_team_tracker("kalman", DT, noise, 25.0)
    for bad in (-1.0, np.nan, np.inf, "1", True):
        with pytest.raises(ValueError, match="quiet_accel_psd"):
            optional_psd("quiet_accel_psd", bad)
    assert tracker_settings(None, None) == {
        "quiet_accel_psd": None,
        "imm_switch_prob": 0.2,
        "passive_accel_psd": None,
    }
    expected = {"quiet_accel_psd": 1.0, "imm_switch_prob": 0.2, "passive_accel_psd": 0.0}
    assert tracker_settings(1.0, 0.0) == expected


def test_planners_default_to_one_filter_plus_passive_tracks_and_the_imm_is_an_option():
    import vo_env
    from baselines.lab.registry import make_policy

    env = vo_env.parallel_env(scenario="paper4")
    env.reset(seed=0)
    for name, active_cls in (("vo-mpc", BatchTeamTracker), ("det-mpc", BatchTeamTracker),
                             ("goal+shield", BatchTeamTracker)):  # fmt: skip
        pol = make_policy(name)
        pol.reset(env, seed=0)
        tracker = pol.neighbors.tracker if hasattr(pol, "neighbors") else pol.shield.neighbors.tracker
        assert isinstance(tracker, ActivitySplitTracker) and isinstance(tracker.active, active_cls), name
    paper = make_policy("vo-mpc-paper")
    paper.reset(env, seed=0)
    assert type(paper.neighbors.tracker) is BatchTeamTracker
    assert paper.settings()["quiet_accel_psd"] is None and paper.settings()["passive_accel_psd"] is None
    assert make_policy("vo-mpc").settings()["passive_accel_psd"] == 0.0
    imm = make_policy("vo-mpc", quiet_accel_psd=1.0)
    imm.reset(env, seed=0)
    assert isinstance(imm.neighbors.tracker.active, IMMTeamTracker)
    assert imm.settings()["quiet_accel_psd"] == 1.0
    with pytest.raises(ValueError, match="passive_accel_psd"):
        make_policy("vo-mpc", passive_accel_psd=-1.0)
