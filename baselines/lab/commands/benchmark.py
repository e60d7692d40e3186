#!/usr/bin/env python
"""Benchmarks of vo-env. Each sub-command prints a markdown table and writes a JSON file.

Sub-commands (``vo-env benchmark --help`` lists the registered ones)::

    vo-env benchmark env [--sizes 6 12 50 200] [--steps 300] [--repeats 3] [--out FILE]
    vo-env benchmark planner [--sizes 50 100 200] [--cvxpy-steps 40] [--episodes 1]
    vo-env benchmark shield [--episodes 10] [--predictive-horizon 10]
    vo-env benchmark sweep [--policy vo-mpc] [--scenario paper1] [--episodes 12] [--workers 2]
    vo-env benchmark load [--sizes 10000 100000] [--format yaml]
    vo-env benchmark all [--out-dir results/benchmarks]   # every registered benchmark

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
import functools
import importlib.metadata
import json
import math
import multiprocessing as mp
import os
import re
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.sb3_policy import TRUST_FLAG_HELP, trust_all_models
from baselines.lab.episodes import one_blas_thread
from baselines.lab.provenance import machine_info, usable_cores
from baselines.policy import Policy
from vo_env import validation as check
from vo_env.files import atomic_write_json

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


#: ``--steps`` of the benchmarks that run whole episodes.
CUT_STEPS = arg(
    "--steps",
    type=check.cli_int(1),
    default=None,
    help="cut every episode at this many steps (default: full)",
)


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


def header(name: str, date: str, machine: dict[str, Any]) -> str:
    return (
        f"## benchmark `{name}` ({date})\n\n"
        f"{machine['cpu']}, {machine['cores']} cores ({machine['cores_usable']} usable), "
        f"Python {machine['python']}, NumPy {machine['numpy']}, PettingZoo {machine['pettingzoo']}, "
        f"MPE2 {machine['mpe2']}, DAQP {machine.get('daqp')} ({machine.get('daqp_build')})"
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
# env: vo-env vs MPE2's simple_spread (the newest version installed) steps per second

#: The issue's target: at N = 12 agents, at least this many times MPE2's env-steps per second.
ENV_TARGET_N = 12
ENV_TARGET_RATIO = 10.0


def _make_ours(scenario: str, n: int | None):
    import vo_env

    return vo_env.parallel_env(scenario) if n is None else vo_env.parallel_env(scenario, n_agents=n)


def mpe2_simple_spread() -> tuple[str, Callable[..., Any]]:
    """The newest ``simple_spread`` that the installed MPE2 ships: (its name, its parallel_env factory).

    PettingZoo >= 1.28 has a registry that MPE2 >= 1.2 fills on import (``mpe/simple_spread-v4``);
    older releases expose versioned modules (``mpe2.simple_spread_v3``). Either way the version is
    found, not named here, so an upstream release that bumps it does not break the benchmark.
    """
    import importlib
    import pkgutil

    import mpe2
    import pettingzoo

    if hasattr(pettingzoo, "spec"):
        try:
            spec = pettingzoo.spec("parallel", "mpe/simple_spread")
        except Exception:  # an MPE2 that registers nothing (its error type is PettingZoo's own): probe
            pass
        else:
            return spec.id, functools.partial(pettingzoo.make, "parallel", spec.id)
    versions = [
        int(m.group(1))
        for info in pkgutil.iter_modules(mpe2.__path__)
        if (m := re.fullmatch(r"simple_spread_v(\d+)", info.name))
    ]
    if not versions:
        raise ImportError(f"MPE2 {mpe2.__version__} ships no simple_spread environment")
    name = f"simple_spread_v{max(versions)}"
    return name, importlib.import_module(f"mpe2.{name}").parallel_env


def _make_mpe2(n: int, max_cycles: int):
    _name, make = mpe2_simple_spread()
    return make(N=n, continuous_actions=True, max_cycles=max_cycles)


def _mpe2_available() -> bool:
    try:
        import mpe2  # noqa: F401
    except ImportError:
        return False
    return True


@benchmark(
    "env",
    "env-steps per second of vo-env vs MPE2 simple_spread through the ParallelEnv API",
    arg(
        "--sizes",
        type=check.cli_int(2, check.MAX_AGENTS),
        nargs="+",
        default=[6, 12, 50, 200],
        help="numbers of agents N",
    ),
    arg("--steps", type=check.cli_int(1), default=300, help="env steps per timed run"),
    arg(
        "--repeats",
        type=check.cli_int(1),
        default=3,
        help="timed runs per configuration (the median is reported)",
    ),
    arg("--warmup", type=check.cli_int(0), default=50, help="untimed steps before the timed runs"),
    arg(
        "--max-seconds",
        type=check.cli_float(0.0, open_min=True),
        default=20.0,
        help="cut a timed run short after this many seconds (MPE2 at N = 200 runs about 1 step/s)",
    ),
    arg("--no-paper4", action="store_true", help="skip the paper4 (N = 12) row"),
    arg("--no-mpe2", action="store_true", help="time vo-env only"),
    arg("--seed", type=check.cli_int(0), default=0),
)
def env_benchmark(args: argparse.Namespace) -> BenchResult:
    if args.steps < 1 or args.repeats < 1 or args.warmup < 0:
        raise SystemExit("--steps and --repeats must be >= 1, --warmup >= 0")
    with_mpe2 = not args.no_mpe2 and _mpe2_available()
    mpe2_name = mpe2_simple_spread()[0] if with_mpe2 else None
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
        f"| scenario | N | vo-env steps/s | MPE2 `{mpe2_name}` steps/s | vo-env / MPE2 |",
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
            "mpe2_env": f"{mpe2_name}: parallel_env(N, continuous_actions=True, max_cycles)",
            "mpe2": with_mpe2,
        },
        "rows": rows,
        "target": target,
    }
    return BenchResult(data, "\n".join(lines), notes)


# ----------------------------------------------------------------------------------------
# batched: the batched env against the ParallelEnv, and PPO on each

#: The learned-policy issue's targets: agent-steps/s of the batched env at N = 12, and PPO's
#: end-to-end real agent-steps/s.
BATCHED_TARGET_RATE = 1e6
TRAIN_TARGET_RATE = 2e4
#: ... and the batched env's best rate against VMAS's best on the CPU, same run.
VMAS_TARGET_RATIO = 5.0
#: VMAS scenes timed beside it: MPE's simple_spread (no sensors: the lightest) and navigation
#: (agents with LIDAR, goals, collisions: the closest to vo-env's task).
VMAS_SCENARIOS = ("simple_spread", "navigation")


def _time_batched(n_worlds: int, n_agents: int, seconds: float, seed: int) -> tuple[int, float]:
    """(agent-steps done, seconds) of the batched env's step loop, zero actions, auto-resets inside."""
    import vo_env

    batch = vo_env.batched_env("circle", n_worlds, n_agents=n_agents)
    batch.reset(seed=seed)
    actions = np.zeros((n_worlds, batch.max_agents, 2))
    for _ in range(5):
        batch.step(actions)
    clock = time.perf_counter
    start, done = clock(), 0
    while clock() - start < seconds:
        _, _, _, _, info = batch.step(actions)
        done += int(info["acted"].sum())
    return done, clock() - start


