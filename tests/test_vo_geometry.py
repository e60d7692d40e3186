"""Tests for baselines.vo.geometry: hand-worked cones, properties, degenerate cases, chance constraint."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.special import erf
from scipy.stats import norm

from baselines.vo.geometry import (
    Cone,
    choose_side,
    clip_range,
    closest_approach,
    collision_cone,
    in_cone,
    kappa,
    planar_norm,
    ray_hits_disc,
    side_normal,
    time_to_collision,
    truncated_half_plane,
    velocity_constraint,
)

# Any floating-point warning (divide by zero, invalid value) is a failure.
pytestmark = pytest.mark.filterwarnings("error")

PROPS = settings(max_examples=200, deadline=None)

coord = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
vec = st.tuples(coord, coord).map(np.array)
radius = st.floats(0.01, 5.0)
delta_st = st.floats(1e-6, 0.5 - 1e-6)


@st.composite
def cov_st(draw: st.DrawFn) -> np.ndarray:
    """Random symmetric PSD 2x2 covariance L L^T."""
    a, b, c = draw(st.floats(0, 2)), draw(st.floats(-2, 2)), draw(st.floats(0, 2))
    low = np.array([[a, 0.0], [b, c]])
    return low @ low.T


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _deg(x: float) -> float:
    return math.radians(x)


# ---------------------------------------------------------------- hand-worked case
# p_ij = (2, 0), r = 1 -> sin a = 1/2, a = 30 deg.
# T1 = R(-30) (1,0) = (cos 30, -sin 30) = (0.8660, -0.5);  T2 = (0.8660, 0.5).
# N1 = R(-90) T1 = (T1y, -T1x) = (-0.5, -0.8660);  N2 = R(+90) T2 = (-T2y, T2x) = (-0.5, 0.8660).
C30, S30 = math.sqrt(3) / 2, 0.5


def test_hand_worked_cone() -> None:
    cone = collision_cone([2.0, 0.0], 1.0)
    assert isinstance(cone, Cone)
    np.testing.assert_allclose(cone.t1, [math.cos(_deg(-30)), math.sin(_deg(-30))], atol=1e-15)
    np.testing.assert_allclose(cone.t2, [math.cos(_deg(30)), math.sin(_deg(30))], atol=1e-15)
    np.testing.assert_allclose(cone.t1, [C30, -S30], atol=1e-15)
    np.testing.assert_allclose(cone.t2, [C30, S30], atol=1e-15)
    np.testing.assert_allclose(cone.n1, [-S30, -C30], atol=1e-15)
    np.testing.assert_allclose(cone.n2, [-S30, C30], atol=1e-15)
    assert cone.distance == pytest.approx(2.0)
    assert not cone.overlap
    np.testing.assert_allclose(cone.direction, [1.0, 0.0])


@pytest.mark.parametrize(
    ("v", "expected"),
    [
        ((1.0, 0.0), True),
        ((0.0, 1.0), False),
        ((-1.0, 0.0), False),
        ((1.0, 0.5), True),  # atan(0.5) = 26.6 deg < 30 deg
        ((1.0, -0.5), True),
        ((1.0, 0.7), False),  # atan(0.7) = 35.0 deg > 30 deg
        ((1.0, -0.7), False),
        ((0.0, 0.0), False),  # zero relative velocity: no collision course
    ],
)
def test_hand_worked_in_cone(v: tuple[float, float], expected: bool) -> None:
    assert bool(in_cone(v, [2.0, 0.0], 1.0)) is expected
    assert bool(ray_hits_disc(v, [2.0, 0.0], 1.0)) is expected


def test_zero_velocity_half_plane_test_alone_says_inside() -> None:
    """Documented override: the half-plane test puts the apex v=0 inside; in_cone does not."""
    cone = collision_cone([2.0, 0.0], 1.0)
    v = np.zeros(2)
    assert cone.n1 @ v <= 0 and cone.n2 @ v <= 0
    assert not in_cone(v, [2.0, 0.0], 1.0)


def test_rotated_hand_case() -> None:
    """Same cone rotated by 90 deg: p = (0, 2); everything rotates with it."""
    cone = collision_cone([0.0, 2.0], 1.0)
    np.testing.assert_allclose(cone.t1, [S30, C30], atol=1e-15)  # angle 60 deg
    np.testing.assert_allclose(cone.t2, [-S30, C30], atol=1e-15)  # angle 120 deg
    np.testing.assert_allclose(cone.n1, [C30, -S30], atol=1e-15)
    np.testing.assert_allclose(cone.n2, [-C30, -S30], atol=1e-15)


# ---------------------------------------------------------------- degenerate cases
def test_coincident_centres() -> None:
    cone = collision_cone([0.0, 0.0], 1.0)
    assert cone.overlap and cone.distance == 0.0
    np.testing.assert_array_equal(cone.direction, [1.0, 0.0])
    np.testing.assert_array_equal(cone.n1, [-1.0, 0.0])
    np.testing.assert_array_equal(cone.n2, [-1.0, 0.0])
    np.testing.assert_allclose(cone.t1, [0.0, -1.0], atol=1e-15)
    np.testing.assert_allclose(cone.t2, [0.0, 1.0], atol=1e-15)
    assert in_cone([0.0, 0.0], [0.0, 0.0], 1.0)  # in contact, not separating


def test_coincident_centres_membership() -> None:
    p = np.zeros(2)
    assert in_cone([1.0, 0.0], p, 1.0)  # -d . v = -1 <= 0: not separating
    assert not in_cone([-1.0, 0.0], p, 1.0)  # separating along -d
    assert in_cone([0.0, 1.0], p, 1.0)  # -d . v = 0: not strictly separating
    assert ray_hits_disc([-1.0, 0.0], p, 1.0)  # ray starts inside the disc


def test_overlap_and_touching() -> None:
    for p, r in [([0.5, 0.0], 1.0), ([2.0, 0.0], 2.0), ([0.0, -0.3], 0.3)]:
        cone = collision_cone(p, r)
        d = np.asarray(p) / np.linalg.norm(p)
        assert cone.overlap
        np.testing.assert_array_equal(cone.n1, -d)
        np.testing.assert_array_equal(cone.n2, -d)
        np.testing.assert_allclose(cone.t1, [d[1], -d[0]], atol=1e-15)  # R(-90) d
        np.testing.assert_allclose(cone.t2, [-d[1], d[0]], atol=1e-15)  # R(+90) d
        assert in_cone(np.zeros(2), p, r)  # in contact and not separating
        assert ray_hits_disc(np.zeros(2), p, r)
        assert in_cone(d, p, r)
        assert not in_cone(-d, p, r)
        assert in_cone(cone.t1, p, r)  # tangential: not strictly separating


def test_touching_is_continuous_limit() -> None:
    """Just outside contact the normals approach -direction (a -> 90 deg)."""
    near = collision_cone([1.0 + 1e-10, 0.0], 1.0)
    touch = collision_cone([1.0, 0.0], 1.0)
    assert not near.overlap and touch.overlap
    np.testing.assert_allclose(near.n1, touch.n1, atol=1e-4)
    np.testing.assert_allclose(near.n2, touch.n2, atol=1e-4)


def test_tiny_but_nonzero_separation_with_zero_radius() -> None:
    cone = collision_cone([1e-13, 0.0], 0.0)
    for f in (cone.n1, cone.n2, cone.t1, cone.t2, cone.direction):
        assert np.all(np.isfinite(f))
    assert not cone.overlap


def test_zero_velocity_non_overlap() -> None:
    assert not in_cone([0.0, 0.0], [3.0, 4.0], 1.0)
    assert not ray_hits_disc([0.0, 0.0], [3.0, 4.0], 1.0)
    assert choose_side([0.0, 0.0], [3.0, 4.0], 1.0) == 1


def test_negative_radius_rejected() -> None:
    with pytest.raises(ValueError, match="r must be"):
        collision_cone([1.0, 0.0], -0.1)


# ---------------------------------------------------------------- vectorisation
def test_vectorised_matches_elementwise() -> None:
    rng = np.random.default_rng(0)
    p = rng.normal(size=(4, 5, 2)) * 3
    p[0, 0] = 0.0  # coincident
    p[0, 1] = [0.2, 0.1]  # overlap
    v = rng.normal(size=(4, 5, 2))
    v[1, 1] = 0.0
    r = rng.uniform(0.3, 1.5, size=(4, 5))
    cone = collision_cone(p, r)
    inside, hits, side = in_cone(v, p, r), ray_hits_disc(v, p, r), choose_side(v, p, r)
    assert cone.n1.shape == (4, 5, 2) and cone.overlap.shape == (4, 5)
    assert side.dtype.kind == "i"
    for idx in np.ndindex(4, 5):
        c = collision_cone(p[idx], r[idx])
        np.testing.assert_allclose(cone.n1[idx], c.n1)
        np.testing.assert_allclose(cone.n2[idx], c.n2)
        np.testing.assert_allclose(cone.t1[idx], c.t1)
        np.testing.assert_allclose(cone.t2[idx], c.t2)
        assert inside[idx] == in_cone(v[idx], p[idx], r[idx])
        assert hits[idx] == ray_hits_disc(v[idx], p[idx], r[idx])
        assert side[idx] == choose_side(v[idx], p[idx], r[idx])


def test_broadcasting_scalar_radius_and_shared_velocity() -> None:
    p = np.array([[2.0, 0.0], [0.0, 2.0], [-2.0, 0.0]])
    res = in_cone([1.0, 0.0], p, 1.0)
    np.testing.assert_array_equal(res, [True, False, False])
    # radius broadcasting to a larger shape than p's leading dims
    cone = collision_cone([2.0, 0.0], np.array([0.5, 1.0, 3.0]))
    assert cone.n1.shape == (3, 2) and cone.direction.shape == (3, 2)
    np.testing.assert_array_equal(cone.overlap, [False, False, True])


# ---------------------------------------------------------------- properties
@PROPS
@given(p=vec, r=radius)
def test_normals_unit_outward_orthogonal(p: np.ndarray, r: float) -> None:
    assume(np.linalg.norm(p) > r + 1e-6)
    c = collision_cone(p, r)
    for u in (c.n1, c.n2, c.t1, c.t2, c.direction):
        assert np.linalg.norm(u) == pytest.approx(1.0, abs=1e-12)
    assert c.n1 @ p < 0 and c.n2 @ p < 0  # centre on the inner side
    assert abs(c.n1 @ c.t1) < 1e-12 and abs(c.n2 @ c.t2) < 1e-12
    # tangents really are tangent: the disc centre is at distance r from the tangent line
    assert abs(c.n1 @ p) == pytest.approx(r, rel=1e-9, abs=1e-9)
    assert abs(c.n2 @ p) == pytest.approx(r, rel=1e-9, abs=1e-9)
    # T1 is clockwise of p, T2 counter-clockwise
    assert _cross(p, c.t1) <= 1e-12 and _cross(p, c.t2) >= -1e-12


@PROPS
@given(v=vec, p=vec, r=radius)
def test_in_cone_agrees_with_ray_disc(v: np.ndarray, p: np.ndarray, r: float) -> None:
    c = collision_cone(p, r)
    nv = np.linalg.norm(v)
    assume(np.linalg.norm(p) > r + 1e-3 and nv > 1e-3)
    assume(abs(c.n1 @ v) > 1e-6 * nv and abs(c.n2 @ v) > 1e-6 * nv)
    assert bool(in_cone(v, p, r)) == bool(ray_hits_disc(v, p, r))


@PROPS
@given(v=vec, p=vec, r=radius)
def test_in_cone_means_future_collision(v: np.ndarray, p: np.ndarray, r: float) -> None:
    """Brute force: sample the ray densely; min distance to p must be <= r iff in cone."""
    nv = np.linalg.norm(v)
    dist = np.linalg.norm(p)
    assume(dist > r + 1e-3 and nv > 1e-3)
    lam = np.linspace(0.0, 2.0 * (dist + r) / nv, 4001)
    gap = np.min(np.linalg.norm(lam[:, None] * v - p, axis=1)) - r
    assume(abs(gap) > 1e-2)
    assert bool(in_cone(v, p, r)) == (gap < 0)


@PROPS
@given(v=vec, p=vec, r=radius, eps=st.sampled_from([1e-9, 0.0]))
def test_choose_side_maximises_margin(v: np.ndarray, p: np.ndarray, r: float, eps: float) -> None:
    assume(np.linalg.norm(p) > r + 1e-6)
    c = collision_cone(p, r)
    side = choose_side(v, p, r, eps=eps)
    n = side_normal(c, side)
    other = c.n2 if side == 1 else c.n1
    assert n @ v >= other @ v - 1e-9 * (1 + np.linalg.norm(v))
    if np.linalg.norm(v) > 1e-6 and not in_cone(v, p, r):
        assume(min(abs(c.n1 @ v), abs(c.n2 @ v)) > 1e-9 * np.linalg.norm(v))
        assert n @ v > 0  # outside the cone -> already strictly feasible for its side


@PROPS
@given(v=vec, p=vec, r=radius)
def test_choose_side_pair_consistency(v: np.ndarray, p: np.ndarray, r: float) -> None:
    """Neighbour sees (-p, -v): it picks the same index, hence the same half-plane on v_ij."""
    assume(np.linalg.norm(p) > 1e-6)
    s_i = choose_side(v, p, r)
    s_j = choose_side(-v, -p, r)
    assert s_i == s_j
    n_i = side_normal(collision_cone(p, r), s_i)
    n_j = side_normal(collision_cone(-p, r), s_j)
    # host's constraint n_i . v_ij >= k  vs neighbour's n_j . v_ji >= k with v_ji = -v_ij
    np.testing.assert_allclose(n_j, -n_i, atol=1e-12)


@PROPS
@given(v=vec, p=vec, r=radius, band=st.floats(0.0, 2.0))
def test_head_on_band_keeps_pair_consistency(v: np.ndarray, p: np.ndarray, r: float, band: float) -> None:
    """With the head-on band too, the neighbour (-p, -v) picks the same index."""
    assume(np.linalg.norm(p) > 1e-6)
    assert choose_side(v, p, r, head_on_band=band) == choose_side(-v, -p, r, head_on_band=band)


def test_head_on_band_hand_cases() -> None:
    p, r = [2.0, 0.0], 0.5
    # miss distance |p x v| / |v| of v = (1, 0.1): 2 * 0.1 / 1.005 = 0.199 m
    assert choose_side([1.0, 0.1], p, r) == 2  # sign rule: CCW of p
    assert choose_side([1.0, 0.1], p, r, head_on_band=1.0) == 1  # 0.199 < 1.0 * 0.5: pass right
    assert choose_side([1.0, 0.1], p, r, head_on_band=0.3) == 2  # 0.199 > 0.3 * 0.5: sign rule
    assert choose_side([1.0, 1.0], p, r, head_on_band=1.0) == 2  # miss 1.41 m: not a collision course
    assert choose_side([-1.0, 0.1], p, r, head_on_band=1.0) == 2  # moving apart: the sign rule
    assert choose_side([-1.0, -0.1], p, r, head_on_band=1.0) == 1
    with pytest.raises(ValueError, match="head_on_band"):
        choose_side([1.0, 0.0], p, r, head_on_band=-1.0)


@pytest.mark.parametrize("angle", [0.0, 0.7, 2.0, -1.3])
def test_head_on_both_pass_on_their_right(angle: float) -> None:
    """Mirrored head-on: i at origin heading toward j, j heading toward i, speeds equal."""
    u = np.array([math.cos(angle), math.sin(angle)])
    right_of_u = np.array([u[1], -u[0]])  # R(-90) u
    p_i, p_j = np.zeros(2), 5.0 * u
    v_i, v_j = u, -u
    side_i = choose_side(v_i - v_j, p_j - p_i, 1.0)
    side_j = choose_side(v_j - v_i, p_i - p_j, 1.0)
    assert side_i == 1 and side_j == 1
    n_i = side_normal(collision_cone(p_j - p_i, 1.0), side_i)
    n_j = side_normal(collision_cone(p_i - p_j, 1.0), side_j)
    # For v_i: n_i . v_i >= ... pushes i toward its right; likewise j toward its own right.
    assert n_i @ right_of_u > 0
    assert n_j @ (-right_of_u) > 0  # j heads along -u, so its right is -right_of_u


def test_choose_side_hand_cases() -> None:
    p = [2.0, 0.0]
    assert choose_side([1.0, 0.1], p, 1.0) == 2  # CCW of p -> toward T2
    assert choose_side([1.0, -0.1], p, 1.0) == 1
    assert choose_side([1.0, 0.0], p, 1.0) == 1  # head-on tie-break
    assert choose_side([-1.0, 0.0], p, 1.0) == 1
    assert choose_side([1.0, 1e-12], p, 1.0) == 1  # within relative eps
    np.testing.assert_array_equal(choose_side([[0, 1], [0, -1]], p, 1.0), [2, 1])


def test_side_normal_rejects_bad_side() -> None:
    with pytest.raises(ValueError, match="side"):
        side_normal(collision_cone([2.0, 0.0], 1.0), 3)


@PROPS
@given(
    v=vec,
    p=st.one_of(vec, st.just(np.zeros(2)), st.tuples(coord, coord).map(lambda t: np.array(t) * 1e-13)),
    r=st.one_of(radius, st.just(0.0), st.floats(0.0, 1e-12)),
    zero_v=st.booleans(),
)
def test_never_nan(v: np.ndarray, p: np.ndarray, r: float, zero_v: bool) -> None:
    if zero_v:
        v = np.zeros(2)
    c = collision_cone(p, r)
    for f in (c.n1, c.n2, c.t1, c.t2, c.direction, c.distance):
        assert np.all(np.isfinite(f))
    for u in (c.n1, c.n2, c.t1, c.t2, c.direction):
        assert np.linalg.norm(u) == pytest.approx(1.0, abs=1e-12)
    in_cone(v, p, r)
    ray_hits_disc(v, p, r)
    assert choose_side(v, p, r) in (1, 2)
    for mode in ("paper", "one-sided"):
        normals, rhs = velocity_constraint(p, v, r, 0.01 * np.eye(2), 0.05, mode, v_i_prev=v)
        assert np.all(np.isfinite(normals)) and np.all(np.isfinite(rhs))


# ---------------------------------------------------------------- kappa
@PROPS
@given(ang=st.floats(-math.pi, math.pi), cov=cov_st(), d=delta_st)
def test_kappa_matches_normal_quantile(ang: float, cov: np.ndarray, d: float) -> None:
    n = np.array([math.cos(ang), math.sin(ang)])
    expected = norm.ppf(1 - d) * math.sqrt(max(n @ cov @ n, 0.0))
    assert kappa(n, cov, d) == pytest.approx(expected, rel=1e-7, abs=1e-12)


@PROPS
@given(
    ang=st.floats(-math.pi, math.pi),
    cov=cov_st(),
    d1=delta_st,
    d2=delta_st,
    extra=cov_st(),
)
def test_kappa_monotone(ang: float, cov: np.ndarray, d1: float, d2: float, extra: np.ndarray) -> None:
    n = np.array([math.cos(ang), math.sin(ang)])
    lo, hi = sorted((d1, d2))
    assert kappa(n, cov, lo) >= kappa(n, cov, hi) - 1e-12  # decreasing in delta
    assert kappa(n, cov + extra, lo) >= kappa(n, cov, lo) - 1e-12  # increasing in S
    cov_pd = cov + 1e-3 * np.eye(2)
    if hi - lo > 1e-3:
        assert kappa(n, cov_pd, lo) > kappa(n, cov_pd, hi)  # strictly, for S > 0
    if np.linalg.eigvalsh(extra).min() > 1e-3:
        assert kappa(n, cov_pd + extra, lo) > kappa(n, cov_pd, lo)


def test_kappa_hand_values_and_erf_bug() -> None:
    n = np.array([1.0, 0.0])
    s = np.diag([0.04, 9.0])  # sigma along n = 0.2
    # Phi^-1(0.95) = 1.6448536; kappa = 0.2 * 1.6448536 = 0.3289707
    assert kappa(n, s, 0.05) == pytest.approx(0.32897072539, rel=1e-9)
    assert kappa(n, s, 0.5) == pytest.approx(0.0, abs=1e-15)
    assert kappa(n, s, 0.95) == pytest.approx(-0.32897072539, rel=1e-9)  # delta > .5 relaxes
    wrong = math.sqrt(2 * 0.04) * erf(1 - 2 * 0.05)  # the authors' erf version
    assert abs(kappa(n, s, 0.05) - wrong) > 0.05


def test_kappa_tiny_delta_finite() -> None:
    k = kappa([1.0, 0.0], np.eye(2), 1e-20)
    assert np.isfinite(k) and k == pytest.approx(norm.isf(1e-20), rel=1e-9)
    assert kappa([1.0, 0.0], np.zeros((2, 2)), 1e-20) == 0.0


def test_kappa_clips_negative_quadratic_form() -> None:
    s = np.array([[-1e-18, 0.0], [0.0, 1.0]])
    assert kappa([1.0, 0.0], s, 0.05) == 0.0


@pytest.mark.parametrize("bad", [0.0, 1.0, -0.1, 1.5, float("nan")])
def test_kappa_rejects_bad_delta(bad: float) -> None:
    with pytest.raises(ValueError, match="delta") as err:
        kappa([1.0, 0.0], np.eye(2), bad)
    assert str(bad) in str(err.value)
    with pytest.raises(ValueError, match="delta"):
        kappa(np.ones((3, 2)), np.eye(2), np.array([0.1, bad, 0.2]))


def test_kappa_broadcasting() -> None:
    normals = np.array([[1.0, 0.0], [0.0, 1.0]])
    covs = np.stack([np.diag([1.0, 4.0]), np.diag([9.0, 16.0])])[:, None]  # (2,1,2,2)
    k = kappa(normals, covs, np.array([0.05, 0.05]))
    assert k.shape == (2, 2)
    z = norm.ppf(0.95)
    np.testing.assert_allclose(k, z * np.array([[1.0, 2.0], [3.0, 4.0]]))


def test_chance_constraint_empirical() -> None:
    """Gaussian v with N.mean = kappa: Pr(N.v <= 0) must equal delta (within 3 SE)."""
    rng = np.random.default_rng(12345)
    delta, m_draws = 0.05, 200_000
    n = np.array([math.cos(0.4), math.sin(0.4)])
    s = np.array([[0.09, 0.03], [0.03, 0.04]])
    k = float(kappa(n, s, delta))
    mean = k * n + 0.7 * np.array([-n[1], n[0]])  # on the tightened boundary, moved along it
    draws = rng.multivariate_normal(mean, s, size=m_draws)
    frac = np.mean(draws @ n <= 0)
    se = math.sqrt(delta * (1 - delta) / m_draws)
    assert abs(frac - delta) < 3 * se
    # The erf-based kappa of the authors' code is far too small: the violation rate explodes.
    k_wrong = math.sqrt(2 * n @ s @ n) * erf(1 - 2 * delta)
    frac_wrong = np.mean((draws - (k - k_wrong) * n) @ n <= 0)
    assert frac_wrong > delta + 10 * se


# ---------------------------------------------------------------- velocity_constraint
def test_velocity_constraint_paper_rows() -> None:
    p, v_j, r, s, d = np.array([2.0, 0.0]), np.array([0.3, -0.2]), 1.0, 0.01 * np.eye(2), 0.1
    normals, rhs = velocity_constraint(p, v_j, r, s, d, mode="paper")
    assert normals.shape == (2, 2) and rhs.shape == (2,)
    cone = collision_cone(p, r)
    np.testing.assert_allclose(normals, np.stack([cone.n1, cone.n2]))
    k = norm.ppf(1 - d) * 0.1
    np.testing.assert_allclose(rhs, [cone.n1 @ v_j + k, cone.n2 @ v_j + k])


def test_velocity_constraint_one_sided_rows() -> None:
    p, v_j, s = np.array([2.0, 0.0]), np.array([-1.0, 0.0]), 0.01 * np.eye(2)
    cone = collision_cone(p, 1.0)
    normals, rhs = velocity_constraint(p, v_j, 1.0, s, 0.1, v_i_prev=[0.0, 0.3])
    assert normals.shape == (1, 2) and rhs.shape == (1,)
    np.testing.assert_allclose(normals[0], cone.n2)  # v_ij = (1, 0.3) is CCW of p
    normals, _ = velocity_constraint(p, v_j, 1.0, s, 0.1, v_i_prev=[1.0, 0.0])
    np.testing.assert_allclose(normals[0], cone.n1)  # head-on tie-break


def test_velocity_constraint_overlap_rows_are_separation() -> None:
    p = np.array([0.0, 0.5])
    for mode in ("paper", "one-sided"):
        normals, rhs = velocity_constraint(p, np.zeros(2), 1.0, np.eye(2), 0.2, mode, [1.0, 1.0])
        np.testing.assert_array_equal(normals, np.broadcast_to([0.0, -1.0], normals.shape))
        np.testing.assert_allclose(rhs, norm.ppf(0.8))


def test_velocity_constraint_batched_shapes_and_delta_array() -> None:
    rng = np.random.default_rng(3)
    p = rng.normal(size=(3, 4, 2)) * 3
    v_j = rng.normal(size=(3, 4, 2))
    v_prev = rng.normal(size=(3, 4, 2))
    r = np.full((3, 4), 0.5)
    s = np.broadcast_to(0.02 * np.eye(2), (3, 4, 2, 2))
    d = rng.uniform(0.01, 0.2, size=(3, 4))
    n_p, b_p = velocity_constraint(p, v_j, r, s, d, mode="paper")
    n_o, b_o = velocity_constraint(p, v_j, r, s, d, v_i_prev=v_prev)
    assert n_p.shape == (3, 4, 2, 2) and b_p.shape == (3, 4, 2)
    assert n_o.shape == (3, 4, 1, 2) and b_o.shape == (3, 4, 1)
    for idx in np.ndindex(3, 4):
        n1, b1 = velocity_constraint(p[idx], v_j[idx], r[idx], s[idx], d[idx], v_i_prev=v_prev[idx])
        np.testing.assert_allclose(n_o[idx], n1)
        np.testing.assert_allclose(b_o[idx], b1)


def test_velocity_constraint_errors() -> None:
    args = ([2.0, 0.0], [0.0, 0.0], 1.0, np.eye(2), 0.1)
    with pytest.raises(ValueError, match="v_i_prev"):
        velocity_constraint(*args, mode="one-sided")
    with pytest.raises(ValueError, match="mode"):
        velocity_constraint(*args, mode="both", v_i_prev=[0.0, 0.0])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="delta"):
        velocity_constraint([2.0, 0.0], [0.0, 0.0], 1.0, np.eye(2), 0.0, mode="paper")


@PROPS
@given(p=vec, v_j=vec, v_i=vec, v_prev=vec, r=radius, d=delta_st, cov=cov_st())
def test_velocity_constraint_feasible_means_outside_cone(
    p: np.ndarray,
    v_j: np.ndarray,
    v_i: np.ndarray,
    v_prev: np.ndarray,
    r: float,
    d: float,
    cov: np.ndarray,
) -> None:
    """Any v_i satisfying the (kappa > 0) constraints leaves v_ij strictly outside the cone."""
    s = cov + 1e-4 * np.eye(2)  # positive definite -> kappa > 0 for delta < 0.5
    for mode in ("one-sided", "paper"):
        normals, rhs = velocity_constraint(p, v_j, r, s, d, mode, v_i_prev=v_prev)
        if np.all(normals @ v_i >= rhs):
            assert not in_cone(v_i - v_j, p, r)
            if mode == "paper":  # inverted cone: moving apart
                assert (v_i - v_j) @ p < 0 or np.linalg.norm(p) < 1e-12


def test_one_sided_bounds_probability_in_cone() -> None:
    """Mean on the one-sided tightened boundary: Pr(in cone) <= Pr(N.v <= 0) ~= delta."""
    rng = np.random.default_rng(7)
    p, r, v_j, delta = np.array([1.5, 0.4]), 0.6, np.array([-0.5, 0.1]), 0.05
    s = np.array([[0.05, -0.01], [-0.01, 0.08]])
    normals, rhs = velocity_constraint(p, v_j, r, s, delta, v_i_prev=[0.3, 0.5])
    n = normals[0]
    v_i_mean = n * (rhs[0] / (n @ n))  # n . v_i = rhs exactly
    draws = rng.multivariate_normal(v_i_mean - v_j, s, size=100_000)
    p_in = np.mean(in_cone(draws, p, r))
    p_half = np.mean(draws @ n <= 0)
    se = math.sqrt(delta * (1 - delta) / 100_000)
    assert p_in <= p_half
    assert p_half < delta + 3 * se


def test_truncated_half_plane_reuses_a_precomputed_cone_bit_for_bit():
    rng = np.random.default_rng(3)
    p = rng.normal(size=(6, 4, 25, 2)) * 2.0
    p[0, 0, :3] = 0.0  # coincident centres
    r = np.broadcast_to(np.abs(rng.normal(size=(6, 4, 1))) + 0.2, (6, 4, 25))
    v = rng.normal(size=(6, 4, 25, 2))
    side = rng.integers(1, 3, size=(6, 4, 25))
    for tau in (1.0, np.inf):
        want = truncated_half_plane(p, r, v, side, tau)
        got = truncated_half_plane(p, r, v, side, tau, cone=collision_cone(p, r))
        for a, b in zip(want, got, strict=True):
            assert np.array_equal(a, b)
    with pytest.raises(ValueError, match="cone has shape"):
        truncated_half_plane(p, r, v, side, 1.0, cone=collision_cone(p[:, :, 0], r[:, :, 0]))


@settings(max_examples=60)
@given(p=vec, v=vec, r=radius, side=st.sampled_from([1, 2]),
       taus=st.lists(st.one_of(st.floats(0.05, 20.0), st.just(np.inf)), min_size=1, max_size=5))  # fmt: skip
def test_truncated_half_plane_with_one_horizon_per_pair_equals_scalar_calls(p, v, r, side, taus):
    k = len(taus)
    pp, vv = np.tile(p, (k, 1)), np.tile(v, (k, 1))
    normal, offset = truncated_half_plane(pp, np.full(k, r), vv, np.full(k, side), np.array(taus))
    for i, tau in enumerate(taus):
        n_i, o_i = truncated_half_plane(p, r, v, side, tau)
        np.testing.assert_allclose(normal[i], n_i, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(offset[i], o_i, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="tau must be > 0"):
        truncated_half_plane(pp, np.full(k, r), vv, np.full(k, side), np.r_[np.zeros(1), taus[1:]])


def test_kappa_matches_the_quadratic_form():
    rng = np.random.default_rng(4)
    n = rng.normal(size=(5, 7, 2))
    m = rng.normal(size=(5, 7, 2, 2))
    cov = m @ np.swapaxes(m, -1, -2)
    q = np.einsum("...i,...ij,...j->...", n, cov, n)
    want = norm.ppf(1 - 0.1) * np.sqrt(q)
    assert np.allclose(kappa(n, cov, 0.1), want, rtol=1e-12, atol=0.0)


# ---------------------------------------------------------------- closest approach
def test_closest_approach_hand_cases():
    # neighbour 1 m ahead on x, host closing at 1 m/s with a 0.3 m lateral offset: passes 0.3 m
    # away at t = 1 s
    p, v = np.array([1.0, 0.3]), np.array([1.0, 0.0])
    assert closest_approach(p, v, 2.0) == pytest.approx(0.3)
    assert closest_approach(p, v, 0.5) == pytest.approx(math.hypot(0.5, 0.3))  # not there yet
    assert closest_approach(p, v, 0.0) == pytest.approx(math.hypot(1.0, 0.3))  # now
    assert closest_approach(p, -v, 2.0) == pytest.approx(math.hypot(1.0, 0.3))  # moving apart
    assert closest_approach(p, np.zeros(2), 2.0) == pytest.approx(math.hypot(1.0, 0.3))
    assert closest_approach(np.zeros(2), v, 2.0) == 0.0
    assert closest_approach([2.0, 0.0], [1.0, 0.0]) == 0.0  # default: no time limit
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match="horizon"):
            closest_approach(p, v, bad)


@PROPS
@given(p=vec, v=vec, horizon=st.floats(0.0, 10.0))
def test_closest_approach_is_the_minimum_over_time(p: np.ndarray, v: np.ndarray, horizon: float) -> None:
    got = closest_approach(p, v, horizon)
    times = np.linspace(0.0, horizon, 2001)
    sampled = np.linalg.norm(p[None] - times[:, None] * v[None], axis=1)
    assert got <= sampled.min() + 1e-9  # no sampled time comes closer
    assert got >= sampled.min() - np.linalg.norm(v) * horizon / 2000 - 1e-9  # and one is as close
    assert got <= np.linalg.norm(p) + 1e-12


def test_closest_approach_vectorised():
    rng = np.random.default_rng(5)
    p, v = rng.normal(size=(4, 3, 2)), rng.normal(size=(4, 3, 2))
    got = closest_approach(p, v, 1.5)
    assert got.shape == (4, 3)
    for idx in np.ndindex(4, 3):
        assert got[idx] == pytest.approx(float(closest_approach(p[idx], v[idx], 1.5)), abs=1e-15)


# ---------------------------------------------------------------- time to collision
def test_time_to_collision_hand_worked():
    # head-on: 2 m apart, closing at 1 m/s, r = 0.4 m -> the discs touch after 1.6 s
    assert time_to_collision([1.0, 0.0], [2.0, 0.0], 0.4) == pytest.approx(1.6)
    # 3-4-5: neighbour at (3, 4), host moving straight at it at 5 m/s, r = 1 -> (5 - 1) / 5 s
    assert time_to_collision([3.0, 4.0], [3.0, 4.0], 1.0) == pytest.approx(0.8)
    assert time_to_collision([-1.0, 0.0], [2.0, 0.0], 0.4) == np.inf  # moving apart
    assert time_to_collision([0.0, 1.0], [2.0, 0.0], 0.4) == np.inf  # passing by
    assert time_to_collision([0.0, 0.0], [0.3, 0.0], 0.4) == 0.0  # overlapping now
    batch = time_to_collision(np.array([[1.0, 0.0], [0.0, 0.0]]), np.array([[2.0, 0.0], [5.0, 0.0]]), 0.4)
    assert batch.shape == (2,) and batch[0] == pytest.approx(1.6) and batch[1] == np.inf


@PROPS
@given(vec, vec, radius)
def test_time_to_collision_is_where_the_ray_enters_the_disc(v, p, r):
    t = float(time_to_collision(v, p, r))
    assert (t < np.inf) == bool(ray_hits_disc(v, p, r))
    closest = float(closest_approach(p, v))
    assume(abs(closest - r) > 1e-9 * max(1.0, r))  # a grazing ray: either answer is right
    assert (t < np.inf) == (closest < r)
    if 0.0 < t < np.inf:
        assert np.hypot(*(t * v - p)) == pytest.approx(r, rel=1e-6, abs=1e-9)  # on the disc's rim
        earlier = 0.999 * t
        assert np.hypot(*(earlier * v - p)) >= r * (1 - 1e-9)  # and not inside before


@PROPS
@given(v=st.lists(st.tuples(st.floats(-1e150, 1e150), st.floats(-1e150, 1e150)), min_size=1, max_size=20))
def test_planar_norm_has_the_bits_of_numpy_norm(v: list[tuple[float, float]]) -> None:
    arr = np.array(v, dtype=float).reshape(-1, 2)
    got = planar_norm(arr)
    want = np.linalg.norm(arr, axis=-1)
    assert got.shape == want.shape
    assert np.array_equal(got.view(np.int64), want.view(np.int64))


@PROPS
@given(
    x=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=12),
    lo=st.sampled_from([0.0, -0.0, -5.0, 1.0]) | st.floats(-1e6, 1e6),
    width=st.sampled_from([0.0, 1.0]) | st.floats(0.0, 1e6),
)
def test_clip_range_has_the_bits_of_numpy_clip(x: list[float], lo: float, width: float) -> None:
    arr = np.array([*x, 0.0, -0.0, lo, -lo], dtype=float)
    hi = lo + width
    assert np.array_equal(clip_range(arr, lo, hi).view(np.int64), np.clip(arr, lo, hi).view(np.int64))
