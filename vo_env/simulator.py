"""The array core: every agent's and obstacle's state in one array, stepped together.

No Python loop over agents or pairs on the hot path. The simulator knows physics and noise;
it does not know rewards or goals (the scenario and the environment do).
"""

from __future__ import annotations

import numpy as np

from vo_env.dynamics import DoubleIntegrator, Dynamics
from vo_env.noise import NoiseSpec, cholesky_psd


class World:
    """True state of ``n`` agents and ``m`` non-cooperative obstacles.

    Attributes:
        x: (n, 4) agent states [px, py, vx, vy] in m and m/s.
        frozen: (n,) bool, agents that are done and hold their position (no input, no noise).
        obstacle_pos, obstacle_vel: (m, 2) obstacle positions (m) and constant velocities (m/s).
        radii: (n + m,) radii of all entities, agents first, m.
    """

    def __init__(
        self,
        starts: np.ndarray,
        agent_radii: np.ndarray,
        obstacle_starts: np.ndarray,
        obstacle_velocities: np.ndarray,
        obstacle_radii: np.ndarray,
        dynamics: Dynamics | None = None,
        noise: NoiseSpec | None = None,
        dt: float = 0.05,
    ) -> None:
        self.dynamics = dynamics if dynamics is not None else DoubleIntegrator(dt)
        self.noise = noise if noise is not None else NoiseSpec.paper()
        self.dt = self.dynamics.dt
        self._starts = np.asarray(starts, float)
        self._obstacle_starts = np.asarray(obstacle_starts, float).reshape(-1, 2)
        self.obstacle_vel = np.asarray(obstacle_velocities, float).reshape(-1, 2).copy()
        self.radii = np.concatenate([np.asarray(agent_radii, float), np.asarray(obstacle_radii, float)])
        self.n = len(self._starts)
        self.m = len(self._obstacle_starts)
        self._process_factor = cholesky_psd(self.noise.step_covariance(self.dt))
        self.reset()

    def reset(self) -> None:
        self.x = np.zeros((self.n, 4))
        self.x[:, :2] = self._starts
        self.frozen = np.zeros(self.n, dtype=bool)
        self.obstacle_pos = self._obstacle_starts.copy()
        self.time_step = 0

    def step(self, u: np.ndarray, rng: np.random.Generator) -> None:
        """Advance one sampling time under inputs ``u`` (n, 2) in m/s^2 (rows of frozen agents ignored).

        Noise is drawn for every agent every step (frozen or not) so that the random stream, and
        therefore every later draw, does not depend on which agents are done.
        """
        w = self.noise.standard_normal(rng, (self.n, 4)) @ self._process_factor.T
        x_next = self.dynamics.step(self.x, u) + w
        if self.frozen.any():
            live = ~self.frozen
            self.x[live] = x_next[live]
        else:
            self.x[...] = x_next
        if self.m:
            self.obstacle_pos = self.obstacle_pos + self.dt * self.obstacle_vel
        self.time_step += 1

    def freeze(self, mask: np.ndarray) -> None:
        """Agents in ``mask`` hold their current position from now on (velocity set to zero)."""
        new = mask & ~self.frozen
        self.x[new, 2:] = 0.0
        self.frozen |= mask

    @property
    def positions(self) -> np.ndarray:
        """(n + m, 2) positions of all entities, agents first."""
        return np.vstack([self.x[:, :2], self.obstacle_pos])

    @property
    def velocities(self) -> np.ndarray:
        """(n + m, 2) velocities of all entities, agents first."""
        return np.vstack([self.x[:, 2:], self.obstacle_vel])
