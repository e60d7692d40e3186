#!/usr/bin/env python
"""Benchmarks of vo-env. Each sub-command prints a markdown table and writes a JSON file.

Sub-commands (``python scripts/benchmark.py --help`` lists the registered ones)::

    python scripts/benchmark.py env [--sizes 6 12 50 200] [--steps 300] [--repeats 3] [--out FILE]
    python scripts/benchmark.py all [--out-dir results/benchmarks]   # every registered benchmark

Results go to ``results/benchmarks/<name>.json`` unless ``--out`` is given; the file holds the
date, the machine (CPU model, cores, Python and NumPy versions), the configuration, the raw timings
and the table. Speed targets are checked and reported here, never asserted in the tests.

Adding a benchmark is one function::

    @benchmark("planner", "VO-MPC solve time per agent", arg("--agents", type=int, default=12))
    def planner(args) -> BenchResult:
        ...
        return BenchResult(data={...}, table="| ... |")
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vo_env.files import atomic_write_json
from vo_env.provenance import cpu_model

DEFAULT_DIR = Path("results/benchmarks")


# ----------------------------------------------------------------------------------------
# Registry


@dataclass
class BenchResult:
    """What a benchmark function returns: JSON-able ``data`` and a markdown ``table``."""

    data: dict[str, Any]
    table: str
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class Arg:
    """One argparse argument of a benchmark (``flags`` and ``kwargs`` as for add_argument)."""

    flags: tuple[str, ...]
    kwargs: dict[str, Any]


def arg(*flags: str, **kwargs: Any) -> Arg:
    return Arg(flags, kwargs)


@dataclass(frozen=True)
class Benchmark:
    name: str
    help: str
    func: Callable[[argparse.Namespace], BenchResult]
    args: tuple[Arg, ...]


#: name -> Benchmark, in registration order (``all`` runs them in this order).
BENCHMARKS: dict[str, Benchmark] = {}


def benchmark(name: str, help: str, *args: Arg):
    """Register ``func(args) -> BenchResult`` as the sub-command ``name``."""

    def register(func: Callable[[argparse.Namespace], BenchResult]):
        if name in BENCHMARKS or name == "all":
            raise ValueError(f"benchmark {name!r} is already registered")
        BENCHMARKS[name] = Benchmark(name, help, func, args)
        return func

    return register


# ----------------------------------------------------------------------------------------
# Machine information


def machine_info() -> dict[str, Any]:
    cpu = cpu_model()
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        usable = os.cpu_count()
    info: dict[str, Any] = {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "cores_usable": usable,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    for module in ("scipy", "pettingzoo", "mpe2"):
        info[module] = _version(module)
    info["vo_env"] = _version("vo_env")
    return info


def _version(module: str) -> str | None:
    try:
        from importlib.metadata import version

        return version("vo-env" if module == "vo_env" else module)
    except Exception:
        return None


def header(name: str, date: str, machine: dict[str, Any]) -> str:
    return (
        f"## benchmark `{name}` ({date})\n\n"
        f"{machine['cpu']}, {machine['cores']} cores ({machine['cores_usable']} usable), "
        f"Python {machine['python']}, NumPy {machine['numpy']}, PettingZoo {machine['pettingzoo']}, "
        f"MPE2 {machine['mpe2']}"
    )


# ----------------------------------------------------------------------------------------
# Timing helpers


def time_env_steps(
    env: Any, actions: dict[str, Any], steps: int, max_seconds: float = np.inf
) -> tuple[int, float]:
    """Time up to ``steps`` calls of ``env.step(actions)``, restarting the episode when it ends.

    ``env`` must already be reset. A restart (``env.reset()``) is part of the timed loop, as it is
    in training; actions of agents that have left the episode are not passed. The loop stops
    early once ``max_seconds`` have elapsed (for very slow environments).

    Returns:
        (steps done, seconds).
    """
    step_actions = {a: actions[a] for a in env.agents}
    clock = time.perf_counter
    start = clock()
    deadline = start + max_seconds
    done = 0
    while done < steps:
        env.step(step_actions)
        done += 1
        if len(env.agents) != len(step_actions):
            if not env.agents:
                env.reset()
            step_actions = {a: actions[a] for a in env.agents}
        if clock() > deadline:
            break
    return done, clock() - start


def fixed_actions(env: Any) -> dict[str, np.ndarray]:
    """The zero action of every agent, projected into its action space (held for the whole run)."""
    out = {}
    for a in env.possible_agents:
        space = env.action_space(a)
        out[a] = np.clip(np.zeros(space.shape, dtype=space.dtype), space.low, space.high)
    return out


# ----------------------------------------------------------------------------------------
# env: vo-env vs MPE2 simple_spread_v3 steps per second

#: The issue's target: at N = 12 agents, at least this many times MPE2's env-steps per second.
ENV_TARGET_N = 12
ENV_TARGET_RATIO = 10.0


def _make_ours(scenario: str, n: int | None):
    import vo_env

    return vo_env.parallel_env(scenario) if n is None else vo_env.parallel_env(scenario, n_agents=n)


def _make_mpe2(n: int, max_cycles: int):
    from mpe2 import simple_spread_v3

    return simple_spread_v3.parallel_env(N=n, continuous_actions=True, max_cycles=max_cycles)


def _mpe2_available() -> bool:
    try:
        import mpe2  # noqa: F401
    except ImportError:
        return False
    return True


@benchmark(
    "env",
    "env-steps per second of vo-env vs MPE2 simple_spread_v3 through the ParallelEnv API",
    arg("--sizes", type=int, nargs="+", default=[6, 12, 50, 200], help="numbers of agents N"),
    arg("--steps", type=int, default=300, help="env steps per timed run"),
    arg("--repeats", type=int, default=3, help="timed runs per configuration (the median is reported)"),
    arg("--warmup", type=int, default=50, help="untimed steps before the timed runs"),
    arg(
        "--max-seconds",
        type=float,
        default=20.0,
        help="cut a timed run short after this many seconds (MPE2 at N = 200 runs about 1 step/s)",
    ),
    arg("--no-paper4", action="store_true", help="skip the paper4 (N = 12) row"),
    arg("--no-mpe2", action="store_true", help="time vo-env only"),
    arg("--seed", type=int, default=0),
)
def env_benchmark(args: argparse.Namespace) -> BenchResult:
    if args.steps < 1 or args.repeats < 1 or args.warmup < 0:
        raise SystemExit("--steps and --repeats must be >= 1, --warmup >= 0")
    with_mpe2 = not args.no_mpe2 and _mpe2_available()
    configs: list[tuple[str, int | None]] = [("circle", n) for n in args.sizes]
    if not args.no_paper4:
        configs.append(("paper4", None))

    rows = []
    for scenario, n in configs:
        ours = _make_ours(scenario, n)
        ours.reset(seed=args.seed)
        n_agents = ours.scenario.n_agents
        max_steps = ours.scenario.max_steps
        envs = {"vo_env": ours}
        if with_mpe2:
            mpe = _make_mpe2(n_agents, max_cycles=max_steps)
            mpe.reset(seed=args.seed)
            envs["mpe2"] = mpe
        actions = {name: fixed_actions(e) for name, e in envs.items()}
        for name, e in envs.items():
            time_env_steps(e, actions[name], args.warmup, args.max_seconds / 4)
        # interleave the two environments' timed runs so both see the same machine load
        runs: dict[str, list[float]] = {name: [] for name in envs}
        counts: dict[str, list[int]] = {name: [] for name in envs}
        for _ in range(args.repeats):
            for name, e in envs.items():
                done, seconds = time_env_steps(e, actions[name], args.steps, args.max_seconds)
                runs[name].append(done / seconds)
                counts[name].append(done)
        for e in envs.values():
            e.close()
        entry: dict[str, Any] = {
            "scenario": ours.scenario.name,
            "n_agents": n_agents,
            "max_steps": max_steps,
            "vo_env_steps_per_s": statistics.median(runs["vo_env"]),
            "vo_env_runs": runs["vo_env"],
            "vo_env_steps_timed": counts["vo_env"],
        }
        entry["mpe2_steps_per_s"] = statistics.median(runs["mpe2"]) if "mpe2" in runs else None
        entry["mpe2_runs"] = runs.get("mpe2", [])
        entry["mpe2_steps_timed"] = counts.get("mpe2", [])
        entry["mpe2_max_cycles"] = max_steps if "mpe2" in runs else None
        mpe2_sps = entry["mpe2_steps_per_s"]
        entry["ratio"] = entry["vo_env_steps_per_s"] / mpe2_sps if mpe2_sps else None
        entry["vo_env_agent_steps_per_s"] = entry["vo_env_steps_per_s"] * n_agents
        rows.append(entry)
        print(
            f"  {entry['scenario']:>10s} N={n_agents:<4d} vo-env {entry['vo_env_steps_per_s']:9.0f}/s"
            + (f"  MPE2 {mpe2_sps:8.0f}/s  ratio {entry['ratio']:6.1f}x" if mpe2_sps else ""),
            file=sys.stderr,
            flush=True,
        )

    target_rows = [r for r in rows if r["n_agents"] == ENV_TARGET_N and r["scenario"].startswith("circle")]
    target: dict[str, Any] = {
        "n_agents": ENV_TARGET_N,
        "min_ratio": ENV_TARGET_RATIO,
        "ratio": None,
        "met": None,
    }
    if target_rows and target_rows[0]["ratio"] is not None:
        target["ratio"] = target_rows[0]["ratio"]
        target["met"] = bool(target["ratio"] >= ENV_TARGET_RATIO)

    lines = [
        "| scenario | N | vo-env steps/s | MPE2 `simple_spread_v3` steps/s | vo-env / MPE2 |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        mpe = _fmt_rate(r["mpe2_steps_per_s"])
        ratio = f"{r['ratio']:.1f}x" if r["ratio"] else "n/a"
        lines.append(
            f"| {r['scenario']} | {r['n_agents']} | {_fmt_rate(r['vo_env_steps_per_s'])} | {mpe} | {ratio} |"
        )
    notes = [
        f"Median of {args.repeats} timed runs of {args.steps} `ParallelEnv.step` calls (a run is cut "
        f"short after {args.max_seconds:g} s) after {args.warmup} warm-up steps; every agent holds its "
        "zero action; episodes restart (inside the timing) when they end. vo-env: default options "
        "(noise on, scale 1)."
        + (
            " MPE2: `continuous_actions=True`, `max_cycles` = vo-env's `max_steps` for the same N, "
            "timed in the same run, interleaved with vo-env."
            if with_mpe2
            else ""
        ),
    ]
    short = sorted(
        {
            r["n_agents"]
            for r in rows
            if any(c < args.steps for c in r["vo_env_steps_timed"] + r["mpe2_steps_timed"])
        }
    )
    if short:
        notes.append(
            f"Runs cut short by --max-seconds at N = {', '.join(map(str, short))} "
            "(steps done are in the JSON)."
        )
    if target["met"] is not None:
        notes.append(
            f"Target at N = {ENV_TARGET_N}: >= {ENV_TARGET_RATIO:.0f}x MPE2; measured "
            f"{target['ratio']:.1f}x: {'met' if target['met'] else 'NOT met'}."
        )
    elif not with_mpe2:
        notes.append("MPE2 not timed (not installed, or --no-mpe2).")
    data = {
        "config": {
            "sizes": args.sizes,
            "steps": args.steps,
            "repeats": args.repeats,
            "warmup": args.warmup,
            "seed": args.seed,
            "max_seconds": args.max_seconds,
            "actions": "zero",
            "vo_env_options": "defaults (noise_scale=1)",
            "mpe2_env": "simple_spread_v3.parallel_env(N, continuous_actions=True, max_cycles)",
            "mpe2": with_mpe2,
        },
        "rows": rows,
        "target": target,
    }
    return BenchResult(data, "\n".join(lines), notes)


def _fmt_rate(x: float | None) -> str:
    """Steps/s for the table: thousands separators, 2 significant digits below 10."""
    if not x:
        return "n/a"
    return f"{x:,.0f}" if x >= 10 else f"{x:.2g}"


# ----------------------------------------------------------------------------------------
# Command line


def run_benchmark(bench: Benchmark, args: argparse.Namespace, out: Path | None) -> Path:
    date = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    machine = machine_info()
    print(header(bench.name, date, machine) + "\n", flush=True)
    result = bench.func(args)
    print(result.table)
    for note in result.notes:
        print(f"\n{note}")
    path = Path(out) if out is not None else DEFAULT_DIR / f"{bench.name}.json"
    payload = {
        "benchmark": bench.name,
        "date": date,
        "machine": machine,
        "command": sys.argv,
        **result.data,
        "table": result.table,
        "notes": result.notes,
    }
    atomic_write_json(path, payload)
    print(f"\nwrote {path}", flush=True)
    return path


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for bench in BENCHMARKS.values():
        sp = sub.add_parser(bench.name, help=bench.help, description=bench.help)
        for a in bench.args:
            sp.add_argument(*a.flags, **a.kwargs)
        sp.add_argument(
            "--out",
            type=Path,
            default=None,
            help=f"JSON output file (default {DEFAULT_DIR}/{bench.name}.json)",
        )
    sp = sub.add_parser("all", help="run every registered benchmark with its default options")
    sp.add_argument("--out-dir", type=Path, default=DEFAULT_DIR, help="directory of the JSON files")
    return p


def default_args(bench: Benchmark) -> argparse.Namespace:
    p = argparse.ArgumentParser(add_help=False)
    for a in bench.args:
        p.add_argument(*a.flags, **a.kwargs)
    return p.parse_args([])


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "all":
        for bench in BENCHMARKS.values():
            run_benchmark(bench, default_args(bench), args.out_dir / f"{bench.name}.json")
            print()
        return 0
    run_benchmark(BENCHMARKS[args.command], args, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
