"""Run policies on many seeded episodes, serially, in worker processes or on Ray, and summarise them.

Episode ``e`` of a run with base seed ``S`` is reset with seed ``S + e`` (:func:`run_episode`).
"""

from __future__ import annotations

import math
import multiprocessing as mp
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import vo_env
from baselines.lab.episodes import SOFTENED_SLACK, one_blas_thread, run_episode
from baselines.lab.registry import make_policy


@dataclass(frozen=True)
class EvalSpec:
    """What to evaluate: a policy (by name, with options) on an environment (with options)."""

    policy: str
    env_options: dict[str, Any] = field(default_factory=dict)
    policy_options: dict[str, Any] = field(default_factory=dict)

    def make_env(self, **extra):
        return vo_env.parallel_env(**{**self.env_options, **extra})

    def make_policy(self):
        return make_policy(self.policy, **self.policy_options)


# --------------------------------------------------------------------- parallel workers
_WORKER: dict[str, Any] = {}


def scene_options(args: Any) -> dict[str, Any]:
    """The env options that a command's scene flags ask for.

    Reads ``scenario_file`` (or ``scenario``), ``noise_scale`` and, when set (not None),
    ``n_agents``, ``max_steps`` and ``noise_truncation`` from ``args`` (an argparse namespace).
    """
    options: dict[str, Any] = {"noise_scale": args.noise_scale}
    if args.scenario_file is not None:
        options["scenario_file"] = str(args.scenario_file)
    else:
        options["scenario"] = args.scenario
    for key in ("n_agents", "max_steps", "noise_truncation"):
        if getattr(args, key, None) is not None:
            options[key] = getattr(args, key)
    return options


def _worker_init(spec: EvalSpec) -> None:
    one_blas_thread()
    _WORKER["env"] = spec.make_env()
    _WORKER["policy"] = spec.make_policy()


def _worker_run(item: tuple[int, int]) -> tuple[int, dict]:
    index, seed = item
    row = run_episode(_WORKER["env"], _WORKER["policy"], seed)
    row["episode"] = index
    return index, row


def evaluate(
    spec: EvalSpec,
    episodes: int,
    seed: int = 0,
    workers: int = 1,
    backend: str = "local",
    skip: Iterable[int] = (),
    on_result: Callable[[dict], None] | None = None,
    progress: bool = True,
    ray_address: str | None = None,
) -> list[dict]:
    """Run ``episodes`` episodes (indices not in ``skip``) and return their rows, by index.

    ``workers`` > 1 runs them in local processes; ``backend="ray"`` runs them as Ray tasks.
    ``on_result`` is called with each row as it completes (to save it, for resumable runs).
    """
    if episodes < 0:
        raise ValueError(f"episodes must be >= 0, got {episodes}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    skip = set(skip)
    todo = [(e, seed + e) for e in range(episodes) if e not in skip]
    rows: dict[int, dict] = {}
    bar = _progress(len(todo), f"{spec.policy}", progress)

    def done(index: int, row: dict) -> None:
        rows[index] = row
        if on_result is not None:
            on_result(row)
        bar.update(1)
        bar.set_postfix(success=f"{np.mean([r['success'] for r in rows.values()]):.2f}")

    try:
        if backend == "ray":
            from baselines.lab.ray_backend import run_on_ray

            for index, row in run_on_ray(spec, todo, workers, ray_address):
                done(index, row)
        elif backend != "local":
            raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
        elif workers == 1 or len(todo) <= 1:
            env, policy = spec.make_env(), spec.make_policy()
            with one_blas_thread():  # as the workers; restored after
                for index, s in todo:
                    row = run_episode(env, policy, s)
                    row["episode"] = index
                    done(index, row)
        else:
            # fork is cheapest, but a parent that has loaded torch (a PPO policy) deadlocks its
            # forked children in torch's thread pools: start those workers from a fresh server
            ctx = mp.get_context("forkserver" if "torch" in sys.modules else "fork")
            with ctx.Pool(workers, initializer=_worker_init, initargs=(spec,)) as pool:
                for index, row in pool.imap_unordered(_worker_run, todo):
                    done(index, row)
    finally:
        bar.close()
    return [rows[i] for i in sorted(rows)]


def _progress(total: int, desc: str, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=not enabled, leave=False, dynamic_ncols=True)


# --------------------------------------------------------------------- summaries
def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarize(rows: list[dict]) -> dict[str, Any]:
    """Aggregate per-episode rows into the summary of docs/design.md s.7."""
    n = len(rows)
    if n == 0:
        return {"episodes": 0}
    success = np.array([r["success"] for r in rows])
    goal = np.array([r["goal_reached"] for r in rows])
    mind = np.array([np.inf if r["min_distance"] is None else r["min_distance"] for r in rows])
    ttg = [r["mean_time_to_goal"] for r in rows if r["mean_time_to_goal"] is not None]
    solve = [r["solve_ms_median"] for r in rows if r.get("solve_ms_median") is not None]
    out: dict[str, Any] = {
        "episodes": n,
        "success_rate": float(success.mean()),
        "success_ci95": list(wilson_interval(int(success.sum()), n)),
        "goal_rate": float(goal.mean()),
        "goal_ci95": list(wilson_interval(int(goal.sum()), n)),
        "collision_rate": float(1.0 - success.mean()),
        "collisions_total": int(sum(r["collisions"] for r in rows)),
        "min_distance": _finite(mind.min()),
        "min_distance_successful": _finite(mind[success].min()) if success.any() else None,
        "mean_min_distance": _finite(mind[np.isfinite(mind)].mean()) if np.isfinite(mind).any() else None,
        "mean_min_distance_successful": (_finite(mind[success].mean()) if success.any() else None),
        "mean_time_to_goal": float(np.mean(ttg)) if ttg else None,
        "solve_ms_median": float(np.median(solve)) if solve else None,
        "fallbacks_total": int(sum(r.get("fallbacks", 0) for r in rows)),
        "seeds": [r["seed"] for r in rows],
    }
    if any("intervention_rate" in r for r in rows):
        inter = sum(r.get("interventions", 0) for r in rows)
        steps = sum(r.get("agent_steps", 0) for r in rows)
        out["intervention_rate"] = inter / max(steps, 1)
    return out


def _finite(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


__all__ = ["SOFTENED_SLACK", "EvalSpec", "evaluate", "one_blas_thread", "run_episode", "summarize",
           "wilson_interval"]  # fmt: skip
