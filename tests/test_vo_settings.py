"""VOSettings: one set of options, three presets, shared by the VO-MPC and the shield."""

from __future__ import annotations

import dataclasses

import pytest

from baselines.lab.registry import make_policy
from baselines.shield import VOShield
from baselines.vo.settings import FIELD_NAMES, SHIELD_BRAKING_SHARE, SHIELD_TIME_HORIZON, VOSettings
from baselines.vo_mpc import VOMPC


def test_presets_differ_where_the_planner_and_the_shield_differ():
    planner, shield = VOSettings.planner(), VOSettings.shield()
    differ = {f for f in FIELD_NAMES if getattr(planner, f) != getattr(shield, f)}
    assert differ == {"horizon", "time_horizon", "passive_position_delta", "neighbor_lookahead",
                      "take_over_softened", "braking_share", "urgency_time", "barrier", "rho",
                      "route"}  # fmt: skip
    assert (shield.horizon, shield.braking_share, shield.barrier) == (1, SHIELD_BRAKING_SHARE, None)
    assert VOShield().settings()["time_horizon"] == SHIELD_TIME_HORIZON


def test_options_override_a_preset_by_name():
    a = VOShield(horizon=10, delta=0.05)
    b = VOShield(VOSettings.shield().replace(horizon=10, delta=0.05))
    assert a.settings() == b.settings() and a.horizon == 10
    assert VOMPC(delta=0.05).settings() == VOMPC(VOSettings.planner().replace(delta=0.05)).settings()
    assert VOMPC().vo_settings == VOSettings.planner() and VOShield().vo_settings == VOSettings.shield()


def test_every_setting_is_accepted_by_both_and_reaches_their_settings():
    """One concept: a field changed from its preset changes what both report (or is refused)."""
    changed = {"delta": 0.05, "safety_margin": 0.1, "responsibility": 1.0, "sensing_radius": 3.0,
               "max_neighbors": 5, "accel_psd": 9.0, "slack_urgency": 0.5, "v_max": 4.0,
               "passive_position_delta": 0.01, "passive_time_horizon": 0.3}  # fmt: skip
    for cls, preset in ((VOMPC, VOSettings.planner()), (VOShield, VOSettings.shield())):
        base = cls().settings()
        for key, value in changed.items():
            assert cls(**{key: value}).settings() != base, (cls.__name__, key)
        assert dataclasses.replace(preset) == preset


def test_the_paper_preset_is_vo_mpc_paper():
    paper = make_policy("vo-mpc-paper")
    assert paper.name == "vo-mpc-paper" and paper.vo_settings == VOSettings.paper()
    assert make_policy("vo-mpc-paper", delta=0.2).settings()["delta"] == 0.2


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match=r"unknown VO setting.*'deltaa'"):
        VOShield(deltaa=0.1)
    with pytest.raises(ValueError, match=r"unknown VO setting.*'control_weight'"):
        VOMPC(control_weight=1.0)  # the shield's own cost, not a VO setting
    with pytest.raises(ValueError, match=r"barrier=None .* is the shield's"):
        VOMPC(barrier=None)
    with pytest.raises(ValueError, match="time_horizon=None"):
        VOMPC(VOSettings.shield().replace(barrier=False))


@pytest.mark.parametrize(
    ("field", "bad"),
    [("horizon", 0), ("horizon", 2.0), ("max_neighbors", True), ("sensing_radius", 0.0),
     ("v_max", float("nan")), ("accel_psd", -1.0), ("prediction_accel_psd", "0.1"),
     ("quiet_accel_psd", -2.0), ("rho", 0.0), ("tracker", "kalman"), ("noise", 1.0),
     ("neighbor_lookahead", -1.0), ("take_over_softened", 1), ("braking_share", 1.5),
     ("barrier", "yes"), ("barrier_braking", 0.0), ("barrier_delta", 0.6), ("slack_urgency", -0.1),
     ("urgency_time", -1.0),
     ("delta", 1.0), ("mode", "both"), ("time_horizon", -1.0), ("passive_time_horizon", 0.0),
     ("responsibility", 0.0), ("position_delta", 1.5)],
)  # fmt: skip
def test_the_settings_check_every_field_themselves(field, bad):
    """One home for the checks: the settings refuse a bad field, whoever builds them."""
    with pytest.raises(ValueError, match=field):
        VOSettings(**{field: bad})
    with pytest.raises(ValueError, match=field):
        VOSettings.shield().replace(**{field: bad})


def test_resolved_fills_in_what_the_shields_horizon_chooses():
    one_step, predictive = VOSettings.shield().resolved(), VOSettings.shield().replace(horizon=10).resolved()
    assert (one_step.barrier, one_step.time_horizon) == (True, SHIELD_TIME_HORIZON)
    assert (predictive.barrier, predictive.time_horizon) == (False, VOSettings.planner().time_horizon)
    assert VOSettings(rho=None).resolved().rho > 0
    with pytest.raises(ValueError, match="one-step"):
        VOSettings.shield().replace(horizon=10, barrier=True).resolved()
    assert VOSettings(braking_share=1).braking_share == 1.0 and isinstance(
        VOSettings(braking_share=1).braking_share, float
    )
