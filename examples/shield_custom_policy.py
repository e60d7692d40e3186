"""Put the VO safety shield around your own policy and compare it with the unshielded policy.

Shows the two ways to use :mod:`baselines.shield` with a policy that knows nothing about
collision avoidance, here a function ``my_policy(observation) -> acceleration`` that heads
straight for the goal at up to 1 m/s (it reads only the observation: goal offset, m, and own
velocity, m/s):

1. ``ShieldWrapper(env)``: a PettingZoo wrapper; every action you pass to ``env.step`` is
   minimally corrected by the chance-constrained VO shield, and ``infos[agent]["shield"]``
   reports what it did (``intervened``, ``correction`` in m/s^2, ...). The same wrapper is
   what ``scripts/train.py --shield`` trains behind.
2. ``ShieldedPolicy(policy)``: the same shield around a :class:`baselines.policy.Policy`
   (your own subclass, or one from the registry: ``make_policy("goal+shield")`` is
   ``ShieldedPolicy(make_policy("goal"))``), scored by ``baselines.lab.evaluation.run_episode``.

On the unshielded run a ``VOShield`` only watches (its corrections are computed, not applied),
so both runs report how many agent-steps the shield corrected (or would have corrected).

Run::

    python examples/shield_custom_policy.py           # circle6: six agents swap through the centre
    python examples/shield_custom_policy.py --tiny    # circle4, 120 steps (a few seconds)
"""

from __future__ import annotations

import argparse

import numpy as np

import vo_env
from baselines.lab.evaluation import run_episode
from baselines.lab.registry import make_policy
from baselines.policy import Policy
from baselines.shield import ShieldedPolicy, ShieldWrapper, VOShield


def my_policy(obs: np.ndarray, speed: float = 1.0, gain: float = 2.0) -> np.ndarray:
    """Acceleration (2,) m/s^2 toward the goal at up to ``speed`` m/s (``gain`` in 1/s); no avoidance."""
    to_goal, velocity = obs[4:6], obs[2:4]
    distance = float(np.hypot(*to_goal))
    desired = to_goal * (min(speed, distance) / max(distance, 1e-9))
    return np.clip(gain * (desired - velocity), -5.0, 5.0)


def run(options: dict, seed: int, shielded: bool) -> tuple[int, dict]:
    """One episode of ``my_policy``; returns (agent-steps the shield corrected, episode summary)."""
    env = vo_env.parallel_env(**options)
    shield = VOShield()
    if shielded:
        env = ShieldWrapper(env, shield)  # filters every action passed to env.step
    observations, infos = env.reset(seed=seed)
    if not shielded:
        shield.reset(env, seed)  # a watching shield: filter() is called, its output ignored
    corrected = 0
    while env.agents:
        actions = {a: my_policy(observations[a]) for a in env.agents}
        if not shielded:
            shield.filter(actions, infos)
            corrected += sum(t["intervened"] for t in shield.last_info.values())
        observations, _, _, _, infos = env.step(actions)
        if shielded:
            corrected += sum(info["shield"]["intervened"] for info in infos.values())
        observations = {a: observations[a] for a in env.agents}  # drop the agents that just finished
        infos = {a: infos[a] for a in env.agents}
    return corrected, env.unwrapped.episode_summary()


class MyPolicy(Policy):
    """``my_policy`` behind the shared Policy interface (all live agents in one call)."""

    name = "my-policy"

    def act(self, observations: dict[str, np.ndarray], infos: dict[str, dict]) -> dict[str, np.ndarray]:
        return {a: my_policy(o) for a, o in observations.items()}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--tiny", action="store_true", help="circle4 for 120 steps (for tests)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    options = {"scenario": "circle", "n_agents": 4 if args.tiny else 6, "noise_scale": 1.0}
    if args.tiny:
        options["max_steps"] = 120

    results = {}
    for label, shielded in (("without shield", False), ("with shield", True)):
        corrected, s = run(options, args.seed, shielded)
        results[label] = {"interventions": corrected, **s}
        print(f"{label:>16}: interventions {corrected:4d}  min distance {s['min_distance']:.3f} m  "
              f"collisions {s['collisions']}  agents at goal {s['agents_at_goal']} of "
              f"{s['n_agents']}")  # fmt: skip

    # the Policy route: the same shield around a Policy object, scored by the shared harness
    env = vo_env.parallel_env(**options)
    for policy in (ShieldedPolicy(MyPolicy()), make_policy("goal+shield")):
        row = run_episode(env, policy, seed=args.seed)
        print(f"{policy.name:>16}: interventions {row['interventions']:4d}  min distance "
              f"{row['min_distance']:.3f} m  collisions {row['collisions']}  (run_episode)")  # fmt: skip
    return results


if __name__ == "__main__":
    main()
