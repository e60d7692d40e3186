"""Velocity-obstacle geometry: collision cones, chance-constraint margins, side rule.

This is the single home of the VO maths used by the planner, the safety shield and the metrics
(docs/design.md s.3). Everything is pure NumPy, vectorised over arbitrary leading dimensions
``...`` (inputs broadcast against each other), and never returns NaN or emits floating-point
warnings for finite inputs, including the degenerate cases (overlapping discs, coincident
centres, zero relative velocity).

Conventions (host ``i``, neighbour ``j``; positions in m, velocities in m/s):

* ``p_ij = p_j - p_i`` (..., 2), ``r = r_i + r_j`` (...), ``v_ij = v_i - v_j`` (..., 2).
* ``sin a = r / |p_ij|``, ``cos a = sqrt(|p_ij|^2 - r^2) / |p_ij|``; ``R(t)`` rotates
  counter-clockwise by ``t``.
* Tangents ``T1 = R(-a) p_ij``, ``T2 = R(+a) p_ij`` and outward normals ``N1 = R(-pi/2) T1``,
  ``N2 = R(+pi/2) T2``, all returned as unit vectors.
* ``v_ij`` is in the collision cone iff ``N1 . v_ij <= 0`` and ``N2 . v_ij <= 0``.

Degenerate geometry. When the discs overlap or touch (``|p_ij| <= r``) the half-angle is
clamped to ``a = pi/2``: the tangents become ``-/+`` the perpendicular of the direction and both
normals become ``-direction``. This is the continuous limit at ``|p_ij| = r`` and is the only
safe constraint left, "separate along ``-p_ij``". Coincident centres (``|p_ij| < 1e-12``) use
the fixed fallback direction ``(1, 0)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import erfcinv

__all__ = [
    "Cone",
    "choose_side",
    "clip_range",
    "closest_approach",
    "closest_approach_time",
    "collision_cone",
    "in_cone",
    "kappa",
    "planar_norm",
    "ray_hits_disc",
    "side_normal",
    "time_to_collision",
    "truncated_half_plane",
    "velocity_constraint",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

#: Below this centre distance (m) the direction of ``p_ij`` is undefined; use ``(1, 0)``.
COINCIDENT_TOL = 1e-12
_FALLBACK_DIRECTION = np.array([1.0, 0.0])


@dataclass(frozen=True)
class Cone:
    """Collision cone of one or many host/neighbour pairs (shapes broadcast over ``...``).

    Attributes:
        n1, n2: outward unit normals of the two cone edges, (..., 2).
        t1, t2: unit tangent (edge) directions, ``t1`` clockwise and ``t2`` counter-clockwise of
            ``direction``, (..., 2).
        distance: centre distance ``|p_ij|`` (m), (...).
        overlap: ``|p_ij| <= r`` (discs touch or overlap), (...) bool.
        direction: unit ``p_ij``, fallback ``(1, 0)`` when ``|p_ij| < 1e-12``, (..., 2).
    """

    n1: FloatArray
    n2: FloatArray
    t1: FloatArray
    t2: FloatArray
    distance: FloatArray
    overlap: BoolArray
    direction: FloatArray


def _dot(a: FloatArray, b: FloatArray) -> FloatArray:
    """Inner product over the last axis of length 2 (broadcasting).

    Written out: the same rounding as ``np.sum(a * b, axis=-1)`` (two products, one sum) at a
    fraction of the cost of a reduction over a length-2 axis.
    """
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def clip_range(x: ArrayLike, lo: ArrayLike, hi: ArrayLike) -> FloatArray:
    """``np.clip(x, lo, hi)`` without its Python wrapper: the same bits wherever ``lo <= hi``
    (NaN stays NaN; the bound first, so a tie of signed zeros resolves as in ``np.clip``);
    cheaper on the few-element arrays of one agent or one team."""
    return np.minimum(hi, np.maximum(lo, x))


def planar_norm(v: FloatArray) -> FloatArray:
    """Euclidean norm (...) over a last axis of length 2: the same bits as
    ``np.linalg.norm(v, axis=-1)`` (two squares, one sum, a square root) without its reduction."""
    return np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1])


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Planar cross product ``a_x b_y - a_y b_x`` over the last axis (broadcasting)."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _as_vec(x: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != 2:
        raise ValueError(f"{name} must have shape (..., 2), got {arr.shape}")
    return arr


def _as_radius(r: ArrayLike) -> FloatArray:
    arr = np.asarray(r, dtype=float)
    if np.any(arr < 0):
        bad = [float(x) for x in arr[arr < 0].ravel()[:5]]
        raise ValueError(f"combined radius r must be >= 0, got {bad!r}")
    return arr


def _direction(p: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Return ``(|p|, unit p)`` with the fixed fallback direction for ``|p| < 1e-12``."""
    dist = np.hypot(p[..., 0], p[..., 1])
    tiny = dist < COINCIDENT_TOL
    if not tiny.any():
        return dist, p / dist[..., None]
    direction = p / np.where(tiny, 1.0, dist)[..., None]
    direction[tiny] = _FALLBACK_DIRECTION
    return dist, direction


