"""One settings object for the VO pipeline that the VO-MPC and the shield share, with presets.

:class:`VOSettings` holds every option of the shared pipeline (risk levels and cones, neighbour
selection and tracking, speed caps, the braking barrier, slack weighting and the QP's horizon);
the planner and the shield differ only in their presets and in their own cost:

==============  ===========================================================================
preset          for
==============  ===========================================================================
``planner()``   :class:`~baselines.vo_mpc.VOMPC` (``vo-mpc``): 25 steps, reciprocal, capped, routed
``shield()``    :class:`~baselines.shield.VOShield`: one step, the barrier, full take-over
``paper()``     the paper's Problem 2 as published (``vo-mpc-paper``)
==============  ===========================================================================

``VOMPC(settings, **options)`` and ``VOShield(settings, **options)`` take a preset (default
their own) with any field overridden by name, so ``VOShield(horizon=10)`` and
``VOShield(VOSettings.shield().replace(horizon=10))`` are the same filter. The settings check
every field when made (a ValueError names a wrong one), give the cone builder its options
(:meth:`VOSettings.builder_options`) and the policies their ``settings()`` record
(:meth:`VOSettings.record`), so neither the planner nor the shield repeats any of it. The
evidence behind the defaults is in docs/results.md s.14.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

from baselines.estimation.kalman import DEFAULT_ACCEL_PSD
from baselines.estimation.tracking import TRACKER_KINDS, optional_psd, tracker_settings
from baselines.qp.mpc_qp import DEFAULT_RHO
from baselines.vo.constraints import (
    DEFAULT_BARRIER_BRAKING,
    DEFAULT_BARRIER_DELTA,
    DEFAULT_BRAKING_SHARE,
    DEFAULT_HEAD_ON_BAND,
    DEFAULT_MAX_NEIGHBORS,
    DEFAULT_NEIGHBOR_LOOKAHEAD,
    DEFAULT_PASSIVE_POSITION_DELTA,
    DEFAULT_RESPONSIBILITY,
    DEFAULT_SAFETY_MARGIN,
    DEFAULT_SENSING_RADIUS,
    DEFAULT_SLACK_URGENCY,
    DEFAULT_TIME_HORIZON,
    DEFAULT_URGENCY_TIME,
    VOConstraintBuilder,
    check_braking_share,
    check_flag,
    check_lookahead,
    check_slack_urgency,
)
from baselines.vo.escape import ESCAPE_FROM
from baselines.vo.routing import DEFAULT_CLEARANCE, DEFAULT_STALL_TIME
from vo_env.noise import NoiseSpec
from vo_env.validation import choice, integer, number, positive

#: The shield's speed-and-separation share of the input bound (the VO-MPC's is 0.5). Two agents
#: closing head-on at the cap, both braking at 90% of the bound, stop within the gap when
#: 2 * share / 0.9 <= 1, i.e. share <= 0.45.
SHIELD_BRAKING_SHARE = 0.4
#: The one-step shield's cone truncation, s (the VO-MPC's is 0.5): a one-step filter has no
#: horizon of its own to see a collision coming, so its cones reach further ahead.
SHIELD_TIME_HORIZON = 1.0
#: The predictive filter's cone truncation, s: the VO-MPC's, since it plans a horizon of its own.
PREDICTIVE_TIME_HORIZON = DEFAULT_TIME_HORIZON


@dataclass(frozen=True)
class VOSettings:
    """Options of the VO pipeline (the planner's and the shield's presets differ; see the table).

    Risk and cones:
        delta: risk level per neighbour, step and half-plane, in (0, 1) (paper: 0.1).
        mode: ``"one-sided"`` or ``"paper"`` (both half-planes).
        kappa_cov: ``"relative"`` or ``"paper"`` (the host-only kappa).
        time_horizon: s, cones truncated at this time (``inf``: the paper's cone; None, shield
            only: 1 s one-step, 0.5 s predictive).
        passive_time_horizon: s, the same toward neighbours that do not avoid (None: as above).
        safety_margin: m, added to r_i + r_j in the cones.
        position_uncertainty: inflate r_i + r_j by the position-error quantile.
        position_delta: risk level of that inflation (None: ``delta``).
        passive_position_delta: the same toward neighbours that do not avoid (None:
            ``position_delta``).
        responsibility: share of the avoidance taken toward agents that also avoid (0.5
            reciprocal, 1 the paper's full responsibility).
        head_on_band: collision courses passing closer than this fraction of r_i + r_j pass on
            the right (0: the sign rule alone).
    Neighbours and tracking:
        sensing_radius: m; max_neighbors: K neighbours constrained.
        neighbor_lookahead: s, the K are those that come closest within this time (0: nearest).
        take_over_softened: full correction toward a neighbour softened on the previous step.
        tracker: ``"batch"`` or ``"filterpy"``; accel_psd, prediction_accel_psd: m^2/s^3, the
            Kalman filters' and the open-loop prediction's unknown-acceleration densities;
        quiet_accel_psd: IMM with a quiet model of this psd (None: one filter);
        passive_accel_psd: separate filter for neighbours that do not avoid (None: as others).
        noise: the model's noise (None: the environment's).
    Caps, barrier and the QP:
        braking_share: speed-and-separation cap as a share of the input bound (0: off).
        sight_limit: with the cap, also cap every agent, whatever it sees, at the speed that
            stops it within the sensing radius (space beyond it counts as occupied: no outrunning
            the sensor). On in both presets: an agent behind its reference (or a learned policy,
            at up to 5.7 m/s) otherwise meets a neighbour that appears at 2 m too fast to avoid.
        barrier: the braking-distance barrier rows (None, shield only: on for one step).
        barrier_braking: the barrier's braking share of a_max; barrier_delta: its risk level.
        slack_urgency: m, rows weighted by clip(slack_urgency / gap, 1, 20) (0 with urgency_time 0:
            equal).
        urgency_time: s, and by at least clip(urgency_time / ttc, 1, 20), ttc the time to
            collision at the estimated velocities (0, the shield's: by distance only).
        horizon: steps the QP covers (the planner's horizon; the shield: 1 one-step, more
            predictive); v_max: m/s per axis; rho: L1 slack weight (None: the QP's default).
        escape: VO-MPC only: a softened plan is compared with sampled escape manoeuvres by their
            predicted clearance over the horizon and the best is followed
            (:mod:`baselines.vo.escape`).
        route: VO-MPC only: an agent stalled where the straight way to its goal crosses a static
            disc (an obstacle tracked as slower than 0.25 m/s by one standard deviation) follows
            the shortest path around the static discs in view instead of the environment's
            reference (:mod:`baselines.vo.routing`); changes the reference only, never a row.
        route_clearance: m, added to r_host + r_disc around the static discs on a route.
        route_stall_time: s, a blocked agent is routed once it has come closer to its goal by
            less than 0.1 m/s times this over this long (0: as soon as its way is blocked), and
            stays routed while blocked.
        escape_from: which predicted touch starts an escape: ``"any"`` neighbour, or only a
            ``"passive"`` one (movers, static discs, agents not known to avoid), whose predicted
            track a re-plan can trust; agents that avoid turn away, so their constant-velocity
            prediction overstates the danger; or (``"with_passive"``) a touch with any
            neighbour, by a host with a passive neighbour in its set (where no neighbour is
            passive, agents that all avoid share the rows' work, as without escapes).
    """

    delta: float = 0.1
    mode: str = "one-sided"
    kappa_cov: str = "relative"
    time_horizon: float | None = DEFAULT_TIME_HORIZON
    passive_time_horizon: float | None = None
    safety_margin: float = DEFAULT_SAFETY_MARGIN
    position_uncertainty: bool = True
    position_delta: float | None = None
    passive_position_delta: float | None = DEFAULT_PASSIVE_POSITION_DELTA
    responsibility: float = DEFAULT_RESPONSIBILITY
    head_on_band: float = DEFAULT_HEAD_ON_BAND
    sensing_radius: float = DEFAULT_SENSING_RADIUS
    max_neighbors: int = DEFAULT_MAX_NEIGHBORS
    neighbor_lookahead: float = DEFAULT_NEIGHBOR_LOOKAHEAD
    take_over_softened: bool = False
    tracker: str = "batch"
    accel_psd: float = DEFAULT_ACCEL_PSD
    prediction_accel_psd: float = 0.1
    quiet_accel_psd: float | None = None
    passive_accel_psd: float | None = 0.0
    noise: NoiseSpec | None = None
    braking_share: float = DEFAULT_BRAKING_SHARE
    sight_limit: bool = True
    barrier: bool | None = False
    barrier_braking: float = DEFAULT_BARRIER_BRAKING
    barrier_delta: float = DEFAULT_BARRIER_DELTA
    slack_urgency: float = DEFAULT_SLACK_URGENCY
    urgency_time: float = DEFAULT_URGENCY_TIME
    horizon: int = 25
    v_max: float = 10.0
    rho: float | None = None
    escape: bool = False
    escape_from: str = "any"
    route: bool = False
    route_clearance: float = DEFAULT_CLEARANCE
    route_stall_time: float = DEFAULT_STALL_TIME

    def __post_init__(self) -> None:
        """Check every field (ValueError naming a wrong one); numbers are kept as floats."""
        keep = object.__setattr__
        for name in ("horizon", "max_neighbors"):
            keep(self, name, integer(name, getattr(self, name), minimum=1))
        for name in ("sensing_radius", "v_max"):
            keep(self, name, positive(name, getattr(self, name)))
        for name in ("accel_psd", "prediction_accel_psd"):
            keep(self, name, number(name, getattr(self, name), minimum=0))
        for name in ("quiet_accel_psd", "passive_accel_psd"):
            keep(self, name, optional_psd(name, getattr(self, name)))
        if self.rho is not None:
            keep(self, "rho", positive("rho", self.rho))
        choice("tracker", self.tracker, TRACKER_KINDS)
        if self.noise is not None and not isinstance(self.noise, NoiseSpec):
            raise ValueError(f"noise must be a NoiseSpec or None, got {self.noise!r}")
        keep(self, "neighbor_lookahead", check_lookahead(self.neighbor_lookahead))
        keep(self, "take_over_softened", check_flag("take_over_softened", self.take_over_softened))
        keep(self, "braking_share", check_braking_share(self.braking_share))
        keep(self, "sight_limit", check_flag("sight_limit", self.sight_limit))
        keep(self, "escape", check_flag("escape", self.escape))
        choice("escape_from", self.escape_from, ESCAPE_FROM)
        keep(self, "route", check_flag("route", self.route))
        keep(self, "route_clearance", number("route_clearance", self.route_clearance, minimum=0, unit="m"))
        keep(self, "route_stall_time", number("route_stall_time", self.route_stall_time, minimum=0, unit="s"))
        keep(self, "slack_urgency", check_slack_urgency(self.slack_urgency))
        keep(self, "urgency_time", number("urgency_time", self.urgency_time, minimum=0, unit="s"))
        if self.barrier is not None:
            keep(self, "barrier", check_flag("barrier", self.barrier))
        keep(self, "barrier_braking", number("barrier_braking", self.barrier_braking, minimum=0, maximum=1,
                                             open_min=True))  # fmt: skip
        keep(self, "barrier_delta", number("barrier_delta", self.barrier_delta, minimum=0, maximum=0.5,
                                           open_min=True))  # fmt: skip
        probe = self.builder_options(self.time_horizon if self.time_horizon is not None else float("inf"))
        VOConstraintBuilder(NoiseSpec(), 0.05, **probe)  # the cone options, checked where they are used

    def resolved(self) -> VOSettings:
        """These settings with the shield's None fields given the values its horizon chooses:
        ``barrier`` on for one step, ``time_horizon`` 1 s one-step and 0.5 s predictive, ``rho``
        the QP's default. ValueError if the barrier is asked of a predictive filter."""
        one_step = self.horizon == 1
        barrier = one_step if self.barrier is None else self.barrier
        if barrier and not one_step:
            raise ValueError("barrier=True needs the one-step filter (horizon=1)")
        time_horizon = self.time_horizon
        if time_horizon is None:
            time_horizon = SHIELD_TIME_HORIZON if one_step else PREDICTIVE_TIME_HORIZON
        rho = DEFAULT_RHO if self.rho is None else self.rho
        return replace(self, barrier=barrier, time_horizon=time_horizon, rho=rho)

    def builder_options(self, time_horizon: float | None = None) -> dict[str, Any]:
        """The keyword arguments of :class:`~baselines.vo.constraints.VOConstraintBuilder`
        (``time_horizon``: the cones' truncation, s; default the field's)."""
        return dict(
            delta=self.delta,
            mode=self.mode,
            kappa_cov=self.kappa_cov,
            time_horizon=self.time_horizon if time_horizon is None else time_horizon,
            safety_margin=self.safety_margin,
            position_uncertainty=self.position_uncertainty,
            responsibility=self.responsibility,
            head_on_band=self.head_on_band,
            position_delta=self.position_delta,
            passive_position_delta=self.passive_position_delta,
            passive_time_horizon=self.passive_time_horizon,
        )

    def record(self) -> dict[str, Any]:
        """Every field as ``Policy.settings()`` reports it (JSON-able; the noise by its repr, the
        tracker's IMM switch probability beside its psd)."""
        return {
            **self.builder_options(),
            "horizon": self.horizon,
            "sensing_radius": self.sensing_radius,
            "max_neighbors": self.max_neighbors,
            "neighbor_lookahead": self.neighbor_lookahead,
            "take_over_softened": self.take_over_softened,
            "noise": None if self.noise is None else repr(self.noise),
            "tracker": self.tracker,
            "accel_psd": self.accel_psd,
            "prediction_accel_psd": self.prediction_accel_psd,
            **tracker_settings(self.quiet_accel_psd, self.passive_accel_psd),
            "braking_share": self.braking_share,
            "sight_limit": self.sight_limit,
            "barrier": self.barrier,
            "barrier_braking": self.barrier_braking,
            "barrier_delta": self.barrier_delta,
            "slack_urgency": self.slack_urgency,
            "urgency_time": self.urgency_time,
            "rho": self.rho,
            "v_max": self.v_max,
            "escape": self.escape,
            "escape_from": self.escape_from,
            **self._route_record(),
        }

    def _route_record(self) -> dict[str, Any]:
        """The route fields, recorded only when on (cells saved before routing existed are route-less)."""
        if not self.route:
            return {}
        return {"route": True, "route_clearance": self.route_clearance,
                "route_stall_time": self.route_stall_time}  # fmt: skip

    @classmethod
    def planner(cls) -> VOSettings:
        """The VO-MPC's defaults (``vo-mpc``): the shared defaults, with routes around static discs."""
        return cls(route=True)

    @classmethod
    def shield(cls) -> VOSettings:
        """The shield's defaults: one step, cones to 1 s, the barrier, full take-over."""
        return cls(time_horizon=None, passive_position_delta=None, neighbor_lookahead=0.0,
                   take_over_softened=True, braking_share=SHIELD_BRAKING_SHARE, urgency_time=0.0,
                   barrier=None, horizon=1, rho=DEFAULT_RHO)  # fmt: skip

    @classmethod
    def paper(cls) -> VOSettings:
        """The paper's Problem 2 as published (only erf -> erfinv corrected): both half-planes,
        the host-only kappa, the untruncated cone, full responsibility, no radius inflation, no
        speed cap or sight limit, one Kalman filter per neighbour, the K nearest neighbours, slack
        weights by distance only."""
        return cls(mode="paper", kappa_cov="paper", time_horizon=float("inf"), safety_margin=0.0,
                   position_uncertainty=False, responsibility=1.0, braking_share=0.0,
                   quiet_accel_psd=None, passive_accel_psd=None, passive_position_delta=None,
                   neighbor_lookahead=0.0, sight_limit=False, urgency_time=0.0)  # fmt: skip

    def replace(self, **options: Any) -> VOSettings:
        """These settings with the named fields changed (ValueError naming an unknown one)."""
        unknown = sorted(set(options) - FIELD_NAMES)
        if unknown:
            raise ValueError(f"unknown VO setting(s) {', '.join(map(repr, unknown))}; "
                             f"known: {', '.join(sorted(FIELD_NAMES))}")  # fmt: skip
        return replace(self, **options)


#: The names of the fields of :class:`VOSettings`.
FIELD_NAMES = frozenset(f.name for f in fields(VOSettings))
