"""Trajectory recording for plots and animations (true state, every step)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class EpisodeLog:
    """The true trajectory of one episode.

    After :meth:`arrays` the lists become arrays: ``positions`` (T+1, n, 2) m, ``velocities``
    (T+1, n, 2) m/s, ``actions`` (T, n, 2) m/s^2, ``obstacle_positions`` (T+1, m, 2) m,
    ``references`` (T+1, n, 2) m, ``times`` (T+1,) s. ``markers`` maps a name (for example
    ``"shield_intervened"``) to a (T, n) bool array that plots can mark.
    """

    scenario_name: str
    dt: float
    goals: np.ndarray
    radii: np.ndarray
    obstacle_radii: np.ndarray
    positions: list = field(default_factory=list)
    velocities: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    obstacle_positions: list = field(default_factory=list)
    references: list = field(default_factory=list)
    markers: dict = field(default_factory=dict)

    def record(
        self, x: np.ndarray, obstacle_pos: np.ndarray, reference: np.ndarray, action: np.ndarray | None = None
    ) -> None:
        self.positions.append(x[:, :2].copy())
        self.velocities.append(x[:, 2:].copy())
        self.obstacle_positions.append(obstacle_pos.copy())
        self.references.append(reference.copy())
        if action is not None:
            self.actions.append(action.copy())

    def mark(self, name: str, values: np.ndarray) -> None:
        """Append one step of a per-agent marker (n,) bool, e.g. shield interventions."""
        self.markers.setdefault(name, []).append(np.asarray(values, bool).copy())

    @property
    def n_steps(self) -> int:
        return max(len(self.positions) - 1, 0)

    def arrays(self) -> dict[str, np.ndarray]:
        n = len(self.goals)
        out = {
            "times": np.arange(len(self.positions)) * self.dt,
            "positions": np.asarray(self.positions).reshape(-1, n, 2),
            "velocities": np.asarray(self.velocities).reshape(-1, n, 2),
            "actions": np.asarray(self.actions).reshape(-1, n, 2),
            "obstacle_positions": np.asarray(self.obstacle_positions).reshape(len(self.positions), -1, 2),
            "references": np.asarray(self.references).reshape(-1, n, 2),
            "goals": np.asarray(self.goals),
            "radii": np.asarray(self.radii),
            "obstacle_radii": np.asarray(self.obstacle_radii),
        }
        for name, values in self.markers.items():
            out[f"marker_{name}"] = np.asarray(values).reshape(-1, n)
        return out

    def save(self, path) -> None:
        """Write the arrays to a ``.npz`` file."""
        np.savez_compressed(path, scenario_name=self.scenario_name, dt=self.dt, **self.arrays())
