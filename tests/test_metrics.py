"""Episode metrics on hand-made trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vo_env.metrics import EpisodeStats, clearance, close_pairs, pairwise_distances


def test_collision_events_min_distance_and_time_to_goal():
    stats = EpisodeStats(2, np.array([0.1, 0.1, 0.2]), dt=0.1, goal_tolerance=0.1)
    goals = np.array([[1.0, 0.0], [-1.0, 0.0]])
    obstacle = [5.0, 5.0]
    xs = [-0.5, -0.2, -0.05, -0.2, -0.08, 0.5, 0.95]  # agent 0 x; agent 1 mirrors
    for t, x in enumerate(xs):
        pos = np.array([[x, 0.0], [-x, 0.0], obstacle])
        stats.update(pos, goals, None if t == 0 else np.zeros((2, 2)))
    s = stats.summary()
    # distance 0.1 (t=2) and 0.16 (t=4) are both < 0.2: two separate collision onsets
    assert s["collisions"] == 2 and s["collision_steps"] == 2 and not s["success"]
    assert s["min_distance"] == pytest.approx(0.1)
    assert s["min_clearance"] == pytest.approx(-0.1)
    assert s["time_to_goal"] == [pytest.approx(0.6), pytest.approx(0.6)]
    assert s["goal_reached"]
    assert s["path_length"][0] == pytest.approx(0.3 + 0.15 + 0.15 + 0.12 + 0.58 + 0.45)
    # the onsets, stamped with their step (0 = the reset): steps 2 and 4, the pair (0, 1)
    assert stats.onset_log == [(2, 0, 1, "agent-agent"), (4, 0, 1, "agent-agent")]


def test_agent_obstacle_collision_counts_and_obstacle_pairs_do_not():
    radii = np.array([0.1, 0.2, 0.2])
    pos = np.array([[0.0, 0.0], [3.0, 0.0], [3.1, 0.0]])  # obstacles overlap each other only
    i, j, d, dmin = close_pairs(pos, radii, 1, 0.0)
    assert len(i) == 0 and dmin == pytest.approx(3.0)
    pos[1] = [0.25, 0.0]
    i, j, d, _ = close_pairs(pos, radii, 1, 0.0)
    assert (i.tolist(), j.tolist()) == ([0], [1])


def test_close_pairs_large_team_matches_brute_force():
    rng = np.random.default_rng(0)
    pos = rng.uniform(-3, 3, (150, 2))
    radii = rng.uniform(0.05, 0.2, 150)
    i, j, d, dmin = close_pairs(pos, radii, 140, 0.5)
    full = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    clear = full - radii[:, None] - radii[None]
    mask = np.triu(clear < 0.5, 1)
    mask[140:, 140:] = False
    expect = set(zip(*np.nonzero(mask), strict=True))
    assert set(zip(i.tolist(), j.tolist(), strict=True)) == expect
    full[140:, 140:] = np.inf
    np.fill_diagonal(full, np.inf)
    assert dmin == pytest.approx(full.min())


# ---------------------------------------------------------------- pairwise metrics
def test_pairwise_distances_and_clearance() -> None:
    pos = np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 1.0]])
    dist = pairwise_distances(pos)
    expected = np.array([[np.inf, 5.0, 1.0], [5.0, np.inf, math.sqrt(18)], [1.0, math.sqrt(18), np.inf]])
    np.testing.assert_allclose(dist, expected)
    radii = np.array([0.5, 1.0, 0.6])
    clr = clearance(pos, radii)
    np.testing.assert_allclose(clr[0, 1], 3.5)
    np.testing.assert_allclose(clr[0, 2], -0.1)  # overlapping -> negative
    assert np.all(np.isinf(np.diag(clr)))
    np.testing.assert_allclose(clr, clr.T)
    np.testing.assert_allclose(clearance(pos, 0.5)[0, 1], 4.0)  # scalar radius


def test_pairwise_batched() -> None:
    rng = np.random.default_rng(1)
    pos = rng.normal(size=(2, 5, 2))
    dist = pairwise_distances(pos)
    assert dist.shape == (2, 5, 5)
    for b in range(2):
        for i in range(5):
            for j in range(5):
                want = np.inf if i == j else np.linalg.norm(pos[b, i] - pos[b, j])
                assert dist[b, i, j] == pytest.approx(want)