def collision_cone(p_ij: ArrayLike, r: ArrayLike) -> Cone:
    """Collision cone of relative position ``p_ij`` (..., 2) m and combined radius ``r`` (...) m.

    For overlapping or touching discs (``|p_ij| <= r``) the half-angle is clamped to ``pi/2``:
    ``t1 = R(-pi/2) direction``, ``t2 = R(+pi/2) direction`` and ``n1 = n2 = -direction``.
    """
    p = _as_vec(p_ij, "p_ij")
    rr = _as_radius(r)
    dist, d = _direction(p)
    dist, rr = np.broadcast_arrays(dist, rr)
    overlap = dist <= rr
    safe = np.where(overlap, 1.0, dist)  # overlap includes dist == 0 whenever r >= 0
    # sin a = r/|p| in [0, 1); cos a = sqrt((1 - sin a)(1 + sin a)) is scale-free (no overflow
    # or underflow of |p|^2 - r^2) and accurate near contact.
    sin_a = np.where(overlap, 1.0, np.minimum(rr / safe, 1.0))
    cos_a = np.sqrt(np.maximum((1.0 - sin_a) * (1.0 + sin_a), 0.0))
    dx, dy = d[..., 0], d[..., 1]
    shape = (*dist.shape, 2)
    t1, t2 = np.empty(shape), np.empty(shape)
    # R(-a) d and R(+a) d by components, normalised (their norms are 1 up to rounding)
    for t, (tx, ty) in ((t1, (cos_a * dx + sin_a * dy, -sin_a * dx + cos_a * dy)),
                        (t2, (cos_a * dx - sin_a * dy, sin_a * dx + cos_a * dy))):  # fmt: skip
        norm = np.sqrt(tx * tx + ty * ty)
        np.divide(tx, norm, out=t[..., 0])
        np.divide(ty, norm, out=t[..., 1])
    # n1 = R(-pi/2) t1, n2 = R(+pi/2) t2; the overlap rows exactly -direction (they are already,
    # up to rounding)
    d = d if d.shape == shape else np.broadcast_to(d, shape).copy()
    n1, n2 = np.empty(shape), np.empty(shape)
    n1[..., 0], n1[..., 1] = t1[..., 1], -t1[..., 0]
    n2[..., 0], n2[..., 1] = -t2[..., 1], t2[..., 0]
    if overlap.any():
        n1[overlap] = -d[overlap]
        n2[overlap] = -d[overlap]
    return Cone(n1=n1, n2=n2, t1=t1, t2=t2, distance=dist.copy(), overlap=overlap, direction=d)


def in_cone(v_ij: ArrayLike, p_ij: ArrayLike, r: ArrayLike) -> BoolArray:
    """Whether relative velocity ``v_ij`` (..., 2) m/s is in the collision cone, (...) bool.

    Non-overlapping discs: ``N1 . v_ij <= 0 and N2 . v_ij <= 0`` (closed cone), i.e. the ray
    ``{lambda v_ij, lambda >= 0}`` meets the closed disc of radius ``r`` at ``p_ij``. The
    half-plane test alone would report ``v_ij = 0`` (the apex) as inside; here exactly zero
    relative velocity is *outside* ("no collision course": the gap never closes).

    Overlapping or touching discs (``|p_ij| <= r``): "in cone" means not strictly separating,
    ``-direction . v_ij <= 0``; this includes ``v_ij = 0`` (the discs stay in contact), which
    agrees with :func:`ray_hits_disc`.
    """
    v = _as_vec(v_ij, "v_ij")
    cone = collision_cone(p_ij, r)
    inside = (_dot(cone.n1, v) <= 0.0) & (_dot(cone.n2, v) <= 0.0)
    zero = np.all(v == 0.0, axis=-1)
    return inside & ~(zero & ~cone.overlap)


