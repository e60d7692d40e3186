"""Goal tracking: PD control toward the reference, no collision avoidance.

The weakest baseline, and the canonical unsafe policy for shield tests.
"""

from __future__ import annotations

import numpy as np

from baselines.policy import Policy


class GoalTracking(Policy):
    """u = kp (p_ref - p) + kd (v_ref - v), clipped to the action bounds.

    Args:
        kp: position gain, 1/s^2. kd: velocity gain, 1/s. Defaults are critically damped
            with a natural frequency of 2 rad/s.
    """

    name = "goal"

    def __init__(self, kp: float = 4.0, kd: float = 4.0) -> None:
        super().__init__()
        if kp < 0 or kd < 0:
            raise ValueError(f"gains must be >= 0, got kp={kp}, kd={kd}")
        self.kp, self.kd = float(kp), float(kd)

    def act(self, observations, infos):
        agents = list(observations)
        if not agents:
            return {}
        state = np.array([infos[a]["state"] for a in agents])
        ref = np.array([infos[a]["reference"][0] for a in agents])
        u = self.kp * (ref[:, :2] - state[:, :2]) + self.kd * (ref[:, 2:] - state[:, 2:])
        u = self.clip(u)
        return dict(zip(agents, u, strict=True))
