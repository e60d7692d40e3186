"""Neighbour estimation: one constant-velocity Kalman filter per (observer, target) pair.

Every agent (the *observer*) tracks every other entity it measures (other agents and moving
obstacles, the *targets*) with a constant-velocity (CV) Kalman filter on the 4-d state
``[px, py, vx, vy]``. The planners use the estimates and their covariances, propagated over the
horizon with :meth:`predict_horizon`, in the chance constraints (docs/design.md s.3, correction 3).

Model (shared by both implementations, see :func:`cv_transition`, :func:`cv_process_noise`,
:func:`measurement_noise`):

* transition ``F = [[I, dt I], [0, I]]`` (no input: the observer does not know the target's
  acceleration);
* process noise ``Q = noise.step_covariance(dt) + accel_psd * Q_wna(dt)``, where ``Q_wna`` is
  the standard discrete white-noise-acceleration term of a CV model, per axis
  ``[[dt^3/3, dt^2/2], [dt^2/2, dt]]``. The first term is the world's own per-step disturbance;
  the second covers what the model cannot know: neighbours manoeuvre (they plan and avoid), and
  their inputs are hidden from the observer. ``accel_psd`` (m^2/s^3) is the spectral density of
  that unknown acceleration: the model lets a neighbour's velocity drift by a standard deviation
  of ``sqrt(accel_psd * t)``, i.e. about 5 m/s within one second for the default 25, the
  environment's acceleration bound (5 m/s^2 per axis): planning neighbours do brake and swerve
  that hard in a crowd. A smaller value (1.0 was the first default) makes the filter lag behind
  such manoeuvres while reporting a small covariance, and the chance constraints then trust a
  biased estimate (docs/results.md s.14). With the paper's noise (s = 1,
  dt = 0.05 s) the steady-state standard deviations are 0.043 m and 0.22 m/s (1.0: 0.034 m and
  0.18 m/s; raw measurement: 0.1 m and 0.22 m/s); with ``accel_psd = 0`` (an exact CV model,
  right for the non-cooperative constant-velocity obstacles) 0.030 m and 0.043 m/s;
* measurement ``z = x + v``, ``v ~ N(0, R)``, ``H = I``, with
  ``R = noise.measurement_covariance() + MEASUREMENT_FLOOR * I``. The tiny floor keeps ``S = P + R``
  invertible when the noise scale is 0 (exact measurements) and is negligible otherwise.

Track life cycle, per call of ``update`` (one time step):

1. every existing track is predicted one step;
2. tracks whose (observer, target) pair is measured are updated with their measurement (their
   missed counter is reset to 0);
3. pairs without a track start one at ``x = z``, ``P = R`` (that step is not predicted);
4. tracks that were not measured count one more consecutive miss; a track whose count exceeds
   ``max_missed`` is dropped. With ``max_missed = 5`` a track coasts (predict only) through 5
   missed steps and disappears on the 6th; a reappearing target starts a fresh track.

Two implementations with the same interface (:class:`TeamTracker`):

* :class:`FilterpyTeamTracker`, the readable reference: one ``filterpy.kalman.KalmanFilter`` per
  pair, plain Python loops;
* :class:`BatchTeamTracker`, the fast default: all tracks of all observers in stacked arrays,
  kept sorted by (observer, target); prediction and update are vectorised and measurements are
  matched to tracks with ``np.searchsorted``. A test checks that the two agree to 1e-10.

Entity ids are integers in the int32 range (the simulator uses 0..n+m-1, agents first). An
observer may track any id, including its own; the tracker does not interpret ids.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from vo_env.noise import NoiseSpec
from vo_env.validation import integer

__all__ = [
    "DEFAULT_ACCEL_PSD",
    "DEFAULT_MAX_MISSED",
    "MEASUREMENT_FLOOR",
    "BatchTeamTracker",
    "FilterpyTeamTracker",
    "TeamTracker",
    "cv_horizon",
    "cv_process_noise",
    "cv_transition",
    "measurement_noise",
]

#: Spectral density (m^2/s^3) of the unknown acceleration of a tracked neighbour.
DEFAULT_ACCEL_PSD = 25.0  # m^2/s^3, see the module docstring
#: Consecutive missed steps a track survives (predict only) before it is dropped.
DEFAULT_MAX_MISSED = 5
#: Added to the diagonal of the measurement covariance R so that noise scale 0 stays well posed.
MEASUREMENT_FLOOR = 1e-9

_ID_MIN = -(2**31)
_ID_MAX = 2**31 - 1
_EYE4 = np.eye(4)


# --------------------------------------------------------------------------------------------
# Model matrices (shared)
# --------------------------------------------------------------------------------------------


def cv_transition(dt: float) -> np.ndarray:
    """F = [[I, dt I], [0, I]], the (4, 4) constant-velocity transition over one step."""
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    return F


def cv_process_noise(dt: float, noise: NoiseSpec, accel_psd: float = DEFAULT_ACCEL_PSD) -> np.ndarray:
    """(4, 4) per-step process noise of the CV model.

    ``noise.step_covariance(dt)`` (the world's disturbance) plus ``accel_psd`` times the discrete
    white-noise-acceleration covariance, per axis ``[[dt^3/3, dt^2/2], [dt^2/2, dt]]``.
    """
    q = float(accel_psd)
    wna = np.zeros((4, 4))
    for a in (0, 1):  # x and y axes: position index a, velocity index a + 2
        wna[a, a] = dt**3 / 3.0
        wna[a, a + 2] = wna[a + 2, a] = dt**2 / 2.0
        wna[a + 2, a + 2] = dt
    Q = np.asarray(noise.step_covariance(dt), dtype=float) + q * wna
    return 0.5 * (Q + Q.T)


def measurement_noise(noise: NoiseSpec) -> np.ndarray:
    """(4, 4) measurement covariance R used by the filters: ``s * M`` plus a tiny diagonal floor."""
    R = np.asarray(noise.measurement_covariance(), dtype=float)
    return 0.5 * (R + R.T) + MEASUREMENT_FLOOR * _EYE4


def cv_horizon(dt: float, Q: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Powers ``F^k`` and accumulated noise ``Q_k = sum_{j<k} F^j Q F^j'`` for k = 0..horizon.

    ``F = cv_transition(dt)``. Returns two (horizon + 1, 4, 4) arrays; ``Q_0 = 0``. ``F^k`` is
    formed in closed form (``[[I, k dt I], [0, I]]``) so that predicted means carry no rounding
    accumulated over the horizon.
    """
    F = cv_transition(dt)
    k = np.arange(horizon + 1, dtype=float)
    Fk = np.broadcast_to(_EYE4, (horizon + 1, 4, 4)).copy()
    Fk[:, 0, 2] = Fk[:, 1, 3] = k * dt
    Qk = np.zeros((horizon + 1, 4, 4))
    for i in range(1, horizon + 1):
        Qk[i] = F @ Qk[i - 1] @ F.T + Q
    return Fk, Qk


# --------------------------------------------------------------------------------------------
# Interface
# --------------------------------------------------------------------------------------------


@runtime_checkable
class TeamTracker(Protocol):
    """Constant-velocity tracks of every (observer, target) pair of a team."""

    dt: float
    noise: NoiseSpec
    accel_psd: float
    max_missed: int

    def __init__(
        self,
        dt: float,
        noise: NoiseSpec,
        accel_psd: float = DEFAULT_ACCEL_PSD,
        max_missed: int = DEFAULT_MAX_MISSED,
    ) -> None: ...

    def reset(self) -> None:
        """Drop every track."""

    def update(self, observers: np.ndarray, targets: np.ndarray, z: np.ndarray) -> None:
        """One time step: predict all tracks, update measured ones, create new, drop stale.

        ``observers`` (M,) and ``targets`` (M,) are integer entity ids, ``z`` (M, 4) the measured
        ``[px, py, vx, vy]`` of target by observer. Raises ValueError (and changes nothing) on bad
        shapes, non-integer ids, a non-finite row of z (named in the message) or a repeated pair.
        """

    def estimates(self, observer: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(target_ids (T,), means (T, 4), covs (T, 4, 4)) tracked by ``observer``, sorted by id."""

    def all_estimates(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(observers (K,), targets (K,), means (K, 4), covs (K, 4, 4)) of every track, sorted."""

    def predict_horizon(
        self, means: np.ndarray, covs: np.ndarray, horizon: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Open-loop CV prediction, (K, H+1, 4) means and (K, H+1, 4, 4) covs, step 0 = input."""


# --------------------------------------------------------------------------------------------
# Shared base: parameters, validation, horizon prediction
# --------------------------------------------------------------------------------------------


def _as_ids(name: str, value: np.ndarray) -> np.ndarray:
    ids = np.asarray(value)
    if ids.ndim != 1:
        raise ValueError(f"{name} must be a 1-d array of entity ids, got shape {ids.shape}")
    if ids.size == 0:
        return ids.astype(np.int64)
    if ids.dtype.kind not in "iu":
        raise ValueError(f"{name} must hold integer entity ids, got dtype {ids.dtype}")
    small = ids.dtype.itemsize < 4 or (ids.dtype.itemsize == 4 and ids.dtype.kind == "i")
    ids = ids.astype(np.int64, copy=False)
    if not small and (ids.min() < _ID_MIN or ids.max() > _ID_MAX):
        raise ValueError(f"{name} must lie in the int32 range, got [{ids.min()}, {ids.max()}]")
    return ids


def _pair_keys(observers: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """int64 keys whose order is the lexicographic (observer, target) order (ids in int32 range)."""
    return observers * (1 << 32) + (targets - _ID_MIN)


class _CVTrackerBase:
    """Parameters, model matrices, input validation and horizon prediction of both trackers."""

    def __init__(
        self,
        dt: float,
        noise: NoiseSpec,
        accel_psd: float = DEFAULT_ACCEL_PSD,
        max_missed: int = DEFAULT_MAX_MISSED,
    ) -> None:
        dt = float(dt)
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
        accel_psd = float(accel_psd)
        if not np.isfinite(accel_psd) or accel_psd < 0:
            raise ValueError(f"accel_psd must be a finite number >= 0, got {accel_psd!r}")
        max_missed = integer("max_missed", max_missed, minimum=0)
        if not isinstance(noise, NoiseSpec):
            raise TypeError(f"noise must be a vo_env.noise.NoiseSpec, got {type(noise).__name__}")
        self.dt = dt
        self.noise = noise
        self.accel_psd = accel_psd
        self.max_missed = int(max_missed)
        #: (4, 4) transition, process noise, measurement noise and initial track covariance.
        self.F = cv_transition(dt)
        self.Q = cv_process_noise(dt, noise, accel_psd)
        self.R = measurement_noise(noise)
        self.P0 = self.R.copy()
        self._horizon_cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    # -- validation --------------------------------------------------------------------------

    def _validate(
        self, observers: np.ndarray, targets: np.ndarray, z: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Checked (observers int64, targets int64, z float (M, 4), pair keys int64).

        Repeated pairs are checked separately by :meth:`_sort_pairs` (the batch tracker skips it
        when the keys equal its own sorted, unique track keys).
        """
        obs = _as_ids("observers", observers)
        tgt = _as_ids("targets", targets)
        if obs.shape != tgt.shape:
            raise ValueError(
                f"observers and targets must have the same length, got {obs.shape} and {tgt.shape}"
            )
        m = obs.shape[0]
        z = np.asarray(z, dtype=float)
        if m == 0 and z.size == 0:
            z = z.reshape(0, 4)
        if z.shape != (m, 4):
            raise ValueError(f"z must have shape ({m}, 4) for {m} measurements, got {z.shape}")
        if not np.isfinite(z).all():
            i = int(np.flatnonzero(~np.isfinite(z).all(axis=1))[0])
            raise ValueError(f"z row {i} (observer {obs[i]}, target {tgt[i]}) is not finite: {z[i].tolist()}")
        return obs, tgt, z, _pair_keys(obs, tgt)

    @staticmethod
    def _sort_pairs(keys: np.ndarray, obs: np.ndarray, tgt: np.ndarray) -> np.ndarray:
        """Stable argsort of the pair keys; ValueError naming the first repeated pair."""
        order = np.argsort(keys, kind="stable")
        if keys.shape[0] > 1:
            sk = keys[order]
            same = sk[1:] == sk[:-1]
            if same.any():
                j = int(order[1:][same][0])
                raise ValueError(f"duplicate (observer, target) pair ({obs[j]}, {tgt[j]}) in one update")
        return order

    # -- horizon prediction ------------------------------------------------------------------

    def _horizon(self, horizon: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cached = self._horizon_cache.get(horizon)
        if cached is None:
            Fk, Qk = cv_horizon(self.dt, self.Q, horizon)
            cached = (Fk, np.ascontiguousarray(Fk.transpose(0, 2, 1)), Qk)
            if len(self._horizon_cache) > 16:
                self._horizon_cache.clear()
            self._horizon_cache[horizon] = cached
        return cached

    def predict_horizon(
        self, means: np.ndarray, covs: np.ndarray, horizon: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Constant-velocity open-loop prediction of K estimates over ``horizon`` steps.

        Args:
            means: (K, 4) current estimates.
            covs: (K, 4, 4) their covariances.
            horizon: number of steps H >= 0.

        Returns:
            (K, H+1, 4) means ``F^k x`` and (K, H+1, 4, 4) covariances ``F^k P F^k' + Q_k``,
            k = 0..H (step 0 is the input).
        """
        horizon = integer("horizon", horizon, minimum=0)
        means = np.asarray(means, dtype=float)
        covs = np.asarray(covs, dtype=float)
        if means.ndim != 2 or means.shape[1] != 4:
            raise ValueError(f"means must have shape (K, 4), got {means.shape}")
        if covs.shape != (means.shape[0], 4, 4):
            raise ValueError(f"covs must have shape ({means.shape[0]}, 4, 4), got {covs.shape}")
        Fk, FkT, Qk = self._horizon(horizon)
        mean_k = (Fk[None] @ means[:, None, :, None])[..., 0]
        cov_k = Fk[None] @ covs[:, None] @ FkT[None] + Qk[None]
        return mean_k, cov_k

    # -- queries -----------------------------------------------------------------------------

    def all_estimates(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def estimates(self, observer: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(target_ids (T,), means (T, 4), covs (T, 4, 4)) tracked by ``observer``, sorted by id."""
        obs, tgt, means, covs = self.all_estimates()
        mine = obs == int(observer)
        return tgt[mine], means[mine], covs[mine]

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(dt={self.dt}, accel_psd={self.accel_psd}, "
            f"max_missed={self.max_missed}, tracks={self.n_tracks})"
        )

    @property
    def n_tracks(self) -> int:
        raise NotImplementedError


# --------------------------------------------------------------------------------------------
# Reference: one filterpy KalmanFilter per pair
# --------------------------------------------------------------------------------------------


class FilterpyTeamTracker(_CVTrackerBase):
    """Readable reference tracker: a dict of ``filterpy.kalman.KalmanFilter``, one per pair."""

    def __init__(
        self,
        dt: float,
        noise: NoiseSpec,
        accel_psd: float = DEFAULT_ACCEL_PSD,
        max_missed: int = DEFAULT_MAX_MISSED,
    ) -> None:
        super().__init__(dt, noise, accel_psd, max_missed)
        #: (observer, target) -> [filter, consecutive missed steps]
        self._tracks: dict[tuple[int, int], list] = {}

    def reset(self) -> None:
        self._tracks.clear()

    @property
    def n_tracks(self) -> int:
        return len(self._tracks)

    def _new_filter(self, z: np.ndarray):  # -> filterpy.kalman.KalmanFilter
        from filterpy.kalman import KalmanFilter  # imported lazily: filterpy takes ~0.7 s

        kf = KalmanFilter(dim_x=4, dim_z=4)
        kf.F = self.F.copy()
        kf.Q = self.Q.copy()
        kf.H = np.eye(4)
        kf.R = self.R.copy()
        kf.x = z.reshape(4, 1).copy()
        kf.P = self.P0.copy()
        return kf

    def update(self, observers: np.ndarray, targets: np.ndarray, z: np.ndarray) -> None:
        obs, tgt, z, keys = self._validate(observers, targets, z)
        self._sort_pairs(keys, obs, tgt)
        existing = list(self._tracks)
        for key in existing:
            self._tracks[key][0].predict()
        measured = set()
        for o, t, zi in zip(obs.tolist(), tgt.tolist(), z, strict=True):
            key = (o, t)
            measured.add(key)
            track = self._tracks.get(key)
            if track is None:
                self._tracks[key] = [self._new_filter(zi), 0]
            else:
                track[0].update(zi.reshape(4, 1))
                track[1] = 0
        for key in existing:
            if key in measured:
                continue
            track = self._tracks[key]
            track[1] += 1
            if track[1] > self.max_missed:
                del self._tracks[key]

    def all_estimates(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        keys = sorted(self._tracks)
        k = len(keys)
        obs = np.array([o for o, _ in keys], dtype=np.int64)
        tgt = np.array([t for _, t in keys], dtype=np.int64)
        means = np.empty((k, 4))
        covs = np.empty((k, 4, 4))
        for i, key in enumerate(keys):
            kf = self._tracks[key][0]
            means[i] = kf.x[:, 0]
            covs[i] = kf.P
        return obs, tgt, means, covs


# --------------------------------------------------------------------------------------------
# Fast default: every track in stacked arrays
# --------------------------------------------------------------------------------------------


class BatchTeamTracker(_CVTrackerBase):
    """All tracks of all observers in stacked arrays, sorted by (observer, target).

    Layout (structure of arrays, tracks on the last axis so that every operation is one NumPy
    call over all tracks): the 4-d state is split into ``G`` independent groups of size ``d``.
    When Q and R have no x/y cross terms (true for the paper's diagonal W; the white-noise
    acceleration term never adds any), every covariance stays block diagonal and each axis is its
    own 2-state filter ``[p, v]`` (``G = 2, d = 2``, :attr:`axis_decoupled`); otherwise there is
    one 4-state group (``G = 1, d = 4``). Both paths are tested against the filterpy reference.
    Arrays: ``_x`` (G, d, n), ``_P`` (G, d, d, n); ``_keys`` (n,) sorted int64 pair keys with
    ``_obs``/``_tgt``/``_missed`` (n,). Measurements are matched to tracks with
    ``np.searchsorted`` on the keys; the arrays are rebuilt only in steps where tracks are created
    or dropped. The update solves ``S X = P`` (``S = P + R``, SPD) by Gauss-Jordan elimination
    vectorised over tracks, then ``K = X'``, ``x += K (z - x)`` and ``P = R X`` (``= P - K P``),
    symmetrised.
    """

    def __init__(
        self,
        dt: float,
        noise: NoiseSpec,
        accel_psd: float = DEFAULT_ACCEL_PSD,
        max_missed: int = DEFAULT_MAX_MISSED,
        decouple_axes: bool = True,
    ) -> None:
        super().__init__(dt, noise, accel_psd, max_missed)
        cross = (np.arange(4)[:, None] % 2) != (np.arange(4)[None, :] % 2)
        #: True when x and y are independent (block-diagonal covariances, two 2-state filters);
        #: ``decouple_axes=False`` keeps one 4-state group (an IMM's mixing couples the axes).
        independent = bool(np.all(self.Q[cross] == 0) and np.all(self.R[cross] == 0))
        self.axis_decoupled = bool(decouple_axes) and independent
        # _gidx[g, u] = index in [px, py, vx, vy] of local state u of group g
        self._gidx = np.array([[0, 2], [1, 3]]) if self.axis_decoupled else np.arange(4)[None, :]
        gi = self._gidx
        # the same index sets as slices (every group is 0::2 / 1::2, or 0::1): cheaper copies
        self._gslices = [slice(int(idx[0]), None, int(idx[1] - idx[0]) if len(idx) > 1 else 1) for idx in gi]
        self._Qg = self.Q[gi[:, :, None], gi[:, None, :]][..., None]  # (G, d, d, 1)
        self._Rg = self.R[gi[:, :, None], gi[:, None, :]]  # (G, d, d)
        self._P0g = self.P0[gi[:, :, None], gi[:, None, :]][..., None]  # (G, d, d, 1)
        self._Fg = np.ascontiguousarray(self.F[gi[0][:, None], gi[0][None, :]])  # (d, d)
        self.reset()

    def reset(self) -> None:
        g, d = self._gidx.shape
        self._keys = np.empty(0, dtype=np.int64)
        self._obs = np.empty(0, dtype=np.int64)
        self._tgt = np.empty(0, dtype=np.int64)
        self._missed = np.empty(0, dtype=np.int64)
        self._x = np.empty((g, d, 0))
        self._P = np.empty((g, d, d, 0))

    @property
    def n_tracks(self) -> int:
        return self._keys.shape[0]

    # -- vectorised filter steps on the grouped layout ----------------------------------------

    def _predict(self, x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x <- F x, P <- F P F' + Q, with F = [[I, dt I], [0, I]] within each group."""
        g, d, k = x.shape
        h = d // 2
        x = self._Fg @ x
        P = (self._Fg @ P.reshape(g, d, d * k)).reshape(g, d, d, k)  # F P (new array)
        P[:, :, :h] += self.dt * P[:, :, h:]  # (F P) F'
        P += self._Qg
        return x, P

    def _kf_update(self, x: np.ndarray, P: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Update with H = I: x (G, d, k), P (G, d, d, k), z (G, d, k) -> posterior x, P."""
        g, d, k = x.shape
        A = np.concatenate([P + self._Rg[..., None], P], axis=2)  # [S | P], (G, d, 2d, k)
        for i in range(d):  # Gauss-Jordan without pivoting: S is symmetric positive definite
            row = A[:, i] / A[:, i, i][:, None]
            A -= A[:, :, i][:, :, None] * row[:, None]
            A[:, i] = row
        X = A[:, :, d:]  # S^-1 P = K'
        x = x + (X * (z - x)[:, :, None]).sum(axis=1)
        P = (self._Rg @ X.reshape(g, d, d * k)).reshape(g, d, d, k)  # R S^-1 P = (I - K) P
        return x, 0.5 * (P + P.swapaxes(1, 2))

    def update(self, observers: np.ndarray, targets: np.ndarray, z: np.ndarray) -> None:
        obs, tgt, z, keys = self._validate(observers, targets, z)
        n = self._keys.shape[0]
        m = keys.shape[0]
        zg = z.T[self._gidx]  # (G, d, m)

        # the usual step: every track measured, no new pair (in track order, or permuted)
        if n and m == n:
            # track keys are sorted and unique, so equal keys need no duplicate check
            all_tracks = np.array_equal(keys, self._keys)
            if not all_tracks:
                order = self._sort_pairs(keys, obs, tgt)
                all_tracks = np.array_equal(keys[order], self._keys)
                if all_tracks:
                    zg = zg[..., order]
            if all_tracks:
                x, P = self._predict(self._x, self._P)
                self._x, self._P = self._kf_update(x, P, zg)
                self._missed.fill(0)
                return
        else:
            self._sort_pairs(keys, obs, tgt)

        # general step: 1. predict every track, 2. update the measured ones
        if n:
            x, P = self._predict(self._x, self._P)
        else:
            x, P = self._x, self._P
        missed = self._missed + 1
        if n and m:
            pos = np.searchsorted(self._keys, keys)
            found = self._keys[np.minimum(pos, n - 1)] == keys
            rows = pos[found]
            if 2 * rows.shape[0] >= n:
                # mostly measured: update every track (unmeasured ones with z = prior mean, which
                # leaves their mean unchanged) and keep the prior covariance where unmeasured
                zt = x.copy()
                zt[..., rows] = zg[..., found]
                measured = np.zeros(n, dtype=bool)
                measured[rows] = True
                x, P_post = self._kf_update(x, P, zt)
                P = np.where(measured, P_post, P)
            elif rows.shape[0]:
                # np.take keeps the gathered arrays C-contiguous (x[..., rows] would not)
                xr, Pr = self._kf_update(np.take(x, rows, axis=-1), np.take(P, rows, axis=-1), zg[..., found])
                x[..., rows] = xr
                P[..., rows] = Pr
            missed[rows] = 0
        else:
            found = np.zeros(m, dtype=bool)

        # 3./4. drop stale tracks, create new ones (rebuild the sorted arrays only if needed)
        keep = missed <= self.max_missed
        new = ~found
        n_new = int(np.count_nonzero(new))
        if n_new == 0 and keep.all():
            self._x, self._P, self._missed = x, P, missed
            return
        keys_all = np.concatenate([self._keys[keep], keys[new]])
        order = np.argsort(keys_all, kind="stable")
        g, d = self._gidx.shape
        self._keys = keys_all[order]
        self._obs = np.concatenate([self._obs[keep], obs[new]])[order]
        self._tgt = np.concatenate([self._tgt[keep], tgt[new]])[order]
        self._missed = np.concatenate([missed[keep], np.zeros(n_new, dtype=np.int64)])[order]
        # fancy indexing on the last axis returns non-C-contiguous arrays: force C order, which
        # every later vectorised step is several times faster on
        self._x = np.ascontiguousarray(np.concatenate([x[..., keep], zg[..., new]], -1)[..., order])
        P_new = np.broadcast_to(self._P0g, (g, d, d, n_new))
        self._P = np.ascontiguousarray(np.concatenate([P[..., keep], P_new], -1)[..., order])

    # -- queries -------------------------------------------------------------------------------

    def _to_full(self, x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grouped (G, d, k) / (G, d, d, k) -> (k, 4) means and (k, 4, 4) covariances."""
        k = x.shape[-1]
        means = np.empty((k, 4))
        covs = np.zeros((k, 4, 4))
        for g, idx in enumerate(self._gslices):
            means[:, idx] = x[g].T
            covs[:, idx, idx] = P[g].transpose(2, 0, 1)
        return means, covs

    def all_estimates(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        means, covs = self._to_full(self._x, self._P)
        return self._obs.copy(), self._tgt.copy(), means, covs

    def estimates(self, observer: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        observer = int(observer)
        lo = int(np.searchsorted(self._obs, observer, side="left"))
        hi = int(np.searchsorted(self._obs, observer, side="right"))
        means, covs = self._to_full(self._x[..., lo:hi], self._P[..., lo:hi])
        return self._tgt[lo:hi].copy(), means, covs


class ActivitySplitTracker:
    """Two team trackers: one for neighbours that manoeuvre, one for those that do not.

    Finished agents and constant-velocity movers do not accelerate; tracking them with the
    manoeuvring model (``accel_psd`` 25) keeps their velocity estimate as noisy as a raw
    measurement, and the chance constraints then repel agents from a parked neighbour. Here
    measurements flagged inactive go to a second tracker with ``passive_accel_psd`` (default 0,
    the exact constant-velocity model). A pair seen by both (for ``max_missed`` steps after a
    neighbour finishes, the old track coasts) is reported once, from the passive tracker.
    """

    def __init__(self, active: TeamTracker, passive: TeamTracker) -> None:
        self.active, self.passive = active, passive

    def update_split(self, observers, targets, z, is_active) -> None:
        flag = np.asarray(is_active, dtype=bool)
        observers, targets, z = np.asarray(observers), np.asarray(targets), np.asarray(z).reshape(-1, 4)
        self.active.update(observers[flag], targets[flag], z[flag])
        self.passive.update(observers[~flag], targets[~flag], z[~flag])

    def update(self, observers, targets, z) -> None:  # every measurement manoeuvres
        self.update_split(observers, targets, z, np.ones(len(np.asarray(observers)), dtype=bool))

    def all_estimates(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        active = self.active.all_estimates()
        op, tp, mp_, cp_ = self.passive.all_estimates()
        if not len(op):  # nobody inactive yet (most steps): the active tracks as they are
            return active
        oa, ta, ma, ca = active
        keep = ~np.isin(_pair_keys(oa, ta), _pair_keys(op, tp))
        return (np.concatenate([oa[keep], op]), np.concatenate([ta[keep], tp]),
                np.concatenate([ma[keep], mp_]), np.concatenate([ca[keep], cp_]))  # fmt: skip
