#!/usr/bin/env python
"""Compare learned policies and planners, with and without the safety shield, on the same seeds.

Policies (default): ``goal``, ``goal+shield``, ``ppo:MODEL``, ``ppo+shield:MODEL`` for each model
trained without the shield (``--models``, default ``models/ppo_circle6.zip``, the 6-agent circle
only, ``models/ppo_mix.zip``, all three scenes, and ``ppo_circle6_hold.zip`` / ``ppo_mix_hold.zip``,
the same trained to stop and stay at the goal), ``ppo:SHIELD_MODEL`` and
``ppo+shield:SHIELD_MODEL`` (trained with the shield in the loop on all three scenes, default
``models/ppo_shield_mix_pen.zip``, when the file exists), ``vo-mpc``, ``orca``; scenarios: the
6-agent circle, an 8-agent crossing and a 6-agent swap crossed by 3 non-cooperative movers, at
noise 1. Writes under ``--out`` (default
``results/compare/``) a markdown report with the table (success rate with its 95% interval, goal
rate, mean time to goal, intervention rate, compute time per agent-step) and a plot of one
shielded episode with the shield's interventions marked. Resumable like
``vo-env reproduce``: every finished episode is appended to ``cells/<cell>.jsonl`` and
skipped on the next run. Every shielded policy runs once per shield horizon of
``--shield-horizons`` (default ``1,10``: the one-step filter, the default, and the predictive
filter over M = 10 steps); rows of the predictive one are marked ``(M=10)``.

Examples::

    vo-env compare --workers 2                 # >= 100 episodes per cell (long)
    vo-env compare --quick                     # a smoke run

SB3 model files are pickles (loading one runs any code it holds): the shipped models load as
they are (their SHA-256 is in ``models/SHA256SUMS``); other ``--models`` need ``--trust-model``.
"""

from __future__ import annotations

import argparse
import sys
from datetime import datetime, timezone
from pathlib import Path

from agents.sb3_policy import PICKLE_WARNING, TRUST_FLAG_HELP, trust_all_models
from baselines.lab import plotting
from baselines.lab.evaluation import EvalSpec, run_episode, summarize
from baselines.lab.experiments import Cell, CellMismatchError, CellStore, ResultsFileError
from baselines.lab.provenance import cpu_model
from vo_env import validation as check
from vo_env.catalogue import named_scenes
from vo_env.files import atomic_write_text

MODELS = Path("models")  # the shipped models, relative to where the comparison is run
SCENARIOS = named_scenes("circle6", "crossing8", "movers6")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("results/compare"))
    p.add_argument(
        "--models",
        default=",".join(
            str(MODELS / m)
            for m in ("ppo_circle6.zip", "ppo_circle6_hold.zip", "ppo_mix.zip", "ppo_mix_hold.zip")
        ),
        help=f"comma-separated SB3 models trained without the shield. {PICKLE_WARNING}",
    )
    p.add_argument("--shield-model", default=str(MODELS / "ppo_shield_mix_pen.zip"),
                   help="SB3 model trained with the shield in the loop, run with and without it "
                        "(skipped if missing; a pickle, as --models)")  # fmt: skip
    p.add_argument("--policies", help="comma-separated policy names (default: the list above)")
    p.add_argument("--scenarios", default=",".join(SCENARIOS), help=f"from {', '.join(SCENARIOS)}")
    p.add_argument("--shield-horizons", default="1,10",
                   help="comma-separated shield horizons M (steps) each shielded policy runs with: "
                        "1 the one-step filter, M > 1 the predictive filter (default 1,10)")  # fmt: skip
    p.add_argument("--episodes", type=check.cli_int(1, 10_000_000), default=100)
    p.add_argument("--noise", type=check.cli_float(0.0, check.MAX_NOISE_SCALE), default=1.0)
    p.add_argument("--seed", type=check.cli_int(0), default=0)
    p.add_argument("--max-steps", type=check.cli_int(1, check.MAX_STEPS),
                   help="override the scenarios' step limit")  # fmt: skip
    p.add_argument("--workers", type=check.cli_int(1, 1024), default=2)
    p.add_argument("--quick", action="store_true", help="2 episodes of 40 steps per cell")
    p.add_argument("--trust-model", action="store_true", help=TRUST_FLAG_HELP)
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    try:  # the report's folder, before any episode runs
        check.output_dir("--out", args.out)
    except ValueError as exc:
        p.error(str(exc))
    if args.trust_model:
        trust_all_models()
    if args.quick:
        args.episodes, args.max_steps = 2, args.max_steps or 40
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    try:
        args.shield_horizons = [int(m) for m in args.shield_horizons.split(",")]
    except ValueError:
        p.error(f"--shield-horizons must be comma-separated integers, got {args.shield_horizons!r}")
    if not args.shield_horizons or min(args.shield_horizons) < 1:
        p.error(f"--shield-horizons must be integers >= 1, got {args.shield_horizons}")
    unknown = set(args.scenarios.split(",")) - set(SCENARIOS)
    if unknown:
        p.error(f"unknown scenario(s) {sorted(unknown)}; choose from {', '.join(SCENARIOS)}")
    return args


