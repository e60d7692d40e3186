"""The plain PettingZoo loop: reset, step every live agent with a PD controller, print the metrics.

Shows the ParallelEnv API of vo-env without any planner: each agent tracks its own reference
(``infos[agent]["reference"][0]``, position m and velocity m/s) from its own measured state
(``infos[agent]["state"]``) with ``u = kp (p_ref - p) + kd (v_ref - v)`` (m/s^2). The controller
avoids no one, so collisions are possible; the episode ends when every agent is at its goal or
at the step limit. Then ``env.episode_summary()`` (success, min_distance in m, time_to_goal in
s, ...) is printed as JSON.

Run::

    python examples/env_loop.py                 # the paper's 12-agent scenario, full episode
    python examples/env_loop.py --tiny          # 20 steps of the 6-agent paper1 (about 1 s)
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import vo_env


def pd_action(info: dict, kp: float = 4.0, kd: float = 4.0) -> np.ndarray:
    """Acceleration (2,) m/s^2 toward the current reference; gains in 1/s^2 and 1/s."""
    ref, state = info["reference"][0], info["state"]
    return kp * (ref[:2] - state[:2]) + kd * (ref[2:] - state[2:])


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--tiny", action="store_true", help="a 20-step episode of paper1 (for tests)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    options = {"scenario": "paper1", "max_steps": 20} if args.tiny else {"scenario": "paper4"}
    env = vo_env.parallel_env(**options, noise_scale=1.0)
    _, infos = env.reset(seed=args.seed)  # observations: the flat vectors a learner would use
    returns = dict.fromkeys(env.possible_agents, 0.0)
    ended = {"terminated": 0, "truncated": 0}
    steps = 0
    while env.agents:  # agents leave this list when they reach their goal or time runs out
        actions = {agent: pd_action(infos[agent]) for agent in env.agents}
        _, rewards, terminations, truncations, infos = env.step(actions)
        steps += 1
        for agent, reward in rewards.items():
            returns[agent] += reward
            ended["terminated"] += terminations[agent]  # at its goal
            ended["truncated"] += truncations[agent]  # step limit
    summary = env.episode_summary()
    print(f"{summary['scenario']}: {steps} steps, {summary['agents_at_goal']} of {summary['n_agents']} "
          f"agents at their goal, {summary['collisions']} collisions; agents ended by termination "
          f"{ended['terminated']}, by truncation {ended['truncated']}; mean return "
          f"{np.mean(list(returns.values())):.3f}")  # fmt: skip
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
