"""B worlds at once: the batched env's array loop with a goal-seeking controller, and its rates.

``vo_env.batched_env(scene, B)`` steps B worlds of a scene family in one NumPy call: actions
``(B, N, 2)`` m/s^2 in, observations ``(B, N, 11 + 6 K)`` out (the PettingZoo env's layout),
rewards and end flags ``(B, N)``; a world whose agents are all done restarts in the same step.
Each agent here steers toward its goal from its own observation (entries 4-5: goal minus own
position, m; entries 2-3: own velocity, m/s) and avoids no one. Printed as JSON: agent-steps
per second, episodes finished, share of finished episodes with a collision and with every agent
at its goal.

Run::

    python examples/batched_loop.py                 # 256 worlds of a 12-agent circle, 600 steps
    python examples/batched_loop.py --tiny          # 8 worlds, 60 steps (about 1 s)
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import vo_env


def goal_action(obs: np.ndarray, kp: float = 2.0, kd: float = 2.0) -> np.ndarray:
    """(B, N, 2) accelerations, m/s^2: a PD step toward each agent's goal (gains 1/s^2, 1/s)."""
    return kp * obs[..., 4:6] - kd * obs[..., 2:4]


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--tiny", action="store_true", help="8 worlds, 60 steps, short episodes (for tests)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    worlds, steps = (8, 60) if args.tiny else (256, 600)
    env = vo_env.batched_env("circle", worlds, n_agents=12, max_steps=40 if args.tiny else None)
    obs, info = env.reset(seed=args.seed)
    ended = collided = all_home = agent_steps = 0
    start = time.perf_counter()
    for _ in range(steps):
        obs, _rewards, _terminated, truncated, info = env.step(goal_action(obs))
        agent_steps += int(info["acted"].sum())
        done = info["world_done"]
        if done.any():  # those worlds restarted; their last step is in info["final_..."]
            present = info["final_present"][done]
            ended += int(done.sum())
            collided += int((info["episode_collided"][done] & present).any(axis=1).sum())
            # every agent of the scene terminated at its goal at some step (none truncated)
            all_home += int((~truncated[done] | ~present).all(axis=1).sum())
    seconds = time.perf_counter() - start
    summary = {
        "worlds": worlds,
        "steps": steps,
        "agent_steps_per_s": round(agent_steps / seconds),
        "episodes": ended,
        "collision_rate": collided / ended if ended else None,
        "all_home_rate": all_home / ended if ended else None,
    }
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
