"""The VO safety shield: minimally correct any policy's accelerations (docs/design.md s.4).

Given proposed inputs ``u_prop`` for every live agent, the shield returns::

    u_safe = argmin |u - u_prop|^2   s.t.  the chance-constrained VO rows,  |u| <= a_max per axis

with exactly the rows of the VO-MPC: the same Kalman-filter neighbour tracking
(:class:`~baselines.estimation.BatchTeamTracker`), neighbour selection
(:func:`~baselines.vo.constraints.gather_neighbors`), row construction
(:class:`~baselines.vo.constraints.VOConstraintBuilder`) and noise specification (the env's,
unless ``noise`` is given). Rows say ``normal . v_i^k >= rhs`` (m/s) on the host velocity.

One-step filter (``horizon=1``, default)
    The host prediction is ``[x0, x1]`` with ``x1 = A x0 + B u_prop``, so the normals, the side
    of each one-sided row and the cap of a truncated cone are those of the proposal. Row
    ``n . v1 >= rhs`` with ``v1 = v0 + dt u`` is ``(dt n) . u >= rhs - n . v0``. If the proposal
    satisfies every row (to 1e-9 m/s) it is returned unchanged (the same array object: no
    copy, no QP). Otherwise the 2-variable QP is solved exactly with DAQP (dual active set,
    identity Hessian), only for the agents that need it.

Reciprocal share (``responsibility < 1``, default 0.5 as in the VO-MPC)
    Toward neighbours that also avoid, the host takes its share of the deficit measured from
    its *current* (measured) velocity ``v0``, ORCA's choice, not from the proposal's velocity
    (the VO-MPC measures it from its previous plan). Measured from the proposal, a policy that
    keeps pushing into the cone would move its own half-way target with every step, and the
    filtered velocity would settle inside the cone (evidence: docs/results.md s.14).

    A neighbour that the shield itself had to soften on the previous call (no input met its
    rows: it is not doing its share) gets the full correction instead, as obstacles and finished
    agents do (``take_over_softened``, default on). Without it, two agents that meet in a crowd
    each wait for the other's half while one of them is softened, and close in at the
    reciprocal rate. The shield filters the whole team in one call, so this is its own telemetry
    of the previous step (a decentralised deployment would broadcast one bit per agent).
    Evidence: docs/results.md s.14.

Predictive filter (``horizon=M > 1``)
    The first input is free and the rest are planned: :class:`~baselines.qp.mpc_qp.DenseTrackingQP`
    over M steps, cost ``sum_k |v_k - v_prop|^2 + control_weight |u_k|^2`` with
    ``v_prop = v0 + dt u_prop`` (the proposal's one-step velocity, held), subject to the VO rows
    at steps 1..M. The host prediction that fixes the normals is the previous filtered plan
    shifted by one step and re-anchored at the measured state (as in the VO-MPC); without one
    (first step, after a fallback) it is the proposal's plan (``u_prop`` once, then constant
    velocity). If that proposal plan satisfies every row the proposal is returned unchanged;
    otherwise ``u_0`` of the QP is applied. Slacks: one per (neighbour, step); ``slack`` and
    ``fallback`` report the applied input's violation of the step-1 rows (a plan softened only
    later in the horizon is not a fallback). The speed-and-separation cap applies here too: a
    proposal passes only if its next velocity is inside the one-step filter's cap box, and the
    plan's velocities are held to the cap (``QPData.v_cap``, relaxed to braking at 90% of the
    bound). The cones are truncated at the VO-MPC's 0.5 s by default (1 s for the one-step
    filter, which has no horizon of its own). Evidence: docs/results.md s.14.

Braking barrier (one-step filter, ``barrier``, default on)
    One more row per neighbour, ``n . v_1 >= n . v_j - sqrt(2 alpha g)`` (full responsibility
    toward neighbours that do not avoid; the reciprocal share of the excess closing speed toward
    agents that do): the closing speed along the line of centres must stay below the speed from
    which braking at ``alpha = 0.8 a_max`` stops short of contact (the double-integrator barrier
    of Wang, Ames and Egerstedt, T-RO 2017). A velocity obstacle truncated at 1 s does not see a
    mover that is more than 1 s away but too fast to escape later; the barrier does. Its rows
    are softened last (twice the VO rows' weight). docs/design.md, "What the shield guarantees".

Infeasible case (no action satisfies every row within the input bounds), handled the same way
in both variants: the rows are softened with an exact L1 penalty, one slack per row (m/s), as
in the VO-MPC, so the returned action violates the rows as little as possible (the total
violation is minimised first, then the distance to the proposal) and stays inside the input
box. As in the VO-MPC each neighbour's slacks are weighted by ``clip(slack_urgency / gap, 1,
20)`` (:func:`~baselines.vo.constraints.urgency_weights`), so the nearest neighbours' rows are
the last given up (evidence: docs/results.md s.14). The agent reports ``fallback=True`` and the
largest slack in ``slack``. Only if the solver itself fails (never observed) the agent brakes
as hard as the bounds allow (``u = clip(-v0 / dt)``), also with ``fallback=True``. Non-finite
proposals are replaced by that braking input before filtering. Nothing here returns NaN.

Never unsafe by construction: a proposal that satisfies the rows is returned unchanged, and a
corrected one satisfies them whenever that is possible at all.

Telemetry per agent (:attr:`VOShield.last_info`): ``intervened`` (bool), ``correction``
(``|u_safe - u_prop|``, m/s^2), ``fallback`` (bool), ``slack`` (largest row violation of the
returned action, m/s; 0 when feasible), ``shield_ms`` (this agent's share of the batched work
plus its own QP, ms), ``qp_ms`` (its own QP alone, ms; 0 when the proposal passed),
``neighbors`` (constrained neighbours), ``status`` (``"pass"``, ``"projected"``, ``"softened"``,
``"brake"``).

Two ways to use it: :class:`ShieldedPolicy` (a :class:`~baselines.policy.Policy` around any
policy) and :class:`ShieldWrapper` (a PettingZoo ParallelEnv wrapper, e.g. for SB3 training).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper
from scipy.special import ndtri

from baselines.policy import Policy
from baselines.qp.mpc_qp import (
    CAP_BRAKING,
    DEFAULT_RHO,
    DenseTrackingQP,
    QPData,
    require_solver,
    speed_cap_bounds,
)
from baselines.vo.constraints import (
    VOConstraintBuilder,
    braking_barrier_rows,
    speed_caps,
    urgency_weights,
)
from baselines.vo.geometry import clip_range
from baselines.vo.neighbors import NeighborPipeline
from baselines.vo.settings import VOSettings
from vo_env.validation import number, positive

try:
    import daqp
except ImportError:  # pragma: no cover - daqp is a core dependency; VOShield() says so
    daqp = None

__all__ = ["ShieldWrapper", "ShieldedPolicy", "VOShield", "project_2d"]

#: A proposal is safe when every row holds to this tolerance (m/s).
SAFE_TOL = 1e-9
#: A QP solution counts as satisfying a row to this tolerance (m/s), else it is softened.
SOLVED_TOL = 1e-7
_EYE2 = np.eye(2)
#: Statuses that mean the shield could not keep the rows (counted as ``fallback``).
FALLBACK_STATUSES = ("softened", "brake", "backup", "uncertified")


def _finite2(u: np.ndarray) -> bool:
    """Both entries of a (2,) vector finite."""
    return math.isfinite(u[0]) and math.isfinite(u[1])


def project_2d(
    g: np.ndarray,
    h: np.ndarray,
    u_prop: np.ndarray,
    u_max: float,
    rho: float = DEFAULT_RHO,
    weights: np.ndarray | None = None,
) -> tuple[np.ndarray, float, str]:
    """``argmin |u - u_prop|^2`` s.t. ``g u >= h``, ``|u| <= u_max`` per axis, softened if needed.

    Args:
        g: (m, 2) row normals on the input. h: (m,) right-hand sides. u_prop: (2,) proposal.
        u_max: input bound per axis. rho: L1 weight per unit of slack (units of ``h``).
        weights: (m,) positive factors on ``rho`` per row (softened case only), or None (all 1).

    Returns:
        ``(u (2,), slack, status)``: status ``"projected"`` (the hard problem, solved exactly by
        DAQP; slack 0), ``"softened"`` (infeasible: exact L1 penalty ``rho sum_c w_c s_c``, one
        slack per row; ``slack`` = the largest violation of the result) or ``"brake"`` (solver
        failure; ``u`` is zeros, the caller replaces it).
    """
    m = len(h)
    try:
        hi = np.full(m + 2, np.inf)
        hi[:2] = u_max
        lo = np.empty(m + 2)
        lo[:2] = -u_max
        lo[2:] = h
        u, _f, flag, _info = daqp.solve(_EYE2, -u_prop, g, hi, lo, np.zeros(m + 2, dtype=np.int32))
        u = clip_range(np.asarray(u, dtype=float), -u_max, u_max)
        if flag in (1, 2) and _finite2(u) and (m == 0 or (g @ u - h).min() >= -SOLVED_TOL):
            return u, 0.0, "projected"
        # infeasible (or inaccurate): z = [s (m), u (2)], min 0.5 |u - u_prop|^2 + rho sum s
        hess = np.zeros((m + 2, m + 2))
        hess[m:, m:] = _EYE2
        f = np.concatenate([rho * (np.ones(m) if weights is None else weights), -u_prop])
        a = np.hstack([np.eye(m), g])
        hi = np.concatenate([np.full(m, np.inf), np.full(2, u_max), np.full(m, np.inf)])
        lo = np.concatenate([np.zeros(m), np.full(2, -u_max), h])
        z, _f, flag, _info = daqp.solve(hess, f, a, hi, lo, np.zeros(2 * m + 2, dtype=np.int32))
        z = np.asarray(z, dtype=float)
        if flag in (1, 2) and np.isfinite(z).all():
            u = clip_range(z[m:], -u_max, u_max)
            return u, float(max(0.0, (h - g @ u).max())), "softened"
    except Exception:  # never raise from inside the solver
        pass
    return np.zeros(2), np.inf, "brake"


class VOShield:
    """The chance-constrained VO safety filter (see the module docstring).

    Args:
        settings: the VO pipeline's options (:class:`~baselines.vo.settings.VOSettings`;
            default :meth:`VOSettings.shield() <baselines.vo.settings.VOSettings.shield>`). For
            the shield: ``horizon`` 1 is the one-step filter, M > 1 the predictive one;
            ``time_horizon`` None is :data:`SHIELD_TIME_HORIZON` (1 s) one-step and
            :data:`PREDICTIVE_TIME_HORIZON` (0.5 s) predictive; ``barrier`` None is on for the
            one-step filter (True with ``horizon > 1`` is an error); ``braking_share`` caps the
            velocity (one-step: rows ``lo <= v_1 <= hi`` per axis; predictive: the same test of
            the proposal, ``QPData.v_cap`` on the plan; relaxed to braking at 90% of the bound;
            0 leaves the cap out, and with it the sight limit); the IMM is off (the shield
            guards arbitrary policies, and an IMM that trusts its quiet model lags behind a
            learned policy's bang-bang swerves); ``take_over_softened`` is on (see "Reciprocal
            share" in the module docstring). Evidence: docs/results.md s.14.
        control_weight: the predictive filter's tiny input weight (keeps the planned inputs
            after the first one small).
        **options: any field of the settings, overridden by name (``VOShield(horizon=10)``).
    """

    name = "vo-shield"
    #: how a policy's name reads behind this shield (``goal+shield``).
    suffix = "+shield"

    def __init__(
        self,
        settings: VOSettings | None = None,
        *,
        control_weight: float = 1e-6,
        **options: Any,
    ) -> None:
        require_solver("daqp", "the VO shield")
        s = (settings if settings is not None else VOSettings.shield()).replace(**options)
        if s.escape:
            raise ValueError("escape=True is the VO-MPC's (it compares planned trajectories); the shield "
                             "has no plan to compare")  # fmt: skip
        if s.route:
            raise ValueError("route=True is the VO-MPC's (it changes the reference a planner tracks); the "
                             "shield tracks no reference")  # fmt: skip
        self.vo_settings = s
        r = s.resolved()
        self._resolved = r
        self.sight_limit = r.sight_limit
        self.control_weight = positive("control_weight", control_weight)
        self.barrier, self.barrier_braking, self.barrier_delta = r.barrier, r.barrier_braking, r.barrier_delta
        self.braking_share, self.slack_urgency = r.braking_share, r.slack_urgency
        self.urgency_time = r.urgency_time
        self.take_over_softened, self.neighbor_lookahead = r.take_over_softened, r.neighbor_lookahead
        self._builder_options = r.builder_options()
        self.quiet_accel_psd, self.passive_accel_psd = r.quiet_accel_psd, r.passive_accel_psd
        self.delta, self.mode = float(r.delta), r.mode
        self.horizon, self.sensing_radius, self.max_neighbors = r.horizon, r.sensing_radius, r.max_neighbors
        self.model_noise, self.tracker_kind = r.noise, r.tracker
        self.accel_psd, self.prediction_accel_psd = r.accel_psd, r.prediction_accel_psd
        self.rho, self.v_max = r.rho, r.v_max
        self.last_info: dict[str, dict[str, Any]] = {}
        self._qp: DenseTrackingQP | None = None
        self._qp_key: tuple | None = None

    def settings(self) -> dict[str, Any]:
        """Every setting that changes the filter, defaults resolved (see ``Policy.settings``)."""
        return {**self._resolved.record(), "control_weight": self.control_weight}

    # ------------------------------------------------------------------ episode set-up
    def reset(self, env, seed: int | None = None) -> None:
        """Prepare for a new episode of ``env`` (already reset); the shield is deterministic."""
        self.dt = float(env.dt)
        self.dynamics = env.dynamics
        self.u_max = float(env.accel_limit)
        self.noise = self.model_noise if self.model_noise is not None else env.noise
        self.agent_index = dict(env.agent_name_mapping)
        n_agents, n_entities = env.scenario.n_agents, env.scenario.n_agents + env.scenario.n_obstacles
        self.builder = VOConstraintBuilder(self.noise, self.dt, **self._builder_options)
        self.builder.reset(n_agents, n_entities)
        self.neighbors = NeighborPipeline(self.sensing_radius, self.max_neighbors, self.neighbor_lookahead,
                                          self.tracker_kind, self.accel_psd, self.prediction_accel_psd,
                                          self.quiet_accel_psd, self.passive_accel_psd,
                                          self.take_over_softened)  # fmt: skip
        self.neighbors.reset(self.dt, self.noise, self.horizon, n_entities)
        self._barrier_q = float(ndtri(1.0 - self.barrier_delta))
        self._A = np.asarray(self.dynamics.A, dtype=float)
        self._B = np.asarray(self.dynamics.B, dtype=float)
        self.plans: dict[int, np.ndarray] = {}  # predictive: agent index -> (M+1, 4) filtered plan
        self.last_info = {}
        self.last_rows: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        if self.horizon > 1:
            M, K, S = self.horizon, self.max_neighbors, self.builder.rows_per_neighbor
            key = (self.dt, self.u_max, M, K, S)
            if self._qp is None or key != self._qp_key:
                self._qp = DenseTrackingQP(self.dynamics, horizon=M, max_rows=K * S * M, max_slacks=K * M,
                                           Q=np.diag([0.0, 0.0, 1.0, 1.0]), R=np.full(2, self.control_weight),
                                           v_max=self.v_max, u_max=self.u_max, rho=self.rho)  # fmt: skip
                self._qp_key = key

    # ------------------------------------------------------------------ the step
    def filter(self, proposals: dict[str, Any], infos: dict[str, dict]) -> dict[str, np.ndarray]:
        """Safe accelerations (2,) m/s^2 for every agent of ``proposals``, in one batched call."""
        t0 = time.perf_counter()
        agents = list(proposals)
        if not agents:
            self.last_info = {}
            return {}
        A = len(agents)
        try:
            hosts = np.array([self.agent_index[a] for a in agents])
            x0 = np.array([infos[a]["state"] for a in agents], dtype=float).reshape(A, 4)
            radius = np.array([infos[a]["radius"] for a in agents], dtype=float).reshape(A)
            raw = [proposals[a] for a in agents]
            try:  # one conversion for the whole team; any item that is not 2 numbers raises
                u_prop = np.array(raw, dtype=float).reshape(A, 2)
            except ValueError:
                u_prop = np.array([np.asarray(u, dtype=float).reshape(2) for u in raw])
        except (KeyError, IndexError, ValueError, TypeError) as exc:
            problem = self._input_problem(proposals, infos)
            raise ValueError(problem or f"shield: bad input ({exc!r})") from None
        finite = np.logical_and.reduce(np.isfinite(u_prop), axis=1)
        brake = clip_range(-x0[:, 2:] / self.dt, -self.u_max, self.u_max)
        u_prop = np.where(finite[:, None], u_prop, brake)
        in_box = np.logical_and.reduce(np.abs(u_prop) <= self.u_max, axis=1)
        u_c = clip_range(u_prop, -self.u_max, self.u_max)  # what the env would apply

        try:
            nb = self.neighbors.step(hosts, x0, [infos[a]["neighbors"] for a in agents])
        except (KeyError, IndexError, ValueError, TypeError) as exc:
            problem = _neighbor_problem(agents, infos, len(self.neighbors.radii))
            raise ValueError(problem or f"shield: inconsistent neighbour data ({exc!r})") from None
        if self.horizon == 1:
            out, status, slack, qp_s = self._one_step(hosts, x0, radius, nb, u_c)
        else:
            out, status, slack, qp_s = self._predictive(hosts, x0, radius, nb, u_c)
        extra = self._certify(hosts, x0, radius, nb, u_c, out, status, slack)
        fallback = np.array([st in FALLBACK_STATUSES for st in status]) | ~finite
        passed = np.array([st == "pass" for st in status]) & finite
        self.neighbors.remember_softened(hosts, fallback)
        shared = time.perf_counter() - t0 - qp_s.sum()
        counts = nb.valid.sum(axis=1)

        actions: dict[str, np.ndarray] = {}
        info: dict[str, dict[str, Any]] = {}
        for row, a in enumerate(agents):
            if passed[row]:
                # unchanged: the caller's own array if it was already inside the box
                u = raw[row] if in_box[row] else u_c[row]
                correction = 0.0
            else:
                u = out[row]
                correction = float(np.hypot(*(u - u_c[row])))
            actions[a] = u
            info[a] = {
                "intervened": not bool(passed[row]),
                "correction": correction,
                "fallback": bool(fallback[row]),
                "slack": float(slack[row]),
                "shield_ms": 1e3 * (shared / A + qp_s[row]),
                "qp_ms": 1e3 * qp_s[row],
                "neighbors": int(counts[row]),
                "status": str(status[row]) if finite[row] else "brake",
            }
            if extra is not None:
                info[a].update(extra[row])
        self.last_info = info
        return actions

    def _input_problem(self, proposals: dict[str, Any], infos: dict[str, dict]) -> str | None:
        """What is wrong with a call's proposals or infos, naming the agent (None: nothing found)."""
        known = ", ".join(list(self.agent_index)[:3]) + (", ..." if len(self.agent_index) > 3 else "")
        for a, u in proposals.items():
            if a not in self.agent_index:
                return f"shield: proposal for unknown agent {a!r}; the env's agents are {known}"
            if a not in infos:
                return f"shield: no infos for agent {a!r} (pass the infos of the last reset() or step())"
            for key, shape in (("state", (4,)), ("radius", ())):
                try:
                    value = np.asarray(infos[a][key], dtype=float)
                except KeyError:
                    return f"shield: infos[{a!r}] has no {key!r}"
                except (ValueError, TypeError):
                    return f"shield: infos[{a!r}][{key!r}] is not numeric"
                if value.shape != shape:
                    return f"shield: infos[{a!r}][{key!r}] must have shape {shape}, got {value.shape}"
            try:
                shape = np.asarray(u, dtype=float).shape
            except (ValueError, TypeError):
                return f"shield: proposal for {a!r} is not numeric: {u!r}"
            if shape != (2,):
                return f"shield: proposal for {a!r} must have shape (2,), got {shape}"
        return None

    def _certify(self, hosts, x0, radius, nb, u_c, out, status, slack) -> list[dict[str, Any]] | None:
        """Hook after the filter: may change ``out``, ``status`` and ``slack`` in place and return
        extra telemetry per row (:class:`~baselines.certified.CertifiedShield`); here a no-op."""
        return None

    # ------------------------------------------------------------------ variants
    def _one_step(self, hosts, x0, radius, nb, u_c):
        A = len(hosts)
        host = np.empty((A, 2, 4))
        host[:, 0] = x0
        host[:, 1] = x0 @ self._A.T + u_c @ self._B.T
        # the reciprocal share is measured from the current velocity, not the proposal's
        normals, rhs = self.builder.rows(hosts, host, radius, nb, share_from=x0[:, None, 2:])
        n = normals.reshape(A, -1, 2)
        r = rhs.reshape(A, -1)
        used = np.isfinite(r)
        g = self.dt * n  # rows on u: g . u >= h  (m/s)
        h = np.where(used, r - np.einsum("ard,ad->ar", n, x0[:, 2:]), -np.inf)
        n_vo = g.shape[1]  # VO rows per host; the barrier and cap rows (if any) follow them
        if self.barrier:
            g, h, used = self._barrier_rows(x0, radius, nb, g, h, used)
        if self.braking_share:
            g, h, used = self._cap_rows(x0, radius, nb, g, h, used)
        margin = np.einsum("ard,ad->ar", g, u_c) - h
        safe = np.logical_and.reduce(margin >= -SAFE_TOL, axis=1)
        out = u_c.copy()
        status = ["pass"] * A
        slack = np.zeros(A)
        qp_s = np.zeros(A)
        unsafe = np.flatnonzero(~safe)
        if len(unsafe):  # slack weights: VO rows by urgency, barrier rows twice that, cap rows 1
            weight = np.ones(g.shape[:2])
            weight[:, :n_vo] = self._row_weights(x0, radius, nb, n_vo // self.max_neighbors)
            if self.barrier:
                weight[:, n_vo : n_vo + self.max_neighbors] = 2.0 * self._row_weights(x0, radius, nb, 1)
        for row in unsafe.tolist():
            t = time.perf_counter()
            m = used[row]
            u, s, st = project_2d(g[row, m], h[row, m], u_c[row], self.u_max, self.rho, weight[row, m])
            if st == "brake":
                u = clip_range(-x0[row, 2:] / self.dt, -self.u_max, self.u_max)
                s = float((h[row, m] - g[row, m] @ u).max(initial=0.0))
            out[row], slack[row], status[row] = u, max(s, 0.0), st
            qp_s[row] = time.perf_counter() - t
        self.last_rows = {"hosts": hosts, "g": g, "h": h}
        return out, status, slack, qp_s

    def _row_weights(self, x0, radius, nb, per_neighbor: int) -> np.ndarray:
        """(A, K * per_neighbor) slack weights of the VO rows, neighbour-major (all 1 when off)."""
        if not (self.slack_urgency or self.urgency_time):
            return np.ones((len(x0), self.max_neighbors * per_neighbor))
        w = urgency_weights(x0[:, :2], radius, nb, self.slack_urgency, x0[:, 2:], self.urgency_time)
        return np.repeat(w, per_neighbor, axis=1)

    def _caps(self, x0, radius, nb) -> np.ndarray:
        """(A,) speed-and-separation caps, m/s per axis (``inf``: none; all ``inf`` when off)."""
        sight = self.sensing_radius if self.sight_limit else None
        caps = speed_caps(x0, radius, nb, self.braking_share, self.u_max, sight)
        return np.full(len(x0), np.inf) if caps is None else caps

    def _cap_box(self, x0, cap) -> tuple[np.ndarray, np.ndarray]:
        """(A, 2) bounds ``lo <= v_1 <= hi`` (m/s) on the next velocity under the caps."""
        return speed_cap_bounds(cap[:, None], x0[:, 2:], CAP_BRAKING * self.dt * self.u_max)

    def _barrier_rows(self, x0, radius, nb, g, h, used):
        """Append one braking-barrier row per neighbour slot on u (m/s), after the VO rows."""
        n, rhs = braking_barrier_rows(x0[:, :2], x0[:, 2:], radius, nb, self.barrier_braking * self.u_max,
                                      self.dt, self._barrier_q, self._builder_options["safety_margin"],
                                      self._builder_options["responsibility"])  # fmt: skip
        on = np.isfinite(rhs)
        h_b = np.where(on, rhs - np.einsum("akd,ad->ak", n, x0[:, 2:]), -np.inf)
        return (np.concatenate([g, self.dt * n], axis=1), np.concatenate([h, h_b], axis=1),
                np.concatenate([used, on], axis=1))  # fmt: skip

    def _cap_rows(self, x0, radius, nb, g, h, used):
        """Append the speed cap as 4 rows per host on u (``+-v_1 <= bound`` per axis, m/s)."""
        A = len(x0)
        cap = self._caps(x0, radius, nb)
        v0 = x0[:, 2:]
        lo, hi = self._cap_box(x0, cap)  # on v_1
        g_cap = np.zeros((A, 4, 2))
        g_cap[:, 0, 0], g_cap[:, 1, 1], g_cap[:, 2, 0], g_cap[:, 3, 1] = -self.dt, -self.dt, self.dt, self.dt
        h_cap = np.concatenate([v0 - hi, lo - v0], axis=1)  # (-dt u >= v0 - hi), (dt u >= lo - v0)
        on = np.isfinite(cap)[:, None].repeat(4, axis=1)
        h_cap = np.where(on, h_cap, -np.inf)
        return (np.concatenate([g, g_cap], axis=1), np.concatenate([h, h_cap], axis=1),
                np.concatenate([used, on], axis=1))  # fmt: skip

    def _predictive(self, hosts, x0, radius, nb, u_c):
        A, M, dt = len(hosts), self.horizon, self.dt
        x1 = x0 @ self._A.T + u_c @ self._B.T
        proposal = np.empty((A, M + 1, 4))  # u_prop once, then constant velocity
        proposal[:, 0] = x0
        t = dt * np.arange(M)[None, :, None]
        proposal[:, 1:, :2] = x1[:, None, :2] + t * x1[:, None, 2:]
        proposal[:, 1:, 2:] = x1[:, None, 2:]
        host = proposal.copy()
        share = np.repeat(x0[:, None, 2:], M, axis=1)  # reciprocal share: from the previous plan, else v0
        for row, i in enumerate(hosts.tolist()):
            plan = self.plans.get(i)
            if plan is not None:
                host[row, :M] = plan[1:]
                host[row, M, :2] = plan[-1, :2] + dt * plan[-1, 2:]
                host[row, M, 2:] = plan[-1, 2:]
                host[row, :, :2] += x0[row, :2] - host[row, 0, :2]
                host[row, 0] = x0[row]
                share[row] = host[row, 1:, 2:]
        normals, rhs = self.builder.rows(hosts, host, radius, nb, share_from=share)  # (A,K,M,S,2), (A,K,M,S)
        margin = np.einsum("aknsd,ad->akns", normals, x1[:, 2:]) - rhs  # -inf rhs -> +inf margin
        safe = np.all(margin.reshape(A, -1) >= -SAFE_TOL, axis=1)
        cap = self._caps(x0, radius, nb)
        lo, hi = self._cap_box(x0, cap)  # the proposal's next velocity must also obey the cap
        safe &= np.all((x1[:, 2:] <= hi + SAFE_TOL) & (x1[:, 2:] >= lo - SAFE_TOL), axis=1)
        out = u_c.copy()
        status = ["pass"] * A
        slack = np.zeros(A)
        qp_s = np.zeros(A)
        for row in np.flatnonzero(safe).tolist():
            self.plans[int(hosts[row])] = proposal[row]
        rows = np.flatnonzero(~safe)
        if len(rows):
            K, S = normals.shape[1], normals.shape[3]
            step = np.broadcast_to(np.arange(1, M + 1)[None, :, None], (K, M, S))
            slack_id = np.broadcast_to((np.arange(K)[:, None] * M + np.arange(M))[:, :, None], (K, M, S))
            weight = self._row_weights(x0, radius, nb, M * S)  # scales rows: only the softened plan changes
            v_caps = [float(c) if np.isfinite(c) else None for c in cap]
            batch = []
            for row in rows.tolist():
                v = nb.valid[row]
                w = weight[row].reshape(K, M * S)[v].reshape(-1)
                G = np.zeros((int(v.sum()) * M * S, 4))
                G[:, 2:] = normals[row, v].reshape(-1, 2) * w[:, None]
                batch.append(QPData(x0=x0[row], xref=proposal[row], G=G, h=rhs[row, v].reshape(-1) * w,
                                    step=step[v].reshape(-1), slack=slack_id[v].reshape(-1),
                                    n_rows=len(G), v_cap=v_caps[row]))  # fmt: skip
            for row, sol in zip(rows.tolist(), self._qp.solve_batch(batch), strict=True):
                i = int(hosts[row])
                qp_s[row] = sol.solve_time
                if sol.ok:
                    out[row] = np.clip(sol.u[0], -self.u_max, self.u_max)
                    status[row] = "projected"
                    self.plans[i] = sol.x
                else:
                    out[row] = np.clip(-x0[row, 2:] / dt, -self.u_max, self.u_max)
                    status[row] = "brake"
                    self.plans.pop(i, None)
            # the applied input's own violation of the step-1 rows (m/s): a softened plan whose
            # first step is safe is not a fallback
            v1 = x0[rows, 2:] + dt * out[rows]
            viol = rhs[rows, :, 0] - np.einsum("aksd,ad->aks", normals[rows, :, 0], v1)
            step1 = viol.reshape(len(rows), -1).max(axis=1)
            step1 = np.where(step1 > SOLVED_TOL, step1, 0.0)
            slack[rows] = step1
            for row, s1 in zip(rows.tolist(), step1.tolist(), strict=True):
                if status[row] == "projected" and s1 > SOLVED_TOL:
                    status[row] = "softened"
        self.last_rows = {"hosts": hosts, "normals": normals, "rhs": rhs}
        return out, status, slack, qp_s


def _neighbor_problem(agents: list[str], infos: dict[str, dict], n_entities: int) -> str | None:
    """What is inconsistent in the agents' ``infos[a]["neighbors"]``, naming the agent, or None."""
    for a in agents:
        where = f"shield: infos[{a!r}]['neighbors']"
        nb = infos[a].get("neighbors")
        if not isinstance(nb, dict):
            return f"{where} is missing or not a mapping (the shield needs compact_infos=False)"
        for key in ("ids", "states", "radii", "is_agent"):
            if key not in nb:
                return f"{where} has no {key!r}"
        try:
            ids = np.asarray(nb["ids"])
            states = np.asarray(nb["states"], dtype=float)
        except (ValueError, TypeError):
            return f"{where}: ids or states are not numeric"
        m = len(ids) if ids.ndim == 1 else -1
        if m < 0 or ids.dtype.kind not in "iu":
            return f"{where}['ids'] must be a 1-D array of entity ids, got {ids.dtype} shape {ids.shape}"
        if m and (ids.min() < 0 or ids.max() >= n_entities):
            return f"{where}['ids'] must be entity ids 0..{n_entities - 1}, got {ids.min()}..{ids.max()}"
        if states.shape != (m, 4):
            return f"{where}['states'] must have shape ({m}, 4) for {m} ids, got {states.shape}"
        for key in ("radii", "is_agent", "active"):
            if key in nb and np.shape(nb[key]) != (m,):
                return f"{where}[{key!r}] must have shape ({m},) for {m} ids, got {np.shape(nb[key])}"
    return None


class ShieldedPolicy(Policy):
    """Any policy behind the shield: ``act`` asks the inner policy, then filters its actions.

    ``last_info[agent]`` holds the shield's telemetry plus the inner policy's (keys that clash
    with the shield's are kept with an ``inner_`` prefix).
    """

    def __init__(self, policy: Policy, shield: VOShield | None = None) -> None:
        super().__init__()
        self.policy = policy
        self.shield = shield if shield is not None else VOShield()
        self.name = f"{policy.name}{self.shield.suffix}"

    def settings(self) -> dict[str, Any]:
        return {"policy": self.policy.settings(), "shield": self.shield.settings()}

    def reset(self, env, seed: int | None = None) -> None:
        super().reset(env, seed)
        self.policy.reset(env, seed)
        self.shield.reset(env, seed)

    def act(self, observations, infos):
        proposals = self.policy.act(observations, infos)
        actions = self.shield.filter(proposals, infos)
        inner = self.policy.last_info or {}
        info = {}
        for a, tele in self.shield.last_info.items():
            merged = dict(tele)
            for key, value in inner.get(a, {}).items():
                merged[key if key not in tele else f"inner_{key}"] = value
            info[a] = merged
        self.last_info = info
        return actions


class ShieldWrapper(BaseParallelWrapper):
    """PettingZoo ParallelEnv wrapper that passes every action through a :class:`VOShield`.

    ``step(actions)`` filters the (physical, m/s^2) actions with the infos of the previous
    ``reset``/``step``, steps the env with the safe ones and puts the shield's telemetry in
    ``infos[agent]["shield"]``. With ``intervention_penalty = c > 0`` (default 0: rewards are
    untouched) each agent's reward is reduced by ``c * correction`` (m/s^2), so a learner is
    told how much the shield had to change its action; it changes only when the shield
    intervenes. Sits below any action-scaling wrapper (the shield needs physical units). Plain
    attributes only, so it pickles with the env.
    """

    def __init__(self, env: ParallelEnv, shield: VOShield | None = None, intervention_penalty: float = 0.0):
        super().__init__(env)
        self.shield = shield if shield is not None else VOShield()
        self.intervention_penalty = number("intervention_penalty", intervention_penalty, minimum=0)
        self.last_infos: dict[str, dict] = {}

    def reset(self, seed: int | None = None, options: dict | None = None):
        observations, infos = self.env.reset(seed=seed, options=options)
        self.shield.reset(self.env, seed)
        self.last_infos = infos
        return observations, infos

    def step(self, actions: dict[str, Any]):
        if not isinstance(actions, dict):
            kind = type(actions).__name__
            raise ValueError(f"actions must be a dict from agent name to a (2,) array, got {kind}")
        known = {a: u for a, u in actions.items() if a in self.last_infos}
        safe = dict(actions)  # unknown agents: let the env raise its own error
        if known:
            safe.update(self.shield.filter(known, self.last_infos))
        observations, rewards, terminations, truncations, infos = self.env.step(safe)
        for a, tele in self.shield.last_info.items() if known else ():
            if a in infos:
                infos[a]["shield"] = tele
            if self.intervention_penalty and tele["intervened"] and a in rewards:
                rewards[a] = float(rewards[a]) - self.intervention_penalty * tele["correction"]
        self.last_infos = infos
        return observations, rewards, terminations, truncations, infos
