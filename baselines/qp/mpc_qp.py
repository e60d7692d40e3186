"""Tracking QP of one agent: the optimisation core shared by the VO-MPC and the deterministic MPC.

Problem (docs/design.md s.4), for one agent with linear dynamics ``x[k+1] = A x[k] + B u[k]``
from a given nominal ``x0`` (no noise), horizon ``N``::

    min   sum_{k=1..N} (x_k - xref_k)' Q (x_k - xref_k) + sum_{k=0..N-1} u_k' R u_k + rho sum_l s_l
    s.t.  |v_k| <= vbar_k per axis (k = 1..N, v = x[2:4], m/s; vbar_k = v_max, or a cap, below)
          |u_k| <= u_max per axis (k = 0..N-1, m/s^2)
          g_c . x_{k_c} >= h_c - s_{l_c}    for every used constraint row c
          s >= 0

Optional speed cap (``QPData.v_cap``, m/s per axis): ``vbar_k = min(v_max, max(v_cap, |v0| -
0.9 k du))`` per axis and sign, where ``v0`` is the current velocity (the zero-input prediction)
and ``du = u_max dt`` the largest velocity change per step.
Where the current velocity already exceeds the cap, the bound is relaxed to what braking at 90%
of the input bound reaches by step ``k``, so a cap never makes the problem infeasible by itself.

A row ``c`` has a normal ``g_c`` on the full state (VO-MPC: ``[0, 0, n]`` on the velocity, in
m/s; deterministic MPC: ``[a, 0, 0]`` on the position, in m), a right-hand side ``h_c``, a step
``k_c`` in ``1..N`` and a slack index ``l_c`` in ``0..L-1``; several rows may share a slack
(typically one slack per neighbour). Rows are described by :class:`QPData`; the solution is a
:class:`QPSolution`.

Exact penalty. The slack is penalised linearly (an L1 penalty). The soft problem has the same
minimiser as the hard one, with every slack exactly zero, whenever the hard problem is feasible
and, for every slack ``l``, the Lagrange multipliers of the hard rows sharing it sum to at most
``rho`` (then ``s = 0`` with the slack-bound multiplier ``rho - sum`` satisfies the soft KKT
conditions). A row's multiplier is the marginal cost of raising its ``h`` by one unit, so it
scales with the tracking error and inversely with how directly the inputs move ``g . x_k``
(``dv_k/du = dt``, ``dp_k/du ~ k dt^2``). Measured on randomised feasible problems with unit
normals (as :mod:`baselines.vo.geometry` returns), the default weights and ``dt = 0.05`` s, the
largest per-slack sum was about 1.5e3 (velocity rows) and 2.9e3 (position rows) with tracking
errors up to 3 m, and 3.5e3 / 8.6e3 with errors up to 10 m. ``DEFAULT_RHO = 1e5`` keeps a
margin of at least 10 over that range; the penalty stays small enough against the quadratic
cost for the interior-point reference path to remain accurate (slack ~1e-10). Normals that are
not unit vectors scale the multipliers by ``1/|g|``. A positive slack therefore means that the
hard problem is infeasible (or within a hair of it) and is reported, not hidden.

Two solvers with the same interface (:class:`TrackingQP`):

* :class:`DenseTrackingQP`, the fast default: the QP condensed to the inputs and slacks only
  (``x_k = Phi_k x0 + Gamma_k U``), constant Hessian precomputed, gradient and constraint matrix
  assembled with vectorised NumPy, solved by DAQP (dense dual active set), hard problem first
  and the soft one only when needed. Falls back to Clarabel on the same condensed matrices when
  DAQP is not importable. :meth:`DenseTrackingQP.solve_batch` assembles many agents in one
  NumPy pass.
* :class:`CvxpyTrackingQP`, the readable reference: a CVXPY problem built once with Parameters
  (DPP, so re-solving skips canonicalisation), states as variables with dynamics equalities,
  solved by Clarabel. Rows live in per-step blocks of ``max_rows_per_step`` slots.

Neither solver raises from inside the numerical solve: a solver failure returns
``ok=False`` with zero inputs, the matching nominal states and zero slacks (finite, never NaN).
Malformed input (wrong shapes, non-finite values, out-of-range indices) raises ``ValueError``
naming the offending field before any solver is called.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
import scipy.sparse as sp

from baselines.vo.geometry import clip_range
from vo_env.validation import all_finite, integer, number

try:  # the fast path's solver (a core dependency); checked where a planner is built
    import daqp
except ImportError:  # pragma: no cover - exercised only where daqp is missing
    daqp = None


def require_solver(module: str, user: str) -> Any:
    """Import the QP solver ``module`` for ``user``, or raise an ImportError that says what to install.

    Planners and the shield call this at construction, so that a missing solver stops the
    program before the first step instead of turning every step into a silent fallback.
    """
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(
            f"{user} needs the QP solver {module!r}, a core dependency of vo-env that is not "
            f"importable here ({exc}); install it with: pip install {module}"
        ) from exc


__all__ = [
    "CAP_BRAKING",
    "CLARABEL_TOLERANCES",
    "DAQP_EXIT_STATUS",
    "DEFAULT_HORIZON",
    "DEFAULT_MAX_SLACKS",
    "DEFAULT_Q",
    "DEFAULT_R",
    "DEFAULT_RHO",
    "CvxpyTrackingQP",
    "DenseTrackingQP",
    "QPData",
    "QPSolution",
    "TrackingQP",
    "speed_cap_bounds",
]

DEFAULT_HORIZON = 25
DEFAULT_Q = np.diag([10.0, 10.0, 1.0, 1.0])
DEFAULT_R = np.diag([1.0, 1.0])
DEFAULT_RHO = 1e5
DEFAULT_MAX_SLACKS = 8
DEFAULT_V_MAX = 10.0
DEFAULT_U_MAX = 5.0
#: A speed cap below the current speed is relaxed to braking at this share of the input bound
#: (docs/results.md s.14).
CAP_BRAKING = 0.9


def speed_cap_bounds(
    cap: np.ndarray, v_free: np.ndarray, braking: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Velocity bounds ``lo <= v <= hi`` (m/s, per component) under a speed cap, kept reachable.

    Args:
        cap: caps in m/s, broadcastable against ``v_free`` (e.g. (na, 1)).
        v_free: velocities reached with zero input (the current velocity for a double integrator).
        braking: the velocity change braking achieves by then, m/s (``k * CAP_BRAKING * u_max dt``
            at step ``k``), broadcastable.

    A cap below ``|v_free|`` is relaxed to ``|v_free| - braking``, so the bounds never exclude
    every reachable velocity. Shared by the QP's velocity box and the shield's one-step rows.
    """
    hi = np.maximum(cap, v_free - braking)
    lo = -np.maximum(cap, -v_free - braking)
    return lo, hi