def _time_noise_draws(n_worlds: int, n_agents: int, seconds: float, seed: int) -> tuple[int, float, int]:
    """(agent-steps, seconds, draws per agent-step) of the batched env's Gaussian draws alone.

    The same shapes from the same kind of generator as :meth:`BatchedEnv.step` (process noise,
    neighbour measurements, own measurements) and nothing else: a ceiling on the env's rate
    that no change keeping its random stream can pass.
    """
    import vo_env

    batch = vo_env.batched_env("circle", n_worlds, n_agents=n_agents)
    batch.reset(seed=seed)
    rng, k, n = batch.np_random, batch.max_neighbors, batch.max_agents
    shapes = [(n_worlds, n, 4), (n_worlds, n, k, 4), (n_worlds, n, 4)]
    clock = time.perf_counter
    start, loops = clock(), 0
    while clock() - start < seconds:
        for shape in shapes:
            rng.standard_normal(shape)
        loops += 1
    return loops * n_worlds * n, clock() - start, 4 * (k + 2)


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``n`` torch intra-op threads; the process's setting comes back after."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _time_vmas(scenario: str, n_worlds: int, n_agents: int, seconds: float, seed: int) -> tuple[int, float]:
    """(agent-steps done, seconds) of VMAS's ``scenario`` on the CPU, B worlds of ``n_agents``,
    zero actions, one torch thread (the NumPy env's rows run with one BLAS thread); VMAS resets
    nothing by itself, so neither does this."""
    import torch
    import vmas

    with torch_threads(1):
        return _step_vmas(vmas, torch, scenario, n_worlds, n_agents, seconds, seed)


def _step_vmas(vmas: Any, torch: Any, scenario: str, n_worlds: int, n_agents: int, seconds: float,
               seed: int) -> tuple[int, float]:  # fmt: skip
    env = vmas.make_env(scenario, num_envs=n_worlds, device="cpu", continuous_actions=True, seed=seed,
                        n_agents=n_agents)  # fmt: skip
    env.reset()
    actions = [torch.zeros((n_worlds, 2)) for _ in env.agents]
    for _ in range(3):
        env.step(actions)
    clock = time.perf_counter
    start, steps = clock(), 0
    while clock() - start < seconds:
        env.step(actions)
        steps += 1
    return steps * n_worlds * len(env.agents), clock() - start


def vmas_version() -> str | None:
    """The installed VMAS release, or None (the bench extra installs it)."""
    try:
        return importlib.metadata.version("vmas")
    except importlib.metadata.PackageNotFoundError:
        return None


