"""Policies that attack a safety filter: what a shield must survive, not what anyone deploys.

``random``
    Every agent draws its acceleration uniformly from the action box ``[-a_max, a_max]^2``
    each step, from a generator seeded by ``reset(seed)`` (same seed, same actions).
``charge``
    Every agent accelerates at the full input bound toward its nearest measured neighbour (agent,
    mover or static disc, by measured centre distance); with no neighbour in sight it tracks its
    reference like :class:`~baselines.goal.GoalTracking`, so it keeps moving into the crowd.
    "Full" is the largest input in the box along that direction: the axis that dominates is at
    ``a_max``.

Behind the shield (``random+shield``, ``charge+shield``) they probe the two ways a filter fails:
proposals that change abruptly and without pattern, and proposals that aim at contact.
"""

from __future__ import annotations

import numpy as np

from baselines.goal import GoalTracking
from baselines.policy import Policy


class RandomPolicy(Policy):
    """Uniform accelerations in the action box, seeded by ``reset(seed)``."""

    name = "random"

    def __init__(self) -> None:
        super().__init__()
        self._rng = np.random.default_rng(0)

    def reset(self, env, seed: int | None = None) -> None:
        super().reset(env, seed)
        self._rng = np.random.default_rng(seed)

    def act(self, observations, infos):
        agents = list(observations)
        u = self._rng.uniform(-self.accel_limit, self.accel_limit, size=(len(agents), 2))
        return dict(zip(agents, u, strict=True))


class ChargePolicy(Policy):
    """Full acceleration toward the nearest measured neighbour; goal tracking when none is seen."""

    name = "charge"

    def __init__(self) -> None:
        super().__init__()
        self._goal = GoalTracking()

    def reset(self, env, seed: int | None = None) -> None:
        super().reset(env, seed)
        self._goal.reset(env, seed)

    def act(self, observations, infos):
        actions = self._goal.act(observations, infos)
        for a in observations:
            nb = infos[a]["neighbors"]
            states = np.asarray(nb["states"], dtype=float).reshape(-1, 4)
            if not len(states):
                continue
            offset = states[:, :2] - np.asarray(infos[a]["state"], dtype=float)[:2]
            d = offset[int(np.argmin(np.hypot(offset[:, 0], offset[:, 1])))]
            scale = np.abs(d).max()
            if scale > 0:
                actions[a] = self.accel_limit * d / scale
        return actions
