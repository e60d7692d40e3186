"""ORCA baseline (optimal reciprocal collision avoidance) through ``pyrvo``, the C++ RVO2 library.

Each live agent decides alone, from its own measurements only (``infos``; never the true state):
per agent and step one RVO2 problem is built with the host at its measured state and each
measured neighbour within ``neighbor_dist`` as an RVO2 agent at its measured position and
velocity. RVO2 computes the host's ORCA velocity ``v_new`` (the velocity closest to the preferred
one that satisfies one ORCA half-plane per neighbour and ``|v| <= max_speed``); the neighbours'
own ORCA velocities are not computed (``maxNeighbors = 0`` for them) and would be discarded
anyway. Because every agent sees a different noisy world, no two agents share a problem: one
``RVOSimulator`` object is reused for every decision, its agents overwritten in place (slot 0 the
host, slots 1.. the neighbours, unused slots parked far away), and problems are built in
host-relative coordinates (RVO2 computes in float32). ``pyrvo``'s ``clear_agents`` is not used:
RVO2's k-d tree keeps pointers to the deleted agents (a use-after-free that gave wrong
velocities in a test run), so the pool only ever grows.

Preferred velocity: ``v_pref = v_ref + k_p (p_ref - p)`` from the next reference state
(``reference[1]``, or ``reference[0]`` when the horizon is 0), capped at ``max_speed``, and
turned clockwise by ``pref_rotation`` while any neighbour is in range (symmetry breaking).
Action: the acceleration that reaches ``v_new`` in one step, ``u = (v_new - v) / dt``, clipped to
the action box. If RVO2 returns a non-finite velocity, or the own measured state is not finite,
the agent brakes, ``u = clip(-v / dt)`` (zero where that is not finite either), and reports
``fallback``. Telemetry per agent in ``last_info``: ``solve_ms`` (wall time of its decision, with
its share of the batched host-side work), ``fallback``, ``n_neighbors`` (neighbours handed to
RVO2, capped at ``max_neighbors``), ``v_pref``, ``v_orca`` (m/s) and ``responsibility_reduced``.

Non-cooperative neighbours (obstacles, and agents that have finished and hold position: the
``active`` flag of ``infos[agent]["neighbors"]``, or ``is_agent`` when it is absent) do not avoid
anyone, but RVO2 has no per-neighbour responsibility: its ORCA half-plane for neighbour j is
``(v - (v_i + u/2)) . n >= 0``, the host taking half of the smallest change ``u`` of the
relative velocity that leaves the truncated velocity obstacle. This policy gives the host a
responsibility ``rho`` (``obstacle_responsibility``, default 1: the whole change) by handing
RVO2 a shifted neighbour velocity ``v_j + (2 rho - 1) u``, with ``u`` computed here exactly as
RVO2 computes it (``orca_u``). The shift moves the relative velocity along the same projection
normal, so RVO2's own ``u`` for the shifted velocity is ``2 rho u`` and its half-plane becomes
``(v - (v_i + rho u)) . n >= 0``. That holds whenever the projection onto the velocity obstacle
boundary is stable along that normal (always outside the cone; inside, unless the shifted point
crosses to the other leg or the cut-off disc's centre); when it is not, the shift is halved
until it is (at worst no shift, i.e. plain reciprocal ORCA), and the agent's telemetry counts
it in ``responsibility_reduced``. ``obstacle_responsibility=0.5`` gives plain RVO2 behaviour.

ORCA with the radius as given collides under this noise: ORCA is a
deterministic method with no model of measurement or process noise. ``radius_margin`` (added to
every radius) is the usual remedy; the default keeps the given radii.
"""

from __future__ import annotations

import time

import numpy as np

from baselines.policy import Policy
from vo_env.validation import integer

try:
    import pyrvo
except ImportError as exc:  # pragma: no cover - pyrvo is a declared dependency
    raise ImportError("the ORCA baseline needs the 'pyrvo' package (pip install pyrvo)") from exc


