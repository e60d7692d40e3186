"""The perception shared by the VO-MPC and the shield: who the neighbours are and where they go.

Each step, :meth:`NeighborPipeline.step` feeds the hosts' measurements to the Kalman filters
(:func:`~baselines.vo.constraints.feed_tracker`), gathers each host's K most pressing
neighbours within the sensing radius with their constant-velocity predictions over the
horizon (:func:`~baselines.vo.constraints.gather_neighbors`) and, with ``take_over_softened``,
counts neighbours whose own plan was softened on the previous step as not avoiding
(:func:`~baselines.vo.constraints.take_over_from`). The planner and the shield differ only in
what they do with the result (their own cost and rows).
"""

from __future__ import annotations

import numpy as np

from baselines.estimation.kalman import cv_horizon, cv_process_noise
from baselines.estimation.tracking import make_team_tracker
from baselines.vo.constraints import NeighborSet, feed_tracker, gather_neighbors, take_over_from
from vo_env.noise import NoiseSpec


class NeighborPipeline:
    """Kalman tracking and neighbour selection for a team (one instance per planner or shield).

    Args:
        sensing_radius: m; only neighbours whose estimated centre is this close count.
        max_neighbors: K, slots per host.
        neighbor_lookahead: s; rank by the closest approach within this time (0: nearest now).
        tracker, accel_psd, quiet_accel_psd, passive_accel_psd: the Kalman filters
            (:func:`~baselines.estimation.tracking.make_team_tracker`).
        prediction_accel_psd: m^2/s^3, the open-loop horizon prediction's density.
        take_over_softened: toward neighbours flagged by :meth:`remember_softened` on the
            previous step, take the full correction.
    """

    def __init__(self, sensing_radius: float, max_neighbors: int, neighbor_lookahead: float, tracker: str,
                 accel_psd: float, prediction_accel_psd: float, quiet_accel_psd: float | None,
                 passive_accel_psd: float | None, take_over_softened: bool) -> None:  # fmt: skip
        self.sensing_radius = float(sensing_radius)
        self.max_neighbors = int(max_neighbors)
        self.neighbor_lookahead = float(neighbor_lookahead)
        self.tracker_kind = tracker
        self.accel_psd, self.prediction_accel_psd = float(accel_psd), float(prediction_accel_psd)
        self.quiet_accel_psd, self.passive_accel_psd = quiet_accel_psd, passive_accel_psd
        self.take_over_softened = bool(take_over_softened)

    def reset(self, dt: float, noise: NoiseSpec, horizon: int, n_entities: int) -> None:
        """New episode: fresh filters; predictions over ``horizon`` steps of ``dt`` s."""
        self.tracker = make_team_tracker(self.tracker_kind, dt, noise, self.accel_psd, self.quiet_accel_psd,
                                         self.passive_accel_psd)  # fmt: skip
        q_pred = cv_process_noise(dt, noise, self.prediction_accel_psd)
        self.Fk, self.Qk = cv_horizon(dt, q_pred, horizon)
        self.radii = np.zeros(n_entities)  # per entity id, m
        self.active = np.zeros(n_entities, dtype=bool)  # per entity id: an agent that also avoids
        self.softened = np.zeros(n_entities, dtype=bool)  # per entity id: softened on the last step

    def step(self, hosts: np.ndarray, x0: np.ndarray, neighbor_infos: list[dict]) -> NeighborSet:
        """Track this step's measurements and return the hosts' neighbour sets.

        Args:
            hosts: (A,) agent ids. x0: (A, 4) their measured states.
            neighbor_infos: each host's ``infos[agent]["neighbors"]``.
        """
        feed_tracker(self.tracker, hosts, neighbor_infos, self.radii, self.active)
        nb = gather_neighbors(self.tracker.all_estimates(), hosts, x0[:, :2], self.sensing_radius,
                              self.max_neighbors, self.Fk, self.Qk, self.radii, self.active, x0[:, 2:],
                              self.neighbor_lookahead)  # fmt: skip
        if self.take_over_softened:
            take_over_from(nb, self.softened)
        return nb

    def remember_softened(self, hosts: np.ndarray, flags: np.ndarray) -> None:
        """Record which hosts were softened this step (read by the next :meth:`step`)."""
        self.softened[:] = False
        self.softened[hosts] = flags
