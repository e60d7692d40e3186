"""The chance-constrained velocity-obstacle MPC of the paper (Problem 2), done right.

Per agent and step, over a horizon of N steps (paper: N = 25, dt = 0.05 s)::

    min  sum_k |x_k - xref_k|_Q^2 + |u_k|_R^2          (Q = diag(10, 10, 1, 1), R = I)
    s.t. nominal double-integrator dynamics, |v| <= 10 m/s and |u| <= a_max per axis,
         for each of K neighbours j within the sensing radius (those that come closest within
         ``neighbor_lookahead`` at their estimated velocities), k = 1..N:
             N_k . v_i^k >= N_k . v_j^k + kappa_k - s_j          (s_j >= 0, L1 penalty)

The normals N_k are fixed before each solve from the host's previous plan shifted by one step
and the neighbour's Kalman-filter constant-velocity prediction, so the problem is a convex QP.

Constraint modes (docs/design.md s.3, correction 2):

* ``"one-sided"`` (default): per neighbour ONE half-plane, on the side the previous plan's
  relative velocity is already on (ORCA's sign rule; exactly head-on: pass on the right), fixed
  over the horizon. The collision cone lies in the complement of that half-plane, so
  Pr(v_ij in cone) <= delta holds per neighbour and step with no product-of-deltas assumption.
* ``"paper"``: both half-planes, as published (the intersection: the relative velocity must
  point into the inverted cone, i.e. agents must move apart; frequently infeasible and then
  softened by the slack).

kappa (correction 1 and 3): ``kappa = Phi^-1(1 - delta) sqrt(N' S N)`` with the erfinv form,
where ``S`` is, with ``kappa_cov="relative"`` (default), the covariance of the relative velocity:
the host's predicted velocity covariance at step k (process noise accumulated over k steps, plus
its own measurement noise) plus the neighbour's predicted covariance from its Kalman filter;
with ``kappa_cov="paper"``, the paper's literal ``S = s W_v`` (the host's noise only).

A solver failure never crashes and never returns NaN: the agent falls back to its previous plan
shifted by one step (or brakes, if there is none) and reports ``fallback=True``. So does a
"success" whose inputs are NaN, inf or outside the input box (:func:`usable_solution`; status
``unusable_solution``): garbage is never clipped into an action.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from scipy.special import ndtri

from baselines.estimation.kalman import DEFAULT_ACCEL_PSD
from baselines.estimation.tracking import TRACKER_KINDS, optional_psd, tracker_settings
from baselines.policy import SOFTENED_SLACK, Policy, is_softened
from baselines.qp.mpc_qp import CvxpyTrackingQP, DenseTrackingQP, QPData, require_solver
from baselines.vo.constraints import (
    DEFAULT_MAX_NEIGHBORS,
    DEFAULT_SENSING_RADIUS,
    VOConstraintBuilder,
    braking_barrier,
    check_lookahead,
    speed_caps,
    urgency_weights,
)
from baselines.vo.escape import choose_escape, escape_candidates, predicted_clearance
from baselines.vo.neighbors import NeighborPipeline
from baselines.vo.routing import StaticRouter
from baselines.vo.settings import VOSettings
from vo_env.noise import NoiseSpec
from vo_env.validation import all_finite, integer, positive

#: DAQP settings of the softened phase (zero Hessian on the slacks): a fixed proximal weight of 1
#: solves it ~10x faster than the automatic default, to ~1e-5 in u. It can stall (once in 30,000
#: agent-steps of paper4); after 2000 iterations the solve is retried with the automatic weight.
SOFT_DAQP_OPTIONS = {"eps_prox": 1.0, "iter_limit": 2000}


class MPCBase(Policy):
    """Machinery shared by the VO-MPC and the deterministic MPC.

    Holds the QP solver (built once per episode's dynamics), the neighbour trackers, and each
    agent's previous plan; subclasses turn neighbour predictions into constraint rows.

    Args:
        horizon: N, steps. Q, R: weights (4x4, 2x2 or diagonals). v_max: m/s per axis.
        sensing_radius: only neighbours whose estimated centre is this close count, m.
        max_neighbors: K, the number of neighbours constrained per agent.
        neighbor_lookahead: s; the K neighbours are those that come closest within this time at
            their current estimated velocities (:func:`baselines.vo.geometry.closest_approach`);
            0: the K nearest now.
        solver: ``"dense"`` (condensed QP + DAQP, default) or ``"cvxpy"`` (CVXPY + Clarabel).
        tracker: ``"batch"`` (vectorised KF, default) or ``"filterpy"`` (one filterpy KF each).
        accel_psd: the Kalman filters' unknown-acceleration spectral density, m^2/s^3
            (default 25: the env's 5 m/s^2 bound; see :mod:`baselines.estimation.kalman`).
        prediction_accel_psd: the same for the open-loop horizon prediction of neighbours.
        quiet_accel_psd: if set (e.g. 1), each neighbour is tracked by an IMM of a quiet CV
            model (this psd) and the manoeuvring one (``accel_psd``), :mod:`baselines.estimation.imm`;
            None (default): one manoeuvring filter. The IMM gets agents home where hovering
            neighbours block goals, but trusts its quiet model in dense crowds where manoeuvres
            hide in the measurement noise (docs/results.md s.14).
        passive_accel_psd: if set (default 0, the exact CV model), neighbours that do not avoid
            (finished agents, movers) are tracked by a separate filter with this psd
            (:class:`~baselines.estimation.ActivitySplitTracker`); None: as the others.
        noise: the planner's noise model; default: the environment's (a perfect model).
        rho: L1 slack penalty weight.
        separate_slack_steps: the first this many steps of each neighbour get a slack each, the
            later steps share one. A row that cannot be met (typically at step 1, where the
            velocity can change by only a_max dt) is then softened alone instead of relaxing the
            whole horizon; 0 gives one slack per neighbour, horizon - 1 one per (neighbour, step).
    """

    rows_per_neighbor = 1
    #: full responsibility toward neighbours softened on the previous step (VO-MPC option)
    take_over_softened = False

    def __init__(
        self,
        horizon: int = 25,
        Q: Any = None,
        R: Any = None,
        v_max: float = 10.0,
        sensing_radius: float = DEFAULT_SENSING_RADIUS,
        max_neighbors: int = DEFAULT_MAX_NEIGHBORS,
        solver: str = "dense",
        tracker: str = "batch",
        accel_psd: float = DEFAULT_ACCEL_PSD,
        prediction_accel_psd: float = 0.1,
        noise: NoiseSpec | None = None,
        rho: float | None = None,
        separate_slack_steps: int = 8,
        quiet_accel_psd: float | None = None,
        passive_accel_psd: float | None = 0.0,
        neighbor_lookahead: float = 0.0,
    ) -> None:
        super().__init__()
        self.neighbor_lookahead = check_lookahead(neighbor_lookahead)
        self.quiet_accel_psd = optional_psd("quiet_accel_psd", quiet_accel_psd)
        self.passive_accel_psd = optional_psd("passive_accel_psd", passive_accel_psd)
        separate_slack_steps = integer("separate_slack_steps", separate_slack_steps, minimum=0)
        if solver not in ("dense", "cvxpy"):
            raise ValueError(f"solver must be 'dense' or 'cvxpy', got {solver!r}")
        for module in ("daqp",) if solver == "dense" else ("cvxpy", "clarabel"):
            require_solver(module, f"the VO-MPC (solver={solver!r})")
        if tracker not in TRACKER_KINDS:
            raise ValueError(f"tracker must be one of {TRACKER_KINDS}, got {tracker!r}")
        horizon, max_neighbors = (
            integer("horizon", horizon, minimum=1),
            integer("max_neighbors", max_neighbors, minimum=1),
        )
        sensing_radius, v_max = positive("sensing_radius", sensing_radius), positive("v_max", v_max)
        self.horizon = int(horizon)
        self.separate_slack_steps = min(int(separate_slack_steps), self.horizon - 1)
        self.Q, self.R, self.v_max = Q, R, float(v_max)
        self.sensing_radius = float(sensing_radius)
        self.max_neighbors = int(max_neighbors)
        self.solver_kind, self.tracker_kind = solver, tracker
        self.accel_psd, self.prediction_accel_psd = float(accel_psd), float(prediction_accel_psd)
        self.model_noise = noise
        self.rho = rho
        self._solver = None
        self._solver_key: tuple | None = None
        self.router: StaticRouter | None = None  # the VO-MPC's ``route`` option

    def settings(self) -> dict[str, Any]:
        return {
            "class": type(self).__name__,
            "horizon": self.horizon,
            "Q": _json_matrix(self.Q),
            "R": _json_matrix(self.R),
            "v_max": self.v_max,
            "sensing_radius": self.sensing_radius,
            "max_neighbors": self.max_neighbors,
            "solver": self.solver_kind,
            "tracker": self.tracker_kind,
            "accel_psd": self.accel_psd,
            "prediction_accel_psd": self.prediction_accel_psd,
            "noise": None if self.model_noise is None else repr(self.model_noise),
            "rho": self.rho,
            "separate_slack_steps": self.separate_slack_steps,
            **tracker_settings(self.quiet_accel_psd, self.passive_accel_psd),
            "neighbor_lookahead": self.neighbor_lookahead,
        }

    # ------------------------------------------------------------------ episode set-up
    def reset(self, env, seed: int | None = None) -> None:
        super().reset(env, seed)
        self.dt = env.dt
        self.dynamics = env.dynamics
        self.noise = self.model_noise if self.model_noise is not None else env.noise
        self.n_agents = env.scenario.n_agents
        self.agent_index = env.agent_name_mapping
        key = (self.solver_kind, self.dt, self.accel_limit, self.horizon, self.max_neighbors,
               self.separate_slack_steps)  # fmt: skip
        if self._solver is None or key != self._solver_key:
            options = dict(
                horizon=self.horizon,
                max_slacks=self.max_neighbors * (self.separate_slack_steps + 1),
                max_rows=self.max_neighbors * self.rows_per_neighbor * self.horizon,
                Q=self.Q,
                R=self.R,
                v_max=self.v_max,
                u_max=self.accel_limit,
            )
            if self.rho is not None:
                options["rho"] = self.rho
            if self.solver_kind == "dense":
                self._solver = DenseTrackingQP(
                    self.dynamics, soft_solver_options=SOFT_DAQP_OPTIONS, **options
                )
            else:
                per = self.separate_slack_steps + 1
                self._solver = CvxpyTrackingQP(self.dynamics, slack_layout=(per, per - 1), **options)
            self._solver_key = key
        self.neighbors = NeighborPipeline(self.sensing_radius, self.max_neighbors, self.neighbor_lookahead,
                                          self.tracker_kind, self.accel_psd, self.prediction_accel_psd,
                                          self.quiet_accel_psd, self.passive_accel_psd,
                                          self.take_over_softened)  # fmt: skip
        n_entities = env.scenario.n_agents + env.scenario.n_obstacles
        self.neighbors.reset(self.dt, self.noise, self.horizon, n_entities)
        if self.router is not None:
            self.router.reset(self.n_agents)
        self.plans: dict[int, np.ndarray] = {}  # agent index -> (N+1, 4) previous nominal plan
        self.inputs: dict[int, np.ndarray] = {}  # agent index -> (N, 2) previous plan's inputs

    # ------------------------------------------------------------------ the step
    def act(self, observations, infos):
        agents = list(observations)
        if not agents:
            self.last_info = {}
            return {}
        N = self.horizon
        hosts = np.array([self.agent_index[a] for a in agents])
        x0 = np.array([infos[a]["state"] for a in agents], dtype=float)
        radius = np.array([infos[a]["radius"] for a in agents], dtype=float)
        xref = np.stack([_reference_window(infos[a]["reference"], N, self.dt) for a in agents])
        nb = self.neighbors.step(hosts, x0, [infos[a]["neighbors"] for a in agents])
        if self.router is not None:
            self.router.observe(hosts, nb.ids, nb.valid, nb.mean[:, :, 0], nb.vel_cov[:, :, 0], nb.radii)
            goals = np.array([infos[a]["goal"] for a in agents], dtype=float)
            xref = self.router.windows(hosts, x0, radius, goals, xref, self.dt)
        host = self._host_predictions(hosts, x0)
        self._row_weights = None  # (A, K) set by _rows when it scales the rows
        caps = self._speed_caps(x0, radius, nb)  # (A,) m/s per axis, or None
        solutions, valid = self._plan(hosts, x0, xref, host, radius, nb, caps)
        escaped = self._escape(hosts, x0, xref, radius, nb, caps, solutions)  # rows re-planned

        actions, info = {}, {}
        counts = valid.sum(axis=1)
        per_slot = self.separate_slack_steps + 1
        for row, a in enumerate(agents):
            i = int(hosts[row])
            sol = solutions[row]
            usable = sol.ok and usable_solution(sol.u, sol.x, N, self.accel_limit)
            fallback = not usable
            if fallback:
                u = self._fallback(i, x0[row])
                self.plans.pop(i, None)
                self.inputs.pop(i, None)
            else:
                u = sol.u[0]
                self.plans[i] = sol.x
                self.inputs[i] = sol.u
            actions[a] = self.clip(np.asarray(u, dtype=float))
            info[a] = {
                "solve_ms": 1e3 * sol.solve_time,
                "status": sol.status if usable or not sol.ok else UNUSABLE_STATUS,
                "fallback": fallback,
                "slack": self._max_slack(sol.slack, row, per_slot),
                "neighbors": int(counts[row]),
                "escape": row in escaped,
            }
            if self.router is not None:
                info[a]["routed"] = bool(self.router.routed[i])
        self.last_info = info
        if self.take_over_softened:  # remember who was softened, for the next step
            self.neighbors.remember_softened(hosts, np.array([is_softened(info[a]) for a in agents]))
        return actions

    # ------------------------------------------------------------------ pieces
    def _host_predictions(self, hosts: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """(A, N+1, 4): previous plans shifted by one step and re-anchored at the measured state."""
        N = self.horizon
        host = np.empty((len(hosts), N + 1, 4))
        planned = []
        for row, i in enumerate(hosts.tolist()):
            if i in self.plans:
                planned.append(row)
            else:
                host[row] = _coast(x0[row], N, self.dt)
        if planned:  # all hosts with a plan at once (the same element-wise arithmetic)
            plan = np.stack([self.plans[i] for i in hosts[planned].tolist()])  # (P, N+1, 4)
            shifted = np.empty((len(planned), N + 1, 4))
            shifted[:, :N] = plan[:, 1:]
            shifted[:, N, :2] = plan[:, N, :2] + self.dt * plan[:, N, 2:]  # coast one step
            shifted[:, N, 2:] = plan[:, N, 2:]
            shifted[:, :, :2] += (x0[planned, :2] - shifted[:, 0, :2])[:, None]
            shifted[:, 0] = x0[planned]
            host[planned] = shifted
        return host

    def _rows(self, hosts, host, radius, nb):
        """Constraint rows ``G . x_k >= h``: (A, K, N, S, 4), (A, K, N, S) and the slot mask."""
        raise NotImplementedError

    def _speed_caps(self, x0: np.ndarray, radius: np.ndarray, nb) -> np.ndarray | None:
        """(A,) per-axis speed caps of the plans (m/s, ``inf``: none), or None for no caps."""
        return None

    def _plan(self, hosts, x0, xref, host, radius, nb, caps) -> tuple[list, np.ndarray]:
        """Rows around the host predictions ``host`` (A, N+1, 4), then one QP per host:
        (solutions, (A, K) slot mask)."""
        N = self.horizon
        G, h, valid = self._rows(hosts, host, radius, nb)  # (A, K, N, S, 4), (A, K, N, S), (A, K)
        S = G.shape[3]
        step = np.broadcast_to(np.arange(1, N + 1)[None, :, None], (self.max_neighbors, N, S))
        per = self.separate_slack_steps + 1  # slacks per neighbour slot
        own = np.minimum(np.arange(N), self.separate_slack_steps)  # step k-1 -> its slack in the slot
        slack = np.broadcast_to((np.arange(self.max_neighbors)[:, None] * per + own)[:, :, None], step.shape)
        # every host's used slots gathered at once, then cut into per-host blocks (views)
        rows_per_slot = N * S
        G_used = G[valid].reshape(-1, 4)
        h_used = h[valid].reshape(-1)
        slot = np.nonzero(valid)[1]
        step_used = step[slot].reshape(-1)
        slack_used = slack[slot].reshape(-1)
        bounds = np.concatenate(([0], np.cumsum(valid.sum(axis=1)) * rows_per_slot)).tolist()
        batch = []
        for row, i in enumerate(hosts.tolist()):
            a, b = bounds[row], bounds[row + 1]
            cap = None if caps is None or not np.isfinite(caps[row]) else float(caps[row])
            batch.append(self._pack(x0[row], xref[row], G_used[a:b], h_used[a:b], step_used[a:b],
                                    slack_used[a:b], i, cap))  # fmt: skip
        return self._solver.solve_batch(batch), valid

    def _escape(self, hosts, x0, xref, radius, nb, caps, solutions: list) -> set[int]:
        """Rows whose plan was replaced in ``solutions`` by an escape re-plan (none here)."""
        return set()

    def _max_slack(self, slack: np.ndarray, row: int, per_slot: int) -> float:
        """Largest constraint violation of the solution in m/s (row weights undone)."""
        if not slack.size:
            return 0.0
        if self._row_weights is not None and slack.size == self.max_neighbors * per_slot:
            slack = slack.reshape(self.max_neighbors, per_slot) / self._row_weights[row][:, None]
        return float(slack.max())

    def _fallback(self, i: int, x0: np.ndarray) -> np.ndarray:
        """Previous plan shifted by one step, else brake to a stop."""
        u_prev = self.inputs.get(i)
        if u_prev is not None and len(u_prev) > 1:
            return u_prev[1]
        return -x0[2:] / self.dt

    def _pack(self, x0, xref, G, h, step, slack, i, v_cap=None) -> QPData:
        u_prev = self.inputs.get(i)
        warm = None if u_prev is None else np.concatenate([u_prev[1:], u_prev[-1:]])
        return QPData(x0=x0, xref=xref, G=G, h=h, step=step, slack=slack, n_rows=len(h), u_warm=warm,
                      v_cap=v_cap)  # fmt: skip


class VOMPC(MPCBase):
    """The chance-constrained VO-MPC (see the module docstring).

    Args:
        settings: the VO pipeline's options (:class:`~baselines.vo.settings.VOSettings`;
            default :meth:`VOSettings.planner() <baselines.vo.settings.VOSettings.planner>`).
        Q, R, solver, separate_slack_steps: the planner's own cost and QP (see :class:`MPCBase`).
        **options: any field of the settings, overridden by name (``VOMPC(delta=0.05)``).

    Notes on the planner's defaults: ``take_over_softened`` is off (a plan softened anywhere in
    its 25 steps counts, so in a crowd most neighbours would lose their half at once), and the
    speed-and-separation cap (``braking_share`` 0.5, :func:`~baselines.vo.constraints.
    separation_speed_cap`) is a hard bound, never softened, relaxed only to what braking
    reaches; with ``sight_limit`` it also holds every agent to the speed that stops it within
    its sensing radius. When the rows cannot all be met, a neighbour's slack costs more the
    nearer it is in distance or in time to collision (``slack_urgency``, ``urgency_time``). With
    ``route`` (on by default) an agent stalled at static discs follows the shortest path around
    them (:mod:`baselines.vo.routing`). With ``escape`` (off by default) a softened plan
    predicted to touch a neighbour is planned again around an escape manoeuvre
    (:mod:`baselines.vo.escape`). The evidence behind each default: docs/results.md s.12 and
    s.14.
    """

    name = "vo-mpc"

    def __init__(
        self,
        settings: VOSettings | None = None,
        *,
        Q: Any = None,
        R: Any = None,
        solver: str = "dense",
        separate_slack_steps: int = 8,
        **options: Any,
    ) -> None:
        s = (settings if settings is not None else VOSettings.planner()).replace(**options)
        for key in ("barrier", "time_horizon"):
            if getattr(s, key) is None:
                raise ValueError(f"{key}=None (chosen by the filter's horizon) is the shield's; the VO-MPC "
                                 "needs a value")  # fmt: skip
        self.vo_settings = s
        self.barrier, self.barrier_braking, self.barrier_delta = s.barrier, s.barrier_braking, s.barrier_delta
        self._barrier_q = float(ndtri(1.0 - self.barrier_delta))
        self.take_over_softened = s.take_over_softened
        self.slack_urgency, self.braking_share = s.slack_urgency, s.braking_share
        self.urgency_time = s.urgency_time
        self._builder_options = s.builder_options()
        rows = VOConstraintBuilder(NoiseSpec(), 0.05, **self._builder_options).rows_per_neighbor
        self.rows_per_neighbor = rows + int(self.barrier)
        super().__init__(horizon=s.horizon, Q=Q, R=R, v_max=s.v_max, sensing_radius=s.sensing_radius,
                         max_neighbors=s.max_neighbors, solver=solver, tracker=s.tracker,
                         accel_psd=s.accel_psd, prediction_accel_psd=s.prediction_accel_psd,
                         noise=s.noise, rho=s.rho, separate_slack_steps=separate_slack_steps,
                         quiet_accel_psd=s.quiet_accel_psd, passive_accel_psd=s.passive_accel_psd,
                         neighbor_lookahead=s.neighbor_lookahead)  # fmt: skip
        self.delta, self.mode = float(s.delta), s.mode
        if s.route:
            self.router = StaticRouter(s.route_clearance, stall_time=s.route_stall_time)
        if s.mode == "paper":
            self.name = "vo-mpc-paper"

    def settings(self) -> dict[str, Any]:
        return {**super().settings(), **self.vo_settings.record()}

    def reset(self, env, seed=None) -> None:
        super().reset(env, seed)
        self.builder = VOConstraintBuilder(self.noise, self.dt, **self._builder_options)
        n_entities = env.scenario.n_agents + env.scenario.n_obstacles
        self.builder.reset(env.scenario.n_agents, n_entities)

    def _escape(self, hosts, x0, xref, radius, nb, caps, solutions):
        """With ``escape``: a usable softened plan predicted to touch a neighbour within the horizon
        (``escape_from="passive"``: a neighbour that does not avoid; ``"with_passive"``: any, by a
        host with a neighbour that does not avoid) is planned again, its rows
        linearised around the candidate :func:`choose_escape` picks instead of the previous plan
        (:mod:`baselines.vo.escape`). The re-plan replaces it if its predicted clearance is larger
        and non-negative (or the candidate is not clear either); otherwise a candidate predicted
        clear is followed itself (status ``"escape"``). Returns the rows replaced."""
        if not self.vo_settings.escape:
            return set()
        per_slot = self.separate_slack_steps + 1
        rows = [row for row, sol in enumerate(solutions)
                if sol.ok and usable_solution(sol.u, sol.x, self.horizon, self.accel_limit)
                and self._max_slack(sol.slack, row, per_slot) > SOFTENED_SLACK]  # fmt: skip
        if not rows:
            return set()
        plans = np.stack([solutions[row].x for row in rows])[:, None]  # (R, 1, N+1, 4)
        # the cheap test first: which plans are predicted to touch (a neighbour that does not
        # avoid, with escape_from="passive"); candidates are made for those only
        softened = np.array(rows)
        soft_nb = nb.take(softened)
        escape_from = self.vo_settings.escape_from
        among = ~soft_nb.active if escape_from == "passive" else None
        gap = predicted_clearance(plans[..., :2], radius[softened], soft_nb, among)[:, 0]
        if escape_from == "with_passive":  # only hosts with a neighbour that does not avoid
            gap = np.where((soft_nb.valid & ~soft_nb.active).any(axis=1), gap, np.inf)
        touch = np.flatnonzero(gap < 0.0)
        if not touch.size:
            return set()
        r, plans, sub = softened[touch], plans[touch], soft_nb.take(touch)
        cand_x, cand_u = escape_candidates(x0[r], self.horizon, self.dt, self.accel_limit)
        clearance = predicted_clearance(np.concatenate([plans, cand_x], axis=1)[..., :2], radius[r], sub)
        pick = [(j, choose_escape(clearance[j, 0], clearance[j, 1:], cand_u[j, :, 0], solutions[row].u[0]))
                for j, row in enumerate(r.tolist())]  # fmt: skip
        pick = [(j, c) for j, c in pick if c is not None]
        if not pick:
            return set()
        j_idx = np.array([j for j, _ in pick])
        again, around, picked = r[j_idx], cand_x[j_idx, [c for _, c in pick]], sub.take(j_idx)
        weights = self._row_weights
        new, _ = self._plan(hosts[again], x0[again], xref[again], around, radius[again], picked,
                            None if caps is None else caps[again])  # fmt: skip
        new_weights, self._row_weights = self._row_weights, weights
        usable = [sol.ok and usable_solution(sol.u, sol.x, self.horizon, self.accel_limit) for sol in new]
        replanned = np.stack(
            [sol.x if ok else plans[j, 0] for sol, ok, j in zip(new, usable, j_idx, strict=True)]
        )
        new_clear = predicted_clearance(replanned[:, None, :, :2], radius[again], picked)[:, 0]
        replaced = set()
        for n, (j, row) in enumerate(zip(j_idx.tolist(), again.tolist(), strict=True)):
            c = pick[n][1]
            if (
                usable[n]
                and new_clear[n] > clearance[j, 0]
                and (new_clear[n] >= 0 or clearance[j, 1 + c] < 0)
            ):
                solutions[row] = new[n]  # the re-plan, linearised around the escape
                if weights is not None and new_weights is not None:
                    weights[row] = new_weights[n]
            elif clearance[j, 1 + c] >= 0:  # the escape itself: predicted clear, where no plan is
                solutions[row] = replace(solutions[row], u=cand_u[j, c], x=cand_x[j, c], status="escape")
            else:
                continue
            replaced.add(row)
        return replaced

    def _speed_caps(self, x0, radius, nb):
        sight = self.sensing_radius if self.vo_settings.sight_limit else None
        return speed_caps(x0, radius, nb, self.braking_share, self.accel_limit, sight)

    def _rows(self, hosts, host, radius, nb):
        normals, rhs = self.builder.rows(hosts, host, radius, nb)
        if self.barrier:  # one braking-barrier row per neighbour and step, after the VO rows
            n_b, rhs_b = self._barrier_rows(host, radius, nb)
            normals = np.concatenate([normals, n_b[:, :, :, None]], axis=3)
            rhs = np.concatenate([rhs, rhs_b[:, :, :, None]], axis=3)
        G = np.zeros((*normals.shape[:-1], 4))
        G[..., 2:] = normals
        if self.slack_urgency > 0 or self.urgency_time > 0:
            # scale each neighbour's rows by its urgency: a softened problem then gives up the
            # constraints of neighbours far in distance and in time first (their slack costs less)
            w = urgency_weights(
                host[:, 0, :2], radius, nb, self.slack_urgency, host[:, 0, 2:], self.urgency_time
            )
            self._row_weights = w
            G[..., 2:] *= w[:, :, None, None, None]
            rhs = rhs * w[:, :, None, None]
        return G, rhs, nb.valid

    def _barrier_rows(self, host, radius, nb):
        """(A, K, N, 2) normals and (A, K, N) rhs of :func:`~baselines.vo.constraints.braking_barrier`
        on the plan's velocity at steps 1..N, from the previous plan and the neighbour predictions."""
        return braking_barrier(host[:, None, 1:, :2], host[:, None, 1:, 2:], radius[:, None, None],
                               nb.mean[:, :, 1:, :2], nb.mean[:, :, 1:, 2:], nb.radii[:, :, None],
                               nb.pos_cov[:, :, None], nb.vel_cov, nb.active[:, :, None],
                               nb.valid[:, :, None], self.barrier_braking * self.accel_limit, self._barrier_q,
                               self._builder_options["safety_margin"],
                               self._builder_options["responsibility"])  # fmt: skip


