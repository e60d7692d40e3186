"""Scenarios: the paper's exact coordinates, generated layouts, reference trajectories."""

from __future__ import annotations

import numpy as np
import pytest

import vo_env
from vo_env.catalogue import make_scenario
from vo_env.scenarios import circle, crossing, first_overlap, movers, random_pairs

PAPER = {
    "paper1": ([(-4, 0), (-2, 2), (2, 2), (4, 0), (-2, -2), (2, -2)],
               [(4, 0), (-2, -2), (2, -2), (-4, 0), (-2, 2), (2, 2)]),
    "paper2": ([(-4, 0), (-2, 2), (2, 2), (4, 0), (-2, -2), (2, -2)],
               [(4, 0), (2, -2), (-2, -2), (-4, 0), (2, 2), (-2, 2)]),
    "paper3": ([(-6, 0), (-4, 2), (-2, 4), (0, 6), (2, 4), (4, 2), (6, 0), (-4, -2), (-2, -4),
                (0, -6), (2, -4), (4, -2)],
               [(6, 0), (-4, -2), (-2, -4), (0, -6), (2, -4), (4, -2), (-6, 0), (-4, 2), (-2, 4),
                (0, 6), (2, 4), (4, 2)]),
    "paper4": ([(-6, 0), (-4, 2), (-2, 4), (0, 6), (2, 4), (4, 2), (6, 0), (-4, -2), (-2, -4),
                (0, -6), (2, -4), (4, -2)],
               [(6, 0), (4, -2), (2, -4), (0, -6), (-2, -4), (-4, -2), (-6, 0), (4, 2), (2, 4),
                (0, 6), (-2, 4), (-4, 2)]),
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(PAPER))
def test_paper_coordinates(name):
    sc = make_scenario(name)
    starts, goals = PAPER[name]
    np.testing.assert_array_equal(sc.starts, np.array(starts, float))
    np.testing.assert_array_equal(sc.goals, np.array(goals, float))
    assert np.all(sc.radii == 0.1) and sc.dt == 0.05 and sc.reference_duration == 10.0
    assert sc.max_steps == 300


def test_reference_is_a_straight_line_at_constant_speed_then_held():
    sc = make_scenario("paper4")
    ref = sc.reference_states(0, 300)
    np.testing.assert_allclose(ref[:, 0, :2], sc.starts)
    np.testing.assert_allclose(ref[:, 100, :2], (sc.starts + sc.goals) / 2)  # t = 5 s
    np.testing.assert_allclose(ref[:, 200, :2], sc.goals)
    np.testing.assert_allclose(ref[:, 250, :2], sc.goals)
    np.testing.assert_allclose(ref[0, 10, 2:], [1.2, 0.0])
    assert np.all(ref[:, 200:, 2:] == 0)
    # the window starting at step 190 is a suffix of the full one
    np.testing.assert_allclose(sc.reference_states(190, 25), ref[:, 190:216])


@pytest.mark.parametrize("n", [2, 4, 6, 12, 24, 48, 100, 200])
def test_circle_starts_do_not_crowd(n):
    sc = circle(n)
    d = np.linalg.norm(sc.starts[:, None] - sc.starts[None], axis=-1) + np.eye(n) * 1e9
    assert d.min() >= 5 * 0.1 - 1e-9
    np.testing.assert_allclose(sc.goals, -sc.starts)
    speed = np.linalg.norm(sc.reference_velocity(), axis=1)
    assert np.all(speed <= 0.8 + 1e-9)


def test_circle_speed_and_mixed_radii():
    sc = circle(6, speed=2.4)
    np.testing.assert_allclose(np.linalg.norm(sc.reference_velocity(), axis=1), 2.4)
    mixed = circle(8, radii=[0.1, 0.2])
    assert mixed.radii.tolist() == [0.1, 0.2] * 4


def test_random_pairs_seeded_with_clearance():
    a = random_pairs(8, np.random.default_rng(3))
    b = random_pairs(8, np.random.default_rng(3))
    np.testing.assert_array_equal(a.starts, b.starts)
    for pts in (a.starts, a.goals):
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(8) * 1e9
        assert d.min() >= 0.5 - 1e-9


def test_crossing_streams_cross_at_right_angles():
    sc = crossing(6)
    v = sc.reference_velocity()
    assert np.allclose(v[:3, 1], 0) and np.all(v[:3, 0] > 0)
    assert np.allclose(v[3:, 0], 0) and np.all(v[3:, 1] > 0)


def test_movers_head_into_the_swap():
    sc = movers(6, 3, rng=np.random.default_rng(0))
    assert sc.n_obstacles == 3
    # each obstacle's closest approach to the origin is within ~1.5 m
    p, v = sc.obstacle_starts, sc.obstacle_velocities
    t = -(p * v).sum(1) / (v * v).sum(1)
    closest = np.linalg.norm(p + t[:, None] * v, axis=1)
    assert np.all(closest < 1.5) and np.all(t > 0)


def test_first_overlap():
    pts = np.array([[0, 0], [1, 0], [1.15, 0]], float)
    assert first_overlap(pts, np.full(3, 0.1)) == (1, 2)
    assert first_overlap(pts, np.full(3, 0.05)) is None


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"starts": [[0, 0]], "goals": [[1, 1], [2, 2]], "radii": [0.1]}, "disagree"),
        ({"starts": [[0, 0]], "goals": [[1, 1]], "radii": [0.0]}, "positive"),
        ({"starts": [[0, 0], [0.1, 0]], "goals": [[1, 1], [2, 2]], "radii": [0.1, 0.1]}, "overlap"),
        ({"starts": [[0, np.nan]], "goals": [[1, 1]], "radii": [0.1]}, "NaN"),
        ({"starts": [[0, 0, 0]], "goals": [[1, 1]], "radii": [0.1]}, "shape"),
    ],
)
def test_scenario_validation(kwargs, message):
    from vo_env.scenarios import Scenario

    with pytest.raises(ValueError, match=message):
        Scenario("bad", **kwargs)


def test_named_scenes_are_the_commands_scenes_and_unknown_ones_are_named():
    from baselines.lab.commands.compare import SCENARIOS
    from baselines.lab.commands.reproduce import SCENES
    from vo_env.catalogue import NAMED_SCENES, named_scenes

    assert SCENARIOS == named_scenes("circle6", "crossing8", "movers6")
    assert set(SCENES) <= set(NAMED_SCENES)
    for name, options in NAMED_SCENES.items():
        env = vo_env.parallel_env(**options)
        env.reset(seed=0)
        assert env.scenario.n_agents == options.get("n_agents", env.scenario.n_agents), name
    copy = named_scenes("circle6")
    copy["circle6"]["n_agents"] = 99  # a copy: the catalogue is not changed through it
    assert NAMED_SCENES["circle6"]["n_agents"] == 6
    with pytest.raises(ValueError, match=r"unknown named scene.*nope"):
        named_scenes("circle6", "nope")
