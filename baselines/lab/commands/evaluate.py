#!/usr/bin/env python
"""Evaluate a policy on seeded episodes of a scenario and write a JSON summary.

Example::

    vo-env evaluate --policy vo-mpc --scenario paper4 --episodes 100 \\
        --noise-scale 1 --seed 0 --json results/vo-mpc-paper4.json

Episode e uses seed SEED + e (replay one with --seed SEED+e --episodes 1). The JSON holds
``summary`` (the keys of docs/design.md s.7), ``episodes`` (one row per episode) and the ``config``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from baselines.evaluation import EvalSpec, evaluate, summarize
from baselines.registry import policy_names
from vo_env.files import atomic_write_json
from vo_env.scenarios import SCENARIOS


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help=f"one of: {', '.join(policy_names())}")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scenario", default="paper4", help=f"one of: {', '.join(SCENARIOS)}")
    src.add_argument("--scenario-file", type=Path, help="a YAML or JSON scenario file")
    p.add_argument("--n-agents", type=int, help="number of agents (generated scenarios)")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--noise-scale", type=float, default=1.0, help="s in s*W (default 1)")
    p.add_argument("--seed", type=int, default=0, help="base seed; episode e uses seed+e")
    p.add_argument("--max-steps", type=int, help="override the scenario's step limit")
    p.add_argument("--delta", type=float, help="risk level per constraint (VO-MPC, shield)")
    p.add_argument("--horizon", type=int, help="MPC horizon in steps")
    p.add_argument("--mode", choices=["one-sided", "paper"], help="VO constraint mode")
    p.add_argument(
        "--policy-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra policy option (repeatable), value parsed as JSON if possible",
    )
    p.add_argument("--workers", type=int, default=1, help="local worker processes")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--ray-address", help="address of an existing Ray cluster (default: local)")
    p.add_argument("--json", type=Path, help="write the results here (atomically)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    if args.noise_scale < 0:
        p.error("--noise-scale must be >= 0")
    if args.delta is not None and not 0 < args.delta < 1:
        p.error("--delta must be in (0, 1)")
    return args


def build_spec(args: argparse.Namespace) -> EvalSpec:
    env_options: dict = {"noise_scale": args.noise_scale}
    if args.scenario_file is not None:
        env_options["scenario_file"] = str(args.scenario_file)
    else:
        env_options["scenario"] = args.scenario
    if args.n_agents is not None:
        env_options["n_agents"] = args.n_agents
    if args.max_steps is not None:
        env_options["max_steps"] = args.max_steps
    policy_options: dict = {}
    for key, name in (("delta", "delta"), ("horizon", "horizon"), ("mode", "mode")):
        value = getattr(args, key)
        if value is not None:
            policy_options[name] = value
    for item in args.policy_option:
        if "=" not in item:
            raise SystemExit(f"--policy-option expects KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            policy_options[k] = json.loads(v)
        except json.JSONDecodeError:
            policy_options[k] = v
    return EvalSpec(args.policy, env_options, policy_options)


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
        spec.make_env()  # validate the scenario (and file) before any work
        spec.make_policy()
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    rows = evaluate(spec, args.episodes, seed=args.seed, workers=args.workers, backend=args.backend,
                    progress=not args.quiet, ray_address=args.ray_address)  # fmt: skip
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
                "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
                "python": platform.python_version(),
                "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            },
        })  # fmt: skip
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
