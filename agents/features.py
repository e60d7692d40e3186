"""What a learned policy sees: the env's observation, encoded for a neural network.

Two encodings of the env's observation layout (11 own entries, then 6 per neighbour slot; the
table in :mod:`vo_env.env`), both of the same size, so a model's input size still says its
number of neighbour slots:

``"scaled"`` (the default, and the encoding of models saved without a ``features`` setting):
    every entry divided by a fixed physical scale (:func:`observation_scale`: lengths by 4 m,
    velocities by 1 m/s, radii by 0.1 m), absolute positions included.

``"ego"`` (:func:`ego_features`): what does not depend on where the scene lies or how large it
    is, plus each neighbour's time to collision:

    ======  =====================================================================================
    entry   own features
    ======  =====================================================================================
    0-1     unit vector toward the goal (0 at the goal)
    2-3     own velocity / V
    4       goal distance d as d / (d + L), in [0, 1)
    5       own speed / V
    6-7     offset to the reference point / L
    8-9     reference velocity / V
    10      own radius / R
    ======  =====================================================================================

    ======  =====================================================================================
    entry   per neighbour slot (all 0 in an empty slot)
    ======  =====================================================================================
    0-1     unit vector toward the neighbour
    2       proximity (r_i + r_j) / max(distance, r_i + r_j), in (0, 1]; 1 in contact
    3-4     neighbour's velocity relative to the agent / V
    5       urgency min(1 / TTC, 10 / s) / (10 / s), in [0, 1]: TTC the time until the discs touch
            at the current velocities (:func:`baselines.vo.geometry.time_to_collision`)
    ======  =====================================================================================

    with L, V, R the length, velocity and radius scales of :class:`ObsScales`.

:class:`ObservationEncoder` is the one object that applies an encoding: the training wrappers
(:class:`agents.wrappers.ScaleObservations`, :class:`agents.batched_vec_env.BatchedVecEnv`) and
:class:`agents.sb3_policy.SB3Policy` (from the settings saved with the model) all call it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from baselines.vo.geometry import time_to_collision
from vo_env.observation import NEIGHBOR_FEATURES, SELF_FEATURES

__all__ = ["FEATURES", "MAX_URGENCY", "ObsScales", "ObservationEncoder", "ego_features", "observation_scale"]

#: the encodings an :class:`ObservationEncoder` knows
FEATURES = ("scaled", "ego")
#: 1/s, the largest urgency (1 / time to collision) before it is clipped: a contact 0.1 s ahead
MAX_URGENCY = 10.0


@dataclass(frozen=True)
class ObsScales:
    """Physical scales that observation entries are divided by."""

    length: float = 4.0  # m: positions, goal/reference/neighbour offsets
    velocity: float = 1.0  # m/s: own, reference and relative velocities
    radius: float = 0.1  # m: own and neighbour radii

    def __post_init__(self) -> None:
        for key, value in asdict(self).items():
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"ObsScales.{key} must be a positive number, got {value!r}")


def observation_scale(n_neighbors: int, scales: ObsScales = ObsScales()) -> np.ndarray:
    """Per-entry divisor (float32, shape ``(11 + 6 K,)``) for the env's observation layout."""
    L, V, R = scales.length, scales.velocity, scales.radius
    own = [L, L, V, V, L, L, L, L, V, V, R]
    neighbour = [L, L, V, V, R, 1.0]
    out = np.array(own + neighbour * int(n_neighbors), dtype=np.float32)
    assert len(out) == SELF_FEATURES + NEIGHBOR_FEATURES * int(n_neighbors)
    return out


def _unit(v: np.ndarray, norm: np.ndarray) -> np.ndarray:
    return np.where(norm[..., None] > 1e-9, v / np.maximum(norm, 1e-9)[..., None], 0.0)


