"""The stress benchmark: N procedurally drawn scenes x policies x noise levels, resumable.

Each episode ``e`` is a different scene of the ``stress`` family (:mod:`vo_env.stress`), drawn
from seed ``SEED + e``; every policy sees the same scenes. Finished episodes are saved as they
complete (``<out>/cells``), so an interrupted run resumes; the report is rebuilt from the cells.

    vo-env stress --policies vo-mpc,det-mpc,orca,goal+shield --scenes 200 --seed 10000 --noise 1,4
    vo-env stress --policies "orca[radius_margin=0.1]" --scenes 100 --seed 0      # options per policy
    vo-env stress --truncation 3 --noise 4                                        # bounded noise
    vo-env stress --quick                                                         # a smoke run

Writes ``<out>/report.md`` (one table and one figure, ``tradeoff_noise<S>.png``: collision rate
against goal rate, one point per policy, cost as marker size, per noise level),
``<out>/summary.json`` and, for every
episode with a collision (up to ``--failures`` per cell), ``<out>/failures/<name>.yaml`` (the
scene as a scenario file: it replays the episode exactly), ``<name>.png`` (the moment of
closest approach) and a line in ``<out>/failures/README.md`` with the replay command and each
contact onset's cause (what the agents in it reported just before: uncertified, softened,
backup, rows met; :mod:`baselines.lab.contact_causes`), counted in a table of the report.
"""

from __future__ import annotations

import argparse
import json
import re
import shlex
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

import vo_env
from agents.sb3_policy import TRUST_FLAG_HELP, trust_all_models
from baselines.lab import plotting
from baselines.lab.contact_causes import CAUSES, WINDOW, ContactCauses, Onset, cause_counts
from baselines.lab.evaluation import EvalSpec, run_episode, wilson_interval
from baselines.lab.experiments import Cell, CellStore
from baselines.lab.provenance import cpu_model
from baselines.lab.registry import is_policy_name, policy_names
from vo_env import validation as check
from vo_env.files import atomic_write_json, atomic_write_text
from vo_env.metrics import COLLISION_KINDS
from vo_env.noise import MIN_TRUNCATION
from vo_env.scenario_file import write_scenario_file
from vo_env.stress import STRESS_VERSION

DEFAULT_POLICIES = "vo-mpc,det-mpc,orca,goal+shield"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policies", default=DEFAULT_POLICIES,
                   help="comma-separated policy names, each optionally NAME[key=value,...] "
                        f"(default {DEFAULT_POLICIES})")  # fmt: skip
    p.add_argument("--scenes", type=check.cli_int(1, 10_000_000), default=200,
                   help="scenes (episodes) per policy and noise level")  # fmt: skip
    p.add_argument("--seed", type=check.cli_int(0), default=10_000,
                   help="episode e draws its scene from seed SEED+e")  # fmt: skip
    p.add_argument("--noise", default="1", help="comma-separated noise scales s (default 1)")
    p.add_argument("--truncation", type=check.cli_float(MIN_TRUNCATION, 100.0),
                   help="bounded noise: truncate every draw at this many sigmas")  # fmt: skip
    p.add_argument("--difficulty", type=check.cli_float(0.0, 1.0), default=1.0,
                   help="0 (easy) to 1 (the full distribution)")  # fmt: skip
    p.add_argument("--n-agents", type=check.cli_int(2, 10_000), help="fix the number of agents per scene")
    p.add_argument("--movers", type=check.cli_int(0, 1000), help="fix the number of movers of every scene")
    p.add_argument("--workers", type=check.cli_int(1, 1024), default=2, help="local worker processes")
    p.add_argument("--failures", type=check.cli_int(0), default=10,
                   help="failing episodes written per cell")  # fmt: skip
    p.add_argument("--out", type=Path, default=Path("results/stress"))
    p.add_argument("--trust-model", action="store_true", help=TRUST_FLAG_HELP)
    p.add_argument("--quick", action="store_true", help="4 scenes of at most 8 agents, one worker")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if args.quick:
        args.scenes, args.workers = min(args.scenes, 4), 1
        args.difficulty = min(args.difficulty, 0.07)  # at most 8 agents
        args.n_agents = None if args.n_agents is None else min(args.n_agents, 8)
    noise_scale = check.cli_float(0.0, check.MAX_NOISE_SCALE)
    try:
        args.noise = [noise_scale(text) for text in args.noise.split(",")]
        args.policies = parse_policies(args.policies)
        check.output_dir("--out", args.out)  # before any episode runs
    except (ValueError, argparse.ArgumentTypeError) as exc:
        p.error(f"--noise: {exc}" if isinstance(exc, argparse.ArgumentTypeError) else str(exc))
    if args.trust_model:
        trust_all_models()
    return args