def ray_hits_disc(v_ij: ArrayLike, p_ij: ArrayLike, r: ArrayLike) -> BoolArray:
    """Independent ray/disc test: does ``{lambda v_ij, lambda >= 0}`` meet the closed disc?

    Solves ``|lambda v - p|^2 = r^2``, i.e. ``|v|^2 lambda^2 - 2 (p.v) lambda + |p|^2 - r^2 = 0``,
    and checks for a real root with ``lambda >= 0``. Shapes as :func:`in_cone`, (...) bool.
    Zero ``v_ij`` gives False unless the discs already overlap/touch (then True, ``lambda = 0``).
    """
    return time_to_collision(v_ij, p_ij, r) < np.inf


def time_to_collision(v_ij: ArrayLike, p_ij: ArrayLike, r: ArrayLike) -> FloatArray:
    """First ``lambda >= 0`` at which ``lambda v_ij`` enters the closed disc (:func:`ray_hits_disc`).

    With ``p_ij = p_j - p_i`` (m), ``v_ij = v_i - v_j`` (m/s) and ``r = r_i + r_j`` (m) it is the
    time (s) until the two discs touch if both keep their velocities: 0 if they already overlap
    or touch, ``inf`` if they never meet. Shapes as :func:`in_cone`, (...) float.
    """
    v = _as_vec(v_ij, "v_ij")
    p = _as_vec(p_ij, "p_ij")
    rr = _as_radius(r)
    a = _dot(v, v)
    b = _dot(p, v)  # half of -linear coefficient
    c = _dot(p, p) - rr**2
    overlap = c <= 0.0
    disc = b * b - a * c
    # For c > 0 both roots share the sign of b (their product c / a > 0), so b > 0 is needed.
    hit = (a > 0.0) & (disc >= 0.0) & (b > 0.0) & ~overlap
    # the smaller root, written as c / (b + sqrt(disc)) to keep its digits when disc ~ b^2
    root = c / np.where(hit, b + np.sqrt(np.maximum(disc, 0.0)), 1.0)
    return np.where(overlap, 0.0, np.where(hit, root, np.inf))


def closest_approach_time(p_ij: ArrayLike, v_ij: ArrayLike, horizon: ArrayLike = np.inf) -> FloatArray:
    """The ``t`` in ``[0, horizon]`` (s) that minimises ``|p_ij - t v_ij|``, (...) s.

    ``p_ij`` (..., 2) m, ``v_ij`` (..., 2) m/s; zero relative velocity gives 0. With ``v_ij`` a
    segment's direction and ``horizon = 1`` it is where a point projects onto the segment.
    """
    p = _as_vec(p_ij, "p_ij")
    v = _as_vec(v_ij, "v_ij")
    h = np.asarray(horizon, dtype=float)
    if not np.all(h >= 0.0):  # also NaN
        raise ValueError(f"horizon must be >= 0 s, got {horizon!r}")
    vv = _dot(v, v)
    return np.clip(_dot(p, v) / np.where(vv > 0.0, vv, 1.0), 0.0, h)


def closest_approach(p_ij: ArrayLike, v_ij: ArrayLike, horizon: ArrayLike = np.inf) -> FloatArray:
    """Smallest centre distance ``min |p_ij - t v_ij|`` over ``0 <= t <= horizon`` (s), (...) m.

    Both entities keep their velocities; ``p_ij`` (..., 2) m, ``v_ij`` (..., 2) m/s. Zero
    relative velocity, or one that moves them apart, gives ``|p_ij|``.
    """
    p = _as_vec(p_ij, "p_ij")
    v = _as_vec(v_ij, "v_ij")
    t = closest_approach_time(p, v, horizon)
    gap = p - t[..., None] * v
    return np.hypot(gap[..., 0], gap[..., 1])


