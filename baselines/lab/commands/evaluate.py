#!/usr/bin/env python
"""Evaluate a policy on seeded episodes of a scenario and write a JSON summary.

Example::

    vo-env evaluate --policy vo-mpc --scenario paper4 --episodes 100 \\
        --noise-scale 1 --seed 0 --json results/vo-mpc-paper4.json

Episode e uses seed SEED + e (replay one with --seed SEED+e --episodes 1). The JSON holds
``summary`` (the keys of docs/design.md s.7), ``episodes`` (one row per episode) and the ``config``.

Learned policies (``ppo:PATH``, ``ppo+shield:PATH``): SB3 model files are pickles, and loading
one runs any code it holds. The shipped models (``models/``, checked by SHA-256) load as they
are; any other file needs ``--trust-model``: pass it only for files you trust.

Every bad flag value is an ``error:`` line and exit status 2 before anything runs, and so is a
``--json`` path that cannot be written or a ``--ray-address`` where nothing answers.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from agents.sb3_policy import PICKLE_WARNING, TRUST_FLAG_HELP, trust_all_models
from baselines.lab.evaluation import EvalSpec, evaluate, scene_options, summarize
from baselines.lab.provenance import machine_info
from baselines.lab.ray_backend import check_ray_address
from baselines.lab.registry import policy_names
from vo_env import validation as check
from vo_env.catalogue import SCENARIOS
from vo_env.files import atomic_write_json

#: Most episodes (and local worker processes) one command runs.
MAX_EPISODES, MAX_WORKERS = 10_000_000, 1024


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help=f"one of: {', '.join(policy_names())}. {PICKLE_WARNING}")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scenario", default="paper4", help=f"one of: {', '.join(SCENARIOS)}")
    src.add_argument("--scenario-file", type=Path, help="a YAML or JSON scenario file")
    p.add_argument("--n-agents", type=check.cli_int(1, check.MAX_AGENTS),
                   help="number of agents (generated scenarios)")  # fmt: skip
    p.add_argument("--episodes", type=check.cli_int(1, MAX_EPISODES), default=10)
    p.add_argument("--noise-scale", type=check.cli_float(0.0, check.MAX_NOISE_SCALE), default=1.0,
                   help="s in s*W (default 1)")  # fmt: skip
    p.add_argument("--noise-truncation", type=check.cli_float(0.5, 100.0),
                   help="bounded noise: truncate every draw at this many sigmas (default: none)")  # fmt: skip
    p.add_argument("--seed", type=check.cli_int(0), default=0, help="base seed; episode e uses seed+e")
    p.add_argument("--max-steps", type=check.cli_int(1, check.MAX_STEPS),
                   help="override the scenario's step limit")  # fmt: skip
    p.add_argument("--delta", type=check.cli_float(0.0, 1.0, open_min=True, open_max=True),
                   help="risk level per constraint (VO-MPC, shield)")  # fmt: skip
    p.add_argument("--horizon", type=check.cli_int(1, check.MAX_HORIZON), help="MPC horizon in steps")
    p.add_argument("--mode", choices=["one-sided", "paper"], help="VO constraint mode")
    p.add_argument(
        "--policy-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra policy option (repeatable), value parsed as JSON if possible",
    )
    p.add_argument("--workers", type=check.cli_int(1, MAX_WORKERS), default=1, help="local worker processes")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--ray-address", help="address of an existing Ray cluster (default: local)")
    p.add_argument("--json", type=Path, help="write the results here (atomically)")
    p.add_argument("--trust-model", action="store_true", help=TRUST_FLAG_HELP)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    args.policy_options = {}
    for item in args.policy_option:
        key, sep, value = item.partition("=")
        if not sep or not key:
            p.error(f"--policy-option expects KEY=VALUE, got {item!r}")
        args.policy_options[key] = check.option_value(value)
    try:  # before any episode runs: where the results go, and where the cluster is
        if args.json is not None:
            check.output_file("--json", args.json)
        if args.backend == "ray":
            check_ray_address(args.ray_address)
        elif args.ray_address is not None:
            p.error("--ray-address needs --backend ray")
    except ValueError as exc:
        p.error(str(exc))
    if args.trust_model:
        trust_all_models()
    return args


def build_spec(args: argparse.Namespace) -> EvalSpec:
    env_options = scene_options(args)
    policy_options: dict = {}
    for key, name in (("delta", "delta"), ("horizon", "horizon"), ("mode", "mode")):
        value = getattr(args, key)
        if value is not None:
            policy_options[name] = value
    policy_options.update(getattr(args, "policy_options", {}))
    return EvalSpec(args.policy, env_options, policy_options)


def preflight(spec: EvalSpec, seed: int) -> None:
    """Build the env and the policy and reset both once (ValueError for any bad option, model
    or scenario file), so that a mistake is reported before any episode runs."""
    env, policy = spec.make_env(), spec.make_policy()
    env.reset(seed=seed)
    policy.reset(env, seed=seed)


def format_table(summary: dict, title: str) -> str:
    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    lo, hi = summary["success_ci95"]
    lines = [
        title,
        f"  episodes            {summary['episodes']}",
        f"  success rate        {summary['success_rate']:.3f}  (95% CI {lo:.3f}-{hi:.3f})",
        f"  goal rate           {summary['goal_rate']:.3f}",
        f"  collisions          {summary['collisions_total']}",
        f"  min distance        {f(summary['min_distance'], '.3f')} m"
        f"   (successful runs {f(summary['min_distance_successful'], '.3f')} m)",
        f"  mean min distance   {f(summary['mean_min_distance'], '.3f')} m",
        f"  mean time to goal   {f(summary['mean_time_to_goal'], '.2f')} s",
        f"  solve time          {f(summary['solve_ms_median'], '.3f')} ms per agent-step (median)",
    ]
    if "intervention_rate" in summary:
        lines.append(f"  intervention rate   {summary['intervention_rate']:.3f}")
    if summary.get("fallbacks_total"):
        lines.append(f"  fallbacks           {summary['fallbacks_total']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        spec = build_spec(args)
        preflight(spec, args.seed)  # the scenario (and file), the policy and its options, before any work
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        rows = evaluate(spec, args.episodes, seed=args.seed, workers=args.workers, backend=args.backend,
                        progress=not args.quiet, ray_address=args.ray_address)  # fmt: skip
    except ValueError as exc:  # e.g. a Ray cluster that does not accept the connection
        print(f"error: {exc}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    summary = summarize(rows)
    summary["wall_time_s"] = wall
    source = args.scenario_file or args.scenario
    print(format_table(summary, f"{args.policy} on {source}, noise x{args.noise_scale:g}"))
    if args.json is not None:
        atomic_write_json(args.json, {
            "summary": summary,
            "episodes": rows,
            "config": {
                "policy": args.policy, "env_options": spec.env_options,
                "policy_options": spec.policy_options, "episodes": args.episodes,
                "seed": args.seed, "workers": args.workers, "backend": args.backend,
                "machine": machine_info(),
            },
        })  # fmt: skip
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