def parse_policies(text: str) -> list[tuple[str, dict[str, Any]]]:
    """``"vo-mpc,orca[radius_margin=0.1]"`` -> ``[("vo-mpc", {}), ("orca", {"radius_margin": 0.1})]``."""
    out = []
    for item in re.findall(r"[^,\[]+(?:\[[^\]]*\])?", text):
        item = item.strip()
        m = re.fullmatch(r"([^\[\]]+?)(?:\[(.*)\])?", item)
        if not item or m is None:
            raise ValueError(f"bad policy entry {item!r} in --policies")
        name, opts = m.group(1), {}
        for pair in filter(None, (m.group(2) or "").split(",")):
            key, sep, value = pair.partition("=")
            if not sep or not key.strip():
                raise ValueError(f"bad option {pair!r} of policy {name!r}: use key=value")
            opts[key.strip()] = check.option_value(value)
        if not is_policy_name(name):
            raise ValueError(f"unknown policy {name!r}; known: {', '.join(policy_names())}")
        out.append((name, opts))
    if not out:
        raise ValueError("--policies names no policy")
    return out


def env_options(args: argparse.Namespace, noise: float) -> dict[str, Any]:
    opts: dict[str, Any] = {"scenario": "stress", "noise_scale": noise, "difficulty": args.difficulty}
    for key in ("n_agents", "movers"):
        if getattr(args, key) is not None:
            opts[key] = getattr(args, key)
    if args.truncation is not None:
        opts["noise_truncation"] = args.truncation
    return opts


def make_cells(args: argparse.Namespace) -> list[Cell]:
    label = f"stress{STRESS_VERSION}"
    return [
        Cell(EvalSpec(name, env_options(args, noise), opts), args.scenes, args.seed, label=label)
        for noise in args.noise
        for name, opts in args.policies
    ]