def kappa(normals: ArrayLike, cov: ArrayLike, delta: ArrayLike) -> FloatArray:
    """Chance-constraint margin ``kappa = sqrt(2 n'Sn) erfinv(1 - 2 delta)``, shape (...).

    For ``v ~ N(m, S)``, ``Pr(n . v <= 0) <= delta  <=>  n . m >= kappa`` (paper Lemma 1);
    equivalently ``kappa = Phi^-1(1 - delta) sqrt(n'Sn)`` in m/s.

    Correction 1 (docs/design.md): the authors' code uses ``erf`` here; the correct inverse is
    ``erfinv``. It is evaluated as ``erfcinv(2 delta)``, which equals ``erfinv(1 - 2 delta)``
    exactly but does not round to ``inf`` for tiny ``delta`` (``1 - 2e-18 == 1.0``).

    Args:
        normals: unit normals ``n`` (..., 2).
        cov: covariance ``S`` of the relative velocity (..., 2, 2), (m/s)^2, broadcastable.
        delta: risk level(s) in the open interval (0, 1), scalar or broadcastable to (...).
            ``delta > 0.5`` gives a negative (relaxing) margin.

    Raises:
        ValueError: if any ``delta`` is not in (0, 1) (the message names the bad value).
    """
    n = _as_vec(normals, "normals")
    s = np.asarray(cov, dtype=float)
    if s.ndim < 2 or s.shape[-2:] != (2, 2):
        raise ValueError(f"cov must have shape (..., 2, 2), got {s.shape}")
    d = np.asarray(delta, dtype=float)
    bad = ~((d > 0.0) & (d < 1.0))  # also catches NaN
    if np.any(bad):
        got = float(d) if d.ndim == 0 else [float(x) for x in d[bad].ravel()[:5]]
        raise ValueError(f"delta must lie in the open interval (0, 1), got {got!r}")
    # n'Sn written out over the four entries (in the order of a sum over the flattened 2x2 block;
    # several times faster than the generic reduction over two small axes)
    nx, ny = n[..., 0], n[..., 1]
    q = nx * s[..., 0, 0] * nx + nx * s[..., 0, 1] * ny
    q += ny * s[..., 1, 0] * nx
    q += ny * s[..., 1, 1] * ny
    q = np.maximum(q, 0.0)  # rounding can make n'Sn slightly negative
    return np.sqrt(2.0 * q) * erfcinv(2.0 * d)


def choose_side(
    v_ij: ArrayLike, p_ij: ArrayLike, r: ArrayLike, eps: float = 1e-9, head_on_band: float = 0.0
) -> IntArray:
    """One-sided mode's side rule (ORCA's sign rule), int array (...) in {1, 2}.

    With ``s = p_x v_y - p_y v_x``: ``s > eps |p||v|`` means ``v_ij`` is rotated counter-clockwise
    from ``p_ij`` (toward ``T2``) -> side 2; ``s < -eps |p||v|`` -> side 1. Otherwise (head-on,
    moving straight apart, or zero relative velocity) the fixed tie-break "pass on the right"
    returns 1: the relative velocity turns clockwise and the host keeps the neighbour on its left.

    For non-overlapping discs the chosen normal maximises the margin: ``N_side . v_ij =
    max(N1 . v_ij, N2 . v_ij)`` (``N2.v - N1.v = 2 |v| cos a sin(theta)``), so a ``v_ij`` outside
    the cone is already strictly feasible for its side. The rule is consistent between the two
    agents of a pair: ``s`` is invariant under ``(p, v) -> (-p, -v)`` and ``N_k(-p) = -N_k(p)``,
    so the neighbour picks the same index and imposes the *same* half-plane on ``v_ij``; in a
    symmetric head-on encounter both pass on their right. ``eps`` is a relative tolerance.

    ``head_on_band`` (a fraction of ``r``, default 0) widens the tie: an approaching pair
    (``p . v > 0``) whose straight-line miss distance ``|s| / |v|`` is below ``head_on_band * r``
    counts as head-on and passes on the right. Under noise the sign of ``s`` in a near head-on
    encounter is a coin toss *per agent* (each uses its own estimate of the other), and two
    agents that pick different sides push their relative velocity toward opposite legs and
    swerve the same way; a band of ``1`` (the whole cone: every collision course passes on the
    right, the rule of the road) moves the decision boundary to the legs, where a disagreement
    costs least. The band keeps the pair consistency (``|s| / |v|`` and ``p . v`` are invariant
    too) but not the margin maximisation inside the band.
    """
    v = _as_vec(v_ij, "v_ij")
    p = _as_vec(p_ij, "p_ij")
    rr = _as_radius(r)
    if not np.isfinite(head_on_band) or head_on_band < 0:
        raise ValueError(f"head_on_band must be a finite number >= 0, got {head_on_band!r}")
    s = _cross(p, v)
    speed = np.hypot(v[..., 0], v[..., 1])
    tol = eps * np.hypot(p[..., 0], p[..., 1]) * speed
    side = np.where(s > tol, 2, 1)
    if head_on_band > 0:
        head_on = (_dot(p, v) > 0) & (np.abs(s) < head_on_band * rr * speed)
        side = np.where(head_on, 1, side)
    shape = np.broadcast_shapes(s.shape, np.shape(r))
    return np.broadcast_to(side.astype(np.int64), shape).copy()


