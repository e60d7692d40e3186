"""Interacting multiple model (IMM) tracking of neighbours: a quiet and a manoeuvring CV model.

One constant-velocity model cannot serve both kinds of neighbour a planner meets. A neighbour
that brakes or swerves at the environment's 5 m/s^2 needs a large unknown-acceleration density
(``accel_psd`` 25 m^2/s^3), or the filter lags behind it while reporting a small covariance. A
neighbour that cruises or hovers near its goal is then estimated almost as noisily as a raw
measurement: at noise scale 4 the steady-state velocity standard deviation is 0.42 m/s per
axis (0.28 m/s with ``accel_psd`` 1), and the chance constraints keep agents whose estimates are
that uncertain about half a metre apart even when both are at rest. The IMM runs both models on
every track and weights them by how well each predicted the last measurements (Bar-Shalom,
Li and Kirubarajan, *Estimation with Applications to Tracking and Navigation*, s.11.6.6).

Per track and time step, with models ``j = 1..M``, mode probabilities ``mu``, the Markov switch
matrix ``T`` (``T[i, j]`` = P(model j next | model i now)):

1. mixing: ``cbar = mu T``, ``omega[i, j] = T[i, j] mu[i] / cbar[j]``; each model starts from
   ``x0_j = sum_i omega[i, j] x_i`` and ``P0_j = sum_i omega[i, j] (P_i + (x_i - x0_j)(..)')``;
2. each model predicts (and, if measured, updates) as a plain Kalman filter;
3. measured tracks: ``mu_j ~ cbar_j N(z; x_j^-, P_j^- + R)``; the next step's ``omega`` and
   ``cbar`` are recomputed from ``mu``. Unmeasured (coasting) tracks keep ``mu``, ``omega``
   and ``cbar`` unchanged;
4. the reported estimate is the moment-matched mixture ``x = sum_j mu_j x_j``,
   ``P = sum_j mu_j (P_j + (x_j - x)(x_j - x)')``.

This follows ``filterpy.kalman.IMMEstimator`` step for step (including step 3's handling of
coasting tracks); :class:`FilterpyIMMTeamTracker` is that reference, one ``IMMEstimator`` per
pair, and a test checks that :class:`IMMTeamTracker` (all tracks in stacked arrays, built from
one :class:`~baselines.estimation.BatchTeamTracker` per model) agrees with it to 1e-9.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from baselines.estimation.kalman import (
    DEFAULT_MAX_MISSED,
    BatchTeamTracker,
    FilterpyTeamTracker,
)
from vo_env.noise import NoiseSpec

__all__ = [
    "DEFAULT_QUIET_ACCEL_PSD",
    "DEFAULT_SWITCH_PROB",
    "FilterpyIMMTeamTracker",
    "IMMTeamTracker",
    "switch_matrix",
]

#: Unknown-acceleration density of the quiet model, m^2/s^3 (a cruising or hovering neighbour).
DEFAULT_QUIET_ACCEL_PSD = 1.0
#: Per-step probability of leaving the current model (mean sojourn 1 / p steps: 0.25 s at dt 0.05).
#: 0.2 rather than the more usual 0.05: neighbours switch from cruising to braking within a few
#: steps (docs/results.md s.14).
DEFAULT_SWITCH_PROB = 0.2


def switch_matrix(n_models: int, switch_prob: float) -> np.ndarray:
    """(M, M) Markov matrix: stay with ``1 - p``, move to each other model with ``p / (M - 1)``."""
    if not (np.isfinite(switch_prob) and 0.0 < switch_prob < 1.0):
        raise ValueError(f"switch_prob must lie in (0, 1), got {switch_prob!r}")
    T = np.full((n_models, n_models), switch_prob / (n_models - 1))
    np.fill_diagonal(T, 1.0 - switch_prob)
    return T


def _check_models(accel_psds: Sequence[float], initial_probs: Sequence[float] | None) -> tuple:
    psds = tuple(float(q) for q in accel_psds)
    if len(psds) < 2:
        raise ValueError(f"an IMM needs at least two models, got accel_psds={accel_psds!r}")
    if not all(np.isfinite(q) and q >= 0 for q in psds):
        raise ValueError(f"accel_psds must be finite numbers >= 0, got {accel_psds!r}")
    mu0 = np.full(len(psds), 1.0 / len(psds)) if initial_probs is None else np.asarray(initial_probs, float)
    if mu0.shape != (len(psds),) or not np.all(np.isfinite(mu0)) or mu0.min() <= 0:
        raise ValueError(f"initial_probs must be {len(psds)} positive numbers, got {initial_probs!r}")
    return psds, mu0 / mu0.sum()


class IMMTeamTracker:
    """IMM tracks of every (observer, target) pair, vectorised over tracks (see the module doc).

    Args:
        dt: step, s. noise: the world's noise model (process and measurement).
        accel_psds: one CV model per entry, m^2/s^3 (default: quiet 1, manoeuvring 25).
        switch_prob: per-step probability of leaving a model, in (0, 1).
        initial_probs: mode probabilities of a new track (default uniform).
        max_missed: consecutive missed steps a track coasts before it is dropped.

    Same interface as :class:`~baselines.estimation.TeamTracker`; ``accel_psd`` is the largest
    model's, which :meth:`predict_horizon` uses. :meth:`mode_probabilities` reports ``mu``.
    """

    def __init__(
        self,
        dt: float,
        noise: NoiseSpec,
        accel_psds: Sequence[float] = (DEFAULT_QUIET_ACCEL_PSD, 25.0),
        switch_prob: float = DEFAULT_SWITCH_PROB,
        initial_probs: Sequence[float] | None = None,
        max_missed: int = DEFAULT_MAX_MISSED,
    ) -> None:
        self.accel_psds, self._mu0 = _check_models(accel_psds, initial_probs)
        # one 4-state group per track: the mixture's spread term couples the x and y axes
        self.models = [BatchTeamTracker(dt, noise, q, max_missed, decouple_axes=False)
                       for q in self.accel_psds]  # fmt: skip
        self.T = switch_matrix(len(self.models), switch_prob)
        self.switch_prob = float(switch_prob)
        base = self.models[0]
        self.dt, self.noise, self.max_missed = base.dt, base.noise, base.max_missed
        self.accel_psd = max(self.accel_psds)
        self._widest = self.models[int(np.argmax(self.accel_psds))]
        self.reset()

    def reset(self) -> None:
        for m in self.models:
            m.reset()
        M = len(self.models)
        self._mu = np.empty((M, 0))
        self._omega = np.empty((M, M, 0))

    @property
    def n_tracks(self) -> int:
        return self.models[0].n_tracks

    def _new_mixing(self, mu: np.ndarray) -> np.ndarray:
        """omega[i, j, n] = T[i, j] mu[i, n] / cbar[j, n] for (M, n) mode probabilities."""
        cbar = self.T.T @ mu
        return self.T[:, :, None] * mu[:, None, :] / cbar[None, :, :]

    def update(self, observers: np.ndarray, targets: np.ndarray, z: np.ndarray) -> None:
        """One time step (see :meth:`baselines.estimation.TeamTracker.update`)."""
        base = self.models[0]
        obs, tgt, z, keys = base._validate(observers, targets, z)
        base._sort_pairs(keys, obs, tgt)
        n = base.n_tracks
        old_keys = base._keys
        mu = self._mu
        if n:
            xs = np.stack([m._x for m in self.models])  # (M, G, d, n)
            Ps = np.stack([m._P for m in self.models])  # (M, G, d, d, n)
            w = self._omega  # (M_from, M_to, n)
            loglik = []
            pos = np.searchsorted(old_keys, keys)
            found = old_keys[np.minimum(pos, n - 1)] == keys
            rows = pos[found]
            zg = z.T[base._gidx][..., found]  # (G, d, k)
            for j, model in enumerate(self.models):
                x0 = np.einsum("in,igdn->gdn", w[:, j], xs)
                dx = xs - x0[None]
                P0 = np.einsum("in,igabn->gabn", w[:, j], Ps + dx[:, :, :, None] * dx[:, :, None, :])
                model._x, model._P = np.ascontiguousarray(x0), np.ascontiguousarray(P0)
                if rows.size:
                    xp, Pp = model._predict(x0[..., rows], P0[..., rows])
                    loglik.append(_gaussian_loglik(zg - xp, Pp + model._Rg[..., None]))
            if rows.size:
                logpost = np.log(self.T.T @ mu[:, rows]) + np.array(loglik)  # (M, k)
                logpost -= logpost.max(axis=0, keepdims=True)
                post = np.exp(logpost)
                mu = mu.copy()
                mu[:, rows] = post / post.sum(axis=0, keepdims=True)
        omega = self._omega.copy()
        if n and rows.size:
            omega[..., rows] = self._new_mixing(mu[:, rows])
        for m in self.models:
            m.update(obs, tgt, z)
        # carry mu / omega over to the (possibly rebuilt) sorted track order; new tracks get mu0
        new_keys = base._keys
        k = new_keys.shape[0]
        self._mu = np.repeat(self._mu0[:, None], k, axis=1)
        self._omega = np.repeat(self._new_mixing(self._mu0[:, None]), k, axis=2)
        if n and k:
            at = np.searchsorted(old_keys, new_keys)
            kept = old_keys[np.minimum(at, n - 1)] == new_keys
            self._mu[:, kept] = mu[:, at[kept]]
            self._omega[..., kept] = omega[..., at[kept]]

    def _mixture(self) -> tuple[np.ndarray, np.ndarray]:
        """Moment-matched (G, d, n) mean and (G, d, d, n) covariance over the models."""
        xs = np.stack([m._x for m in self.models])
        Ps = np.stack([m._P for m in self.models])
        x = np.einsum("in,igdn->gdn", self._mu, xs)
        dx = xs - x[None]
        P = np.einsum("in,igabn->gabn", self._mu, Ps + dx[:, :, :, None] * dx[:, :, None, :])
        return x, P

    def all_estimates(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(observers, targets, means (K, 4), covs (K, 4, 4)) of every track, sorted."""
        base = self.models[0]
        means, covs = base._to_full(*self._mixture())
        return base._obs.copy(), base._tgt.copy(), means, covs

    def estimates(self, observer: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs, tgt, means, covs = self.all_estimates()
        mine = obs == int(observer)
        return tgt[mine], means[mine], covs[mine]

    def mode_probabilities(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(observers (K,), targets (K,), mu (K, M)): each track's model probabilities."""
        base = self.models[0]
        return base._obs.copy(), base._tgt.copy(), self._mu.T.copy()

    def predict_horizon(self, means, covs, horizon):
        """Open-loop prediction with the widest (largest ``accel_psd``) model."""
        return self._widest.predict_horizon(means, covs, horizon)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(dt={self.dt}, accel_psds={self.accel_psds}, "
                f"switch_prob={self.switch_prob}, tracks={self.n_tracks})")  # fmt: skip


def _gaussian_loglik(y: np.ndarray, S: np.ndarray) -> np.ndarray:
    """log N(y; 0, S) summed over groups: y (G, d, k), S (G, d, d, k) -> (k,)."""
    g, d = y.shape[:2]
    St = np.moveaxis(S, -1, 0)  # (k, G, d, d)
    yt = np.moveaxis(y, -1, 0)[..., None]  # (k, G, d, 1)
    sol = np.linalg.solve(St, yt)[..., 0]
    maha = (yt[..., 0] * sol).sum(axis=(1, 2))
    _, logdet = np.linalg.slogdet(St)
    return -0.5 * (maha + logdet.sum(axis=1) + g * d * np.log(2.0 * np.pi))


class FilterpyIMMTeamTracker(FilterpyTeamTracker):
    """Readable reference: one ``filterpy.kalman.IMMEstimator`` (of CV Kalman filters) per pair."""

    def __init__(
        self,
        dt: float,
        noise: NoiseSpec,
        accel_psds: Sequence[float] = (DEFAULT_QUIET_ACCEL_PSD, 25.0),
        switch_prob: float = DEFAULT_SWITCH_PROB,
        initial_probs: Sequence[float] | None = None,
        max_missed: int = DEFAULT_MAX_MISSED,
    ) -> None:
        self.accel_psds, self._mu0 = _check_models(accel_psds, initial_probs)
        super().__init__(dt, noise, max(self.accel_psds), max_missed)
        self.T = switch_matrix(len(self.accel_psds), switch_prob)
        self.switch_prob = float(switch_prob)
        self._models = [FilterpyTeamTracker(dt, noise, q, max_missed) for q in self.accel_psds]

    def _new_filter(self, z: np.ndarray):  # -> filterpy.kalman.IMMEstimator
        from filterpy.kalman import IMMEstimator

        return IMMEstimator([m._new_filter(z) for m in self._models], self._mu0.copy(), self.T)

    def mode_probabilities(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        keys = sorted(self._tracks)
        mu = np.array([self._tracks[key][0].mu for key in keys]).reshape(len(keys), len(self.accel_psds))
        obs = np.array([o for o, _ in keys], dtype=np.int64)
        return obs, np.array([t for _, t in keys], dtype=np.int64), mu