# ------------------------------------------------------------------------------ the figures
def stress_summary(rows: list[dict]) -> dict[str, Any]:
    """The stress table's figures of one cell's episode rows (rates with 95% Wilson intervals)."""
    n = len(rows)
    if n == 0:
        return {"scenes": 0}
    free = sum(bool(r["success"]) for r in rows)
    agents = sum(r["n_agents"] for r in rows)
    agents_free = agents - sum(r["agents_in_collision"] for r in rows)
    goals = sum(bool(r["goal_reached"]) for r in rows)
    home = sum(r["agents_at_goal"] for r in rows)
    extra = [r["max_time_to_goal"] - r["reference_duration"] for r in rows
             if r.get("max_time_to_goal") is not None and "reference_duration" in r]  # fmt: skip
    steps = max(sum(r.get("agent_steps", 0) for r in rows), 1)
    clearance = [r["min_clearance"] for r in rows if r.get("min_clearance") is not None]
    kinds = {k: sum(r.get("collisions_by_kind", {}).get(k, 0) for r in rows) for k in COLLISION_KINDS}
    solve = [r["solve_ms_median"] for r in rows if r.get("solve_ms_median") is not None]
    out = {
        "scenes": n,
        "collision_free": free / n,
        "collision_free_ci95": list(wilson_interval(free, n)),
        "agents_collision_free": agents_free / agents,
        "agents_collision_free_ci95": list(wilson_interval(agents_free, agents)),
        "goal_rate": goals / n,
        "goal_ci95": list(wilson_interval(goals, n)),
        "agents_home": home / agents,
        "agents_home_ci95": list(wilson_interval(home, agents)),
        "extra_time_to_goal_s": float(np.mean(extra)) if extra else None,
        "min_clearance": min(clearance) if clearance else None,
        "fallback_rate": sum(r.get("fallbacks", 0) for r in rows) / steps,
        "softened_rate": sum(r.get("softened", 0) for r in rows) / steps,
        "collisions_by_kind": kinds,
        "ms_per_agent_step": float(np.median(solve)) if solve else None,
        "failing_seeds": [r["seed"] for r in rows if not r["success"]],
    }
    if all("intervention_rate" in r for r in rows):
        out["intervention_rate"] = sum(r["interventions"] for r in rows) / steps
    if all("backups" in r for r in rows):  # the certified shield (cells from 2026-12-24 on)
        out["backup_rate"] = sum(r["backups"] for r in rows) / steps
        out["uncertified_rate"] = sum(r["uncertified"] for r in rows) / steps
    return out


def _shield_rates(s: dict[str, Any]) -> str:
    """'intervention / backup / uncertified' rates of a cell, '-' for what its policy does not report."""
    keys = ("intervention_rate", "backup_rate", "uncertified_rate")
    return " / ".join("-" if s.get(k) is None else f"{s[k]:.4f}" for k in keys)


def _rate(value: float, ci: list[float]) -> str:
    return f"{value:.3f} ({ci[0]:.3f}-{ci[1]:.3f})"


