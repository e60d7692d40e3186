"""The neighbour tracker a planner or shield asks for, built from its settings in one place."""

from __future__ import annotations

from baselines.estimation.imm import DEFAULT_SWITCH_PROB, FilterpyIMMTeamTracker, IMMTeamTracker
from baselines.estimation.kalman import ActivitySplitTracker, BatchTeamTracker, FilterpyTeamTracker
from vo_env.noise import NoiseSpec
from vo_env.validation import number

__all__ = ["TRACKER_KINDS", "make_team_tracker", "optional_psd", "tracker_settings"]

TRACKER_KINDS = ("batch", "filterpy")


def optional_psd(name: str, value: float | None) -> float | None:
    """``value`` as a float, or None; ValueError naming ``name`` unless finite and >= 0."""
    return None if value is None else number(name, value, minimum=0, unit="m^2/s^3")


def tracker_settings(quiet_accel_psd: float | None, passive_accel_psd: float | None) -> dict:
    """The optional tracker settings of a policy's ``settings()`` (None: not used)."""
    return {
        "quiet_accel_psd": quiet_accel_psd,
        "imm_switch_prob": DEFAULT_SWITCH_PROB,
        "passive_accel_psd": passive_accel_psd,
    }


def make_team_tracker(
    kind: str,
    dt: float,
    noise: NoiseSpec,
    accel_psd: float,
    quiet_accel_psd: float | None = None,
    passive_accel_psd: float | None = None,
):
    """A :class:`~baselines.estimation.TeamTracker` for neighbours.

    Args:
        kind: ``"batch"`` (vectorised, default) or ``"filterpy"`` (the readable reference).
        dt: step, s. noise: the planner's noise model.
        accel_psd: unknown-acceleration density of manoeuvring neighbours, m^2/s^3.
        quiet_accel_psd: if set, an IMM of a quiet model (this density) and the manoeuvring one
            (:mod:`baselines.estimation.imm`); else one CV filter per neighbour.
        passive_accel_psd: if set, neighbours flagged inactive (finished agents, movers) are
            tracked by a separate single-model filter with this density
            (:class:`~baselines.estimation.ActivitySplitTracker`).
    """
    if kind not in TRACKER_KINDS:
        raise ValueError(f"tracker must be one of {TRACKER_KINDS}, got {kind!r}")
    single = BatchTeamTracker if kind == "batch" else FilterpyTeamTracker
    if quiet_accel_psd is None:
        tracker = single(dt, noise, accel_psd=accel_psd)
    else:
        imm = IMMTeamTracker if kind == "batch" else FilterpyIMMTeamTracker
        tracker = imm(dt, noise, accel_psds=(quiet_accel_psd, accel_psd))
    if passive_accel_psd is not None:
        tracker = ActivitySplitTracker(tracker, single(dt, noise, accel_psd=passive_accel_psd))
    return tracker
