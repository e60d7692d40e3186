"""The certified shield: the one-step VO filter plus a backup that must stay possible (docs/design.md s.8).

Every call, after the VO filter of :class:`~baselines.shield.VOShield`, each agent's action is
checked by :func:`~baselines.vo.backup.check_paths`: from the state the action leads to, some
backup of the family (brake at once, or swerve for ``flee_time`` and brake) must keep every
tracked neighbour out of the chance-constrained contact distance for ``backup_time`` seconds.

Neighbour model: entities that are not filtered in the same call keep their estimated velocity
(movers, static discs, finished agents). The agents of the call are decided in order; toward
agent ``j`` the host takes the path ``j`` committed to: the backup it chose this call if it was
decided before the host, else the remainder of the backup it stored on the last call (what it
executes if it finds nothing better, so the pair's two checks use the same two paths); an agent
with neither is taken at constant velocity for one step and then braking, with the margin of
:func:`~baselines.vo.backup.input_spread` for the input of that step. That model is used with
``certify_agents=True``. By default (``certify_agents=False``) the agents of the call are left
out of the certificate altogether: full responsibility toward neighbours that do not avoid,
reciprocity through the filter's rows toward those that run this shield; ``certified`` then
means certified toward the others, and the rows rank next (a certified action that meets
them, else the one that violates them least; an uncertified step takes the least risk among
the candidates that meet them, if any does).

Order of choice per agent:

1. the filter's action (the proposal if it passed, else the correction), if it is certified
   (its own status: ``"pass"``, ``"projected"`` or ``"softened"``);
2. the certified action nearest the proposal among braking, blends of the proposal and of the
   correction toward braking, and a ``grid x grid`` lattice of the input box, preferring those
   that satisfy the VO rows (status ``"certified"``; one that does not: ``"softened"``);
3. if none is certified: the stored backup, executed in feedback on the measured velocity, if
   what remains of it is still certified under the model of now (status ``"backup"``);
4. otherwise (no stored backup, or its assumptions broke: a neighbour appeared, a mover
   turned) the candidate of least risk, reported as ``"uncertified"`` (``certified=False``).

Never a silently softened filter: every applied action is certified, the execution of a
certified backup, or reported as outside the guarantee.

Telemetry per agent (added to :attr:`VOShield.last_info`): ``certified`` (the applied action
is certified), ``backup`` (a backup is being executed), ``risk`` (union-bound contact
probability of this step under the Gaussian model, :func:`~baselines.vo.backup.step_risk`) and
``risk_spent`` (its sum over the episode so far: a bound on the probability that this agent has
touched anyone).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from baselines.shield import SAFE_TOL, VOShield
from baselines.vo.backup import (
    BACKUP_TIME,
    FLEE_TIME,
    N_BACKUP_DIRECTIONS,
    backup_input,
    backup_plans,
    check_paths,
    follow_backups,
    input_spread,
    neighbor_paths,
    noise_tables,
    relative_sigma,
    step_risk,
)
from baselines.vo.settings import VOSettings
from vo_env.validation import flag, integer, number, positive

__all__ = ["GRID", "CertifiedShield"]

#: Lattice points per axis of the input box searched when neither proposal nor correction certifies.
GRID = 7
#: Fractions of the way from the proposal (and from the correction) toward braking, also searched.
BLENDS = (0.25, 0.5, 0.75)


class CertifiedShield(VOShield):
    """The one-step VO shield with certified backups (see the module docstring).

    Args:
        settings, **options: as :class:`~baselines.shield.VOShield` (``horizon`` must be 1).
        backup_time: s, > 0, how long each backup is checked; it must leave time to stop
            (a backup ends at rest if the speed is at most ``a_max (backup_time - flee_time)``).
        flee_time: s, in [0, backup_time), how long a swerving backup accelerates.
        n_directions: swerve directions (0..64; 0 leaves braking as the only backup).
        grid: lattice points per axis (2..41) searched when the proposal and the filter's
            correction are not certified.
        certify_agents: certify toward the agents filtered in the same call too (True), or only
            toward neighbours that do not avoid (False, the default: movers, static discs,
            finished agents; toward agents that run this shield the filter's reciprocal VO rows
            are the constraint, each side taking its share, and among certified actions the one
            that violates them least is taken).
    """

    name = "vo-shield-certified"
    suffix = "+certified"

    def __init__(
        self,
        settings: VOSettings | None = None,
        *,
        backup_time: float = BACKUP_TIME,
        flee_time: float = FLEE_TIME,
        n_directions: int = N_BACKUP_DIRECTIONS,
        grid: int = GRID,
        certify_agents: bool = False,
        **options: Any,
    ) -> None:
        super().__init__(settings, **options)
        if self.horizon != 1:
            raise ValueError(f"CertifiedShield certifies the one-step filter: horizon must be 1, "
                             f"got {self.horizon}")  # fmt: skip
        self.backup_time = positive("backup_time", backup_time, maximum=60.0, unit="s")
        self.flee_time = number("flee_time", flee_time, minimum=0.0, maximum=60.0, unit="s")
        if self.flee_time >= self.backup_time:
            raise ValueError(f"flee_time ({self.flee_time} s) must be shorter than backup_time "
                             f"({self.backup_time} s)")  # fmt: skip
        self.n_directions = integer("n_directions", n_directions, minimum=0, maximum=64)
        self.grid = integer("grid", grid, minimum=2, maximum=41)
        self.certify_agents = flag("certify_agents", certify_agents)

    def settings(self) -> dict[str, Any]:
        certify_settings = {"backup_time": self.backup_time, "flee_time": self.flee_time,
                            "n_directions": self.n_directions, "grid": self.grid,
                            "certify_agents": self.certify_agents}  # fmt: skip
        return {**super().settings(), "certify": certify_settings}

    def reset(self, env, seed: int | None = None) -> None:
        super().reset(env, seed)
        self._steps = max(1, round(self.backup_time / self.dt))
        self._flee_steps = round(self.flee_time / self.dt)
        self._margin = float(self._builder_options["safety_margin"])
        self._noise_tables = noise_tables(self.noise, self.dt, self._steps)  # fixed for the episode
        axis = np.linspace(-self.u_max, self.u_max, self.grid)
        self._lattice = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1).reshape(-1, 2)
        #: agent index -> (backup index, its next step): the backup promised by the last certified step
        self._backups: dict[int, tuple[int, int]] = {}
        self._risk_spent = np.zeros(env.scenario.n_agents)

    # ------------------------------------------------------------------ the hook
    def _plans(self, x0: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """(A, C, B, S+1, 2) backup paths (m) after inputs (A, C, 2) from states x0 (A, 4)."""
        x1 = x0[:, None] @ self._A.T + inputs @ self._B.T
        return backup_plans(x1, self._steps, self.dt, self.u_max, self.n_directions, self._flee_steps)

    def _certify(self, hosts, x0, radius, nb, u_c, out, status, slack) -> list[dict[str, Any]]:
        A = len(hosts)
        # the certificate's model: agents filtered in this call run this shield; the filter's own
        # ``active`` also drops neighbours it softened last step
        # per entity id (and a last False entry for empty slots, id -1): filtered in this call
        in_call = np.zeros(len(self.neighbors.radii) + 1, dtype=bool)
        in_call[hosts] = True
        active = nb.valid & in_call[nb.ids]
        if self.certify_agents:
            nb, need = replace(nb, active=active), np.ones(A, dtype=bool)
        else:  # the agents of the call are left to the filter's rows: the certificate sees the others
            nb = replace(nb, valid=nb.valid & ~active, active=np.zeros_like(active))
            # the hosts with anything to be certified against; the others' braking meets nothing
            need = nb.valid.any(axis=1)
        rows = np.flatnonzero(need)
        for row in np.flatnonzero(~need):
            self._backups[int(hosts[row])] = (0, 0)
        certified, executing, risk = ~need, np.zeros(A, dtype=bool), np.zeros(A)
        if len(rows):
            sub = nb if len(rows) == A else nb.take(rows)
            decided = (certified, executing, risk)
            self._certify_rows(rows, hosts, x0, radius, sub, u_c, out, status, slack, *decided)
        self._risk_spent[hosts] += risk
        return [{"certified": bool(certified[row]), "backup": bool(executing[row]), "risk": float(risk[row]),
                 "risk_spent": float(self._risk_spent[hosts[row]])} for row in range(A)]  # fmt: skip

    def _certify_rows(self, rows, hosts, x0, radius, nb, u_c, out, status, slack, certified, executing, risk):
        """Decide the hosts ``rows`` in order (``nb``: their neighbour sets, one per row), writing
        ``out``, ``status``, ``slack``, ``certified``, ``executing`` and ``risk`` in place."""
        xs = x0[rows]
        paths = neighbor_paths(nb, self._steps, self.dt, self.u_max)
        sigma = relative_sigma(xs, nb, self.noise, self.dt, self._steps, self.u_max, self._noise_tables)
        spread = input_spread(nb, self._steps, self.dt, self.u_max)
        # every agent's committed path: the backup it stored last step, executed from its state now
        committed: dict[int, np.ndarray] = {}
        # (only agents of the call are modelled by them: without any in the certificate, none needed)
        holders = [row for row in rows if int(hosts[row]) in self._backups] if nb.active.any() else []
        if holders:
            b, start = np.array([self._backups[int(hosts[row])] for row in holders]).T
            followed = follow_backups(x0[holders], b, start, self._steps, self.dt, self.u_max,
                                      self.n_directions, self._flee_steps)  # fmt: skip
            committed = {int(hosts[row]): followed[i] for i, row in enumerate(holders)}
        kept = out[rows].copy()  # what the filter applies (``u_c`` itself where the proposal passed)
        plans = self._plans(xs, kept[:, None])
        g, h = self.last_rows["g"], self.last_rows["h"]
        for i, row in enumerate(rows):  # in order: each agent is certified against the choices made before it
            for k in np.flatnonzero(nb.active[i]):
                j = int(nb.ids[i, k])
                if j in committed:  # decided this call, or holding a backup it will execute if it must
                    paths[i, k], spread[i, k] = committed[j], 0.0
            host = int(hosts[row])
            one = np.array([i])
            model = (paths[one], sigma[one], spread[one])
            u, status[row], certified[row], executing[row], backup, path = self._choose(
                row, host, x0, radius, nb.take(one), model, u_c, kept[i], status[row], plans[one]
            )
            out[row] = u
            slack[row] = max(0.0, float(np.max(h[row] - g[row] @ u, initial=0.0)))
            if executing[row]:  # the stored backup, one step further; others already assumed it
                b, step = self._backups[host]
                self._backups[host] = (b, step + 1)
            elif certified[row]:
                self._backups[host] = (backup, 0)
                committed[host] = path
            else:  # uncertified: no promise to keep; neighbours deciding later model it as braking
                self._backups.pop(host, None)
                committed.pop(host, None)
        x1 = xs @ self._A.T + out[rows] @ self._B.T
        risk[rows] = step_risk(x1, radius[rows], nb, paths, sigma)  # toward the neighbours certified against

    def _choose(self, row, host, x0, radius, nb, model, u_c, kept, status, plans):
        """``(u, status, certified, executing, backup, path)`` of one agent (module docstring, steps 1-4).

        ``kept`` (2,) is the filter's action and ``plans`` (1, 1, B, S+1, 2) its backups; ``path``
        (S+1, 2) is the chosen backup's (None unless a new one is certified).
        """
        sel = np.flatnonzero(nb.valid[0])  # only the slots in use (most of K are empty)
        if not len(sel):  # nothing to meet: braking is a backup of everything
            return kept, status, True, False, 0, plans[0, 0, 0]
        nb = nb.slots(sel)
        model = tuple(m[:, sel] for m in model)
        x0r, radius_r = x0[row : row + 1], radius[row : row + 1]
        q, margin = self._barrier_q, self._margin
        first = check_paths(plans, x0r, radius_r, nb, *model, q, margin)
        if first.certified[0, 0]:
            b = int(first.backup[0, 0])
            return kept, status, True, False, b, plans[0, 0, b]
        brake = np.clip(-x0[row, 2:] / self.dt, -self.u_max, self.u_max)
        blends = [(1 - a) * u + a * brake for u in (u_c[row], kept) for a in BLENDS]
        cand = np.concatenate([brake[None], np.array(blends), self._lattice])  # (C, 2)
        searched = self._plans(x0r, cand[None])
        check = check_paths(searched, x0r, radius_r, nb, *model, q, margin)
        ok = check.certified[0]
        g, h = self.last_rows["g"][row], self.last_rows["h"][row]
        violation = np.max(h[None] - cand @ g.T, axis=1, initial=0.0)
        if ok.any():
            keeps_rows = ok & (violation <= SAFE_TOL)
            if keeps_rows.any():
                pool = np.flatnonzero(keeps_rows)
            elif self.certify_agents:
                pool = np.flatnonzero(ok)
            else:  # the rows are all that protects toward agents of the call: violate them least
                pool = np.flatnonzero(ok & (violation <= violation[ok].min() + SAFE_TOL))
            c = int(pool[np.argmin(np.linalg.norm(cand[pool] - u_c[row], axis=1))])
            b = int(check.backup[0, c])
            return cand[c], "certified" if keeps_rows.any() else "softened", True, False, b, searched[0, c, b]
        stored = self._backups.get(host)
        if stored is not None:  # execute it while its certificate still holds under the model of now
            b, step = stored
            rest = follow_backups(x0r, np.array([b]), np.array([step]), self._steps, self.dt, self.u_max,
                                  self.n_directions, self._flee_steps)  # fmt: skip
            if check_paths(rest[:, None, None], x0r, radius_r, nb, *model, q, margin).certified[0, 0]:
                u = backup_input(
                    x0[row, 2:], b, step, self.dt, self.u_max, self.n_directions, self._flee_steps
                )
                return u, "backup", True, True, b, None
        # outside the guarantee (no backup yet, or its assumptions broke): the least-risk candidate
        # (without certify_agents the risk counts only the others: among those keeping the rows)
        risk = np.concatenate([first.risk[0], check.risk[0]])
        options = np.concatenate([kept[None], cand])
        if not self.certify_agents:
            off_rows = np.concatenate([[np.max(h - g @ kept, initial=0.0)], violation]) > SAFE_TOL
            if not off_rows.all():
                risk = np.where(off_rows, np.inf, risk)
        u = options[int(np.argmin(risk))]
        return u, "uncertified", False, False, -1, None
