"""Roll out vo-env through TorchRL's ``PettingZooWrapper`` and check its specs.

Shows the two settings TorchRL needs:

* ``compact_infos=True``: the wrapper turns every info entry into a fixed-shape tensor spec, so
  the variable-length ``neighbors`` entry of the default infos makes it fail ("Could not infer
  dtype of dict"); compact infos keep only the fixed-shape entries (``state``, ``goal``,
  ``reference``, ``clearance``, ``collision`` ...; see the ``vo_env.env`` docstring).
* ``terminate_on_goal=False``: the wrapper sends an action for every agent of a group at every
  step and ends the episode when any agent is done, so here every agent stays live until the
  step limit (truncation) instead of leaving at its goal.

The policy is a TensorDict function: PD tracking of the reference read from the observation
(entries 6-7: reference position minus own position, m; 8-9: reference velocity, m/s; 2-3: own
velocity, m/s), ``u = 4 dp + 4 dv`` clipped to the action box (m/s^2).

Run (needs ``pip install torchrl``; without it the script says so and exits with status 0)::

    python examples/torchrl_rollout.py           # paper4, a full 300-step episode
    python examples/torchrl_rollout.py --tiny    # paper1, 20 steps (a few seconds)
"""

from __future__ import annotations

import argparse
import importlib.util
import sys

import vo_env


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--tiny", action="store_true", help="paper1 for 20 steps (for tests)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if importlib.util.find_spec("torchrl") is None:
        print("torchrl is not installed (pip install torchrl); skipping this example")
        return 0
    import torch
    from tensordict import TensorDictBase
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    options = {"scenario": "paper1", "max_steps": 20} if args.tiny else {"scenario": "paper4"}
    base = vo_env.parallel_env(**options, compact_infos=True, terminate_on_goal=False)
    env = PettingZooWrapper(base, return_state=True, seed=args.seed)  # state: the true global state
    (group, agents), = env.group_map.items()  # fmt: skip
    info_keys = sorted(env.observation_spec[group, "info"].keys())
    print(f"group {group!r}: {len(agents)} agents; info keys: {info_keys}")
    check_env_specs(env)  # a short random rollout checked against every spec
    print("check_env_specs: ok")

    limit = float(base.accel_limit)

    def pd_policy(td: TensorDictBase) -> TensorDictBase:
        """Write ``(group, "action")`` (n, 2) m/s^2 from ``(group, "observation")``."""
        obs = td[group, "observation"]
        u = 4.0 * obs[..., 6:8] + 4.0 * (obs[..., 8:10] - obs[..., 2:4])
        td[group, "action"] = u.clamp(-limit, limit)
        return td

    with torch.no_grad():
        rollout = env.rollout(base.scenario.max_steps + 1, policy=pd_policy, break_when_any_done=True)
    nxt = rollout["next", group]
    truncated = bool(rollout["next", "truncated"][-1])
    print(f"rollout: {rollout.batch_size[0]} steps (step limit {base.scenario.max_steps}), "
          f"truncated at the end: {truncated}")  # fmt: skip
    print(f"reward per agent: {nxt['reward'].sum(0).squeeze(-1).mean():.3f}; "
          f"collision agent-steps: {int(nxt['info', 'collision'].sum())}; "
          f"min clearance (capped at 1 m): {float(nxt['info', 'clearance'].min()):.3f} m")  # fmt: skip
    summary = base.episode_summary()
    print(f"env metrics: steps {summary['steps']}, min distance {summary['min_distance']:.3f} m, "
          f"agents at goal {summary['agents_at_goal']} of {summary['n_agents']}")  # fmt: skip
    env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