def ego_features(obs: np.ndarray, scales: ObsScales = ObsScales()) -> np.ndarray:
    """The ``"ego"`` encoding (module docstring) of observations ``obs`` (..., 11 + 6 K), float32."""
    x = np.asarray(obs, dtype=np.float64)
    k, extra = divmod(x.shape[-1] - SELF_FEATURES, NEIGHBOR_FEATURES)
    if k < 0 or extra:
        raise ValueError(f"observations of size {x.shape[-1]} are not 11 + 6 K entries")
    L, V, R = scales.length, scales.velocity, scales.radius
    out = np.zeros(x.shape, dtype=np.float32)
    velocity, goal = x[..., 2:4], x[..., 4:6]
    goal_distance = np.hypot(goal[..., 0], goal[..., 1])
    out[..., 0:2] = _unit(goal, goal_distance)
    out[..., 2:4] = velocity / V
    out[..., 4] = goal_distance / (goal_distance + L)
    out[..., 5] = np.hypot(velocity[..., 0], velocity[..., 1]) / V
    out[..., 6:8] = x[..., 6:8] / L
    out[..., 8:10] = x[..., 8:10] / V
    out[..., 10] = x[..., 10] / R
    if k:
        nb = x[..., SELF_FEATURES:].reshape(*x.shape[:-1], k, NEIGHBOR_FEATURES)
        valid = nb[..., 5] > 0.5
        offset, relative_velocity = nb[..., 0:2], nb[..., 2:4]
        reach = x[..., 10][..., None] + nb[..., 4]
        distance = np.hypot(offset[..., 0], offset[..., 1])
        ttc = time_to_collision(-relative_velocity, offset, reach)
        urgency = np.minimum(np.where(ttc > 0.0, 1.0 / np.where(ttc > 0.0, ttc, 1.0), np.inf), MAX_URGENCY)
        encoded = np.concatenate(
            [
                _unit(offset, distance),
                (reach / np.maximum(distance, reach))[..., None],
                relative_velocity / V,
                (urgency / MAX_URGENCY)[..., None],
            ],
            axis=-1,
        )
        out[..., SELF_FEATURES:] = np.where(valid[..., None], encoded, 0.0).reshape(*x.shape[:-1], -1)
    return out


@dataclass(frozen=True, eq=False)  # eq=False: identity comparison (a NumPy field has no plain ==)
class ObservationEncoder:
    """An observation encoding (``features``, one of :data:`FEATURES`) for one env layout.

    Args:
        dim: observation size, 11 + 6 K.
        features: ``"scaled"`` or ``"ego"`` (module docstring).
        scales: the physical scales of both encodings.
        scale: ``"scaled"`` only, an explicit (dim,) per-entry divisor (default
            :func:`observation_scale` of ``scales``).
    """

    dim: int
    features: str = "scaled"
    scales: ObsScales = ObsScales()
    scale: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.features not in FEATURES:
            raise ValueError(f"features must be one of {FEATURES}, got {self.features!r}")
        k, extra = divmod(self.dim - SELF_FEATURES, NEIGHBOR_FEATURES)
        if k < 0 or extra:
            raise ValueError(f"observations of size {self.dim} are not 11 + 6 K entries")
        scale = observation_scale(k, self.scales) if self.scale is None else self.scale
        scale = np.asarray(scale, dtype=np.float32)
        if scale.shape != (self.dim,) or not np.all(scale > 0):
            raise ValueError(f"scale must be positive with shape ({self.dim},), got shape {scale.shape}")
        object.__setattr__(self, "scale", scale)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Encoded observations (..., dim) float32."""
        if self.features == "ego":
            return ego_features(obs, self.scales)
        return np.asarray(obs, dtype=np.float32) / self.scale

    def settings(self) -> dict[str, Any]:
        """What a saved model records to rebuild this encoder (:meth:`from_settings`)."""
        return {
            "features": self.features,
            "obs_scales": asdict(self.scales),
            "obs_scale": self.scale.tolist(),
        }

    @classmethod
    def from_settings(cls, settings: dict[str, Any], dim: int) -> ObservationEncoder | None:
        """The encoder a model's saved settings describe (None: the model saw raw observations)."""
        features = settings.get("features", "scaled")
        if features == "scaled" and settings.get("obs_scale") is None:
            return None
        scales = ObsScales(**settings["obs_scales"]) if "obs_scales" in settings else ObsScales()
        return cls(dim, features, scales, settings.get("obs_scale") if features == "scaled" else None)
