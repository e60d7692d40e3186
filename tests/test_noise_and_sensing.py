"""Noise statistics against the specification; neighbour selection against brute force."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import vo_env
from vo_env import sensing
from vo_env.noise import PAPER_W, NoiseSpec, cholesky_psd, correlate
from vo_env.sensing import nearest_from_distances, nearest_neighbors
from vo_env.simulator import World


@pytest.mark.parametrize("scale", [0.25, 1.0, 4.0])
def test_process_noise_covariance_matches_spec(scale):
    n = 4000
    noise = NoiseSpec.paper(scale)
    world = World(np.zeros((n, 2)), np.full(n, 0.1), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0),
                  noise=noise)  # fmt: skip
    rng = np.random.default_rng(0)
    samples = []
    for _ in range(10):
        world.reset()
        world.step(np.zeros((n, 2)), rng)
        samples.append(world.x.copy())
    w = np.concatenate(samples)
    expected = noise.step_covariance(0.05)
    # 40000 samples: relative standard error of a variance ~ 0.7%, of a covariance ~ 0.5% of diag
    np.testing.assert_allclose(np.cov(w.T), expected, rtol=0.04, atol=0.03 * expected.max())
    assert np.allclose(expected, 0.05**2 * scale * PAPER_W)


def test_measurement_noise_covariance_matches_spec():
    noise = NoiseSpec(process=np.zeros(4), scale=2.0)
    sc = vo_env.Scenario("two", np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([[0.0, 1.0], [1.0, 1.0]]),
                         np.array([0.1, 0.1]))  # fmt: skip
    env = vo_env.parallel_env(sc, noise=noise, terminate_on_goal=False, max_steps=3000)
    _, infos = env.reset(seed=0)
    err = []
    for _ in range(3000):
        truth = np.concatenate([env.world.x[1, :2], env.world.x[1, 2:]])
        err.append(infos["agent_0"]["neighbors"]["states"][0] - truth)
        _, _, _, _, infos = env.step({a: np.zeros(2) for a in env.agents})
    # 3000 samples: 3 standard errors of a velocity covariance are 3 * 0.1 / sqrt(3000) = 0.0055
    np.testing.assert_allclose(np.cov(np.array(err).T), 2.0 * PAPER_W, rtol=0.08, atol=0.0055)


@pytest.mark.parametrize(
    "cov",
    [
        PAPER_W,
        np.diag([0.0, 0.02, 0.0, 0.3]),
        np.zeros((4, 4)),
        [[2, 1, 0, 0], [1, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
    ],
    ids=["paper", "diagonal-with-zeros", "zero", "correlated"],
)
def test_correlate_is_the_matrix_product_bit_for_bit(cov):
    """The elementwise path for diagonal factors gives exactly ``z @ L^T`` (the env's trajectories
    and the ParallelEnv-batched equality rest on it); ``overwrite`` reuses the draws' memory."""
    factor_t = np.ascontiguousarray(cholesky_psd(np.asarray(cov, float)).T)
    z = np.random.default_rng(3).standard_normal((5000, 4)) * np.array([1.0, -2.0, 1e-3, 7.0])
    expected = z @ factor_t
    assert np.array_equal(correlate(z, factor_t), expected)
    z_copy = z.copy()
    out = correlate(z_copy, factor_t, overwrite=True)
    assert np.array_equal(out, expected)
    if np.count_nonzero(factor_t) == np.count_nonzero(np.diag(factor_t)) and np.diag(factor_t).any():
        assert out is z_copy  # scaled in place


def test_noise_spec_validation():
    with pytest.raises(ValueError, match="scale"):
        NoiseSpec(scale=-1)
    with pytest.raises(ValueError, match="4x4"):
        NoiseSpec(process=np.eye(3))
    with pytest.raises(ValueError, match="semi-definite"):
        NoiseSpec(process=-np.eye(4))
    L = cholesky_psd(np.diag([1.0, 0.0, 2.0, 0.0]))
    np.testing.assert_allclose(L @ L.T, np.diag([1.0, 0.0, 2.0, 0.0]), atol=1e-12)


@given(
    shape=st.tuples(st.integers(1, 5), st.integers(1, 6), st.integers(2, 14)),
    k=st.integers(1, 10),
    radius=st.sampled_from([0.5, 2.0, np.inf]),
    seed=st.integers(0, 10_000),
)
def test_selecting_minima_equals_the_stable_sort(shape, k, radius, seed):
    """Neighbour selection by repeated minima gives the stable sort's slots and distances, ties
    (equal distances, -0.0 against 0.0) and +inf entries included."""
    rng = np.random.default_rng(seed)
    d = rng.choice([0.0, -0.0, 0.25, 0.5, 1.0, 3.0, np.inf], size=shape)
    mixed = rng.random(shape) < 0.5  # continuous distances among the tied ones
    d[mixed] = rng.uniform(0.0, 4.0, shape)[mixed]
    limit, rows = sensing.SELECT_MAX, sensing.SELECT_MIN_ROWS
    try:
        sensing.SELECT_MAX, sensing.SELECT_MIN_ROWS = 64, 0  # force the minima
        selected = nearest_from_distances(d, k, radius)
        sensing.SELECT_MAX = 0  # force the sort
        sorted_ = nearest_from_distances(d, k, radius)
    finally:
        sensing.SELECT_MAX, sensing.SELECT_MIN_ROWS = limit, rows
    np.testing.assert_array_equal(selected[0], sorted_[0])
    assert np.array_equal(selected[1].view(np.int64), sorted_[1].view(np.int64))


@given(
    n=st.integers(2, 90),
    k=st.integers(1, 8),
    radius=st.floats(0.5, 20.0),
    seed=st.integers(0, 10_000),
)
def test_kdtree_neighbours_equal_brute_force(n, k, radius, seed):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-5, 5, (n, 2))
    observers = max(1, n - 3)
    ib, db = nearest_neighbors(pos, observers, k, radius, method="brute")
    it, dt = nearest_neighbors(pos, observers, k, radius, method="kdtree")
    np.testing.assert_allclose(db, dt, rtol=1e-12)
    np.testing.assert_array_equal(ib, it)
    # brute force from scratch
    d = np.linalg.norm(pos[:observers, None] - pos[None], axis=-1)
    d[np.arange(observers), np.arange(observers)] = np.inf
    for i in range(observers):
        expect = [j for j in np.argsort(d[i], kind="stable")[:k] if d[i, j] <= radius]
        assert ib[i, : len(expect)].tolist() == expect
        assert np.all(ib[i, len(expect) :] == -1)