def cells(args) -> list[Cell]:
    # the shield-trained model also runs without the shield: what the shield does for it
    shielded = ""
    if Path(args.shield_model).is_file():
        shielded = f",ppo:{args.shield_model},ppo+shield:{args.shield_model}"
    learned = ",".join(f"ppo:{m},ppo+shield:{m}" for m in args.models.split(",")) + shielded
    policies = args.policies or f"goal,goal+shield,{learned},vo-mpc,orca"
    out = []
    for scenario in args.scenarios.split(","):
        env = {**SCENARIOS[scenario], "noise_scale": args.noise}
        if args.max_steps:
            env["max_steps"] = args.max_steps
        for policy in policies.split(","):
            horizons = args.shield_horizons if "+shield" in policy else [1]
            variants = [{} if m == 1 else {"horizon": m} for m in horizons]
            out += [
                Cell(EvalSpec(policy, env, opts), args.episodes, args.seed, label="cmp") for opts in variants
            ]
    return out


def table(store: CellStore, all_cells: list[Cell]) -> str:
    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    lines = ["| scenario | policy | episodes | success (95% CI) | goal rate | mean time to goal [s] "
             "| intervention rate | ms per agent-step |", "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for cell in all_cells:
        rows = store.rows(cell)
        if not rows:
            continue
        s = summarize(rows)
        lo, hi = s["success_ci95"]
        name = cell.spec.policy
        horizon = cell.spec.policy_options.get("horizon")
        scenario = next(
            k for k, v in SCENARIOS.items() if all(cell.spec.env_options.get(a) == b for a, b in v.items())
        )
        success = f"{s['success_rate']:.2f} ({lo:.2f}-{hi:.2f})"
        ttg, rate = f(s["mean_time_to_goal"], ".2f"), f(s.get("intervention_rate"), ".3f")
        timing = [ttg, rate, f(s["solve_ms_median"], ".3f")]
        label = f"`{name}`" + (f" (M={horizon})" if horizon else "")
        cols = [scenario, label, str(s["episodes"]), success, f"{s['goal_rate']:.2f}", *timing]
        lines.append("| " + " | ".join(cols) + " |")
    return "\n".join(lines)


def shield_plot(args, out: Path) -> Path:
    """One shielded goal-tracker episode on the circle, interventions marked."""
    spec = EvalSpec("goal+shield", {**SCENARIOS["circle6"], "noise_scale": args.noise, "record": True,
                                    **({"max_steps": args.max_steps} if args.max_steps else {})})  # fmt: skip
    env, policy = spec.make_env(), spec.make_policy()
    run_episode(env, policy, args.seed, log_markers=True)
    title = f"goal+shield on circle6, noise x{args.noise:g}, seed {args.seed}"
    return plotting.plot_trajectories(
        env.episode_log.arrays(), out / "figures/shield_interventions.png", title
    )


def main(argv=None) -> int:
    args = parse_args(argv)
    all_cells = cells(args)
    try:
        for cell in all_cells:  # fail on a bad policy, model or option before any work
            cell.spec.make_policy()
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    store = CellStore(args.out / "cells")
    try:
        try:
            store.run(all_cells, workers=args.workers, progress=not args.quiet, desc="compare")
        finally:
            write_report(args, argv, store, all_cells)
    except (CellMismatchError, ResultsFileError) as exc:  # saved results that cannot be used
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def write_report(args, argv, store: CellStore, all_cells: list[Cell]) -> None:
    """``report.md`` (the table and the shield plot) from the saved cells."""
    figure = shield_plot(args, args.out)
    report = "\n".join([
        "# Learned policies and planners, with and without the shield", "",
        f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, {cpu_model()}, noise x{args.noise:g}, "
        f"seeds {args.seed}..{args.seed + args.episodes - 1} per cell.", "",
        f"Command: `vo-env compare {' '.join(sys.argv[1:] if argv is None else argv)}`", "",
        table(store, all_cells), "",
        f"![shield interventions]({figure.relative_to(args.out)})", "",
    ])  # fmt: skip
    atomic_write_text(args.out / "report.md", report)
    print(table(store, all_cells))
    print(f"wrote {args.out / 'report.md'}")


if __name__ == "__main__":
    raise SystemExit(main())