def report_table(summaries: list[tuple[Cell, dict]]) -> list[str]:
    """Markdown lines: one table per noise level, one row per policy."""
    lines: list[str] = []
    for noise in sorted({c.spec.env_options["noise_scale"] for c, _ in summaries}):
        lines += [
            f"### Noise {noise:g} x W", "",
            "| policy | scenes | collision-free (95% CI) | agents collision-free | all goals | agents home "
            "| extra time to goal [s] | min clearance [m] | collisions a-a / a-mover / a-static / "
            "mover-parked | fallback / softened rate | intervention / backup / uncertified rate "
            "| ms/agent-step |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]  # fmt: skip
        for cell, s in summaries:
            if cell.spec.env_options["noise_scale"] != noise or not s["scenes"]:
                continue
            name = _policy_label(cell)
            kinds = " / ".join(str(s["collisions_by_kind"][k]) for k in COLLISION_KINDS)
            extra = "-" if s["extra_time_to_goal_s"] is None else f"{s['extra_time_to_goal_s']:.2f}"
            clear = "-" if s["min_clearance"] is None else f"{s['min_clearance']:+.3f}"
            ms = "-" if s["ms_per_agent_step"] is None else f"{s['ms_per_agent_step']:.3f}"
            lines.append(
                f"| {name} | {s['scenes']} | {_rate(s['collision_free'], s['collision_free_ci95'])} "
                f"| {_rate(s['agents_collision_free'], s['agents_collision_free_ci95'])} "
                f"| {_rate(s['goal_rate'], s['goal_ci95'])} "
                f"| {_rate(s['agents_home'], s['agents_home_ci95'])} | {extra} | {clear} | {kinds} "
                f"| {s['fallback_rate']:.4f} / {s['softened_rate']:.4f} | {_shield_rates(s)} | {ms} |"
            )
        lines.append("")
    return lines


def tradeoff_figures(summaries: list[tuple[Cell, dict]], out: Path) -> list[str]:
    """``out/tradeoff_noise<S>.png`` per noise level (one point per policy); markdown lines."""
    lines: list[str] = []
    for noise in sorted({c.spec.env_options["noise_scale"] for c, _ in summaries}):
        points = {}
        for cell, s in summaries:
            if cell.spec.env_options["noise_scale"] == noise and s["scenes"]:
                kind, sep, path = cell.spec.policy.partition(":")  # a model file shows as its stem
                name = policy_entry(kind + (f":{Path(path).stem}" if sep else ""), cell.spec.policy_options)
                points[name] = (1.0 - s["collision_free"], s["goal_rate"], s["ms_per_agent_step"])
        if points:
            name = f"tradeoff_noise{noise:g}.png"
            plotting.plot_tradeoff(points, out / name, title=f"stress scenes, noise {noise:g} x W")
            lines += [f"![collision rate against goal rate, noise {noise:g}]({name})", ""]
    return lines


# ------------------------------------------------------------------------------ failures
def write_failures(cell: Cell, rows: list[dict], out: Path, limit: int) -> tuple[list[str], list[Onset]]:
    """Scene file, closest-approach picture, replay command and contact causes of each failing
    episode: (README lines, the replays' onsets).

    Each episode is replayed from the written scene file (which must reproduce the saved row's
    collisions; a line says so if it does not), so the command given is checked to work; the
    replay's telemetry gives each contact onset its cause (:mod:`baselines.lab.contact_causes`).
    """
    lines, onsets = [], []
    env_opts = cell.spec.env_options
    for row in [r for r in rows if not r["success"]][:limit]:
        seed = int(row["seed"])
        stem = _slug(f"{cell.key}_seed{seed}")
        env = cell.spec.make_env()
        env.reset(seed=seed)
        scene = out / f"{stem}.yaml"
        write_scenario_file(env.scenario, scene, f"stress seed {seed}: {cell.spec.policy} collided")
        replay_env = vo_env.parallel_env(scenario_file=scene, noise_scale=env_opts["noise_scale"],
                                         noise_truncation=env_opts.get("noise_truncation"),
                                         record=True)  # fmt: skip
        causes = ContactCauses(replay_env.agent_name_mapping, replay_env.dt)
        replay = run_episode(replay_env, cell.spec.make_policy(), seed, on_step=causes.record)
        found = causes.classify(replay_env.stats.onset_log, replay_env.scenario.n_agents)
        onsets += found
        plotting.plot_closest_approach(replay_env.episode_log.arrays(), out / f"{stem}.png",
                                       f"{cell.spec.policy} on {env.scenario.name}, seed {seed}")  # fmt: skip
        command = ["vo-env", "evaluate", "--policy", cell.spec.policy, "--scenario-file", str(scene),
                   "--seed", str(seed), "--episodes", "1",
                   "--noise-scale", f"{env_opts['noise_scale']:g}"]  # fmt: skip
        if env_opts.get("noise_truncation") is not None:
            command += ["--noise-truncation", f"{env_opts['noise_truncation']:g}"]
        for key, value in cell.spec.policy_options.items():
            command += ["--policy-option", f"{key}={json.dumps(value)}"]
        if cell.spec.policy.startswith("ppo"):
            command.append("--trust-model")
        kinds = ", ".join(f"{k} {v}" for k, v in row["collisions_by_kind"].items() if v)
        same = replay["collisions_by_kind"] == row["collisions_by_kind"]
        note = "" if same else f" (the replay gave {replay['collisions_by_kind']}: it differs)"
        why = "; ".join(f"step {o.step}: agent {o.agent} - {o.other} ({o.kind}), {o.cause}" for o in found)
        lines.append(f"- `{stem}`: {row['n_agents']} agents, {kinds}, min clearance "
                     f"{row['min_clearance']:+.3f} m{note}. Onsets: {why}. Replay: `{shlex.join(command)}` "
                     f"([picture]({stem}.png))")  # fmt: skip
    return lines, onsets


def cause_table(found: list[tuple[Cell, list[Onset]]]) -> list[str]:
    """Markdown table: the contact onsets of the replayed failing episodes, by kind and cause."""
    if not any(onsets for _, onsets in found):
        return []
    lines = ["Contact onsets of the failing episodes replayed, by cause (what the agents involved "
             f"reported in the {WINDOW:g} s before; see `baselines/lab/contact_causes.py`):", "",
             "| policy | noise | kind | " + " | ".join(CAUSES) + " |",
             "|---|---|---|" + "---:|" * len(CAUSES)]  # fmt: skip
    for cell, onsets in found:
        for kind, counts in cause_counts(onsets).items():
            lines.append(f"| {_policy_label(cell)} | {cell.spec.env_options['noise_scale']:g} | {kind} | "
                         + " | ".join(str(counts[c]) for c in CAUSES) + " |")  # fmt: skip
    return [*lines, ""]


def policy_entry(policy: str, options: dict[str, Any]) -> str:
    """One ``--policies`` entry, ``NAME[key=value,...]``, that :func:`parse_policies` reads back."""
    if not options:
        return policy
    return f"{policy}[{','.join(f'{k}={_option_text(v)}' for k, v in options.items())}]"


def _option_text(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value)  # true, 0.1, null as typed


def _policy_label(cell: Cell) -> str:
    """The policy and its options as ``--policies`` spells them (in backticks), for the tables."""
    return f"`{policy_entry(cell.spec.policy, cell.spec.policy_options)}`"


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.+-]+", "-", text)