#: DAQP exit flags (daqp ``types.h``) mapped to the status strings of :class:`QPSolution`.
DAQP_EXIT_STATUS: dict[int, str] = {
    2: "optimal",  # soft optimal; no DAQP soft constraints are used here
    1: "optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration_limit",
    -5: "nonconvex",
    -6: "overdetermined_initial",
    -7: "time_limit",
    -8: "unsupported",
}
_OK_STATUS = ("optimal", "optimal_inaccurate")
#: Clarabel tolerances of the reference path (and of the dense path's Clarabel fallback). With a
#: positive slack the objective is dominated by ``rho * s`` (1e5..1e6), so Clarabel's default
#: relative gap (1e-8) stops early and leaves input errors up to ~1e-3; an absolute gap of 1e-8
#: (relative 1e-13) brings the inputs to within ~4e-6 of the active-set solution.
CLARABEL_TOLERANCES: dict[str, float] = {
    "tol_gap_abs": 1e-8,
    "tol_gap_rel": 1e-13,
    "tol_feas": 1e-12,
    "tol_ktratio": 1e-10,
}


@dataclass
class QPData:
    """One agent's problem instance (state dimension ``nx``, input dimension ``nu``).

    Attributes:
        x0: (nx,) initial nominal state ``[px, py, vx, vy]`` (m, m/s).
        xref: (N+1, nx) reference for steps ``0..N``; step 0 is not used by the cost.
        G: (C, nx) constraint normals; rows ``>= n_rows`` are padding and ignored.
        h: (C,) right-hand sides, in the units of ``G @ x``.
        step: (C,) int, step ``k`` in ``1..N`` each row acts on.
        slack: (C,) int, slack index in ``0..L-1`` each row may use.
        n_rows: number of rows in use (the first ``n_rows``), at most the solver's ``max_rows``.
        u_warm: optional (N, nu) warm start (previous plan shifted), m/s^2. It may change the
            solve time, never the solution.
        v_cap: optional speed cap per axis, m/s (>= 0), tighter than the solver's ``v_max``; see
            the module docstring. None: ``v_max``.
    """

    x0: np.ndarray
    xref: np.ndarray
    G: np.ndarray
    h: np.ndarray
    step: np.ndarray
    slack: np.ndarray
    n_rows: int
    u_warm: np.ndarray | None = None
    v_cap: float | None = None


@dataclass
class QPSolution:
    """Result of one solve; every array is finite, also on failure.

    Attributes:
        u: (N, nu) planned inputs (m/s^2); zeros when ``ok`` is False.
        x: (N+1, nx) predicted nominal states, ``x[0] = x0``.
        slack: (L,) slack values (>= 0); positive only if the hard problem is infeasible.
        status: ``"optimal"``, ``"optimal_inaccurate"``, or the failure reason (``"infeasible"``,
            ``"iteration_limit"``, ``"failed"``, ...).
        ok: True when ``u`` is a usable (optimal or near-optimal) solution.
        solve_time: wall time of the whole call in s (validation, assembly, solver, unpacking);
            in :meth:`DenseTrackingQP.solve_batch` the shared work is split evenly.
        iterations: solver iterations, if the solver reports them.
        objective: optimal cost including the constant tracking term; ``inf`` when not ``ok``.
    """

    u: np.ndarray
    x: np.ndarray
    slack: np.ndarray
    status: str
    ok: bool
    solve_time: float
    iterations: int | None
    objective: float = math.inf


@runtime_checkable
class TrackingQP(Protocol):
    """Interface shared by :class:`DenseTrackingQP` and :class:`CvxpyTrackingQP`."""

    horizon: int
    max_rows: int
    max_slacks: int

    def solve(self, data: QPData) -> QPSolution:
        """Solve one instance; raises ``ValueError`` only for malformed ``data``."""
        ...

    def solve_batch(self, batch: list[QPData]) -> list[QPSolution]:
        """Solve many independent instances."""
        ...


@dataclass
class _Checked:
    """Validated, float64 views of a :class:`QPData` (used rows only)."""

    x0: np.ndarray  # (nx,)
    xref: np.ndarray  # (N, nx), steps 1..N
    G: np.ndarray  # (m, nx)
    h: np.ndarray  # (m,)
    step: np.ndarray  # (m,) int64 in 1..N
    slack: np.ndarray  # (m,) int64 in 0..L-1
    u_warm: np.ndarray | None  # (N, nu)
    v_cap: float | None  # m/s per axis


def _cap_of(c: _Checked) -> float:
    """The instance's speed cap, m/s (``inf`` when it has none)."""
    return math.inf if c.v_cap is None else c.v_cap


def _weight(value: Any, dim: int, name: str, *, definite: bool) -> np.ndarray:
    """A symmetric (dim, dim) weight from a matrix or its diagonal; checks (semi)definiteness."""
    w = np.asarray(value, dtype=float)
    if w.shape == (dim,):
        w = np.diag(w)
    if w.shape != (dim, dim) or not np.all(np.isfinite(w)):
        raise ValueError(f"{name} must be a finite ({dim}, {dim}) matrix or ({dim},) diagonal")
    if not np.allclose(w, w.T, rtol=0.0, atol=1e-12 * max(1.0, float(np.abs(w).max()))):
        raise ValueError(f"{name} must be symmetric")
    w = 0.5 * (w + w.T)
    eig = np.linalg.eigvalsh(w)
    if (definite and eig.min() <= 0.0) or eig.min() < -1e-12 * max(1.0, float(eig.max())):
        kind = "positive definite" if definite else "positive semidefinite"
        raise ValueError(f"{name} must be {kind}")
    return w