def side_normal(cone: Cone, side: ArrayLike) -> FloatArray:
    """Normal of the chosen side: ``cone.n1`` where ``side == 1`` else ``cone.n2``, (..., 2)."""
    sd = np.asarray(side)
    if not np.all((sd == 1) | (sd == 2)):
        raise ValueError(f"side must be 1 or 2, got {np.unique(sd)}")
    return np.where((sd == 1)[..., None], cone.n1, cone.n2)


def velocity_constraint(
    p_ij: ArrayLike,
    v_j: ArrayLike,
    r: ArrayLike,
    cov: ArrayLike,
    delta: ArrayLike,
    mode: Literal["one-sided", "paper"] = "one-sided",
    v_i_prev: ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Linear chance constraints on the host velocity: ``normals . v_i >= rhs`` for every row.

    Each row is ``N . v_i >= N . v_j + kappa(N, cov, delta)``, i.e. ``N . v_ij >= kappa``, which
    makes ``Pr(N . v_ij <= 0) <= delta`` for Gaussian ``v_ij`` with covariance ``cov``.

    Modes:
        ``"paper"`` (S = 2): both rows, N1 and N2 -- the paper's literal Problem 2. Requiring
        both is the intersection of the half-planes, which forces ``v_ij`` into the inverted
        cone (agents must move apart) and is infeasible for agents closing in on each other
        unless softened (correction 2, docs/design.md).
        ``"one-sided"`` (S = 1): the single row of the side picked by :func:`choose_side` on
        ``v_ij = v_i_prev - v_j`` (the previous plan's relative velocity). Because the cone is
        ``{N1.v <= 0} & {N2.v <= 0}``, the event ``{v_ij in cone}`` is contained in
        ``{N_side . v_ij <= 0}``, hence ``Pr(v_ij in cone) <= Pr(N_side . v_ij <= 0) <= delta``
        with no product-of-deltas assumption.

    For overlapping/touching discs every row is the separation row ``N = -direction``.

    Args:
        p_ij: relative position (..., 2) m. v_j: neighbour velocity (..., 2) m/s.
        r: combined radius (...) m. cov: covariance of ``v_ij`` (..., 2, 2) (m/s)^2 (the caller
            picks relative covariance, correction 3, or the paper's host-only one).
        delta: risk level(s) in (0, 1), scalar or (...). v_i_prev: host velocity of the previous
            plan (..., 2) m/s; required for ``"one-sided"``.

    Returns:
        ``(normals (..., S, 2), rhs (..., S))``.
    """
    cone = collision_cone(p_ij, r)
    vj = _as_vec(v_j, "v_j")
    if mode == "paper":
        normals = np.stack([cone.n1, cone.n2], axis=-2)
    elif mode == "one-sided":
        if v_i_prev is None:
            raise ValueError('mode="one-sided" requires v_i_prev (previous-plan host velocity)')
        v_rel = _as_vec(v_i_prev, "v_i_prev") - vj
        side = choose_side(v_rel, p_ij, r)
        normals = side_normal(cone, side)[..., None, :]
    else:
        raise ValueError(f'mode must be "one-sided" or "paper", got {mode!r}')
    s = np.asarray(cov, dtype=float)[..., None, :, :]
    d = np.asarray(delta, dtype=float)
    d = d[..., None] if d.ndim else d
    k = kappa(normals, s, d)
    rhs = _dot(normals, vj[..., None, :]) + k
    normals, rhs = np.broadcast_arrays(normals, rhs[..., None])
    return normals.copy(), rhs[..., 0].copy()


def truncated_half_plane(
    p_ij: ArrayLike,
    r: ArrayLike,
    v_ij: ArrayLike,
    side: ArrayLike,
    tau: ArrayLike = np.inf,
    cone: Cone | None = None,
) -> tuple[FloatArray, FloatArray]:
    """One-sided half-plane ``normal . v_ij >= offset`` excluding the VO truncated at ``tau``.

    The truncated velocity obstacle ``{v : |v t - p_ij| <= r for some 0 < t <= tau}`` (relative
    velocities that collide within ``tau`` seconds) is the cone of :func:`collision_cone` with its
    apex region cut off by the disc of radius ``r / tau`` centred at ``p_ij / tau``; it is convex.
    The half-plane is tangent to it at the boundary part nearest to ``v_ij`` (ORCA's
    construction): the cut-off disc when ``v_ij`` projects onto it (normal ``(v_ij - p/tau)``
    normalised, offset ``normal . p / tau + r / tau``), otherwise the leg of the fixed ``side``
    (normal ``N_side``, offset 0, exactly the paper's one-sided row). With ``tau = inf`` it is
    always the leg: the paper's untruncated cone. Since the truncated VO lies in
    ``{normal . v <= offset}``, ``Pr(normal . v_ij <= offset) <= delta`` bounds the probability
    of a collision course within ``tau``. Overlapping discs get the separation row
    ``-direction . v_ij >= 0``.

    Args:
        p_ij: (..., 2) relative position p_j - p_i, m. r: (...) combined radius, m.
        v_ij: (..., 2) the relative velocity the choice is made for (previous plan), m/s.
        side: (...) int in {1, 2}, the leg kept over the horizon (:func:`choose_side`).
        tau: time horizon, s (> 0; ``inf`` for the untruncated cone); a scalar, or an array
            that broadcasts to the shape of ``r`` (one horizon per pair).
        cone: ``collision_cone(p_ij, r)`` if the caller has it already (it is not recomputed;
            its shape must be the broadcast shape of ``p_ij`` and ``r``).

    Returns:
        ``(normal (..., 2) unit, offset (...) m/s)``.
    """
    tau_arr = np.asarray(tau, dtype=float)
    if not np.all(tau_arr > 0):
        raise ValueError(f"tau must be > 0 (inf for the untruncated cone), got {tau!r}")
    if cone is None:
        cone = collision_cone(p_ij, r)
    elif cone.distance.shape != np.broadcast_shapes(np.shape(p_ij)[:-1], np.shape(r)):
        raise ValueError(f"cone has shape {cone.distance.shape}, expected that of p_ij and r")
    leg = side_normal(cone, side)
    offset = np.zeros(cone.distance.shape)
    finite = np.isfinite(tau_arr)
    if not finite.any():
        return leg, offset
    p = _as_vec(p_ij, "p_ij")
    rr = np.broadcast_to(_as_radius(r), cone.distance.shape)
    v = _as_vec(v_ij, "v_ij")
    if tau_arr.ndim == 0:
        tau = float(tau_arr)  # the common case: one horizon, plain float arithmetic
    else:
        tau = np.broadcast_to(np.where(finite, tau_arr, 1.0), cone.distance.shape)
    tau_v = tau if tau_arr.ndim == 0 else tau[..., None]
    w = v - p / tau_v
    wp = _dot(w, p)
    w2 = _dot(w, w)
    on_cap = (wp < 0) & (wp * wp > rr * rr * w2) & ~cone.overlap & finite
    wn = np.sqrt(w2)
    safe = wn > COINCIDENT_TOL
    cap_normal = w / np.where(safe, wn, 1.0)[..., None]
    bad = on_cap & ~safe  # relative velocity at the disc's centre: separate along -direction
    if bad.any():
        cap_normal = np.array(np.broadcast_to(cap_normal, cone.direction.shape))
        cap_normal[bad] = -cone.direction[bad]
    normal = np.where(on_cap[..., None], cap_normal, leg)
    offset = np.where(on_cap, _dot(cap_normal, p) / tau + rr / tau, 0.0)
    return normal, offset