# ------------------------------------------------------------------------------ main
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    argv_text = sys.argv[1:] if argv is None else list(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    store = CellStore(args.out / "cells", log=(lambda _msg: None) if args.quiet else print)
    cells = make_cells(args)
    store.run(cells, workers=args.workers, progress=not args.quiet, desc="stress scenes")
    summaries = [(cell, stress_summary(store.rows(cell))) for cell in cells]
    failure_lines: list[str] = []
    found: list[tuple[Cell, list[Onset]]] = []
    if args.failures:
        failures = args.out / "failures"
        failures.mkdir(exist_ok=True)
        for cell in cells:
            lines, onsets = write_failures(cell, store.rows(cell), failures, args.failures)
            failure_lines += lines
            found.append((cell, onsets))
        text = "# Failing stress episodes\n\n" + "\n".join(failure_lines) + "\n"
        atomic_write_text(failures / "README.md", text)
    date = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    command = shlex.join(["vo-env", "stress", *argv_text])
    bounded = f", noise truncated at {args.truncation:g} sigma" if args.truncation else ""
    lines = [
        "# Stress benchmark", "",
        f"{date}, {cpu_model()}. Command: `{command}`.", "",
        f"Scenes: seeds {args.seed}-{args.seed + args.scenes - 1} of the stress family (version "
        f"{STRESS_VERSION}, difficulty {args.difficulty:g}{bounded}); every policy sees the same scenes. "
        "Collision-free: no contact in the episode; agents collision-free: share of agents never in "
        "contact; all goals: every agent home; agents home: share of agents at their goal at the end; "
        "extra time to goal: last arrival minus the reference's.", "",
        *report_table(summaries),
        *tradeoff_figures(summaries, args.out),
        f"Failing episodes: [failures/README.md](failures/README.md) ({len(failure_lines)} written).", "",
        *cause_table(found),
    ]  # fmt: skip
    atomic_write_text(args.out / "report.md", "\n".join(lines))
    atomic_write_json(args.out / "summary.json", {
        "date": date, "command": command,
        "cells": [{"key": c.key, "policy": c.spec.policy, "policy_options": c.spec.policy_options,
                   "env_options": c.spec.env_options, **s} for c, s in summaries],
    })  # fmt: skip
    if not args.quiet:
        print("\n".join(report_table(summaries)))
        print(f"wrote {args.out / 'report.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
