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
                      "take_over_softened", "braking_share", "barrier", "rho"}  # fmt: skip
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