def orca_u(
    rel_pos: np.ndarray, rel_vel: np.ndarray, radius: np.ndarray, time_horizon: float, dt: float
) -> np.ndarray:
    """RVO2's smallest relative-velocity change ``u`` that leaves the truncated velocity obstacle.

    The same case analysis as ``RVO::Agent::computeNewVelocity`` (cut-off circle, left/right leg,
    or, when already overlapping, the cut-off circle of one time step), vectorised, in float64.

    Args:
        rel_pos: (k, 2) neighbour position minus host position, m.
        rel_vel: (k, 2) host velocity minus neighbour velocity, m/s.
        radius: (k,) combined radii, m.
        time_horizon: ORCA time horizon tau, s. dt: time step, s.

    Returns:
        (k, 2) u, m/s; zero where RVO2's formula is undefined (coincident cut-off centre).
    """
    p = np.asarray(rel_pos, dtype=float).reshape(-1, 2)
    v = np.asarray(rel_vel, dtype=float).reshape(-1, 2)
    r = np.broadcast_to(np.asarray(radius, dtype=float), (len(p),))
    dist_sq = np.einsum("ij,ij->i", p, p)
    r_sq = r * r
    colliding = dist_sq <= r_sq
    u = np.zeros_like(p)

    def towards_circle(w: np.ndarray, rad: np.ndarray) -> np.ndarray:
        wl = np.linalg.norm(w, axis=1)
        ok = wl > 0
        out = np.zeros_like(w)
        out[ok] = ((rad[ok] - wl[ok]) / wl[ok])[:, None] * w[ok]
        return out

    inv_tau = 1.0 / time_horizon
    w = v - inv_tau * p
    w_sq = np.einsum("ij,ij->i", w, w)
    dot = np.einsum("ij,ij->i", w, p)
    cutoff = ~colliding & (dot < 0) & (dot * dot > r_sq * w_sq)
    legs = ~colliding & ~cutoff
    if cutoff.any():
        u[cutoff] = towards_circle(w[cutoff], r[cutoff] * inv_tau)
    if legs.any():
        pl, rl, wl, vl = p[legs], r[legs], w[legs], v[legs]
        dsq = dist_sq[legs]
        leg = np.sqrt(np.maximum(dsq - rl * rl, 0.0))
        px, py = pl[:, 0], pl[:, 1]
        left = px * wl[:, 1] - py * wl[:, 0] > 0
        d_left = np.stack([px * leg - py * rl, px * rl + py * leg], axis=1)
        d_right = -np.stack([px * leg + py * rl, -px * rl + py * leg], axis=1)
        d = np.where(left[:, None], d_left, d_right) / dsq[:, None]
        u[legs] = np.einsum("ij,ij->i", vl, d)[:, None] * d - vl
    if colliding.any():
        inv_dt = 1.0 / dt
        u[colliding] = towards_circle(v[colliding] - inv_dt * p[colliding], r[colliding] * inv_dt)
    return u


def _parking(slot: int) -> tuple[float, float]:
    """Where unused RVO2 slots wait: far from the host at the origin, and from each other."""
    return (1.0e4 + 10.0 * slot, 1.0e4)


