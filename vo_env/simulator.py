"""The array core: the state of B worlds of agents and obstacles, stepped in one call.

:class:`BatchedWorld` is the physics of vo-env: B worlds, each with up to N agents and M
non-cooperative obstacles, held in padded arrays and advanced together (no Python loop over
worlds, agents or pairs). :class:`World` is one scene: a :class:`BatchedWorld` with B = 1 whose
arrays it exposes without the batch axis. The PettingZoo env steps a :class:`World`, the batched
env (:mod:`vo_env.batched`) a :class:`BatchedWorld`, so both run the same physics.

The simulator knows physics and noise; it does not know rewards or goals (the scenario and the
environments do).
"""

from __future__ import annotations

import numpy as np

from vo_env.dynamics import DoubleIntegrator, Dynamics
from vo_env.noise import NoiseSpec, cholesky_psd, correlate


class BatchedWorld:
    """True state of ``B`` worlds with up to ``N`` agents and ``M`` obstacles each.

    Slots beyond a world's own counts are padding: absent (``present`` False), frozen, radius 0.

    Attributes:
        x: (B, N, 4) agent states [px, py, vx, vy] in m and m/s.
        frozen: (B, N) bool, agents that are done (or absent) and hold still (no input, no noise).
        present: (B, N) bool, slots that hold an agent of the world's scene.
        obstacle_pos, obstacle_vel: (B, M, 2) obstacle positions (m) and constant velocities (m/s).
        obstacle_present: (B, M) bool, slots that hold an obstacle of the world's scene.
        radii: (B, N + M) radii of all entity slots, agents first, m (0 for absent slots).
        time_step: (B,) int, steps since each world's last :meth:`load`.
    """

    def __init__(
        self,
        n_worlds: int,
        max_agents: int,
        max_obstacles: int,
        dynamics: Dynamics | None = None,
        noise: NoiseSpec | None = None,
        dt: float = 0.05,
    ) -> None:
        self.dynamics = dynamics if dynamics is not None else DoubleIntegrator(dt)
        self.noise = noise if noise is not None else NoiseSpec.paper()
        self.dt = self.dynamics.dt
        self.b, self.n, self.m = int(n_worlds), int(max_agents), int(max_obstacles)
        b, n, m = self.b, self.n, self.m
        self._process_factor_t = np.ascontiguousarray(cholesky_psd(self.noise.step_covariance(self.dt)).T)
        self.x = np.zeros((b, n, 4))
        self.frozen = np.ones((b, n), dtype=bool)
        self.present = np.zeros((b, n), dtype=bool)
        self.obstacle_pos = np.zeros((b, m, 2))
        self.obstacle_vel = np.zeros((b, m, 2))
        self.obstacle_present = np.zeros((b, m), dtype=bool)
        self._entity_present = np.zeros((b, n + m), dtype=bool)
        self.radii = np.zeros((b, n + m))
        self.time_step = np.zeros(b, dtype=np.int64)
        self._starts = np.zeros((b, n, 2))
        self._obstacle_starts = np.zeros((b, m, 2))

    def load(
        self,
        world: int,
        starts: np.ndarray,
        agent_radii: np.ndarray,
        obstacle_starts: np.ndarray,
        obstacle_velocities: np.ndarray,
        obstacle_radii: np.ndarray,
    ) -> None:
        """Put a scene into world ``world``: (n, 2) starts, (n,) radii, (m, 2) / (m, 2) / (m,) obstacles.

        The world starts over from its starts at rest (time step 0); ``n <= N``, ``m <= M``.
        """
        starts = np.asarray(starts, float).reshape(-1, 2)
        obstacle_starts = np.asarray(obstacle_starts, float).reshape(-1, 2)
        n, m = len(starts), len(obstacle_starts)
        if n > self.n or m > self.m:
            raise ValueError(f"world {world}: a scene of {n} agents and {m} obstacles does not fit "
                             f"{self.n} agent and {self.m} obstacle slots")  # fmt: skip
        self._starts[world] = 0.0
        self._starts[world, :n] = starts
        self._obstacle_starts[world] = 0.0
        self._obstacle_starts[world, :m] = obstacle_starts
        self.obstacle_vel[world] = 0.0
        self.obstacle_vel[world, :m] = np.asarray(obstacle_velocities, float).reshape(-1, 2)
        self.radii[world] = 0.0
        self.radii[world, :n] = np.asarray(agent_radii, float)
        self.radii[world, self.n : self.n + m] = np.asarray(obstacle_radii, float)
        self.present[world] = False
        self.present[world, :n] = True
        self.obstacle_present[world] = False
        self.obstacle_present[world, :m] = True
        self._entity_present[world] = np.concatenate([self.present[world], self.obstacle_present[world]])
        self.restart(world)

    def restart(self, world: int) -> None:
        """World ``world`` back to its scene's starts, at rest, time step 0."""
        self.x[world] = 0.0
        self.x[world, :, :2] = self._starts[world]
        self.frozen[world] = ~self.present[world]
        self.obstacle_pos[world] = self._obstacle_starts[world]
        self.time_step[world] = 0

    def step(self, u: np.ndarray, rng: np.random.Generator) -> None:
        """Advance every world one sampling time under inputs ``u`` (B, N, 2) in m/s^2.

        Rows of frozen agents are ignored. Noise is drawn for every slot every step (frozen or
        not), so the random stream, and every later draw, does not depend on who is done.
        """
        b, n = self.b, self.n
        z = self.noise.standard_normal(rng, (b, n, 4))
        w = correlate(z.reshape(b * n, 4), self._process_factor_t, overwrite=True)
        x_next = (self.dynamics.step(self.x.reshape(b * n, 4), u.reshape(b * n, 2)) + w).reshape(b, n, 4)
        if self.frozen.any():
            np.copyto(self.x, x_next, where=~self.frozen[..., None])
        else:
            self.x[...] = x_next
        if self.m:
            self.obstacle_pos += self.dt * self.obstacle_vel
        self.time_step += 1

    def freeze(self, mask: np.ndarray) -> None:
        """Agents in ``mask`` (B, N) hold their current position from now on (velocity set to zero)."""
        new = mask & ~self.frozen
        self.x[new, 2:] = 0.0
        self.frozen |= mask

    @property
    def positions(self) -> np.ndarray:
        """(B, N + M, 2) positions of all entity slots, agents first."""
        return np.concatenate([self.x[..., :2], self.obstacle_pos], axis=1)

    @property
    def velocities(self) -> np.ndarray:
        """(B, N + M, 2) velocities of all entity slots, agents first."""
        return np.concatenate([self.x[..., 2:], self.obstacle_vel], axis=1)

    @property
    def entity_present(self) -> np.ndarray:
        """(B, N + M) bool, which entity slots hold an agent or obstacle of the scene (read only)."""
        return self._entity_present


