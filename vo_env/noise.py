"""One noise specification shared by the simulator and every planner that reasons about noise.

The world and a planner's model of it are both described by a :class:`NoiseSpec`; pass the
same object to both to make them agree, or two different ones for robustness studies.

Process noise follows the paper's reference implementation: the noisy ODE
``xdot = f(x, u) + xi`` with ``xi ~ N(0, scale * W)`` is integrated over one step, so the
per-step disturbance is ``w = dt * xi`` with ``Cov(w) = dt**2 * scale * W``.
Measurements of *other* entities (position and velocity) carry Gaussian noise with
covariance ``scale * M`` (the paper: ``M = W``). An agent's measurement of its own state
carries covariance ``scale * S`` (default zero: odometry is taken as exact).

``truncation`` (optional, in standard deviations) makes every draw a truncated Gaussian: each
whitened component is redrawn until it lies within ``[-truncation, truncation]``, so process and
measurement errors are bounded (the bounded-noise variant, under which a planner that respects
the bound has no excuse for a collision). ``None`` is the untruncated Gaussian.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vo_env.validation import number

#: Smallest truncation, in sigmas (a narrower bound would make rejection sampling crawl).
MIN_TRUNCATION = 0.5

#: The paper's covariance W = diag(0.01, 0.01, 0.05, 0.05) over [px, py, vx, vy].
PAPER_W = np.diag([0.01, 0.01, 0.05, 0.05])


def _as_cov(name: str, value: np.ndarray | list | tuple) -> np.ndarray:
    cov = np.asarray(value, dtype=float)
    if cov.ndim == 1:
        cov = np.diag(cov)
    if cov.shape != (4, 4):
        raise ValueError(f"NoiseSpec.{name} must be a 4x4 covariance or 4 variances, got shape {cov.shape}")
    if not np.all(np.isfinite(cov)):
        raise ValueError(f"NoiseSpec.{name} contains NaN or inf")
    if not np.allclose(cov, cov.T):
        raise ValueError(f"NoiseSpec.{name} must be symmetric")
    if np.linalg.eigvalsh(cov).min() < -1e-12:
        raise ValueError(f"NoiseSpec.{name} must be positive semi-definite")
    return cov


@dataclass(frozen=True)
class NoiseSpec:
    """Gaussian noise of the world (and of a planner's model of it).

    Attributes:
        process: W, 4x4 covariance of the continuous-time state noise xi over [px, py, vx, vy].
        measurement: M, 4x4 covariance of a measurement of another entity's [p, v] (m, m/s).
        self_measurement: S, 4x4 covariance of an agent's measurement of its own state.
        scale: s >= 0, multiplies all three (the paper's table uses s in {1/4, 1, 4}).
        truncation: None, or c >= 0.5: every standard-normal component is drawn within [-c, c].
    """

    process: np.ndarray = field(default_factory=lambda: PAPER_W.copy())
    measurement: np.ndarray = field(default_factory=lambda: PAPER_W.copy())
    self_measurement: np.ndarray = field(default_factory=lambda: np.zeros((4, 4)))
    scale: float = 1.0
    truncation: float | None = None

    def __post_init__(self) -> None:
        for name in ("process", "measurement", "self_measurement"):
            object.__setattr__(self, name, _as_cov(name, getattr(self, name)))
        scale = float(self.scale)
        if not np.isfinite(scale) or scale < 0:
            raise ValueError(f"NoiseSpec.scale must be a finite number >= 0, got {self.scale!r}")
        object.__setattr__(self, "scale", scale)
        if self.truncation is not None:  # >= 0.5 sigma: rejection keeps >= 38% of the draws
            c = number("NoiseSpec.truncation", self.truncation, minimum=MIN_TRUNCATION, maximum=100.0)
            object.__setattr__(self, "truncation", c)

    @classmethod
    def paper(cls, scale: float = 1.0, truncation: float | None = None) -> NoiseSpec:
        """The paper's setting: W for the process and for measurements of others."""
        return cls(scale=scale, truncation=truncation)

    @classmethod
    def noiseless(cls) -> NoiseSpec:
        return cls(scale=0.0)

    def with_scale(self, scale: float) -> NoiseSpec:
        return NoiseSpec(self.process, self.measurement, self.self_measurement, scale, self.truncation)

    def with_truncation(self, truncation: float | None) -> NoiseSpec:
        return NoiseSpec(self.process, self.measurement, self.self_measurement, self.scale, truncation)

    def standard_normal(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        """Standard-normal draws of ``shape``, truncated to ``[-truncation, truncation]`` if set.

        Untruncated, this is exactly ``rng.standard_normal(shape)`` (the same stream).
        """
        z = rng.standard_normal(shape)
        if self.truncation is None:
            return z
        outside = np.abs(z) > self.truncation
        while outside.any():  # rejection: ~0.27% of draws at 3 sigma
            z[outside] = rng.standard_normal(int(outside.sum()))
            outside = np.abs(z) > self.truncation
        return z

    def step_covariance(self, dt: float) -> np.ndarray:
        """Cov(w) = dt^2 * s * W of the per-step process disturbance, shape (4, 4)."""
        return dt * dt * self.scale * self.process

    def measurement_covariance(self) -> np.ndarray:
        """s * M, covariance of a measurement of another entity's [p, v], shape (4, 4)."""
        return self.scale * self.measurement

    def self_measurement_covariance(self) -> np.ndarray:
        """s * S, covariance of an agent's measurement of its own state, shape (4, 4)."""
        return self.scale * self.self_measurement

    @property
    def is_zero(self) -> bool:
        return self.scale == 0.0 or not (
            self.process.any() or self.measurement.any() or self.self_measurement.any()
        )


def correlate(z: np.ndarray, factor_t: np.ndarray, overwrite: bool = False) -> np.ndarray:
    """``z @ factor_t`` for standard-normal draws ``z`` (..., 4) and a transposed factor (4, 4).

    A diagonal factor (the paper's W, any diagonal covariance) scales each column instead: the
    same bits as the product, whose off-diagonal terms add exact zeros, without a BLAS call (a
    threaded one waits on a busy core); a zero factor gives zeros. Other factors use the product.
    ``overwrite``: the result may be written into ``z`` (the caller's draws are then gone).
    """
    diagonal = np.diag(factor_t)
    if np.count_nonzero(factor_t) != np.count_nonzero(diagonal):
        return z @ factor_t
    if not diagonal.any():
        return np.zeros(z.shape)
    return np.multiply(z, diagonal, out=z if overwrite else None)


def cholesky_psd(cov: np.ndarray) -> np.ndarray:
    """A factor L with L @ L.T == cov for a PSD matrix (zeros allowed), shape like ``cov``."""
    vals, vecs = np.linalg.eigh(cov)
    return vecs * np.sqrt(np.clip(vals, 0.0, None))
