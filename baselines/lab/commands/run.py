#!/usr/bin/env python
"""Run one episode of one policy on one scenario and write its plots and animation.

Writes under --out: ``trajectories.png`` (2-D, with references), ``trajectories_3d.png``
(x-y-time), ``distances.png`` (pairwise centre distances with the 2r line), ``animation.gif``,
``episode.json`` (the episode's metrics) and ``trajectory.npz`` (the raw true trajectory).

Example::

    vo-env run --policy vo-mpc --scenario paper4 --out results/main

``ppo:PATH`` policies: SB3 model files are pickles (loading one runs any code it holds); files
other than the shipped models need ``--trust-model``. A bad flag value, or an ``--out`` that is
not a writable folder, is an ``error:`` line and exit status 2 before the episode runs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agents.sb3_policy import PICKLE_WARNING, TRUST_FLAG_HELP, trust_all_models
from baselines.lab import plotting
from baselines.lab.evaluation import EvalSpec, run_episode, scene_options
from baselines.lab.registry import policy_names
from vo_env import validation as check
from vo_env.catalogue import SCENARIOS
from vo_env.files import atomic_write_json


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", default="vo-mpc",
                   help=f"one of: {', '.join(policy_names())}. {PICKLE_WARNING}")  # fmt: skip
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scenario", default="paper4", help=f"one of: {', '.join(SCENARIOS)}")
    src.add_argument("--scenario-file", type=Path, help="a YAML or JSON scenario file")
    p.add_argument("--n-agents", type=check.cli_int(1, check.MAX_AGENTS),
                   help="number of agents (generated scenarios)")  # fmt: skip
    p.add_argument("--noise-scale", type=check.cli_float(0.0, check.MAX_NOISE_SCALE), default=1.0)
    p.add_argument("--seed", type=check.cli_int(0), default=0)
    p.add_argument("--max-steps", type=check.cli_int(1, check.MAX_STEPS))
    p.add_argument("--out", type=Path, default=Path("results/run"))
    p.add_argument("--max-frames", type=check.cli_int(1, 100_000), default=150,
                   help="animation frames (subsampled)")  # fmt: skip
    p.add_argument("--no-animation", action="store_true")
    p.add_argument("--trust-model", action="store_true", help=TRUST_FLAG_HELP)
    args = p.parse_args(argv)
    try:  # before the episode runs
        check.output_dir("--out", args.out)
    except ValueError as exc:
        p.error(str(exc))
    if args.trust_model:
        trust_all_models()
    return args


def _num(x: float | None, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def main(argv=None) -> int:
    args = parse_args(argv)
    spec = EvalSpec(args.policy, {**scene_options(args), "record": True})
    try:
        env = spec.make_env()
        policy = spec.make_policy()
        env.reset(seed=args.seed)  # a policy that cannot act in this env says so now
        policy.reset(env, seed=args.seed)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    row = run_episode(env, policy, args.seed, log_markers=True)
    log = env.episode_log.arrays()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    title = f"{args.policy} on {env.scenario.name}, noise x{args.noise_scale:g}, seed {args.seed}"
    written = [
        plotting.plot_trajectories(log, out / "trajectories.png", title=title),
        plotting.plot_trajectories_3d(log, out / "trajectories_3d.png", title=title),
        plotting.plot_pairwise_distances(log, out / "distances.png", title=title),
    ]
    if not args.no_animation:
        written.append(plotting.animate(log, out / "animation.gif", max_frames=args.max_frames))
    env.episode_log.save(out / "trajectory.npz")
    atomic_write_json(out / "episode.json", {"policy": args.policy, "seed": args.seed, "metrics": row})
    print(title)
    print(f"  collision-free: {row['success']}   all goals reached: {row['goal_reached']}")
    print(
        f"  min distance {_num(row['min_distance'], '.3f')} m   mean time to goal "
        f"{_num(row['mean_time_to_goal'], '.2f')} s   solve {_num(row['solve_ms_median'], '.3f')} ms per "
        "agent-step (median)"
    )
    for path in [*written, out / "episode.json", out / "trajectory.npz"]:
        print(f"  wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
