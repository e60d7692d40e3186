"""Observation encodings for learned policies (agents/features.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.features import MAX_URGENCY, ObservationEncoder, ObsScales, ego_features, observation_scale
from agents.wrappers import ScaleObservations
from vo_env.observation import observation_size


def _observation(k: int = 2) -> np.ndarray:
    """An agent of radius 0.2 at (5, 5) moving at (1, 0) m/s with its goal 5 m away at (8, 9), a
    neighbour of radius 0.2 dead ahead at 2 m, at rest (closing at 1 m/s), and empty slots."""
    obs = np.zeros(observation_size(k), dtype=np.float32)
    obs[0:11] = [5, 5, 1, 0, 3, 4, 0.5, 0, 1, 0, 0.2]
    obs[11:17] = [2, 0, -1, 0, 0.2, 1]  # relative position, relative velocity, radius, valid
    return obs


def test_ego_features_hand_worked():
    out = ego_features(_observation())
    np.testing.assert_allclose(out[0:2], [0.6, 0.8], atol=1e-7)  # toward the goal
    np.testing.assert_allclose(out[2:4], [1.0, 0.0])
    assert out[4] == pytest.approx(5 / (5 + 4))  # d / (d + L), L = 4 m
    assert out[5] == pytest.approx(1.0) and out[10] == pytest.approx(2.0)  # speed / V, r / R
    np.testing.assert_allclose(out[6:10], [0.125, 0, 1, 0], atol=1e-7)
    # neighbour: ahead, proximity (0.2 + 0.2) / 2, closing at 1 m/s, discs touch in 1.6 s
    np.testing.assert_allclose(out[11:17], [1, 0, 0.2, -1, 0, (1 / 1.6) / MAX_URGENCY], atol=1e-6)
    assert not out[17:].any()  # an empty slot is all zeros


def test_urgency_saturates_in_contact_and_vanishes_when_parting():
    touching, parting = _observation(1), _observation(1)
    touching[11] = 0.3  # centres 0.3 m apart, radii 0.4 m: overlapping
    parting[13] = 1.0  # the neighbour moves away at 1 m/s relative
    assert ego_features(touching)[13] == pytest.approx(1.0) and ego_features(touching)[16] == 1.0
    assert ego_features(parting)[16] == 0.0


@settings(max_examples=50, deadline=None)
@given(st.floats(-50, 50), st.floats(-50, 50))
def test_ego_features_do_not_depend_on_where_the_scene_lies(dx, dy):
    obs = _observation()
    moved = obs.copy()
    moved[0:2] += np.float32([dx, dy])  # the absolute position: the only absolute entry
    np.testing.assert_array_equal(ego_features(moved), ego_features(obs))


def test_the_scaled_encoder_is_the_fixed_division_and_round_trips_through_its_settings():
    batch = np.stack([_observation(), 2 * _observation()])
    scaled = ObservationEncoder(batch.shape[1])
    np.testing.assert_array_equal(scaled(batch), batch / observation_scale(2))
    ego = ObservationEncoder(batch.shape[1], "ego", ObsScales(length=2.0))
    for encoder in (scaled, ego):
        again = ObservationEncoder.from_settings(encoder.settings(), batch.shape[1])
        np.testing.assert_array_equal(again(batch), encoder(batch))
    np.testing.assert_array_equal(ego(batch), ego_features(batch, ObsScales(length=2.0)))
    old = ObservationEncoder.from_settings({"obs_scale": observation_scale(2).tolist()}, batch.shape[1])
    np.testing.assert_array_equal(old(batch), scaled(batch))  # models saved before "features"
    assert ObservationEncoder.from_settings({}, batch.shape[1]) is None
    with pytest.raises(ValueError, match="features must be one of"):
        ObservationEncoder(23, "raw")
    with pytest.raises(ValueError, match="not 11 \\+ 6 K"):
        ObservationEncoder(24)


def test_the_wrapper_takes_an_encoder():
    import vo_env

    env = ScaleObservations(vo_env.parallel_env("circle", n_agents=3), encoder=ObservationEncoder(35, "ego"))
    obs, _ = env.reset(seed=1)
    raw, _ = vo_env.parallel_env("circle", n_agents=3).reset(seed=1)
    for agent, o in obs.items():
        np.testing.assert_array_equal(o, ego_features(raw[agent]))
    with pytest.raises(ValueError, match="size 23"):
        ScaleObservations(vo_env.parallel_env("circle", n_agents=3), encoder=ObservationEncoder(23, "ego"))
