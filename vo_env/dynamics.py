"""Pluggable agent dynamics. The simulator steps every agent at once through one of these.

The default is the paper's planar double integrator with exact zero-order hold::

    x[k+1] = A x[k] + B u[k] + w[k],   x = [px, py, vx, vy] (m, m/s),  u = [ax, ay] (m/s^2)
    A = [[I, dt I], [0, I]],   B = [[dt^2/2 I], [dt I]]
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Dynamics(Protocol):
    """Linear time-invariant discrete dynamics x' = A x + B u, vectorised over agents."""

    dt: float
    state_dim: int
    input_dim: int
    A: np.ndarray
    B: np.ndarray

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Noise-free step of states ``x`` (n, state_dim) under inputs ``u`` (n, input_dim)."""
        ...


class DoubleIntegrator:
    """Planar double integrator, exact ZOH discretisation with sampling time ``dt`` (s)."""

    state_dim = 4
    input_dim = 2

    def __init__(self, dt: float = 0.05) -> None:
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self.dt = float(dt)
        eye = np.eye(2)
        self.A = np.block([[eye, self.dt * eye], [np.zeros((2, 2)), eye]])
        self.B = np.vstack([0.5 * self.dt**2 * eye, self.dt * eye])
        # Transposes kept contiguous: x @ A.T is the batched form of A x.
        self._At = np.ascontiguousarray(self.A.T)
        self._Bt = np.ascontiguousarray(self.B.T)

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return x @ self._At + u @ self._Bt

    def __repr__(self) -> str:
        return f"DoubleIntegrator(dt={self.dt})"