class ORCAPolicy(Policy):
    """ORCA (RVO2 via ``pyrvo``) toward the reference, one decision per agent from its own measurements.

    Args:
        time_horizon: ORCA time horizon tau, s (default 2.0): neighbours are avoided for
            collisions predicted within tau.
        neighbor_dist: only measured neighbours within this centre distance count, m (default 3.0;
            the env's sensing radius is 3 m too).
        max_neighbors: at most this many (the nearest) neighbours count (default 10).
        max_speed: speed cap of the ORCA velocity, m/s. ``None`` (default): twice the agent's
            reference speed (the largest reference speed it has seen this episode), at least
            ``min_speed``.
        min_speed: lower bound of the automatic speed cap, m/s (default 0.5).
        radius_margin: added to every radius (host and neighbours), m (default 0.0).
        k_p: position gain of the preferred velocity, 1/s (default 1.0).
        obstacle_responsibility: share of the avoidance the host takes for non-cooperative
            neighbours (obstacles, finished agents), in [0.5, 1] (default 1.0; 0.5 = plain
            reciprocal RVO2). See the module docstring.
        pref_rotation: when any neighbour is within ``neighbor_dist``, the preferred velocity is
            turned clockwise by this angle, rad (default 0.01; 0 disables): a "pass on the right"
            convention that breaks the perfectly symmetric deadlocks of noiseless swaps (8- and
            16-agent circle swaps never finish without it). RVO2's own examples add a random
            1e-4 m/s perturbation instead, which does not break these. Larger angles (0.02 and
            up) made noiseless paper4 graze by 1-3 mm: noiseless ORCA passes at exactly
            r_i + r_j, and the velocity lag of the clipped acceleration decides the rest.
    """

    name = "orca"

    def __init__(
        self,
        time_horizon: float = 2.0,
        neighbor_dist: float = 3.0,
        max_neighbors: int = 10,
        max_speed: float | None = None,
        min_speed: float = 0.5,
        radius_margin: float = 0.0,
        k_p: float = 1.0,
        obstacle_responsibility: float = 1.0,
        pref_rotation: float = 0.01,
    ) -> None:
        super().__init__()
        for key, value in (("time_horizon", time_horizon), ("neighbor_dist", neighbor_dist),
                           ("min_speed", min_speed)):  # fmt: skip
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{key} must be a finite number > 0, got {value!r}")
        if max_speed is not None and (not np.isfinite(max_speed) or max_speed <= 0):
            raise ValueError(f"max_speed must be None or a finite number > 0, got {max_speed!r}")
        integer("max_neighbors", max_neighbors, minimum=0)
        if not np.isfinite(radius_margin) or radius_margin < 0:
            raise ValueError(f"radius_margin must be a finite number >= 0, got {radius_margin!r}")
        if not np.isfinite(k_p) or k_p < 0:
            raise ValueError(f"k_p must be a finite number >= 0, got {k_p!r}")
        if not np.isfinite(pref_rotation) or abs(pref_rotation) >= np.pi / 2:
            raise ValueError(f"pref_rotation must be a finite angle in (-pi/2, pi/2), got {pref_rotation!r}")
        if not 0.5 <= obstacle_responsibility <= 1.0:
            raise ValueError(f"obstacle_responsibility must be in [0.5, 1], got {obstacle_responsibility!r}")
        self.time_horizon = float(time_horizon)
        self.neighbor_dist = float(neighbor_dist)
        self.max_neighbors = int(max_neighbors)
        self.max_speed = None if max_speed is None else float(max_speed)
        self.min_speed = float(min_speed)
        self.radius_margin = float(radius_margin)
        self.k_p = float(k_p)
        self.obstacle_responsibility = float(obstacle_responsibility)
        self.pref_rotation = float(pref_rotation)
        c, sn = np.cos(self.pref_rotation), np.sin(self.pref_rotation)
        self._turn_right = np.array([[c, sn], [-sn, c]])  # clockwise by pref_rotation
        self._sim = pyrvo.RVOSimulator()
        self._slots = 0  # RVO2 agents in self._sim (slot 0: host)
        self._used = 0  # neighbour slots filled by the last decision
        self._ref_speed: dict[str, float] = {}

    def reset(self, env, seed: int | None = None) -> None:
        super().reset(env, seed)
        self._ref_speed = {}

    def __getstate__(self) -> dict:  # the RVO2 simulator is rebuilt, not pickled (process workers)
        state = self.__dict__.copy()
        state.update(_sim=None, _slots=0, _used=0)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._sim = pyrvo.RVOSimulator()

    def act(self, observations, infos):
        agents = list(observations)
        if not agents:
            self.last_info = {}
            return {}
        t0 = time.perf_counter()
        # host-side quantities for every agent at once (the per-agent loop holds only what differs)
        x = np.array([infos[a]["state"] for a in agents], dtype=float).reshape(len(agents), 4)
        refs = [np.asarray(infos[a]["reference"], dtype=float) for a in agents]
        ref = np.array([r[1] if len(r) > 1 else r[0] for r in refs])
        vmax = self._speed_caps(agents, refs)
        v_pref = ref[:, 2:] + self.k_p * (ref[:, :2] - x[:, :2])
        speed = np.linalg.norm(v_pref, axis=1)
        over = speed > vmax
        v_pref[over] *= (vmax[over] / speed[over])[:, None]
        shared_ms = 1e3 * (time.perf_counter() - t0) / len(agents)

        v_new = np.zeros((len(agents), 2))
        info: dict = {}
        for i, agent in enumerate(agents):
            t1 = time.perf_counter()
            v_new[i], tele = self._decide(infos[agent], x[i], float(vmax[i]), v_pref[i])
            tele["solve_ms"] = shared_ms + 1e3 * (time.perf_counter() - t1)
            info[agent] = tele
        t2 = time.perf_counter()
        dt = np.array([float(infos[a]["dt"]) for a in agents])
        bad = ~np.all(np.isfinite(v_new), axis=1) | ~np.all(np.isfinite(x), axis=1)
        v_new[bad] = 0.0  # brake
        u = self.clip((v_new - x[:, 2:]) / dt[:, None])
        broken = ~np.all(np.isfinite(u), axis=1)  # non-finite own measurement: nothing sensible to do
        u[broken] = 0.0
        tail_ms = 1e3 * (time.perf_counter() - t2) / len(agents)
        for i, agent in enumerate(agents):
            tele = info[agent]
            tele["fallback"] = bool(bad[i] or broken[i])
            tele["v_orca"] = v_new[i]
            tele["solve_ms"] += tail_ms
        self.last_info = info
        return dict(zip(agents, u, strict=True))

    # ------------------------------------------------------------------ one decision
    def _speed_caps(self, agents: list[str], refs: list[np.ndarray]) -> np.ndarray:
        if self.max_speed is not None:
            return np.full(len(agents), self.max_speed)
        try:
            r = np.stack(refs)[:, :, 2:]  # (n, H+1, 2); references share one horizon
            seen = np.sqrt(np.max(np.einsum("ijk,ijk->ij", r, r), axis=1, initial=0.0))
        except ValueError:  # ragged horizons
            seen = np.array([np.max(np.linalg.norm(r[:, 2:], axis=1), initial=0.0) for r in refs])
        caps = np.empty(len(agents))
        for i, agent in enumerate(agents):
            best = max(self._ref_speed.get(agent, 0.0), float(seen[i]))
            self._ref_speed[agent] = best
            caps[i] = max(2.0 * best, self.min_speed)
        return caps

    def _decide(self, inf: dict, x: np.ndarray, vmax: float, v_pref: np.ndarray) -> tuple[np.ndarray, dict]:
        """RVO2's velocity for one host from its own infos (non-finite if RVO2 fails), and telemetry."""
        dt = float(inf["dt"])
        v = x[2:]
        nb = inf["neighbors"]
        states = np.asarray(nb["states"], dtype=float).reshape(-1, 4)
        rel_pos = states[:, :2] - x[:2]
        near = np.einsum("ij,ij->i", rel_pos, rel_pos) < self.neighbor_dist**2
        rel_pos, nb_vel = rel_pos[near], states[near, 2:]
        radii = np.asarray(nb["radii"], dtype=float).reshape(-1)[near] + self.radius_margin
        passive = ~np.asarray(nb.get("active", nb["is_agent"]), dtype=bool).reshape(-1)[near]
        r_host = float(inf["radius"]) + self.radius_margin

        if self.pref_rotation and len(rel_pos):
            v_pref = self._turn_right @ v_pref
        reduced = 0
        if self.obstacle_responsibility > 0.5 and passive.any():
            shift, reduced = self._responsibility_shift(
                rel_pos[passive], v - nb_vel[passive], r_host + radii[passive], dt
            )
            nb_vel[passive] += shift  # nb_vel is a fresh array (boolean indexing copies)
        v_new = self._solve(dt, r_host, vmax, v, v_pref, rel_pos, nb_vel, radii)
        tele = {
            "n_neighbors": int(min(len(rel_pos), self.max_neighbors)),
            "v_pref": v_pref,
            "responsibility_reduced": reduced,
        }
        return v_new, tele

    def _solve(self, dt, r_host, vmax, v, v_pref, rel_pos, nb_vel, radii) -> np.ndarray:
        """RVO2's new host velocity (2,) for one host-relative problem (may be non-finite)."""
        sim = self._sim
        th, nd = self.time_horizon, self.neighbor_dist
        m = len(rel_pos)
        while self._slots < m + 1:  # grow the pool; new slots start parked
            k = self._slots
            sim.add_agent(_parking(k), nd, self.max_neighbors if k == 0 else 0, th, th, 0.1, 1.0, (0.0, 0.0))
            self._slots += 1
        sim.set_time_step(dt)
        sim.set_agent_position(0, (0.0, 0.0))
        sim.set_agent_velocity(0, (float(v[0]), float(v[1])))
        sim.set_agent_pref_velocity(0, (float(v_pref[0]), float(v_pref[1])))
        sim.set_agent_radius(0, r_host)
        sim.set_agent_max_speed(0, vmax)
        for k, (p, w, r) in enumerate(zip(rel_pos.tolist(), nb_vel.tolist(), radii.tolist(), strict=True), 1):
            sim.set_agent_position(k, p)
            sim.set_agent_velocity(k, w)
            sim.set_agent_radius(k, r)
        for k in range(m + 1, self._used + 1):  # park the slots this problem does not use
            sim.set_agent_position(k, _parking(k))
            sim.set_agent_velocity(k, (0.0, 0.0))
        self._used = m
        sim.do_step()
        return np.array(sim.get_agent_velocity(0).to_tuple(), dtype=float)

    def _responsibility_shift(
        self, rel_pos: np.ndarray, rel_vel: np.ndarray, radius: np.ndarray, dt: float
    ) -> tuple[np.ndarray, int]:
        """Neighbour-velocity shifts (k, 2) that make RVO2's half-plane take ``rho`` of ``u``.

        Returns the shifts and how many neighbours needed a smaller shift than ``2 rho - 1``.
        """
        th = self.time_horizon
        u = orca_u(rel_pos, rel_vel, radius, th, dt)
        target = 2.0 * self.obstacle_responsibility - 1.0
        shift = np.zeros_like(u)
        pending = np.ones(len(u), dtype=bool)
        reduced = np.zeros(len(u), dtype=bool)
        for s in (target, target / 2, target / 4, target / 8):
            idx = np.flatnonzero(pending)
            if not len(idx):
                break
            # RVO2 sees relative velocity rel_vel - s u; its u must then be (1 + s) u
            u2 = orca_u(rel_pos[idx], rel_vel[idx] - s * u[idx], radius[idx], th, dt)
            err = np.linalg.norm(u2 - (1.0 + s) * u[idx], axis=1)
            ok = err <= 1e-6 + 1e-3 * np.linalg.norm(u[idx], axis=1)
            shift[idx[ok]] = s * u[idx[ok]]
            pending[idx[ok]] = False
            reduced[idx] |= s != target
        reduced |= pending  # left unshifted: plain reciprocal ORCA
        return shift, int(reduced.sum())