def _positive(value: Any, name: str) -> float:
    v = float(value)
    if not (np.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


def _place_in_blocks(block: np.ndarray, counts: np.ndarray, capacity: int) -> np.ndarray:
    """Slot ``block * capacity + j`` of each row, ``j`` its rank (in row order) within its block.

    ``counts[b]`` is the number of rows in block ``b`` (already checked to be <= ``capacity``).
    """
    order = np.argsort(block, kind="stable")
    start = np.concatenate(([0], np.cumsum(counts)))[block[order]]
    slot = np.empty(len(block), dtype=np.int64)
    slot[order] = block[order] * capacity + (np.arange(len(block)) - start)
    return slot


def _count(value: Any, name: str, minimum: int) -> int:
    return integer(name, value, minimum=minimum)


def _prediction(a: np.ndarray, b: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Condensed prediction ``x_k = Phi[k-1] x0 + Gam[k-1] U``, ``U = [u_0; ...; u_{N-1}]``.

    Returns ``Phi`` (N, nx, nx) and ``Gam`` (N, nx, N*nu) (block lower triangular in ``k``).
    """
    nx, nu = b.shape
    phi = np.empty((n, nx, nx))
    gam = np.zeros((n, nx, n * nu))
    power = np.eye(nx)
    for k in range(n):  # construction only
        if k > 0:
            gam[k, :, : k * nu] = a @ gam[k - 1, :, : k * nu]
        gam[k, :, k * nu : (k + 1) * nu] = b
        power = a @ power
        phi[k] = power
    return phi, gam


def _int_field(value: Any, name: str, m: int, lo: int, hi: int) -> np.ndarray:
    """First ``m`` entries of an integer index array, checked to lie in ``lo..hi``."""
    arr = np.asarray(value)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
    used = arr[:m]
    if used.dtype.kind in "iu":
        out = used.astype(np.int64, copy=False)
    elif used.dtype.kind in "fb" or used.size == 0:
        f = used.astype(float)
        if not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
            raise ValueError(f"{name} must hold integers")
        out = f.astype(np.int64)
    else:
        raise ValueError(f"{name} must hold integers, got dtype {arr.dtype}")
    if out.size and (out.min() < lo or out.max() > hi):
        raise ValueError(f"{name} entries must lie in {lo}..{hi}")
    return out


@dataclass
class _Assembly:
    """Per-call data of the dense path for ``na`` instances with ``m`` used rows in total."""

    ft: np.ndarray  # (na, N nu) whitened gradient
    const: np.ndarray  # (na,) constant tracking cost
    lo_fix: np.ndarray  # (na, N nu + N nv) bounds of the fixed rows (input box, velocity box)
    hi_fix: np.ndarray
    comps: np.ndarray  # state components with a nonzero normal in some row
    rhs: np.ndarray  # (m,) lower bounds of the constraint rows
    offsets: np.ndarray  # (na + 1,) row ranges per instance


class _TrackingQPBase:
    """Configuration, validation and roll-out shared by both solver paths."""

    def __init__(
        self,
        dynamics: Any,
        horizon: int = DEFAULT_HORIZON,
        max_rows: int | None = None,
        max_slacks: int = DEFAULT_MAX_SLACKS,
        Q: Any = None,
        R: Any = None,
        v_max: float = DEFAULT_V_MAX,
        u_max: float = DEFAULT_U_MAX,
        rho: float = DEFAULT_RHO,
        velocity_index: tuple[int, ...] = (2, 3),
    ) -> None:
        a = np.asarray(dynamics.A, dtype=float)
        b = np.asarray(dynamics.B, dtype=float)
        if a.ndim != 2 or a.shape[0] != a.shape[1] or b.ndim != 2 or b.shape[0] != a.shape[0]:
            raise ValueError(f"dynamics.A/B have incompatible shapes {a.shape}, {b.shape}")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            raise ValueError("dynamics.A/B must be finite")
        self.dynamics = dynamics
        self.nx, self.nu = b.shape
        self.A, self.B = a, b
        self.horizon = _count(horizon, "horizon", 1)
        self.max_slacks = _count(max_slacks, "max_slacks", 0)
        if max_rows is None:  # both half-planes of every neighbour at every step
            max_rows = 2 * self.max_slacks * self.horizon
        self.max_rows = _count(max_rows, "max_rows", 0)
        self.Q = _weight(DEFAULT_Q if Q is None else Q, self.nx, "Q", definite=False)
        self.R = _weight(DEFAULT_R if R is None else R, self.nu, "R", definite=True)
        self.v_max = _positive(v_max, "v_max")
        self.u_max = _positive(u_max, "u_max")
        self.rho = _positive(rho, "rho")
        vi = tuple(int(i) for i in velocity_index)
        if any(i < 0 or i >= self.nx for i in vi) or len(set(vi)) != len(vi):
            raise ValueError(f"velocity_index {velocity_index!r} is not a set of state indices")
        self.velocity_index = vi
        self.Phi, self.Gam = _prediction(a, b, self.horizon)
        self._phi_flat = np.ascontiguousarray(self.Phi.reshape(-1, self.nx))  # (N nx, nx)
        self._gam_flat = np.ascontiguousarray(self.Gam.reshape(self.horizon * self.nx, -1))  # (N nx, N nu)
        # largest change of each bounded velocity component in one step (u_max dt), m/s
        self._dv_step = self.u_max * np.abs(b[list(vi)]).sum(axis=1)

    # ------------------------------------------------------------------ validation
    def _check(self, data: QPData) -> _Checked:
        """Validate ``data`` at the API boundary; raises ``ValueError`` naming the field."""
        if not isinstance(data, QPData):
            raise TypeError(f"expected QPData, got {type(data).__name__}")
        n, nx = self.horizon, self.nx
        x0 = np.asarray(data.x0, dtype=float)
        if x0.shape != (nx,):
            raise ValueError(f"x0 must have shape ({nx},), got {x0.shape}")
        if not all_finite(x0):
            raise ValueError("x0 must be finite")
        xref = np.asarray(data.xref, dtype=float)
        if xref.shape != (n + 1, nx):
            raise ValueError(f"xref must have shape ({n + 1}, {nx}), got {xref.shape}")
        xref = xref[1:]
        if not all_finite(xref):
            raise ValueError("xref must be finite")
        g = np.asarray(data.G, dtype=float)
        if g.ndim != 2 or g.shape[1] != nx:
            raise ValueError(f"G must have shape (C, {nx}), got {g.shape}")
        c = g.shape[0]
        m = data.n_rows
        m = integer("n_rows", m)
        if not 0 <= m <= min(c, self.max_rows):
            raise ValueError(f"n_rows must lie in 0..min(len(G)={c}, max_rows={self.max_rows})")
        h = np.asarray(data.h, dtype=float)
        if h.shape != (c,):
            raise ValueError(f"h must have shape ({c},) like G, got {h.shape}")
        for name, arr in (("step", data.step), ("slack", data.slack)):
            if np.shape(arr) != (c,):
                raise ValueError(f"{name} must have shape ({c},) like G, got {np.shape(arr)}")
        g, h = g[:m], h[:m]
        if not all_finite(g):
            raise ValueError("G must be finite in the used rows")
        if not all_finite(h):
            raise ValueError("h must be finite in the used rows")
        step = _int_field(data.step, "step", m, 1, n)
        if m and self.max_slacks == 0:
            raise ValueError("slack: the solver was built with max_slacks=0 but rows are used")
        slack = _int_field(data.slack, "slack", m, 0, self.max_slacks - 1)
        u_warm = data.u_warm
        if u_warm is not None:
            u_warm = np.asarray(u_warm, dtype=float)
            if u_warm.shape != (n, self.nu):
                raise ValueError(f"u_warm must have shape ({n}, {self.nu}), got {u_warm.shape}")
            if not all_finite(u_warm):
                raise ValueError("u_warm must be finite")
        v_cap = data.v_cap
        if v_cap is not None:
            v_cap = number("v_cap", v_cap, minimum=0, unit="m/s")
        return _Checked(x0, xref, g, h, step, slack, u_warm, v_cap)

    # ------------------------------------------------------------------ helpers
    def _velocity_bounds(self, c: _Checked) -> tuple[np.ndarray, np.ndarray]:
        """(N, nv) lower and upper bounds of the bounded velocity components at steps 1..N."""
        n, nv = self.horizon, len(self.velocity_index)
        v_free = (self.Phi @ c.x0)[:, list(self.velocity_index)].reshape(1, -1)  # inputs zero
        lo, hi = self._capped_bounds(np.array([[_cap_of(c)]]), v_free)
        return lo.reshape(n, nv), hi.reshape(n, nv)

    def _capped_bounds(self, cap: np.ndarray, v0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds (na, N nv) under caps ``cap`` (na, 1; ``inf``: none, the ``v_max`` box), given the
        zero-input velocities ``v0`` (na, N nv, step-major): a cap below ``|v0|`` is relaxed to
        braking at 90% of ``u_max``."""
        n = self.horizon
        brake = CAP_BRAKING * (np.arange(1, n + 1)[:, None] * self._dv_step).reshape(-1)  # (N nv,)
        lo, hi = speed_cap_bounds(cap, v0, brake)
        return np.maximum(lo, -self.v_max), np.minimum(hi, self.v_max)

    def _rollout(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Nominal states (N+1, nx) from ``x0`` under inputs ``u`` (N, nu)."""
        x = np.empty((self.horizon + 1, self.nx))
        x[0] = x0
        # one product each with the stacked 2-D maps (the bits of the per-step products)
        x[1:] = (self._phi_flat @ x0 + self._gam_flat @ u.reshape(-1)).reshape(self.horizon, self.nx)
        return x

    def _failure(self, x0: np.ndarray, status: str, t0: float, iters: int | None) -> QPSolution:
        u = np.zeros((self.horizon, self.nu))
        return QPSolution(
            u=u,
            x=self._rollout(x0, u),
            slack=np.zeros(self.max_slacks),
            status=status,
            ok=False,
            solve_time=time.perf_counter() - t0,
            iterations=iters,
        )

    def solve_batch(self, batch: list[QPData]) -> list[QPSolution]:
        """Solve independent instances one after the other (overridden by the dense path)."""
        return [self.solve(d) for d in batch]


class DenseTrackingQP(_TrackingQPBase):
    """Fast path: the QP condensed to the inputs (and slacks), solved by DAQP.

    Condensing ``x_k = Phi_k x0 + Gam_k U`` gives ``0.5 U' H U + f' U + const`` with the constant
    ``H = 2 (Gam' Qbar Gam + Rbar)`` and ``f = 2 Gam' Qbar (Phi x0 - Xref)``. With the Cholesky
    factor ``H = Rc' Rc`` the inputs are whitened, ``w = Rc U``, so the Hessian is the identity
    and every constant row (input box ``Rc^-1``, velocity box ``Gam_v Rc^-1``) is precomputed;
    per call only ``f``, the velocity-box bounds and the used constraint rows
    ``g_c Gam_{k_c} Rc^-1 w (+ s_{l_c}) >= h_c - g_c Phi_{k_c} x0`` are assembled (vectorised).
    Padding rows are never passed to the solver.

    Exact two-phase solve (same minimiser as the soft problem, see the module docstring):

    1. the hard QP (no slacks, strictly convex). If DAQP finds it optimal and, for every slack,
       the row multipliers sharing it sum to at most ``rho``, then ``(U, s = 0)`` satisfies the
       KKT conditions of the soft problem and is its unique minimiser;
    2. otherwise (hard problem infeasible, multipliers above ``rho``, or any DAQP failure) the
       soft QP in ``z = [s (L), w]``, whose zero slack block of the Hessian DAQP handles with its
       proximal-point regularisation; ``s >= 0`` are DAQP simple bounds (the first entries of
       the bound vectors).

    Args:
        dynamics: object with ``A`` (nx, nx) and ``B`` (nx, nu), e.g.
            :class:`vo_env.dynamics.DoubleIntegrator`.
        horizon: ``N`` steps.
        max_rows: maximum number of used constraint rows ``C`` (default ``2 * max_slacks * N``).
        max_slacks: number of slack variables ``L``.
        Q, R: state (nx, nx) and input (nu, nu) weights, or their diagonals; ``R`` definite.
        v_max: velocity bound per axis, m/s.  u_max: input bound per axis, m/s^2.
        rho: L1 slack weight (see the module docstring).
        velocity_index: state indices bounded by ``v_max``.
        backend: ``"daqp"``, ``"clarabel"`` or ``"auto"`` (DAQP if importable, else Clarabel on
            the same condensed soft problem).
        solver_options: extra keyword settings for ``daqp.solve`` (e.g. ``iter_limit``).
        soft_solver_options: settings added for the soft phase only. DAQP's default automatic
            proximal weight is the most accurate; a fixed ``{"eps_prox": 1.0}`` trades ~5e-6
            in the inputs for a shorter tail of soft-phase solve times. If the soft phase fails
            with these settings it is retried once with ``solver_options`` alone.
    """

    def __init__(
        self,
        dynamics: Any,
        horizon: int = DEFAULT_HORIZON,
        max_rows: int | None = None,
        max_slacks: int = DEFAULT_MAX_SLACKS,
        Q: Any = None,
        R: Any = None,
        v_max: float = DEFAULT_V_MAX,
        u_max: float = DEFAULT_U_MAX,
        rho: float = DEFAULT_RHO,
        velocity_index: tuple[int, ...] = (2, 3),
        backend: str = "auto",
        solver_options: dict[str, Any] | None = None,
        soft_solver_options: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(dynamics, horizon, max_rows, max_slacks, Q, R, v_max, u_max, rho, velocity_index)
        if backend == "auto":
            backend = "daqp" if daqp is not None else "clarabel"
        if backend not in ("daqp", "clarabel"):
            raise ValueError(f"backend must be 'auto', 'daqp' or 'clarabel', got {backend!r}")
        if backend == "daqp" and daqp is None:
            raise ValueError("backend='daqp' requested but daqp is not importable: pip install daqp")
        if backend == "clarabel":
            require_solver("clarabel", "the dense MPC QP (backend='clarabel')")
        self.backend = backend
        self.solver_options = dict(solver_options or {})
        self.soft_solver_options = {**self.solver_options, **(soft_solver_options or {})}

        n, nx, nl = self.horizon, self.nx, self.max_slacks
        nu_n = n * self.nu
        self.n_u = nu_n
        gam2 = self.Gam.reshape(n * nx, nu_n)
        phi2 = self.Phi.reshape(n * nx, nx)
        qgam = np.kron(np.eye(n), self.Q) @ gam2
        hess = 2.0 * (gam2.T @ qgam + np.kron(np.eye(n), self.R))
        self.H = 0.5 * (hess + hess.T)  # (N nu, N nu), Hessian in U
        rc = np.linalg.cholesky(self.H).T  # upper: H = rc' rc
        ri = np.linalg.solve(rc, np.eye(nu_n))  # rc^-1 (upper triangular)
        self._rc, self._ri = rc, ri
        self._phi2_t = np.ascontiguousarray(phi2.T)  # (nx, N nx)
        f_x0 = 2.0 * qgam.T @ phi2  # f = f_x0 x0 + f_ref xref
        f_ref = -2.0 * qgam.T
        self._ft_x0_t = np.ascontiguousarray((ri.T @ f_x0).T)  # whitened gradient maps
        self._ft_ref_t = np.ascontiguousarray((ri.T @ f_ref).T)
        # Whitened prediction rows per state component: gt[i, k-1] = Gam_k[i] rc^-1.
        self._gt = np.ascontiguousarray((self.Gam @ ri).transpose(1, 0, 2))  # (nx, N, N nu)
        vi = list(self.velocity_index)
        self._vel_flat = (np.arange(n)[:, None] * nx + np.array(vi)).reshape(-1)
        n_vel = n * len(vi)
        self._n_fixed = nu_n + n_vel
        self._a_fixed = np.vstack([ri, (self.Gam[:, vi, :] @ ri).reshape(n_vel, nu_n)])
        self._h_soft = np.zeros((nl + nu_n, nl + nu_n))
        self._h_soft[nl:, nl:] = np.eye(nu_n)
        self._eye = np.eye(nu_n)
        self._inf = np.full(self.max_rows, np.inf)
        self._steps0 = np.arange(n)  # step k - 1 of each row of a whole-horizon block

    # ------------------------------------------------------------------ assembly
    def _assemble(self, checked: list[_Checked]) -> _Assembly:
        """One vectorised pass over every instance: gradients, constants, rows and bounds."""
        n, nx, nu_n = self.horizon, self.nx, self.n_u
        na = len(checked)
        if na == 1:
            c0 = checked[0]
            x0, xr = c0.x0[None, :], c0.xref.reshape(1, -1)
        else:
            x0 = np.stack([c.x0 for c in checked])  # (na, nx)
            xr = np.stack([c.xref.reshape(-1) for c in checked])  # (na, N nx)
        free = x0 @ self._phi2_t  # (na, N nx): predicted states with U = 0
        err = free - xr
        const = np.einsum("ai,ai->a", err, (err.reshape(na, n, nx) @ self.Q).reshape(na, -1))
        ft = x0 @ self._ft_x0_t + xr @ self._ft_ref_t  # (na, N nu) whitened gradient
        vfree = free[:, self._vel_flat]
        lo_fix = np.empty((na, self._n_fixed))
        hi_fix = np.empty((na, self._n_fixed))
        lo_fix[:, :nu_n], hi_fix[:, :nu_n] = -self.u_max, self.u_max
        lo_v, hi_v = self._capped_bounds(np.array([_cap_of(c) for c in checked])[:, None], vfree)
        np.subtract(lo_v, vfree, out=lo_fix[:, nu_n:])
        np.subtract(hi_v, vfree, out=hi_fix[:, nu_n:])
        m_each = [c.h.shape[0] for c in checked]
        offsets = np.zeros(na + 1, dtype=np.int64)
        np.cumsum(m_each, out=offsets[1:])
        m_tot = int(offsets[-1])
        rhs = np.zeros(m_tot)
        comps = np.zeros(0, dtype=np.int64)
        if m_tot:
            if na == 1:
                g, h, k = c0.G, c0.h, c0.step - 1
                xfree = free.reshape(n, nx)[k]
            else:
                g = np.concatenate([c.G for c in checked])
                h = np.concatenate([c.h for c in checked])
                k = np.concatenate([c.step for c in checked]) - 1
                agent = np.repeat(np.arange(na), m_each)
                xfree = free.reshape(na, n, nx)[agent, k]  # (m_tot, nx)
            comps = np.flatnonzero(g.any(axis=0))
            rhs = h - np.einsum("ci,ci->c", g, xfree)
        return _Assembly(ft, const, lo_fix, hi_fix, comps, rhs, offsets)

    def _system(self, asm: _Assembly, c: _Checked, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows ``A`` and bounds ``lo <= A w <= hi`` of instance ``i``.

        The rows ``g_c Gam_{k_c} Rc^-1`` are formed per instance, one state component at a time,
        straight into ``A`` below the constant rows: each instance's block stays in cache (one
        pass over every instance's rows at once is memory-bound at 100 agents).
        """
        o0, o1 = asm.offsets[i], asm.offsets[i + 1]
        nfix = self._n_fixed
        a = np.empty((nfix + o1 - o0, self.n_u))
        a[:nfix] = self._a_fixed
        if o1 > o0:
            rows = a[nfix:]
            k = c.step - 1
            n, m = self.horizon, o1 - o0
            # rows in whole-horizon blocks (steps 1..N in order, as the planners lay them out):
            # broadcast each block against the prediction rows instead of gathering them
            blocks = m % n == 0 and bool((k.reshape(-1, n) == self._steps0).all())
            for n_comp, j in enumerate(asm.comps.tolist()):  # state components, not rows
                g_j = c.G[:, j, None]
                if blocks:
                    term = (g_j.reshape(-1, n, 1) * self._gt[j]).reshape(m, -1)
                else:
                    term = np.take(self._gt[j], k, axis=0)
                    term *= g_j
                if n_comp == 0:
                    rows[:] = term
                else:
                    rows += term
            if not asm.comps.size:
                rows[:] = 0.0
        lo = np.concatenate((asm.lo_fix[i], asm.rhs[o0:o1]))
        hi = np.concatenate((asm.hi_fix[i], self._inf[: o1 - o0]))
        return a, lo, hi

    # ------------------------------------------------------------------ solvers
    def _daqp(
        self,
        hess: np.ndarray,
        f: np.ndarray,
        a: np.ndarray,
        hi: np.ndarray,
        lo: np.ndarray,
        z0: np.ndarray | None,
        options: dict[str, Any],
    ) -> tuple[np.ndarray, str, np.ndarray, int | None]:
        """One ``daqp.solve`` call: (solution, status, multipliers, iterations)."""
        sense = np.zeros(hi.shape[0], dtype=np.int32)
        opts = options if z0 is None else {**options, "primal_start": z0}
        z, _fval, flag, info = daqp.solve(hess, f, a, hi, lo, sense, **opts)
        status = DAQP_EXIT_STATUS.get(int(flag), f"daqp_exitflag_{int(flag)}")
        info = info if isinstance(info, dict) else {}
        lam = info.get("lam")
        lam = np.zeros(hi.shape[0]) if lam is None else np.asarray(lam, dtype=float)
        return np.asarray(z, dtype=float), status, lam, info.get("iterations")

    def _soft_system(
        self, c: _Checked, a: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows and bounds of the soft QP in ``z = [s, w]`` (slack bounds first)."""
        nl, nfix, m = self.max_slacks, self._n_fixed, c.h.shape[0]
        a_soft = np.zeros((a.shape[0], nl + self.n_u))
        a_soft[:, nl:] = a
        a_soft[nfix + np.arange(m), c.slack] = 1.0
        lo_s = np.concatenate([np.zeros(nl), lo])
        hi_s = np.concatenate([np.full(nl, np.inf), hi])
        return a_soft, lo_s, hi_s

    def _clarabel(
        self, f: np.ndarray, a: np.ndarray, hi: np.ndarray, lo: np.ndarray
    ) -> tuple[np.ndarray, str, int | None]:
        """Clarabel on the soft QP (simple bounds = first ``len(hi) - len(a)`` variables)."""
        import clarabel

        nv, ns = a.shape[1], hi.shape[0] - a.shape[0]
        full = np.vstack([np.eye(nv)[:ns], a])
        up, dn = np.isfinite(hi), np.isfinite(lo)
        mat = sp.csc_matrix(np.vstack([full[up], -full[dn]]))
        rhs = np.concatenate([hi[up], -lo[dn]])
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        for key, value in CLARABEL_TOLERANCES.items():
            setattr(settings, key, value)
        p = sp.triu(sp.csc_matrix(self._h_soft), format="csc")
        sol = clarabel.DefaultSolver(
            p, f, mat, rhs, [clarabel.NonnegativeConeT(rhs.shape[0])], settings
        ).solve()
        name = str(sol.status)
        status = {"Solved": "optimal", "AlmostSolved": "optimal_inaccurate"}.get(name, name)
        return np.asarray(sol.x, dtype=float), status, int(sol.iterations)

    def _solve_one(
        self, c: _Checked, ft: np.ndarray, a: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> tuple[np.ndarray | None, np.ndarray, str, int | None]:
        """Two-phase solve of one instance: (w or None, slacks, status, iterations)."""
        nl, nfix = self.max_slacks, self._n_fixed
        iters = 0
        if self.backend == "daqp":
            z0 = None
            if c.u_warm is not None:
                z0 = self._rc @ clip_range(c.u_warm.reshape(-1), -self.u_max, self.u_max)
            w, status, lam, it = self._daqp(self._eye, ft, a, hi, lo, z0, self.solver_options)
            iters += it or 0
            if status in _OK_STATUS:
                mult = np.bincount(c.slack, weights=np.maximum(-lam[nfix:], 0.0), minlength=nl)
                if not mult.size or mult.max() <= self.rho:
                    return w, np.zeros(nl), status, iters
            if nl == 0:
                return None, np.zeros(0), status, iters
            a_s, lo_s, hi_s = self._soft_system(c, a, lo, hi)
            f_s = np.concatenate([np.full(nl, self.rho), ft])
            # start from zero slacks (their bounds, mostly active at the optimum, start in the
            # working set) and the warm-start inputs: half the active-set iterations of a cold
            # start, same solution (circle100 soft phase: 144 -> 72 iterations)
            zs0 = np.zeros(nl + self.n_u)
            if z0 is not None:
                zs0[nl:] = z0
            z, status, _lam, it = self._daqp(
                self._h_soft, f_s, a_s, hi_s, lo_s, zs0, self.soft_solver_options
            )
            iters += it or 0
            if status not in _OK_STATUS and self.soft_solver_options != self.solver_options:
                # a fixed proximal weight can stall (paper4, noise 0.25, seed 43: 10^4 iterations
                # without progress); DAQP's automatic weight solves the same problem in ~70
                z, status, _lam, it = self._daqp(self._h_soft, f_s, a_s, hi_s, lo_s, zs0, self.solver_options)
                iters += it or 0
        else:
            a_s, lo_s, hi_s = self._soft_system(c, a, lo, hi)
            f_s = np.concatenate([np.full(nl, self.rho), ft])
            z, status, iters = self._clarabel(f_s, a_s, hi_s, lo_s)
        if status not in _OK_STATUS:
            return None, np.zeros(nl), status, iters
        return z[nl:], np.maximum(z[:nl], 0.0), status, iters

    def _run(self, batch: list[QPData]) -> list[QPSolution]:
        t0 = time.perf_counter()
        checked = [self._check(d) for d in batch]  # raises before any solve
        if not checked:
            return []
        asm = self._assemble(checked)
        shared = (time.perf_counter() - t0) / len(checked)
        out = []
        for i, c in enumerate(checked):
            ti = time.perf_counter() - shared
            ft = asm.ft[i]
            w, s, status, iters = None, np.zeros(self.max_slacks), "failed", None
            try:
                w, s, status, iters = self._solve_one(c, ft, *self._system(asm, c, i))
            except Exception as exc:  # never raise from inside the solver
                w, status = None, f"failed: {type(exc).__name__}"
            if w is None or not (all_finite(w) and all_finite(s)):
                status = status if status not in _OK_STATUS else "failed"
                out.append(self._failure(c.x0, status, ti, iters))
                continue
            u = self._ri @ w
            obj = 0.5 * w @ w + ft @ w + float(asm.const[i]) + self.rho * float(s.sum())
            out.append(
                QPSolution(
                    u=u.reshape(self.horizon, self.nu),
                    x=self._rollout(c.x0, u),
                    slack=s,
                    status=status,
                    ok=True,
                    solve_time=time.perf_counter() - ti,
                    iterations=iters,
                    objective=float(obj),
                )
            )
        return out

    def solve(self, data: QPData) -> QPSolution:
        """Solve one instance (see :class:`QPSolution`); ``ValueError`` on malformed data."""
        return self._run([data])[0]

    def solve_batch(self, batch: list[QPData]) -> list[QPSolution]:
        """Solve many agents' instances: one vectorised assembly pass, then one solve each."""
        return self._run(list(batch))


class CvxpyTrackingQP(_TrackingQPBase):
    """Readable reference path: a DPP CVXPY problem built once, re-solved with Clarabel.

    Rows are placed in per-step blocks: ``max_rows_per_step`` slots at each step ``k``, so the
    parameter shapes are fixed (``C = N * max_rows_per_step`` slots). The row constraint is
    ``sum(G_par * (E @ X), axis=1) >= h_par - S_par @ s`` with ``E`` a constant selection of the
    slot's state and ``S_par`` a (C, L) 0/1 Parameter choosing the slot's slack; both products
    are parameter-times-variable, so the problem is DPP (:attr:`problem` ``.is_dpp()``). Unused
    slots get ``G = 0``, ``h = -1``, no slack: strictly inactive.

    Arguments as :class:`DenseTrackingQP`, plus ``max_rows_per_step`` (default
    ``ceil(max_rows / N)``) and ``solver_options`` for Clarabel (via ``problem.solve``). The
    warm start is ignored (Clarabel is an interior-point solver).

    ``slack_layout = (per, sep)`` declares the planners' slack structure: a row at step ``k``
    with slack ``l`` belongs to group ``l // per`` and ``l % per == min(k - 1, sep)`` (the first
    ``sep`` steps of a group have a slack each, later steps share one). Slots are then laid out
    by (group, step), so the slot-to-slack map is a constant sparse matrix instead of the dense
    (C, L) Parameter: the canonicalised problem has ~1% of the nonzeros and Clarabel solves it
    about an order of magnitude faster. Rows that break the declared layout raise ValueError.
    """

    def __init__(
        self,
        dynamics: Any,
        horizon: int = DEFAULT_HORIZON,
        max_rows: int | None = None,
        max_slacks: int = DEFAULT_MAX_SLACKS,
        Q: Any = None,
        R: Any = None,
        v_max: float = DEFAULT_V_MAX,
        u_max: float = DEFAULT_U_MAX,
        rho: float = DEFAULT_RHO,
        velocity_index: tuple[int, ...] = (2, 3),
        max_rows_per_step: int | None = None,
        solver_options: dict[str, Any] | None = None,
        slack_layout: tuple[int, int] | None = None,
    ) -> None:
        require_solver("cvxpy", "the CVXPY reference QP")
        require_solver("clarabel", "the CVXPY reference QP")
        import cvxpy as cp

        super().__init__(dynamics, horizon, max_rows, max_slacks, Q, R, v_max, u_max, rho, velocity_index)
        n, nx, nu, nl = self.horizon, self.nx, self.nu, self.max_slacks
        self.slack_layout: tuple[int, int, int, int] | None = None
        slack_of_slot = None
        if slack_layout is not None:
            per, sep = (_count(v, "slack_layout", 0) for v in slack_layout)
            if per < 1 or sep >= per or nl % per:
                raise ValueError(f"slack_layout (per, sep) needs 0 <= sep < per and max_slacks % per == 0, "
                                 f"got {slack_layout!r} with max_slacks={nl}")  # fmt: skip
            groups = nl // per
            cell = -(-self.max_rows // (groups * n)) if groups else 0
            self.slack_layout = (per, sep, groups, cell)
            self.max_rows_per_step = groups * cell
            nc = groups * n * cell
            slot_step = np.tile(np.repeat(np.arange(1, n + 1), cell), groups)
            slack_of_slot = np.repeat(np.arange(groups), n * cell) * per + np.minimum(slot_step - 1, sep)
        else:
            if max_rows_per_step is None:
                max_rows_per_step = -(-self.max_rows // n)
            self.max_rows_per_step = _count(max_rows_per_step, "max_rows_per_step", 0)
            nc = n * self.max_rows_per_step
            slot_step = np.repeat(np.arange(1, n + 1), self.max_rows_per_step)
        self.n_slots = nc
        self.solver_options = {**CLARABEL_TOLERANCES, **(solver_options or {})}
        self._cp = cp

        x = cp.Variable((n + 1, nx), name="x")
        u = cp.Variable((n, nu), name="u")
        self.x0_par = cp.Parameter(nx, name="x0")
        self.xref_par = cp.Parameter((n, nx), name="xref")
        w, v = np.linalg.eigh(self.Q)
        q_half = v * np.sqrt(np.clip(w, 0.0, None))  # ||e q_half||^2 = e Q e'
        w, v = np.linalg.eigh(self.R)
        r_half = v * np.sqrt(w)
        cost = cp.sum_squares((x[1:] - self.xref_par) @ q_half) + cp.sum_squares(u @ r_half)
        vi = list(self.velocity_index)
        # velocity bounds are Parameters: +-v_max, or a per-instance speed cap (QPData.v_cap)
        self.v_hi_par = cp.Parameter((n, len(vi)), name="v_hi", value=np.full((n, len(vi)), self.v_max))
        self.v_lo_par = cp.Parameter((n, len(vi)), name="v_lo", value=np.full((n, len(vi)), -self.v_max))
        cons = [
            x[0] == self.x0_par,
            x[1:] == x[:-1] @ self.A.T + u @ self.B.T,
            x[1:, vi] <= self.v_hi_par,
            x[1:, vi] >= self.v_lo_par,
            u <= self.u_max,
            u >= -self.u_max,
        ]
        self.x_var, self.u_var = x, u
        self.s_var = None
        if nl:
            s = cp.Variable(nl, name="s")
            self.s_var = s
            cost = cost + self.rho * cp.sum(s)
            cons.append(s >= 0)
        if nc and nl:
            self.G_par = cp.Parameter((nc, nx), name="G")
            self.h_par = cp.Parameter(nc, name="h")
            sel = sp.csr_matrix((np.ones(nc), (np.arange(nc), slot_step)), shape=(nc, n + 1))
            lhs = cp.sum(cp.multiply(self.G_par, sel @ x), axis=1)
            if slack_of_slot is None:
                self.S_par = cp.Parameter((nc, nl), name="S")
                cons.append(lhs >= self.h_par - self.S_par @ s)
            else:
                pick = sp.csr_matrix((np.ones(nc), (np.arange(nc), slack_of_slot)), shape=(nc, nl))
                cons.append(lhs >= self.h_par - pick @ s)
        self.problem = cp.Problem(cp.Minimize(cost), cons)

    def _slots(self, c: _Checked) -> np.ndarray:
        """Slot of each used row in the per-step blocks; ``ValueError`` if a block overflows."""
        m = c.step.shape[0]
        if m == 0:
            return np.zeros(0, dtype=np.int64)
        if self.slack_layout is not None:
            return self._layout_slots(c)
        per = self.max_rows_per_step
        counts = np.bincount(c.step, minlength=self.horizon + 1)
        if counts.max() > per:
            k = int(np.argmax(counts))
            raise ValueError(f"step: {counts[k]} rows at step {k} exceed max_rows_per_step={per}")
        return _place_in_blocks(c.step - 1, counts[1:], per)

    def _layout_slots(self, c: _Checked) -> np.ndarray:
        """Slots under ``slack_layout``: block (group, step), ``cell`` rows each."""
        per, sep, groups, cell = self.slack_layout
        group, own = np.divmod(c.slack, per)
        bad = own != np.minimum(c.step - 1, sep)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"row {i}: slack {c.slack[i]} at step {c.step[i]} breaks slack_layout "
                             f"(per={per}, sep={sep})")  # fmt: skip
        block = group * self.horizon + (c.step - 1)
        counts = np.bincount(block, minlength=groups * self.horizon)
        if counts.max() > cell:
            raise ValueError(f"{counts.max()} rows share one (group, step) block; at most {cell} fit")
        return _place_in_blocks(block, counts, cell)

    def solve(self, data: QPData) -> QPSolution:
        """Solve one instance with Clarabel through CVXPY (no warm start)."""
        cp = self._cp
        t0 = time.perf_counter()
        c = self._check(data)
        slot = self._slots(c)
        self.x0_par.value = c.x0
        self.xref_par.value = c.xref
        self.v_lo_par.value, self.v_hi_par.value = self._velocity_bounds(c)
        if self.n_slots and self.max_slacks:
            g = np.zeros((self.n_slots, self.nx))
            h = np.full(self.n_slots, -1.0)
            g[slot], h[slot] = c.G, c.h
            self.G_par.value, self.h_par.value = g, h
            if self.slack_layout is None:
                sel = np.zeros((self.n_slots, self.max_slacks))
                sel[slot, c.slack] = 1.0
                self.S_par.value = sel
        try:
            with warnings.catch_warnings():  # "may be inaccurate": reported in the status
                warnings.simplefilter("ignore", UserWarning)
                self.problem.solve(solver=cp.CLARABEL, warm_start=False, **self.solver_options)
            raw = self.problem.status
        except Exception as exc:  # never raise from inside the solver
            return self._failure(c.x0, f"failed: {type(exc).__name__}", t0, None)
        status = {cp.OPTIMAL: "optimal", cp.OPTIMAL_INACCURATE: "optimal_inaccurate"}.get(raw, str(raw))
        stats = self.problem.solver_stats
        iters = None if stats is None else stats.num_iters
        u = self.u_var.value
        if status not in _OK_STATUS or u is None or not np.all(np.isfinite(u)):
            return self._failure(c.x0, status if status not in _OK_STATUS else "failed", t0, iters)
        s = np.zeros(self.max_slacks) if self.s_var is None else self.s_var.value
        u = np.array(u, dtype=float)
        return QPSolution(
            u=u,
            x=np.array(self.x_var.value, dtype=float),
            slack=np.maximum(np.asarray(s, dtype=float), 0.0),
            status=status,
            ok=True,
            solve_time=time.perf_counter() - t0,
            iterations=iters,
            objective=float(self.problem.value),
        )
