"""Tests for baselines.lab.plotting: files decode as non-blank images, the GIF's frame count, the
pairwise-distance helper against brute force, distance vs clearance, and markers."""

from __future__ import annotations

import itertools

import imageio.v3 as iio
import numpy as np
import pytest
from PIL import Image

from baselines.lab import plotting
from vo_env.rendering import agent_colors

DT = 0.05


def make_log(
    n: int = 3,
    steps: int = 30,
    m: int = 1,
    radii=None,
    obstacle_radii=None,
    marker: bool = False,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """A small EpisodeLog.arrays()-like dict: n agents swap across a circle of radius 2 m."""
    rng = np.random.default_rng(seed)
    ang = 2 * np.pi * np.arange(n) / n
    starts = 2.0 * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    goals = -starts
    s = np.linspace(0, 1, steps + 1)[:, None, None]
    refs = starts + s * (goals - starts)
    pos = refs + np.cumsum(rng.normal(0, 0.01, refs.shape), axis=0)
    vel = np.gradient(pos, DT, axis=0)
    obs_start = np.tile([[-3.0, 0.5]], (m, 1)) + np.arange(m)[:, None] * [0.0, 0.6]
    obs = obs_start + np.linspace(0, 1, steps + 1)[:, None, None] * [6.0, 0.0]
    log = {
        "times": np.arange(steps + 1) * DT,
        "positions": pos,
        "velocities": vel,
        "actions": np.diff(vel, axis=0) / DT,
        "obstacle_positions": obs.reshape(steps + 1, m, 2),
        "references": refs,
        "goals": goals,
        "radii": np.full(n, 0.2) if radii is None else np.asarray(radii, float),
        "obstacle_radii": np.full(m, 0.2) if obstacle_radii is None else np.asarray(obstacle_radii, float),
    }
    if marker:
        mk = np.zeros((steps, n), bool)
        mk[[3, 10, 11, 20], [0, 1, 1, 2]] = True
        log["marker_shield_intervened"] = mk
    return log


def read_png(path) -> np.ndarray:
    img = iio.imread(path)
    assert img.dtype == np.uint8 and img.ndim == 3
    return img[..., :3]


def assert_real_image(path, min_px: int = 200) -> np.ndarray:
    assert path.exists() and path.stat().st_size > 1000
    img = read_png(path)
    assert img.shape[0] > min_px and img.shape[1] > min_px
    assert img.reshape(-1, 3).astype(float).var(axis=0).sum() > 0
    # not nearly all one colour: plots are mostly white, but lines and text are drawn
    assert (img.min(axis=-1) < 200).mean() > 0.005
    return img


def count_colour(img: np.ndarray, rgb, tol: int = 12) -> int:
    return int((np.abs(img.astype(int) - np.asarray(rgb)).max(axis=-1) <= tol).sum())


def rgb255(color) -> np.ndarray:
    return np.round(np.asarray(color)[:3] * 255).astype(int)


PURE_RED = (255, 0, 0)


# ----------------------------------------------------------------------------- static plots
def test_trajectories_png_has_every_agent_colour(tmp_path):
    log = make_log()
    out = plotting.plot_trajectories(log, tmp_path / "a" / "b" / "traj.png", title="swap")
    assert out == tmp_path / "a" / "b" / "traj.png"  # parent folders created, path returned
    img = assert_real_image(out)
    for c in agent_colors(3):
        assert count_colour(img, rgb255(c)) > 50
    assert count_colour(img, PURE_RED, tol=30) == 0  # no markers in this log


def test_markers_drawn_when_present(tmp_path):
    log = make_log(marker=True)
    pts = plotting.marker_points(log)
    assert list(pts) == ["shield intervened"]
    np.testing.assert_array_equal(pts["shield intervened"], [[3, 0], [10, 1], [11, 1], [20, 2]])
    img = read_png(plotting.plot_trajectories(log, tmp_path / "traj.png"))
    assert count_colour(img, PURE_RED, tol=30) > 20
    img3 = read_png(plotting.plot_trajectories_3d(log, tmp_path / "traj3d.png"))
    assert count_colour(img3, PURE_RED, tol=30) > 5
    plain = read_png(plotting.plot_trajectories_3d(make_log(), tmp_path / "plain3d.png"))
    assert count_colour(plain, PURE_RED, tol=30) == 0


def test_trajectories_3d_png(tmp_path):
    img = assert_real_image(plotting.plot_trajectories_3d(make_log(), tmp_path / "t3.png"))
    for c in agent_colors(3):
        assert count_colour(img, rgb255(c)) > 20


def test_world_limits_cover_everything_and_are_square():
    log = make_log(m=2)
    (x0, x1), (y0, y1) = plotting.world_limits(log)
    assert x1 - x0 == pytest.approx(y1 - y0)
    for key in ("positions", "references", "goals", "obstacle_positions"):
        p = log[key].reshape(-1, 2)
        assert (p[:, 0] > x0).all() and (p[:, 0] < x1).all()
        assert (p[:, 1] > y0).all() and (p[:, 1] < y1).all()


# ----------------------------------------------------------------------------- distances
def brute_force(log, clearance: bool) -> float:
    pos, obs = log["positions"], log["obstacle_positions"]
    r, ro = log["radii"], log["obstacle_radii"]
    best = np.inf
    for k in range(len(pos)):
        for i, j in itertools.combinations(range(pos.shape[1]), 2):
            d = np.hypot(*(pos[k, i] - pos[k, j])) - (r[i] + r[j] if clearance else 0)
            best = min(best, d)
        for i in range(pos.shape[1]):
            for j in range(obs.shape[1]):
                d = np.hypot(*(pos[k, i] - obs[k, j])) - (r[i] + ro[j] if clearance else 0)
                best = min(best, d)
    return best


def test_pairwise_series_uniform_radii_is_distance():
    log = make_log(n=4, m=2)
    s = plotting.pairwise_series(log)
    assert s.kind == "distance" and s.threshold == pytest.approx(0.4)
    assert s.values.shape == (4 * 3 // 2 + 4 * 2, 31)
    assert s.is_obstacle.sum() == 8 and len(s.labels) == len(s.values)
    assert s.min_value == pytest.approx(brute_force(log, clearance=False))
    p, k = s.argmin
    assert s.values[p, k] == s.min_value


@pytest.mark.parametrize("radii, obstacle_radii", [([0.1, 0.2, 0.3], [0.2]), ([0.2, 0.2, 0.2], [0.5])])
def test_pairwise_series_mixed_radii_is_clearance(radii, obstacle_radii):
    log = make_log(radii=radii, obstacle_radii=obstacle_radii)
    s = plotting.pairwise_series(log)
    assert s.kind == "clearance" and s.threshold == 0.0
    assert s.min_value == pytest.approx(brute_force(log, clearance=True))
    assert s.min_value != pytest.approx(brute_force(log, clearance=False))


def test_pairwise_distance_png_and_no_pairs(tmp_path):
    log = make_log(marker=True)
    assert_real_image(plotting.plot_pairwise_distances(log, tmp_path / "d.png", title="d"))
    mixed = make_log(radii=[0.1, 0.2, 0.3])
    assert_real_image(plotting.plot_pairwise_distances(mixed, tmp_path / "c.png"))
    lone = make_log(n=1, m=0)
    assert np.isnan(plotting.pairwise_series(lone).min_value)
    assert_real_image(plotting.plot_pairwise_distances(lone, tmp_path / "none.png"))


# ----------------------------------------------------------------------------- animation
@pytest.mark.parametrize("n_states, max_frames", [(31, 12), (31, 200), (201, 200), (5, 1)])
def test_frame_indices(n_states, max_frames):
    idx = plotting.frame_indices(n_states, max_frames)
    assert len(idx) == min(n_states, max_frames)
    assert idx[0] == 0 and (max_frames == 1 or idx[-1] == n_states - 1)
    assert (np.diff(idx) > 0).all()
    if len(idx) > 2:  # evenly spread: gaps differ by at most one state
        assert np.ptp(np.diff(idx)) <= 1


@pytest.mark.parametrize("max_frames", [12, 200])
def test_animate_frame_count_and_content(tmp_path, max_frames):
    log = make_log(m=1)
    out = plotting.animate(log, tmp_path / "gif" / "ep.gif", fps=10, max_frames=max_frames)
    frames = iio.imread(out, index=None)
    expected = len(plotting.frame_indices(31, max_frames))
    assert frames.shape[0] == expected == min(31, max_frames)
    assert frames.shape[1:3] == (360, 360)
    assert out.stat().st_size < 400_000
    first, last = frames[0][..., :3], frames[-1][..., :3]
    assert not np.array_equal(first, last)  # the agents moved
    for c in agent_colors(3):
        assert count_colour(first, rgb255(c), tol=20) > 20
    with Image.open(out) as im:
        assert im.info["duration"] == 100 and im.info["loop"] == 0


def test_animate_without_trail_or_obstacles(tmp_path):
    out = plotting.animate(make_log(m=0), tmp_path / "plain.gif", max_frames=5, trail=False)
    assert iio.imread(out, index=None).shape[0] == 5


# ----------------------------------------------------------------------------- generic lines
def test_plot_lines(tmp_path):
    x = np.array([2, 4, 8, 16])
    series = {
        "planner": (np.array([5.0, 9, 20, 45]), np.array([1.0, 2, 3, 5])),
        "orca": (np.array([0.1, 0.2, 0.4, 0.9]), None),
    }
    out = plotting.plot_lines(
        x,
        series,
        tmp_path / "l" / "t.png",
        "number of agents",
        "compute time [ms]",
        title="t",
        hline=(50, "dt = 50 ms"),
        logy=True,
    )
    img = assert_real_image(out)
    c0, c1 = (rgb255(c) for c in agent_colors(2))  # the default cycle is tab10 too
    assert count_colour(img, c0) > 20 and count_colour(img, c1) > 20
    assert_real_image(plotting.plot_lines(x, {"a": (x * 1.0, None)}, tmp_path / "p.png", "x", "y", hline=3.0))


def test_plot_tradeoff_draws_one_marker_per_policy(tmp_path):
    points = {"vo-mpc": (0.10, 0.79, 3.1), "goal+shield": (0.03, 0.76, 0.25), "orca": (0.9, 0.95, None)}
    img = assert_real_image(plotting.plot_tradeoff(points, tmp_path / "t.png", title="t"))
    colours = [rgb255(c) for c in agent_colors(3)]  # one cycle colour per policy
    assert all(count_colour(img, c) > 20 for c in colours)