#: Status of a solution the solver called a success whose inputs or states are unusable.
UNUSABLE_STATUS = "unusable_solution"
#: Relative excess over the input bound beyond which a "successful" solution is refused.
INPUT_BOX_TOLERANCE = 1e-3


def usable_solution(u: Any, x: Any, horizon: int, u_max: float) -> bool:
    """True if a solver's inputs ``u`` (N, 2) (m/s^2) and states ``x`` (N+1, 4) are finite, of
    the right shapes and within the input box (up to :data:`INPUT_BOX_TOLERANCE`).

    A "success" that fails this (NaN, inf, inputs far outside the box: a solver fault) is taken
    as a failure: the planner falls back instead of clipping garbage into an action.
    """
    u, x = np.asarray(u, dtype=float), np.asarray(x, dtype=float)
    if u.shape != (horizon, 2) or x.shape != (horizon + 1, 4):
        return False
    if not (all_finite(u) and all_finite(x)):
        return False
    return bool(np.abs(u).max(initial=0.0) <= u_max * (1.0 + INPUT_BOX_TOLERANCE))


def _json_matrix(value: Any) -> Any:
    return None if value is None else np.asarray(value, dtype=float).tolist()


def _coast(x: np.ndarray, steps: int, dt: float) -> np.ndarray:
    """(steps+1, 4) constant-velocity roll-out of state ``x``."""
    t = np.arange(steps + 1)[:, None] * dt
    out = np.repeat(x[None], steps + 1, axis=0)
    out[:, :2] = x[:2] + t * x[2:]
    return out


def _reference_window(reference: np.ndarray, horizon: int, dt: float) -> np.ndarray:
    """(horizon+1, 4): the env's reference window, extended at its last velocity if too short."""
    ref = np.asarray(reference, dtype=float)
    if len(ref) >= horizon + 1:
        return ref[: horizon + 1]
    extra = _coast(ref[-1], horizon + 1 - len(ref), dt)[1:]
    return np.vstack([ref, extra])