def _time_ppo(
    kind: str, n_agents: int, n_worlds: int, timesteps: int, seed: int, threads: int = 1,
    net_arch: tuple[int, ...] = (64, 64),
) -> dict[str, Any]:  # fmt: skip
    """End-to-end SB3 PPO on the ParallelEnv slots (``kind="parallel"``) or the batched ones, with
    ``threads`` torch intra-op threads (the env steps in the same thread between updates), tanh
    hidden layers of sizes ``net_arch`` (actor and critic each)."""
    from stable_baselines3.common.logger import Logger

    import vo_env
    from agents.batched_vec_env import BatchedVecEnv
    from agents.padding_free import PaddingFreePPO
    from agents.vec_env import MultiAgentVecEnv
    from agents.wrappers import ScaleActions, ScaleObservations, observation_scale

    options = {"n_agents": n_agents, "on_collision": "terminate", "terminate_on_goal": False}
    if kind == "parallel":

        def make():
            return ScaleObservations(ScaleActions(vo_env.parallel_env("circle", **options)))

        venv: Any = MultiAgentVecEnv([make] * n_worlds)
    else:
        batch = vo_env.batched_env("circle", n_worlds, **options)
        venv = BatchedVecEnv(batch, observation_scale(batch.n_neighbors), batch.accel_limit)
    n_steps = max(1, 16384 // venv.num_envs)
    with torch_threads(threads):  # the network is built and trained with them
        arch = list(net_arch)
        policy_kwargs = {"net_arch": {"pi": arch, "vf": arch}}
        model = PaddingFreePPO("MlpPolicy", venv, n_steps=n_steps, batch_size=2048, n_epochs=10, seed=seed,
                               device="cpu", policy_kwargs=policy_kwargs)  # fmt: skip
        model.set_logger(Logger(folder=None, output_formats=[]))  # no SB3-<date> folder in the temp dir
        start = time.perf_counter()
        model.learn(total_timesteps=timesteps)
        seconds = time.perf_counter() - start
    steps = model.num_timesteps
    real = int(venv.real_steps)
    return {"kind": kind, "threads": threads, "net_arch": arch,
            "worlds": n_worlds, "slots": venv.num_envs, "n_steps": n_steps,
            "seconds": seconds, "slot_steps": steps, "real_steps": real, "slot_steps_per_s": steps / seconds,
            "real_steps_per_s": None if real is None else real / seconds}  # fmt: skip


@benchmark(
    "batched",
    "agent-steps/s of the batched env (B worlds) vs the ParallelEnv, and SB3 PPO end to end on each",
    arg("--n-agents", type=check.cli_int(2, 64), default=12, help="agents per world (a circle swap)"),
    arg(
        "--worlds",
        type=check.cli_int(1, 1 << 16),
        nargs="+",
        default=[1, 64, 256, 1024, 4096],
        help="batch sizes B",
    ),
    arg("--seconds", type=check.cli_float(0.0, open_min=True), default=3.0, help="timed seconds per row"),
    arg(
        "--vmas-worlds",
        type=check.cli_int(1, 1 << 16),
        nargs="*",
        default=[1024, 4096, 16384],
        help="batch sizes of the VMAS rows (none: skip VMAS; skipped anyway if it is not installed)",
    ),
    arg(
        "--train-timesteps",
        type=check.cli_int(0),
        default=262144,
        help="PPO agent-steps per run (0: skip PPO); shorter runs see fewer finished agents, so "
        "more real transitions per slot-step, and scatter more",
    ),
    arg("--train-worlds", type=check.cli_int(1), default=16, help="worlds (or ParallelEnvs) in the PPO runs"),
    arg(
        "--torch-threads",
        type=check.cli_int(1, 64),
        nargs="+",
        default=[1],
        help="torch intra-op threads of the PPO runs (one pair of runs per value, e.g. 1 2)",
    ),
    arg(
        "--train-net-arch",
        type=check.cli_int(1, 4096),
        nargs="+",
        default=[64, 64],
        help="hidden layer sizes of the PPO runs' actor and critic (SB3's MlpPolicy default; train.py's "
        "is 128 128)",
    ),
    arg("--seed", type=check.cli_int(0), default=0),
)
def batched_benchmark(args: argparse.Namespace) -> BenchResult:
    import vo_env

    n = args.n_agents
    env = vo_env.parallel_env("circle", n_agents=n)
    env.reset(seed=args.seed)
    time_env_steps(env, fixed_actions(env), 20)
    done, seconds = time_env_steps(env, fixed_actions(env), 10**9, args.seconds)
    rows = [{"env": "ParallelEnv", "worlds": 1, "agent_steps_per_s": done * n / seconds}]
    for b in args.worlds:
        with one_blas_thread():
            done, seconds = _time_batched(b, n, args.seconds, args.seed)
        rows.append({"env": "BatchedEnv", "worlds": b, "agent_steps_per_s": done / seconds})
        print(f"  batched B={b:<5d} {done / seconds:12,.0f} agent-steps/s", file=sys.stderr, flush=True)
    floor_worlds = max(args.worlds)
    with one_blas_thread():
        done, seconds, draws = _time_noise_draws(floor_worlds, n, args.seconds, args.seed)
    floor = {"env": f"its {draws} Gaussian draws per agent-step alone", "worlds": floor_worlds,
             "agent_steps_per_s": done / seconds}  # fmt: skip
    rows.append(floor)
    print(f"  draws alone B={floor_worlds:<5d} {done / seconds:12,.0f}", file=sys.stderr, flush=True)
    vmas = vmas_version()
    if vmas is not None:
        for scenario in VMAS_SCENARIOS:
            for b in args.vmas_worlds:
                done, seconds = _time_vmas(scenario, b, n, args.seconds, args.seed)
                rate = done / seconds
                rows.append({"env": f"VMAS {vmas} {scenario}", "worlds": b, "agent_steps_per_s": rate})
                print(f"  VMAS {scenario} B={b:<5d} {rate:12,.0f} agent-steps/s", file=sys.stderr, flush=True)
    base = rows[0]["agent_steps_per_s"]
    lines = ["| env | worlds B | agent-steps/s | vs ParallelEnv |", "|---|---:|---:|---:|"]
    for r in rows:
        r["ratio"] = r["agent_steps_per_s"] / base
        lines.append(f"| {r['env']} | {r['worlds']} | {r['agent_steps_per_s']:,.0f} | {r['ratio']:.1f}x |")
    ours = [r["agent_steps_per_s"] for r in rows if r["env"] == "BatchedEnv"]
    theirs = [r["agent_steps_per_s"] for r in rows if r["env"].startswith("VMAS")]
    best = max(ours) if ours else None
    targets = [make_target("batched env", f">= {BATCHED_TARGET_RATE:,.0f} agent-steps/s at N = {n}",
                           None if best is None else f"{best:,.0f}",
                           None if best is None else best >= BATCHED_TARGET_RATE)]  # fmt: skip
    if best is not None and theirs:
        ratio = best / max(theirs)
        targets.append(make_target("batched env vs VMAS", f">= {VMAS_TARGET_RATIO:g}x VMAS's best on the CPU",
                                   f"{ratio:.1f}x", ratio >= VMAS_TARGET_RATIO))  # fmt: skip
    training = []
    if args.train_timesteps:
        arch = tuple(args.train_net_arch)
        for threads in args.torch_threads:
            for kind in ("parallel", "batched"):
                run = _time_ppo(kind, n, args.train_worlds, args.train_timesteps, args.seed, threads, arch)
                training.append(run)
                rate = run["slot_steps_per_s"]
                print(f"  PPO on {kind}, {threads} torch thread(s): {rate:,.0f} slot-steps/s",
                      file=sys.stderr, flush=True)  # fmt: skip
        lines += [
            "",
            "| PPO on | torch threads | slots | slot-steps/s | real agent-steps/s | seconds |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for run in training:
            real = "n/a" if run["real_steps_per_s"] is None else f"{run['real_steps_per_s']:,.0f}"
            lines.append(f"| {run['kind']} | {run['threads']} | {run['slots']} | "
                         f"{run['slot_steps_per_s']:,.0f} | {real} | {run['seconds']:.1f} |")  # fmt: skip
        rate = max(r["real_steps_per_s"] for r in training if r["kind"] == "batched")
        targets.append(make_target("PPO end to end", f">= {TRAIN_TARGET_RATE:,.0f} real agent-steps/s",
                                   f"{rate:,.0f}", rate >= TRAIN_TARGET_RATE))  # fmt: skip
    notes = [
        f"Circle swap of {n} agents per world, default options (noise on, scale 1), zero actions, "
        f"{args.seconds:g} s per row; the batched env resets worlds inside the timing. Counted: agent "
        "slots that acted. "
        + (
            f"VMAS {vmas} on the CPU, the same {n} agents per world, zero actions, no resets: "
            f"{' and '.join(VMAS_SCENARIOS)}. One core each: one torch thread for VMAS, one BLAS "
            "thread for the batched env."
            if vmas is not None and args.vmas_worlds
            else "VMAS is not installed (the bench extra has it), so it is not timed here."
        ),
        "PPO: SB3 PPO with minibatches of real transitions only (agents.padding_free, as train.py), "
        f"MlpPolicy with tanh hidden layers {' x '.join(map(str, args.train_net_arch))} (actor and critic "
        "each; train.py's default is 128 x 128), "
        "batch 2048, 10 epochs, rollouts of about 16,384 slot-steps, "
        f"{' or '.join(map(str, args.torch_threads))} torch thread(s), "
        f"{args.train_worlds} worlds (ParallelEnvs behind MultiAgentVecEnv, or one BatchedEnv "
        "behind BatchedVecEnv), terminate_on_goal=False and on_collision='terminate' (train.py "
        "--hold-goal). 'Real' agent-steps exclude padding slots.",
        _ceiling_note(floor, rows),
        *[target_note(t) for t in targets],
    ]
    config = {key: getattr(args, key) for key in ("n_agents", "worlds", "seconds", "vmas_worlds",
                                                  "train_timesteps", "train_worlds", "torch_threads",
                                                  "train_net_arch",
                                                  "seed")}  # fmt: skip
    data = {"config": config, "rows": rows, "training": training, "targets": targets}
    return BenchResult(data, "\n".join(lines), notes)


def _ceiling_note(floor: dict[str, Any], rows: list[dict[str, Any]]) -> str:
    """The sentence on the draws-alone row ``floor``: the most any env drawing the same stream could do."""
    theirs = [r["agent_steps_per_s"] for r in rows if r["env"].startswith("VMAS")]
    versus = f", {floor['agent_steps_per_s'] / max(theirs):.1f}x VMAS's best" if theirs else ""
    return (
        f"The row '{floor['env']}' times only the batched env's standard-normal draws (process noise, "
        f"neighbour and own measurements, the env's generator, B = {floor['worlds']}): no env that keeps "
        f"this random stream can step faster ({floor['agent_steps_per_s']:,.0f} agent-steps/s{versus})."
    )


def _fmt_rate(x: float | None) -> str:
    """Steps/s for the table: thousands separators, 2 significant digits below 10."""
    if not x:
        return "n/a"
    return f"{x:,.0f}" if x >= 10 else f"{x:.2g}"


# ----------------------------------------------------------------------------------------
# Policy timing helpers (planner, shield)


class TimedPolicy(Policy):
    """A policy that records the wall time of every ``act`` call of the policy it wraps.

    ``seconds[i]`` is the wall time (s) of call ``i`` and ``live[i]`` the number of agents it
    acted for; the records accumulate over episodes. Telemetry (``last_info``) is passed through,
    so :func:`baselines.lab.evaluation.run_episode` reports fallbacks and interventions as usual.
    """

    def __init__(self, policy: Policy) -> None:
        super().__init__()
        self.policy = policy
        self.name = policy.name
        self.seconds: list[float] = []
        self.live: list[int] = []

    def reset(self, env: Any, seed: int | None = None) -> None:
        super().reset(env, seed)
        self.policy.reset(env, seed)

    def act(self, observations: dict[str, np.ndarray], infos: dict[str, dict]) -> dict[str, np.ndarray]:
        t0 = time.perf_counter()
        actions = self.policy.act(observations, infos)
        self.seconds.append(time.perf_counter() - t0)
        self.live.append(len(observations))
        self.last_info = self.policy.last_info
        return actions


_STAT_KEYS = ("agent_ms_median", "agent_ms_p90", "team_ms_median", "team_ms_p90")


def call_stats(seconds: list[float], live: list[int]) -> dict[str, Any]:
    """Median and p90 of ``act`` wall times: per agent-step (ms / live agent) and per team step (ms).

    Calls with no live agent are left out. Returns ``None`` values when there is no call.
    """
    s = np.asarray(seconds, dtype=float)
    n = np.asarray(live, dtype=float)
    keep = n > 0
    s, n = s[keep], n[keep]
    if not len(s):
        return {"calls": 0, "agent_steps": 0, **dict.fromkeys(_STAT_KEYS)}
    per_agent = 1e3 * s / n
    return {
        "calls": len(s),
        "agent_steps": int(n.sum()),
        "agent_ms_median": float(np.median(per_agent)),
        "agent_ms_p90": float(np.percentile(per_agent, 90)),
        "team_ms_median": float(np.median(1e3 * s)),
        "team_ms_p90": float(np.percentile(1e3 * s, 90)),
    }


#: BLAS thread counts of the timed child processes, unless the caller's environment sets them:
#: the speed targets are for one core, and OpenBLAS's second thread on the small products of
#: the planner costs more than it gives (circle100, one episode: median team step 55.7 ms with
#: one thread, 62.1 ms with two, using 2x the CPU time).
ONE_THREAD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def run_in_fresh_process(func: Callable[..., dict[str, Any]], *args: Any) -> dict[str, Any]:
    """``func(*args)`` in a freshly spawned Python process (so its peak RSS is its own), with
    single-threaded BLAS (:data:`ONE_THREAD_ENV`) unless the environment already sets it.

    A child that dies (e.g. a segmentation fault) gives ``{"error": ...}`` instead of raising.
    """
    ctx = mp.get_context("spawn")
    saved = {k: os.environ.get(k) for k in ONE_THREAD_ENV}
    os.environ.update({k: v for k, v in ONE_THREAD_ENV.items() if saved[k] is None})
    try:
        with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
            return pool.submit(func, *args).result()
    except BrokenProcessPool as exc:
        return {"error": f"worker process died: {exc!r}"}
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far, MiB (``ru_maxrss``)."""
    import resource

    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 2**20 if sys.platform == "darwin" else rss / 2**10  # bytes on macOS, KiB on Linux


def _fmt(x: float | None, digits: int = 2, suffix: str = "") -> str:
    """A number for a table cell, or ``n/a``."""
    return "n/a" if x is None else f"{x:.{digits}f}{suffix}"


def _measured(x: float | None, digits: int = 2, suffix: str = "") -> str | None:
    """A measured value for a target's note, or None when it was not measured."""
    return None if x is None else _fmt(x, digits, suffix)


def _yes_no(x: bool | None, bold_no: bool = True) -> str:
    """``yes`` / ``no`` for a table cell (``no`` in bold unless ``bold_no`` is False), or ``n/a``."""
    return "n/a" if x is None else ("yes" if x else ("**no**" if bold_no else "no"))


def target_note(t: dict[str, Any]) -> str:
    """One target as a sentence ending in ``met`` / ``NOT met`` / ``not measured``."""
    verdict = "not measured" if t["met"] is None else ("met" if t["met"] else "NOT met")
    measured = "" if t["measured"] is None else f"; measured {t['measured']}"
    return f"Target {t['name']}: {t['target']}{measured}: {verdict}."


def make_target(name: str, target: str, measured: Any, met: bool | None) -> dict[str, Any]:
    return {"name": name, "target": target, "measured": measured, "met": None if met is None else bool(met)}


# ----------------------------------------------------------------------------------------
# planner: VO-MPC ms per agent-step, fast path (dense QP + DAQP) vs the CVXPY reference path

#: Issue #5's targets.
PLANNER_PAPER4_MS = 0.5  # fast path median, ms per agent-step, paper4
PLANNER_MIN_SPEEDUP = 10.0  # CVXPY / fast path, same run, same steps
PLANNER_TEAM_N = 100
PLANNER_TEAM_MS = 50.0  # ms per team step (one policy.act call), 100-agent circle
PLANNER_BIG_N = 200
PLANNER_MAX_RSS_BYTES = 1e9  # 1 GB, the 200-agent episode's peak RSS
#: What the planner benchmark keeps of each episode's row.
PLANNER_EPISODE_KEYS = ("scenario", "n_agents", "steps", "success", "goal_reached", "agents_at_goal",
                        "collisions", "min_distance", "fallbacks", "max_slack", "agent_steps")  # fmt: skip
#: What ``--policy`` may time: the VO-MPC alone (the only one with a CVXPY path) or behind a shield.
PLANNER_POLICIES = ("vo-mpc", "vo-mpc+shield", "vo-mpc+certified")


@dataclass(frozen=True)
class PlannerJob:
    """One VO-MPC episode: ``scenario`` (``"paper4"`` or ``"circle"`` with ``n_agents``)."""

    scenario: str
    n_agents: int | None
    solver: str  # "dense" (fast path) or "cvxpy"
    seed: int
    max_steps: int | None  # cut the episode at this many steps (None: the scenario's limit)
    policy: str = "vo-mpc"  # one of PLANNER_POLICIES; behind a shield the solver is "dense"


def planner_job(job: PlannerJob) -> dict[str, Any]:
    """Run one timed VO-MPC episode (meant for a fresh process: see :func:`run_in_fresh_process`).

    Returns the episode's metrics, the wall time (s) and live agents of every ``act`` call, the
    peak RSS (MiB) of the process and ``error`` (None, or the exception's text if it crashed).
    """
    import vo_env
    from baselines.lab.evaluation import run_episode
    from baselines.lab.registry import make_policy

    options: dict[str, Any] = {"noise_scale": 1.0}
    if job.n_agents is not None:
        options["n_agents"] = job.n_agents
    if job.max_steps is not None:
        options["max_steps"] = job.max_steps
    env = vo_env.parallel_env(job.scenario, **options)
    inner = make_policy("vo-mpc", solver=job.solver) if job.policy == "vo-mpc" else make_policy(job.policy)
    policy = TimedPolicy(inner)
    error = None
    try:
        row = run_episode(env, policy, job.seed)
    except Exception as exc:  # a crash is a result here: report it, do not hide it
        error = f"{type(exc).__name__}: {exc}"
        row = env.episode_summary() if env.world is not None else {}
    episode = {k: row.get(k) for k in PLANNER_EPISODE_KEYS}
    episode["seed"] = job.seed
    episode["max_steps"] = env.scenario.max_steps
    episode["completed"] = error is None and not env.agents
    return {
        "job": asdict(job),
        "error": error,
        "episode": episode,
        "seconds": policy.seconds,
        "live": policy.live,
        "peak_rss_mib": peak_rss_mib(),
    }


def _planner_configs(args: argparse.Namespace) -> list[tuple[str, int | None]]:
    configs: list[tuple[str, int | None]] = [] if args.no_paper4 else [("paper4", None)]
    return configs + [("circle", n) for n in args.sizes]


def _run_planner_config(scenario: str, n: int | None, args: argparse.Namespace) -> dict[str, Any]:
    """Every job of one configuration, each in a fresh process; the row of the table's data."""
    fast = []
    for e in range(args.episodes):
        job = PlannerJob(scenario, n, "dense", args.seed + e, args.steps, args.policy)
        fast.append(run_in_fresh_process(planner_job, job))
        _log_planner_job(job, fast[-1])
    sized = n is None or n <= args.cvxpy_max_agents
    with_cvxpy = args.policy == "vo-mpc" and args.cvxpy_steps > 0 and sized
    cvx = None
    if with_cvxpy:
        job = PlannerJob(scenario, n, "cvxpy", args.seed, args.cvxpy_steps)
        cvx = run_in_fresh_process(planner_job, job)
        _log_planner_job(job, cvx)

    ok = [r for r in fast if "episode" in r]
    episodes = [r["episode"] for r in ok]
    errors = [r["error"] for r in fast if r.get("error")]
    seconds = [s for r in ok for s in r["seconds"]]
    live = [k for r in ok for k in r["live"]]
    all_goals = all(ep["goal_reached"] for ep in episodes) if episodes else None
    row: dict[str, Any] = {
        "scenario": episodes[0]["scenario"] if episodes else (scenario if n is None else f"circle{n}"),
        "n_agents": episodes[0]["n_agents"] if episodes else n,
        "episodes": len(fast),
        "fast": call_stats(seconds, live),
        "fast_peak_rss_mib": max((r["peak_rss_mib"] for r in ok), default=None),
        "collision_free": all(ep["success"] for ep in episodes) if episodes else None,
        # an episode cut short by --steps says nothing about reaching the goals
        "all_goals": all_goals if all_goals or args.steps is None else None,
        "completed": bool(episodes) and not errors and all(ep["completed"] for ep in episodes),
        "min_distance": min(
            (ep["min_distance"] for ep in episodes if ep["min_distance"] is not None), default=None
        ),
        "collisions": sum(ep["collisions"] or 0 for ep in episodes),
        "cut_at_steps": args.steps,
        "errors": errors,
        "episode_rows": episodes,
        "cvxpy": None,
        "fast_same_steps": None,
        "ratio": None,
        "cvxpy_error": None,
    }
    if cvx is not None:
        row["cvxpy_error"] = cvx.get("error")
        if "episode" in cvx and ok:
            k = min(len(cvx["seconds"]), len(ok[0]["seconds"]))
            row["cvxpy"] = call_stats(cvx["seconds"][:k], cvx["live"][:k])
            row["cvxpy"]["peak_rss_mib"] = cvx["peak_rss_mib"]
            row["fast_same_steps"] = call_stats(ok[0]["seconds"][:k], ok[0]["live"][:k])
            fast_ms, cvx_ms = row["fast_same_steps"]["agent_ms_median"], row["cvxpy"]["agent_ms_median"]
            row["ratio"] = cvx_ms / fast_ms if fast_ms and cvx_ms else None
    return row


def _log_planner_job(job: PlannerJob, result: dict[str, Any]) -> None:
    stats = call_stats(result.get("seconds", []), result.get("live", []))
    ep = result.get("episode", {})
    print(
        f"  {job.scenario}{job.n_agents or ''} {job.solver:5s} seed {job.seed}: {stats['calls']} steps, "
        f"{_fmt(stats['agent_ms_median'], 3)} ms/agent-step, {_fmt(stats['team_ms_median'], 1)} ms/team "
        f"step, success {ep.get('success')}, goals {ep.get('goal_reached')}, "
        f"min distance {_fmt(ep.get('min_distance'), 3)} m, RSS {_fmt(result.get('peak_rss_mib'), 0)} MiB"
        + (f", ERROR {result['error']}" if result.get("error") else ""),
        file=sys.stderr,
        flush=True,
    )


def _planner_targets(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Issue #5's targets, each ``met`` True / False, or None when its configuration was not run."""
    by_name = {r["scenario"]: r for r in rows}
    p4 = by_name.get("paper4")
    c100 = by_name.get(f"circle{PLANNER_TEAM_N}")
    c200 = by_name.get(f"circle{PLANNER_BIG_N}")
    # safety, goals and completion are judged on whole episodes only (not with --steps)
    c100_full = c100 if c100 and c100["cut_at_steps"] is None else None
    c200_full = c200 if c200 and c200["cut_at_steps"] is None else None

    med = p4["fast"]["agent_ms_median"] if p4 else None
    ratio = p4["ratio"] if p4 else None
    team = c100["fast"]["team_ms_median"] if c100 else None
    free = c100_full["collision_free"] if c100_full else None
    goals = c100_full["all_goals"] if c100_full else None
    done = c200_full["completed"] if c200_full else None
    rss = c200["fast_peak_rss_mib"] if c200 else None
    n100, n200 = f"circle{PLANNER_TEAM_N}", f"circle{PLANNER_BIG_N}"
    return [
        make_target("paper4 fast path", f"median <= {PLANNER_PAPER4_MS} ms per agent-step",
                    _measured(med, 3, " ms"), None if med is None else med <= PLANNER_PAPER4_MS),
        make_target("paper4 speed-up", f">= {PLANNER_MIN_SPEEDUP:.0f}x CVXPY (same run, same steps)",
                    _measured(ratio, 1, "x"), None if ratio is None else ratio >= PLANNER_MIN_SPEEDUP),
        make_target(f"{n100} team step", f"median <= {PLANNER_TEAM_MS:.0f} ms per team step",
                    _measured(team, 1, " ms"), None if team is None else team <= PLANNER_TEAM_MS),
        make_target(f"{n100} safety", "collision-free", None if free is None else _yes_no(free, False), free),
        make_target(f"{n100} goals", "all goals reached", None if goals is None else _yes_no(goals, False),
                    goals),
        make_target(f"{n200} run", "the episode runs to completion",
                    None if done is None else _yes_no(done, False), done),
        make_target(f"{n200} memory", "peak RSS < 1 GB (10^9 bytes)", _measured(rss, 0, " MiB"),
                    None if rss is None else rss * 2**20 < PLANNER_MAX_RSS_BYTES),
    ]  # fmt: skip


@benchmark(
    "planner",
    "VO-MPC ms per agent-step: fast path (dense QP + DAQP) vs the CVXPY reference, paper4 and big circles",
    arg(
        "--sizes",
        type=check.cli_int(2, check.MAX_AGENTS),
        nargs="*",
        default=[50, 100, 200],
        help="circle swap sizes (none: paper4 only)",
    ),
    arg(
        "--steps",
        type=check.cli_int(1),
        default=None,
        help="cut fast-path episodes at this many steps (default: full)",
    ),
    arg(
        "--cvxpy-steps",
        type=check.cli_int(0),
        default=40,
        help="steps timed on the CVXPY path (0: skip CVXPY)",
    ),
    arg(
        "--cvxpy-max-agents", type=check.cli_int(0), default=50, help="skip CVXPY on circles larger than this"
    ),
    arg(
        "--episodes",
        type=check.cli_int(1),
        default=1,
        help="fast-path episodes per configuration (seeds seed, seed+1 ..)",
    ),
    arg("--no-paper4", action="store_true", help="skip the paper4 row"),
    arg("--seed", type=check.cli_int(0), default=0),
    arg(
        "--policy",
        choices=PLANNER_POLICIES,
        default="vo-mpc",
        help="the VO-MPC alone, or behind the one-step or the certified shield (no CVXPY path then)",
    ),
)
def planner_benchmark(args: argparse.Namespace) -> BenchResult:
    """VO-MPC wall time per agent-step (ms) and per team step (ms), peak RSS (MiB), safety and goals.

    Every episode runs in a fresh spawned process (peak RSS is per configuration). The CVXPY path
    is timed on the first ``--cvxpy-steps`` steps of seed ``--seed``; the ratio compares it with
    the fast path's same first steps of the same seed.
    """
    if args.episodes < 1 or args.cvxpy_steps < 0 or (args.steps is not None and args.steps < 1):
        raise SystemExit("--episodes and --steps must be >= 1, --cvxpy-steps >= 0")
    from baselines.lab.registry import make_policy

    horizon = make_policy("vo-mpc").horizon
    rows = [_run_planner_config(scenario, n, args) for scenario, n in _planner_configs(args)]
    targets = _planner_targets(rows)

    lines = [
        "| scenario | N | fast ms/agent-step median (p90) | fast ms/team step median (p90) "
        "| CVXPY ms/agent-step median (steps) | CVXPY / fast | collision-free | all goals "
        "| min distance (m) | peak RSS (MiB) |",
        "|---|---:|---:|---:|---:|---:|---|---|---:|---:|",
    ]
    for r in rows:
        f, c = r["fast"], r["cvxpy"]
        cvx = f"{_fmt(c['agent_ms_median'])} ({c['calls']})" if c else "not run"
        cells = [
            r["scenario"],
            str(r["n_agents"]),
            f"{_fmt(f['agent_ms_median'], 3)} ({_fmt(f['agent_ms_p90'], 3)})",
            f"{_fmt(f['team_ms_median'], 1)} ({_fmt(f['team_ms_p90'], 1)})",
            cvx,
            _fmt(r["ratio"], 1, "x"),
            _yes_no(r["collision_free"]),
            _yes_no(r["all_goals"]),
            _fmt(r["min_distance"], 3),
            _fmt(r["fast_peak_rss_mib"], 0),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    cut = f"cut at {args.steps} steps" if args.steps else "run to the end"
    notes = [
        f'`make_policy("{args.policy}")` (VO-MPC solver="dense", horizon {horizon}) on `paper4` and circle '
        "swaps, noise 1, "
        f"{args.episodes} episode(s) per configuration from seed {args.seed} ({cut}), each in a fresh "
        "process with single-threaded BLAS (one core). ms/agent-step = `policy.act` wall time / live "
        "agents; team step = one `policy.act` call. "
        f'CVXPY (`solver="cvxpy"`): the first {args.cvxpy_steps} steps of seed {args.seed}, circles up to '
        f"N = {args.cvxpy_max_agents}; CVXPY / fast compares medians over the same steps of the same seed "
        "(the fast path's first steps, not its whole episode). Peak RSS: `ru_maxrss` of the fast path's "
        "process (interpreter and imports included).",
    ]
    for r in rows:
        for e in r["errors"] + ([r["cvxpy_error"]] if r.get("cvxpy_error") else []):
            notes.append(f"{r['scenario']}: CRASHED: {e}")
        for ep in r["episode_rows"]:
            if not ep["success"] or (not ep["goal_reached"] and args.steps is None):
                notes.append(
                    f"{r['scenario']} seed {ep['seed']}: {ep['collisions']} collision(s), min distance "
                    f"{_fmt(ep['min_distance'], 3)} m, {ep['agents_at_goal']}/{ep['n_agents']} agents at "
                    f"goal after {ep['steps']} of {ep['max_steps']} steps."
                )
    notes += [target_note(t) for t in targets]
    data = {
        "config": {
            "sizes": args.sizes,
            "steps": args.steps,
            "cvxpy_steps": args.cvxpy_steps,
            "cvxpy_max_agents": args.cvxpy_max_agents,
            "episodes": args.episodes,
            "seed": args.seed,
            "policy": args.policy,
            "horizon": horizon,
            "noise_scale": 1.0,
        },
        "rows": rows,
        "targets": targets,
    }
    return BenchResult(data, "\n".join(lines), notes)


# ----------------------------------------------------------------------------------------
# shield: VOShield cost per agent-step on paper4, one-step and predictive

#: Issue #4's target: the shield's filter call, median ms per agent-step.
SHIELD_TARGET_MS = 0.1
#: What the shield benchmark keeps of each episode's row.
SHIELD_EPISODE_KEYS = ("seed", "steps", "success", "goal_reached", "min_distance", "agent_steps",
                       "interventions", "fallbacks")  # fmt: skip


class ShieldTiming(Policy):
    """The goal tracker behind a :class:`~baselines.shield.VOShield`, timing the two apart.

    Like ``make_policy("goal+shield")`` (:class:`~baselines.shield.ShieldedPolicy`), but
    ``goal_s`` / ``shield_s`` record the wall time (s) of the goal policy's ``act`` and of the
    shield's ``filter`` on every step, ``qp_s`` the part of it inside the agents' QP solves (the
    shield's ``qp_ms`` telemetry), ``live`` the agents; ``last_info`` is the shield's.
    """

    def __init__(self, goal: Policy, shield: Any) -> None:
        super().__init__()
        self.goal, self.shield = goal, shield
        self.name = f"{goal.name}+shield"
        self.goal_s: list[float] = []
        self.shield_s: list[float] = []
        self.qp_s: list[float] = []
        self.live: list[int] = []

    def reset(self, env: Any, seed: int | None = None) -> None:
        super().reset(env, seed)
        self.goal.reset(env, seed)
        self.shield.reset(env, seed)

    def act(self, observations: dict[str, np.ndarray], infos: dict[str, dict]) -> dict[str, np.ndarray]:
        clock = time.perf_counter
        t0 = clock()
        proposals = self.goal.act(observations, infos)
        t1 = clock()
        actions = self.shield.filter(proposals, infos)
        t2 = clock()
        self.goal_s.append(t1 - t0)
        self.shield_s.append(t2 - t1)
        self.qp_s.append(1e-3 * sum(t["qp_ms"] for t in self.shield.last_info.values()))
        self.live.append(len(observations))
        self.last_info = self.shield.last_info
        return actions


@benchmark(
    "shield",
    "VOShield filter cost per agent-step on paper4 (one-step, predictive, certified), intervention rate",
    arg("--episodes", type=check.cli_int(1), default=10, help="episodes per variant (seeds seed, seed+1 ..)"),
    CUT_STEPS,
    arg(
        "--predictive-horizon",
        type=check.cli_int(2, check.MAX_HORIZON),
        default=10,
        help="M of the predictive variant",
    ),
    arg("--scenario", default="paper4"),
    arg("--seed", type=check.cli_int(0), default=0),
)
def shield_benchmark(args: argparse.Namespace) -> BenchResult:
    """Wall time of ``VOShield.filter`` per agent-step (ms), of the goal policy alone, interventions.

    The variants' episodes are interleaved (seed by seed) so that both see the same machine load.
    """
    import vo_env
    from baselines.certified import CertifiedShield
    from baselines.goal import GoalTracking
    from baselines.lab.evaluation import run_episode
    from baselines.shield import VOShield

    if args.episodes < 1 or args.predictive_horizon < 2 or (args.steps is not None and args.steps < 1):
        raise SystemExit("--episodes and --steps must be >= 1, --predictive-horizon >= 2")
    env_options: dict[str, Any] = {"noise_scale": 1.0}
    if args.steps is not None:
        env_options["max_steps"] = args.steps
    # name -> (horizon, shield class, options): the default one-step filter, the same without
    # its braking barrier (what the barrier costs), the predictive filter and the certified one
    # (by default toward neighbours that do not avoid; and toward every neighbour)
    settings = {"one-step": (1, VOShield, {}), "one-step, no barrier": (1, VOShield, {"barrier": False}),
                "predictive": (args.predictive_horizon, VOShield, {}),
                "certified": (1, CertifiedShield, {}),
                "certified toward every neighbour": (1, CertifiedShield,
                                                     {"certify_agents": True})}  # fmt: skip
    variants = {name: horizon for name, (horizon, _, _) in settings.items()}
    envs = {name: vo_env.parallel_env(args.scenario, **env_options) for name in variants}
    policies = {name: ShieldTiming(GoalTracking(), kind(horizon=h, **opts))
                for name, (h, kind, opts) in settings.items()}  # fmt: skip
    episodes: dict[str, list[dict[str, Any]]] = {name: [] for name in variants}
    for e in range(args.episodes):
        for name in variants:
            row = run_episode(envs[name], policies[name], args.seed + e)
            episodes[name].append({k: row.get(k) for k in SHIELD_EPISODE_KEYS})
    rows = []
    for name, horizon in variants.items():
        p, eps = policies[name], episodes[name]
        agent_steps = sum(ep["agent_steps"] for ep in eps)
        mind = [ep["min_distance"] for ep in eps if ep["min_distance"] is not None]
        rows.append(
            {
                "variant": name,
                "horizon": horizon,
                "scenario": envs[name].scenario.name,
                "episodes": len(eps),
                "shield": call_stats(p.shield_s, p.live),
                "in_qp": call_stats(p.qp_s, p.live),
                "outside_qp_share": 1.0 - sum(p.qp_s) / max(sum(p.shield_s), 1e-12),
                "goal": call_stats(p.goal_s, p.live),
                "intervention_rate": sum(ep["interventions"] or 0 for ep in eps) / max(agent_steps, 1),
                "agent_steps": agent_steps,
                "fallbacks": sum(ep["fallbacks"] for ep in eps),
                "fallback_rate": sum(ep["fallbacks"] for ep in eps) / max(agent_steps, 1),
                "success_rate": float(np.mean([ep["success"] for ep in eps])),
                "goal_rate": float(np.mean([ep["goal_reached"] for ep in eps])),
                "min_distance": min(mind) if mind else None,
                "episode_rows": eps,
            }
        )
    targets = [
        make_target(
            f"shield {r['variant']}",
            f"median <= {SHIELD_TARGET_MS} ms per agent-step",
            _fmt(r["shield"]["agent_ms_median"], 4, " ms"),
            r["shield"]["agent_ms_median"] <= SHIELD_TARGET_MS,
        )
        for r in rows
    ]
    lines = [
        "| variant | scenario | shield ms/agent-step median (p90) | outside the QPs (share of the "
        "shield's time) | goal policy ms/agent-step median | shield ms/team step median "
        "| intervention rate | fallback rate | collision-free episodes | goal rate | min distance (m) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        s = r["shield"]
        lines.append(
            f"| {r['variant']} (M = {r['horizon']}) | {r['scenario']} | {_fmt(s['agent_ms_median'], 4)} "
            f"({_fmt(s['agent_ms_p90'], 4)}) | {r['outside_qp_share']:.2f} "
            f"| {_fmt(r['goal']['agent_ms_median'], 4)} "
            f"| {_fmt(s['team_ms_median'], 3)} | {r['intervention_rate']:.3f} | {r['fallback_rate']:.3f} "
            f"| {r['success_rate']:.2f} | {r['goal_rate']:.2f} | {_fmt(r['min_distance'], 3)} |"
        )
    cut = f"cut at {args.steps} steps" if args.steps else "run to the end"
    notes = [
        f"The goal tracker behind `VOShield(horizon=M)` (as `goal+shield`), {args.episodes} episode(s) per "
        f"variant from seed {args.seed} ({cut}), noise scale 1, episodes of the variants interleaved. "
        "ms/agent-step = wall time of `VOShield.filter` (the goal policy's `act` timed apart) / live "
        "agents; outside the QPs = 1 - (time inside the per-agent solves: the one-step projection, "
        "DAQP for the predictive filter) / the filter's time, i.e. the batched NumPy work around "
        "them; intervention rate = agent-steps the shield changed / agent-steps; fallback rate = "
        "agent-steps where no input satisfied every row (softened) / agent-steps.",
        *(target_note(t) for t in targets),
    ]
    data = {
        "config": {
            "episodes": args.episodes,
            "steps": args.steps,
            "scenario": args.scenario,
            "predictive_horizon": args.predictive_horizon,
            "seed": args.seed,
            "noise_scale": 1.0,
        },
        "rows": rows,
        "targets": targets,
    }
    return BenchResult(data, "\n".join(lines), notes)


# ----------------------------------------------------------------------------------------
# sweep: episodes per second of baselines.lab.evaluation.evaluate, serial vs processes vs Ray

#: "close to 2x" with 2 workers: at least this parallel efficiency (speed-up / workers).
SWEEP_MIN_EFFICIENCY = 0.85
#: Row keys that are wall-clock measurements (differ between runs); everything else must match.
TIMING_KEYS = ("solve_ms_median", "solve_ms_p90")


def _ray_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("ray") is not None


def _metrics(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in rows]


@benchmark(
    "sweep",
    "episodes per second of baselines.lab.evaluation.evaluate: serial vs local processes vs Ray",
    arg("--policy", default="vo-mpc", help="a policy name (ppo:PATH: a pickle, see --trust-model)"),
    arg("--scenario", default="paper1"),
    arg(
        "--n-agents",
        type=check.cli_int(1, check.MAX_AGENTS),
        default=None,
        help="agents of a generated scenario (circle, random ..)",
    ),
    arg("--episodes", type=check.cli_int(1), default=12),
    CUT_STEPS,
    arg(
        "--workers",
        type=check.cli_int(2, 1024),
        default=2,
        help="local processes / Ray workers of the parallel runs",
    ),
    arg("--no-ray", action="store_true", help="skip the Ray backend even if Ray is installed"),
    arg("--seed", type=check.cli_int(0), default=0),
    arg("--trust-model", action="store_true", help=TRUST_FLAG_HELP),
)
def sweep_benchmark(args: argparse.Namespace) -> BenchResult:
    """Wall time (s) and episodes per second of one ``evaluate`` call per backend, same episodes.

    The wall time includes starting the workers (process pool, Ray cluster); a last Ray row
    runs on a cluster started beforehand, as a long sweep amortises it. The per-episode metrics
    of every backend are compared with the serial run's (timing keys left out).
    """
    from baselines.lab.evaluation import EvalSpec, evaluate

    if args.episodes < 1 or args.workers < 2 or (args.steps is not None and args.steps < 1):
        raise SystemExit("--episodes and --steps must be >= 1, --workers >= 2")
    if getattr(args, "trust_model", False):
        trust_all_models()
    env_options: dict[str, Any] = {"scenario": args.scenario, "noise_scale": 1.0}
    if args.n_agents is not None:
        env_options["n_agents"] = args.n_agents
    if args.steps is not None:
        env_options["max_steps"] = args.steps
    spec = EvalSpec(args.policy, env_options=env_options)
    modes = [("serial", 1, "local"), (f"{args.workers} local processes", args.workers, "local")]
    ray_status = "skipped (--no-ray)" if args.no_ray else ("run" if _ray_available() else "ray not installed")
    if ray_status == "run":
        modes.append((f"Ray, {args.workers} workers", args.workers, "ray"))

    if ray_status == "run":  # the same again on a cluster started beforehand (start-up amortised)
        modes.append((f"Ray, {args.workers} workers, warm cluster", args.workers, "ray-warm"))

    rows: list[dict[str, Any]] = []
    serial_metrics = None
    for label, workers, backend in modes:
        warm = backend == "ray-warm"
        if warm:
            import ray

            t_init = time.perf_counter()
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            label = f"{label} (ray.init {time.perf_counter() - t_init:.1f} s, not counted)"
        t0 = time.perf_counter()
        try:
            result = evaluate(spec, args.episodes, seed=args.seed, workers=workers,
                              backend="ray" if warm else backend, progress=False)  # fmt: skip
            seconds = time.perf_counter() - t0
        finally:
            if warm:
                ray.shutdown()
        metrics = _metrics(result)
        serial_metrics = metrics if serial_metrics is None else serial_metrics
        rows.append(
            {
                "mode": label,
                "workers": workers,
                "backend": backend,
                "episodes": len(result),
                "seconds": seconds,
                "episodes_per_s": len(result) / seconds,
                "agent_steps": sum(r["agent_steps"] for r in result),
                "same_metrics_as_serial": metrics == serial_metrics,
                "success_rate": float(np.mean([r["success"] for r in result])),
            }
        )
        print(
            f"  {label}: {seconds:.1f} s, {len(result) / seconds:.2f} episodes/s", file=sys.stderr, flush=True
        )
    for r in rows:
        r["speedup"] = r["episodes_per_s"] / rows[0]["episodes_per_s"]
    lines = [
        "| mode | episodes | wall time (s) | episodes/s | speed-up vs serial | same metrics as serial |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['mode']} | {r['episodes']} | {r['seconds']:.1f} | {r['episodes_per_s']:.2f} "
            f"| {r['speedup']:.2f}x | {_yes_no(r['same_metrics_as_serial'])} |"
        )
    if ray_status != "run":
        lines.append(f"| Ray, {args.workers} workers | - | {ray_status} | - | - | - |")
    local = rows[1]
    need = SWEEP_MIN_EFFICIENCY * args.workers
    targets = [
        make_target(
            f"{args.workers} local processes",
            f"speed-up >= {need:.2f}x (close to {args.workers}x)",
            f"{local['speedup']:.2f}x",
            local["speedup"] >= need,
        )
    ]
    cut = f"cut at {args.steps} steps" if args.steps else "run to the end"
    notes = [
        f"`evaluate(EvalSpec({args.policy!r}, {env_options}), {args.episodes}, seed={args.seed}, workers, "
        f"backend)`, episodes {cut}; wall time of the whole call, worker start-up included. "
        f"{usable_cores()} usable core(s) on this machine (shared with other work: a speed-up below "
        "the worker count can be the machine, not the code).",
        *(target_note(t) for t in targets),
    ]
    if ray_status != "run":
        notes.append(f"Ray backend: {ray_status}.")
    data = {
        "config": {
            "policy": args.policy,
            "env_options": env_options,
            "episodes": args.episodes,
            "workers": args.workers,
            "seed": args.seed,
            "ray": ray_status,
        },
        "rows": rows,
        "targets": targets,
    }
    return BenchResult(data, "\n".join(lines), notes)


# ----------------------------------------------------------------------------------------
# load: a generated N-agent scenario file, loaded and reset (validation stays O(n log n))

#: Issue #20's targets: (agents, seconds to load and reset, peak RSS in MiB).
LOAD_TARGETS = ((10_000, 20.0, 2048.0), (100_000, 60.0, 8192.0))
LOAD_SPACING = 0.5  # m between neighbouring starts (radius 0.1 m)


def write_load_scenario(path: Path, n: int, fmt: str = "yaml") -> Path:
    """An ``n``-agent scenario file: starts on a square grid ``LOAD_SPACING`` apart, each goal the
    mirror image (x -> -x) of another agent's start, and four static discs outside the grid."""
    side = math.ceil(math.sqrt(n))
    grid = np.stack(np.divmod(np.arange(n), side), axis=1).astype(float) * LOAD_SPACING
    starts = grid - grid.mean(axis=0)
    goals = starts[::-1] * np.array([-1.0, 1.0])
    edge = float(np.abs(starts).max()) + 2.0
    obstacles = [[edge, 0.0], [-edge, 0.0], [0.0, edge], [0.0, -edge]]
    if fmt == "json":
        pairs = zip(starts.tolist(), goals.tolist(), strict=True)
        agents = [{"start": s, "goal": g, "radius": 0.1} for s, g in pairs]
        statics = [{"start": o, "velocity": [0.0, 0.0], "radius": 0.5} for o in obstacles]
        data = {"name": f"load{n}", "agents": agents, "obstacles": statics}
        path.write_text(json.dumps(data), encoding="utf-8")
        return path
    lines = [f"name: load{n}\n", "agents:\n"]
    lines += [f"  - {{start: [{s[0]!r}, {s[1]!r}], goal: [{g[0]!r}, {g[1]!r}], radius: 0.1}}\n"
              for s, g in zip(starts.tolist(), goals.tolist(), strict=True)]  # fmt: skip
    lines += ["obstacles:\n"] + [f"  - {{start: [{o[0]!r}, {o[1]!r}], velocity: [0, 0], radius: 0.5}}\n"
                                 for o in obstacles]  # fmt: skip
    path.write_text("".join(lines), encoding="utf-8")
    return path


def load_job(path: str, seed: int) -> dict[str, Any]:
    """In a fresh process: seconds to import vo_env, load the file (env construction), reset,
    and one step of zero actions; peak RSS (MiB) after each."""
    t0 = time.perf_counter()
    import vo_env

    t1 = time.perf_counter()
    env = vo_env.parallel_env(scenario_file=path)
    t2 = time.perf_counter()
    rss_load = peak_rss_mib()
    env.reset(seed=seed)
    t3 = time.perf_counter()
    rss_reset = peak_rss_mib()
    env.step({a: np.zeros(2) for a in env.agents})
    t4 = time.perf_counter()
    return {"n_agents": env.scenario.n_agents, "import_s": t1 - t0, "load_s": t2 - t1, "reset_s": t3 - t2,
            "step_s": t4 - t3, "load_reset_s": t3 - t1, "peak_rss_mib_load": rss_load,
            "peak_rss_mib_reset": rss_reset, "peak_rss_mib": peak_rss_mib()}  # fmt: skip


@benchmark(
    "load",
    "seconds and peak RSS to load and reset a generated N-agent scenario file",
    arg(
        "--sizes",
        type=check.cli_int(1, check.MAX_AGENTS),
        nargs="+",
        default=[10_000, 100_000],
        help="numbers of agents N",
    ),
    arg("--format", choices=("yaml", "json"), default="yaml", help="scenario file format"),
    arg("--seed", type=check.cli_int(0), default=0),
)
def load_benchmark(args: argparse.Namespace) -> BenchResult:
    """Load (``parallel_env(scenario_file=...)``, which validates every field) and ``reset`` time
    of an N-agent file, each N in a fresh process (its peak RSS is its own); then one step."""
    import tempfile

    rows = []
    with tempfile.TemporaryDirectory(prefix="vo-env-load-") as tmp:
        for n in args.sizes:
            path = write_load_scenario(Path(tmp) / f"load{n}.{args.format}", n, args.format)
            size_mb = path.stat().st_size / 1e6
            result = run_in_fresh_process(load_job, str(path), args.seed)
            rows.append({"n_agents": n, "file_mb": size_mb, **result})
            done = result.get("error") or (f"load+reset {result['load_reset_s']:.1f} s, peak "
                                           f"{result['peak_rss_mib']:.0f} MiB")  # fmt: skip
            print(f"  N={n}: {done}", file=sys.stderr, flush=True)
    targets = []
    for n, seconds, mib in LOAD_TARGETS:
        row = next((r for r in rows if r["n_agents"] == n and "error" not in r), None)
        measured = None if row is None else f"{row['load_reset_s']:.1f} s, {row['peak_rss_mib']:.0f} MiB"
        met = None if row is None else row["load_reset_s"] < seconds and row["peak_rss_mib"] < mib
        targets.append(make_target(f"N = {n:,}", f"load + reset < {seconds:g} s within {mib:g} MiB", measured,
                                   met))  # fmt: skip
    lines = ["| N | file (MB) | load (s) | reset (s) | load + reset (s) | one step (s) | peak RSS (MiB) |",
             "|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['n_agents']:,} | {r['file_mb']:.1f} | {r['error']} | | | | |")
            continue
        lines.append(f"| {r['n_agents']:,} | {r['file_mb']:.1f} | {r['load_s']:.2f} | {r['reset_s']:.2f} | "
                     f"{r['load_reset_s']:.2f} | {r['step_s']:.2f} | {r['peak_rss_mib']:.0f} |")  # fmt: skip
    notes = [
        f"A {args.format.upper()} file of N agents on a grid ({LOAD_SPACING} m apart, radius 0.1 m, goals "
        "mirrored) and 4 static discs; each N in a fresh process. Load = `vo_env.parallel_env(scenario_file"
        "=...)`: parsing, every field's validation, the KD-tree overlap checks and the env's spaces; reset "
        "= `env.reset(seed)`; peak RSS of that process (Python and the imports included).",
        *(target_note(t) for t in targets),
    ]
    data = {"config": {"sizes": args.sizes, "format": args.format, "seed": args.seed}, "rows": rows,
            "targets": targets}  # fmt: skip
    return BenchResult(data, "\n".join(lines), notes)


# ----------------------------------------------------------------------------------------
# Command line


def output_path(bench: Benchmark, out: str | Path | None) -> Path:
    """The JSON file ``--out`` names (a directory: ``<name>.json`` in it), once it can be written
    (ValueError otherwise): checked before a long run, not after it."""
    path = Path(out) if out is not None else DEFAULT_DIR / f"{bench.name}.json"
    if path.is_dir() or str(out).endswith(("/", os.sep)):  # a directory: the default name in it
        path = path / f"{bench.name}.json"
    return check.output_file("--out", path)


def run_benchmark(bench: Benchmark, args: argparse.Namespace, out: str | Path | None) -> Path:
    try:
        path = output_path(bench, out)
    except ValueError as exc:
        raise SystemExit(f"error: {exc}") from None
    date = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    machine = machine_info()
    print(header(bench.name, date, machine) + "\n", flush=True)
    result = bench.func(args)
    print(result.table)
    for note in result.notes:
        print(f"\n{note}")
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
            type=str,
            default=None,
            help=f"JSON output file, or a directory for {bench.name}.json in it "
            f"(default {DEFAULT_DIR}/{bench.name}.json)",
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
    parser = build_parser()
    args = parser.parse_args(argv)
    try:  # where the results go, before any benchmark runs
        for name in BENCHMARKS if args.command == "all" else [args.command]:
            out = args.out_dir / f"{name}.json" if args.command == "all" else args.out
            output_path(BENCHMARKS[name], out)
    except ValueError as exc:
        parser.error(str(exc))
    if args.command == "all":
        for bench in BENCHMARKS.values():
            run_benchmark(bench, default_args(bench), args.out_dir / f"{bench.name}.json")
            print()
        return 0
    run_benchmark(BENCHMARKS[args.command], args, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