class World:
    """True state of ``n`` agents and ``m`` non-cooperative obstacles: one world of a batch.

    Attributes (views into the batch of one, so writing to them changes the world):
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
        starts = np.asarray(starts, float)
        obstacle_starts = np.asarray(obstacle_starts, float).reshape(-1, 2)
        self.n, self.m = len(starts), len(obstacle_starts)
        self.batch = BatchedWorld(1, self.n, self.m, dynamics, noise, dt)
        self.batch.load(0, starts, agent_radii, obstacle_starts, obstacle_velocities, obstacle_radii)
        self.dynamics, self.noise, self.dt = self.batch.dynamics, self.batch.noise, self.batch.dt
        self.x = self.batch.x[0]
        self.frozen = self.batch.frozen[0]
        self.obstacle_pos = self.batch.obstacle_pos[0]
        self.obstacle_vel = self.batch.obstacle_vel[0]
        self.radii = self.batch.radii[0]

    def reset(self) -> None:
        self.batch.restart(0)

    @property
    def time_step(self) -> int:
        return int(self.batch.time_step[0])

    def step(self, u: np.ndarray, rng: np.random.Generator) -> None:
        """Advance one sampling time under inputs ``u`` (n, 2) in m/s^2 (rows of frozen agents ignored)."""
        self.batch.step(u[None], rng)

    def freeze(self, mask: np.ndarray) -> None:
        """Agents in ``mask`` hold their current position from now on (velocity set to zero)."""
        self.batch.freeze(mask[None])

    @property
    def positions(self) -> np.ndarray:
        """(n + m, 2) positions of all entities, agents first."""
        return np.vstack([self.x[:, :2], self.obstacle_pos])

    @property
    def velocities(self) -> np.ndarray:
        """(n + m, 2) velocities of all entities, agents first."""
        return np.vstack([self.x[:, 2:], self.obstacle_vel])
