#!/usr/bin/env python
"""Reproduce the paper's figures and Table II, and check the chance constraint's calibration.

One command writes everything under ``--out`` (default ``results/paper/``), ending with a
markdown report ``report.md`` that embeds the figures::

    vo-env reproduce --workers 2            # the full run (hours)
    vo-env reproduce --quick                # a smoke run (about a minute)
    vo-env reproduce --report-only          # rebuild report + figures only
    vo-env reproduce --only table --policies vo-mpc,det-mpc --noise 1

Parts (``--only``, comma separated; default all):

* ``figures``: Fig. 5/6 analogues, one recorded episode of ``vo-mpc`` (noise 1, seed
  ``--seed``) on paper1..paper4: 2-D trajectories with references, x-y-time, pair distances.
* ``table``: Table II analogue, ``--scenario`` (paper4) at noise 0.25, 1 and 4 for det-mpc,
  vo-mpc, vo-mpc-paper and orca, ``--episodes`` seeds per cell, beside the paper's numbers.
* ``timing``: Fig. 7 analogue, wall time of ``--timing-policy`` per agent-step and per team
  step on circle swaps of ``--timing-sizes`` agents, ``--timing-steps`` steps each.
* ``scenes``: the paper's scenarios 1-3 and the issue's further scenes (``--scenes``: paper1,
  paper2, paper3, crossing8, circle24, mixed-radii, fast-swap at 2.4 m/s, movers6) for
  ``--scene-policies`` (vo-mpc, det-mpc) at ``--scene-noise`` (default 0.25, 1, 4),
  ``--episodes`` seeds per cell, resumable like the table.
* ``calibration``: Monte Carlo check of Lemma 1 (kappa with erfinv, and the authors' erf)
  on a few collision-cone geometries.

Resumable: each table episode is appended to ``cells/<cell>.jsonl`` as it finishes, and a
re-run skips the saved episodes (see :mod:`baselines.lab.experiments`); recorded episodes,
timing runs and calibration results are cached likewise. Ctrl-C keeps everything saved and
rebuilds the report from it. The cell key hashes the policy, its options and the environment
options (scenario, noise, step limit), so changed options never mix with old results.

Layout of ``--out``::

    report.md                    the report (figures embedded with relative paths)
    summary.json                 Table II, timing and calibration numbers (machine-readable)
    cells/<key>.jsonl            one row per finished episode (Table II and scene cells)
    cells/<key>.spec.json        the cell's identity (policy, options, env options, seed)
    episodes/<key>.npz / .json   recorded episodes of the Fig. 5/6 part (trajectory, metrics)
    timing/<key>.json            one compute-time run per team size
    calibration.json             Monte Carlo counts per geometry and delta
    figures/*.png                every figure of the report
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import brentq
from scipy.special import erf, erfinv, ndtr

from agents.sb3_policy import PICKLE_WARNING, TRUST_FLAG_HELP, trust_all_models
from baselines.lab import plotting
from baselines.lab.evaluation import EvalSpec, one_blas_thread, run_episode, summarize, wilson_interval
from baselines.lab.experiments import Cell, CellMismatchError, CellStore, ResultsFileError, canonical
from baselines.lab.provenance import load_average, machine_info
from baselines.vo import geometry
from vo_env import validation as check
from vo_env.catalogue import named_scenes
from vo_env.files import atomic_write_json, atomic_write_text

PARTS = ("figures", "table", "scenes", "timing", "calibration")
FIGURE_SCENARIOS = ("paper1", "paper2", "paper3", "paper4")
TABLE_POLICIES = ("det-mpc", "vo-mpc", "vo-mpc-paper", "orca")
NOISE_LEVELS = (0.25, 1.0, 4.0)
TIMING_SIZES = (4, 8, 12, 16, 24, 32, 48)
DELTAS = (0.05, 0.1, 0.2)
#: The paper's scenarios 1-3 and the further scenes of the VO-MPC issue: name -> env options.
SCENES: dict[str, dict[str, Any]] = named_scenes(
    "paper1", "paper2", "paper3", "crossing8", "circle24", "mixed-radii", "fast-swap", "movers6"
)
SCENE_POLICIES = ("vo-mpc", "det-mpc")
SAMPLING_TIME_MS = 50.0

#: The paper's Table II (the paper's Table II): noise -> planner -> (success rate, min distance m).
PAPER_TABLE = {
    0.25: {"det-mpc": (0.72, 0.112), "vo-mpc": (1.00, 0.167)},
    1.0: {"det-mpc": (0.61, 0.136), "vo-mpc": (1.00, 0.194)},
    4.0: {"det-mpc": (0.41, 0.148), "vo-mpc": (1.00, 0.231)},
}
#: Which of the paper's columns each of our planners is compared with.
PAPER_COLUMN = {"det-mpc": "det-mpc", "vo-mpc": "vo-mpc", "vo-mpc-paper": "vo-mpc"}

QUICK = {
    "episodes": 2,
    "noise": (1.0,),
    "max_steps": 30,
    "timing_sizes": (4, 8),
    "timing_steps": 20,
    "samples": 2000,
    "scenes": ("crossing8", "fast-swap"),
    "scene_noise": (1.0,),
}
FULL = {
    "episodes": 100,
    "noise": NOISE_LEVELS,
    "max_steps": None,
    "timing_sizes": TIMING_SIZES,
    "timing_steps": 150,
    "samples": 20000,
    "scenes": tuple(SCENES),
    "scene_noise": NOISE_LEVELS,
}


# ============================================================================ configuration
@dataclass
class Config:
    out: Path
    parts: tuple[str, ...]
    episodes: int
    workers: int
    seed: int
    policies: tuple[str, ...]
    noise: tuple[float, ...]
    scenario: str
    max_steps: int | None
    timing_policy: str
    timing_sizes: tuple[int, ...]
    timing_steps: int
    samples: int
    scenes: tuple[str, ...] = ()
    scene_policies: tuple[str, ...] = SCENE_POLICIES
    scene_noise: tuple[float, ...] = (1.0,)
    policy_options: dict[str, dict[str, Any]] = field(default_factory=dict)
    quick: bool = False
    report_only: bool = False
    progress: bool = True
    retime: bool = False

    def options(self, policy: str) -> dict[str, Any]:
        return dict(self.policy_options.get(policy, {}))

    def env_options(self, **kw) -> dict[str, Any]:
        out = dict(kw)
        if self.max_steps is not None:
            out["max_steps"] = self.max_steps
        return out


def _csv(kind):
    def parse(text: str):
        try:
            return tuple(kind(x) for x in text.split(",") if x.strip())
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return parse


def parse_args(argv=None) -> Config:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("results/paper"), help="results folder")
    p.add_argument("--quick", action="store_true", help="smoke run: tiny budgets everywhere")
    p.add_argument("--report-only", action="store_true", help="rebuild report and figures, run nothing")
    p.add_argument("--only", type=_csv(str), default=PARTS, help=f"parts to run: {','.join(PARTS)}")
    p.add_argument("--workers", type=int, default=2, help="local worker processes (table cells)")
    p.add_argument("--seed", type=int, default=0, help="base seed; episode e uses seed+e")
    p.add_argument("--episodes", type=int, help="episodes per Table II cell (default 100, quick 2)")
    p.add_argument("--policies", type=_csv(str), default=TABLE_POLICIES,
                   help=f"Table II planners (ppo:PATH: {PICKLE_WARNING})")  # fmt: skip
    p.add_argument("--noise", type=_csv(float), help="noise scales (default 0.25,1,4; quick 1)")
    p.add_argument("--scenario", default="paper4", help="Table II scenario (default paper4)")
    p.add_argument("--max-steps", type=int, help="step limit of every episode (quick 30)")
    p.add_argument("--scenes", type=_csv(str), help=f"scenes part, from {','.join(SCENES)} (default all)")
    p.add_argument("--scene-policies", type=_csv(str), default=SCENE_POLICIES,
                   help="scenes part planners (ppo:PATH: a pickle, see --trust-model)")  # fmt: skip
    p.add_argument("--scene-noise", type=_csv(float), help="scenes part noise scales (default 0.25,1,4)")
    p.add_argument("--timing-policy", default="vo-mpc",
                   help="a policy name (ppo:PATH: a pickle, see --trust-model)")  # fmt: skip
    p.add_argument("--timing-sizes", type=_csv(int), help="team sizes (default 4,...,48; quick 4,8)")
    p.add_argument("--timing-steps", type=int, help="steps per timing run (default 150; quick 20)")
    p.add_argument("--retime", action="store_true",
                   help="run the timing part again where it is cached (its figures depend on the machine's "
                        "load; the other parts are deterministic and stay cached)")  # fmt: skip
    p.add_argument("--samples", type=int, help="Monte Carlo samples per case (default 20000)")
    p.add_argument(
        "--policy-option",
        action="append",
        default=[],
        metavar="POLICY:KEY=VALUE",
        help="option for one planner (repeatable), VALUE parsed as JSON if possible",
    )
    p.add_argument("--trust-model", action="store_true", help=TRUST_FLAG_HELP)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    a = p.parse_args(argv)
    base = QUICK if a.quick else FULL
    unknown = sorted(set(a.only) - set(PARTS))
    if unknown:
        p.error(f"--only: unknown part(s) {', '.join(unknown)}; known: {', '.join(PARTS)}")
    scenes = tuple(a.scenes) if a.scenes else tuple(base["scenes"])
    unknown = sorted(set(scenes) - set(SCENES))
    if unknown:
        p.error(f"--scenes: unknown scene(s) {', '.join(unknown)}; known: {', '.join(SCENES)}")
    options: dict[str, dict[str, Any]] = {}
    for item in a.policy_option:
        head, sep, value = item.partition("=")
        policy, colon, key = head.partition(":")
        if not (sep and colon and policy and key):
            p.error(f"--policy-option expects POLICY:KEY=VALUE, got {item!r}")
        options.setdefault(policy, {})[key] = check.option_value(value)
    cfg = Config(
        out=a.out,
        parts=tuple(x for x in PARTS if x in a.only),
        episodes=a.episodes if a.episodes is not None else base["episodes"],
        workers=a.workers,
        seed=a.seed,
        policies=tuple(a.policies),
        noise=tuple(a.noise) if a.noise else tuple(base["noise"]),
        scenario=a.scenario,
        max_steps=a.max_steps if a.max_steps is not None else base["max_steps"],
        timing_policy=a.timing_policy,
        timing_sizes=tuple(a.timing_sizes) if a.timing_sizes else tuple(base["timing_sizes"]),
        timing_steps=a.timing_steps if a.timing_steps is not None else base["timing_steps"],
        samples=a.samples if a.samples is not None else base["samples"],
        scenes=scenes,
        scene_policies=tuple(a.scene_policies),
        scene_noise=tuple(a.scene_noise) if a.scene_noise else tuple(base["scene_noise"]),
        policy_options=options,
        quick=a.quick,
        report_only=a.report_only,
        progress=not a.quiet,
        retime=a.retime,
    )
    if cfg.episodes < 1 or cfg.workers < 1 or cfg.timing_steps < 1 or cfg.samples < 10:
        p.error("--episodes, --workers, --timing-steps must be >= 1 and --samples >= 10")
    if cfg.max_steps is not None and cfg.max_steps < 1:
        p.error("--max-steps must be >= 1")
    if any(s < 0 for s in (*cfg.noise, *cfg.scene_noise)):
        p.error("--noise scales must be >= 0")
    try:  # the same limits as the env's, and a results folder that can be written, before any work
        check.integer("--seed", cfg.seed, minimum=0)
        check.integer("--workers", cfg.workers, minimum=1, maximum=1024)
        check.integer("--episodes", cfg.episodes, minimum=1, maximum=10_000_000)
        if cfg.max_steps is not None:
            check.integer("--max-steps", cfg.max_steps, maximum=check.MAX_STEPS)
        for s in (*cfg.noise, *cfg.scene_noise):
            check.number("--noise/--scene-noise", s, minimum=0.0, maximum=check.MAX_NOISE_SCALE)
        for n in cfg.timing_sizes:
            check.integer("--timing-sizes", n, minimum=2, maximum=check.MAX_AGENTS)
        check.output_dir("--out", cfg.out)
    except ValueError as exc:
        p.error(str(exc))
    if a.trust_model:
        trust_all_models()
    return cfg


# ============================================================================ cells
def table_cells(cfg: Config) -> list[tuple[float, str, Cell]]:
    out = []
    for noise in cfg.noise:
        for policy in cfg.policies:
            env = cfg.env_options(scenario=cfg.scenario, noise_scale=float(noise))
            spec = EvalSpec(policy, env, cfg.options(policy))
            out.append((float(noise), policy, Cell(spec, cfg.episodes, cfg.seed, label="table")))
    return out


def scene_cells(cfg: Config) -> list[tuple[str, float, str, Cell]]:
    out = []
    for scene in cfg.scenes:
        for noise in cfg.scene_noise:
            for policy in cfg.scene_policies:
                env = cfg.env_options(**SCENES[scene], noise_scale=float(noise))
                spec = EvalSpec(policy, env, cfg.options(policy))
                out.append((scene, float(noise), policy, Cell(spec, cfg.episodes, cfg.seed, label="scenes")))
    return out


def figure_cells(cfg: Config) -> list[tuple[str, Cell]]:
    out = []
    for scenario in FIGURE_SCENARIOS:
        env = cfg.env_options(scenario=scenario, noise_scale=1.0, record=True)
        out.append((scenario, Cell(EvalSpec("vo-mpc", env, cfg.options("vo-mpc")), 1, cfg.seed, "fig5")))
    return out


def timing_cells(cfg: Config) -> list[tuple[int, Cell]]:
    out = []
    for n in cfg.timing_sizes:
        env = {"scenario": "circle", "n_agents": int(n), "noise_scale": 1.0, "max_steps": cfg.timing_steps}
        spec = EvalSpec(cfg.timing_policy, env, cfg.options(cfg.timing_policy))
        out.append((int(n), Cell(spec, 1, cfg.seed, label="timing")))
    return out


def _log(msg: str) -> None:
    print(msg, flush=True)


def _saved_json(path: Path) -> Any:
    """The JSON object saved in ``path``, or None, with a warning naming the file, if it is not a
    readable JSON object (a damaged results file is left out of the report, never a crash)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        _log(f"warning: {path}: unreadable results file ({exc}); left out (delete it to run it again)")
        return None
    if not isinstance(data, dict):
        _log(f"warning: {path}: not a JSON object; left out (delete it to run it again)")
        return None
    return data


# ============================================================================ figures (Fig. 5, 6)
def run_figures(cfg: Config) -> None:
    from tqdm.auto import tqdm

    cells = figure_cells(cfg)
    todo = [(s, c) for s, c in cells if not _episode_paths(cfg, c)[1].exists()]
    _log(f"figures: {len(cells)} recorded episodes, {len(cells) - len(todo)} cached, {len(todo)} to run")
    for scenario, cell in tqdm(todo, desc="figures", disable=not cfg.progress or not todo):
        env, policy = cell.spec.make_env(), cell.spec.make_policy()
        row = run_episode(env, policy, cell.seed, log_markers=True)
        npz, meta = _episode_paths(cfg, cell)
        npz.parent.mkdir(parents=True, exist_ok=True)
        tmp = npz.with_name(f".{npz.name}.tmp")
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **env.episode_log.arrays())
        os.replace(tmp, npz)
        atomic_write_json(meta, {"scenario": scenario, "identity": cell.identity(), "metrics": row})


def _episode_paths(cfg: Config, cell: Cell) -> tuple[Path, Path]:
    base = cfg.out / "episodes" / cell.key
    return base.with_suffix(".npz"), base.with_suffix(".json")


# ============================================================================ timing (Fig. 7)
def time_episode(spec: EvalSpec, seed: int) -> dict[str, Any]:
    """One episode with the policy's wall time per call (team step) and per live agent."""
    env, policy = spec.make_env(), spec.make_policy()
    observations, infos = env.reset(seed=seed)
    policy.reset(env, seed=seed)
    team_ms: list[float] = []
    live: list[int] = []
    while env.agents:
        t0 = time.perf_counter()
        actions = policy.act(observations, infos)
        team_ms.append(1e3 * (time.perf_counter() - t0))
        live.append(len(observations))
        observations, _, _, _, infos = env.step(actions)
        if len(observations) != len(env.agents):
            observations = {a: observations[a] for a in env.agents}
            infos = {a: infos[a] for a in env.agents}
    team = np.asarray(team_ms)
    per_agent = team / np.maximum(np.asarray(live), 1)
    metrics = env.episode_summary()
    return {
        "n_agents": env.scenario.n_agents,
        "steps": len(team),
        "agent_ms_median": float(np.median(per_agent)),
        "agent_ms_p90": float(np.percentile(per_agent, 90)),
        "team_ms_median": float(np.median(team)),
        "team_ms_p90": float(np.percentile(team, 90)),
        "team_ms": team.tolist(),
        "live": live,
        "success": bool(metrics["success"]),
        "min_distance": metrics["min_distance"],
        "load_average": load_average(),
    }


def run_timing(cfg: Config) -> None:
    from tqdm.auto import tqdm

    cells = timing_cells(cfg)
    todo = [(n, c) for n, c in cells if cfg.retime or not _timing_path(cfg, c).exists()]
    _log(f"timing: {len(cells)} team sizes, {len(cells) - len(todo)} cached, {len(todo)} to run"
         + (" (--retime)" if cfg.retime else ""))  # fmt: skip
    # the planner's time on one core, as benchmark.py measures it (restored afterwards)
    with one_blas_thread():
        for _n, cell in tqdm(todo, desc="timing", disable=not cfg.progress or not todo):
            row = time_episode(cell.spec, cell.seed)
            row["identity"] = cell.identity()
            atomic_write_json(_timing_path(cfg, cell), row)


def _timing_path(cfg: Config, cell: Cell) -> Path:
    return cfg.out / "timing" / f"{cell.key}.json"


# ============================================================================ calibration
#: name -> (p_ij (m), nominal relative velocity v_ij (m/s)); combined radius CAL_RADIUS.
CAL_RADIUS = 0.2
CAL_COV = 0.05 * np.array([[1.0, 0.3], [0.3, 0.6]])  # (m/s)^2, the size of s*M at s = 1


def _rot(v, angle: float) -> list[float]:
    c, s = math.cos(angle), math.sin(angle)
    return [c * v[0] - s * v[1], s * v[0] + c * v[1]]


CAL_GEOMETRIES: dict[str, tuple[list[float], list[float]]] = {
    # host +x at 0.5 m/s, neighbour -x at 0.5 m/s, 1 m ahead
    "head-on": ([1.0, 0.0], [1.0, 0.0]),
    # host +x at 0.8 m/s, neighbour +y at 0.8 m/s, both 0.6 m from the meeting point
    "crossing 90 deg": ([0.6, -0.6], [0.8, -0.8]),
    # host 1.0 m/s behind a neighbour doing 0.4 m/s, slightly offset
    "overtaking": ([0.8, 0.05], [0.6, 0.0]),
    # relative velocity 0.02 rad outside the cone edge (a = asin(0.2 / 1))
    "near-tangent": ([1.0, 0.0], _rot([0.8, 0.0], math.asin(CAL_RADIUS / 1.0) + 0.02)),
    # 0.1 m gap, wide cone (half-angle 42 deg)
    "close range": ([0.3, 0.0], [0.5, 0.2]),
}


def calibration_config(cfg: Config) -> dict[str, Any]:
    return canonical(
        {
            "samples": cfg.samples,
            "seed": cfg.seed,
            "deltas": DELTAS,
            "radius": CAL_RADIUS,
            "cov": CAL_COV,
            "geometries": CAL_GEOMETRIES,
        }
    )


def calibrate(samples: int, seed: int) -> list[dict[str, Any]]:
    """Monte Carlo of Pr(v_ij in cone) and Pr(N . v_ij <= 0) with the mean on the tightened row."""
    L = np.linalg.cholesky(CAL_COV)
    cases = []
    for gi, (name, (p, v_nom)) in enumerate(CAL_GEOMETRIES.items()):
        p, v_nom = np.asarray(p, float), np.asarray(v_nom, float)
        side = int(geometry.choose_side(v_nom, p, CAL_RADIUS))
        normal = geometry.side_normal(geometry.collision_cone(p, CAL_RADIUS), side)
        sigma = float(np.sqrt(normal @ CAL_COV @ normal))
        for di, delta in enumerate(DELTAS):
            rng = np.random.default_rng([seed, gi, di])
            z = rng.standard_normal((samples, 2)) @ L.T  # common random numbers for both kappas
            k_inv = float(geometry.kappa(normal, CAL_COV, delta))
            k_erf = float(math.sqrt(2.0) * sigma * erf(1.0 - 2.0 * delta))
            case: dict[str, Any] = {
                "geometry": name,
                "delta": delta,
                "side": side,
                "samples": samples,
                "normal": normal.tolist(),
                "sigma": sigma,
            }
            for tag, k in (("erfinv", k_inv), ("erf", k_erf)):
                mean = v_nom + (k - normal @ v_nom) * normal  # on the tightened boundary
                v = mean + z
                half = int(np.count_nonzero(v @ normal <= 0.0))
                cone = int(np.count_nonzero(geometry.in_cone(v, p, CAL_RADIUS)))
                case[tag] = {
                    "kappa": k,
                    "mean": mean.tolist(),
                    "half_count": half,
                    "half_p": half / samples,
                    "half_ci95": list(wilson_interval(half, samples)),
                    "half_exact": float(ndtr(-k / sigma)),
                    "cone_count": cone,
                    "cone_p": cone / samples,
                    "cone_ci95": list(wilson_interval(cone, samples)),
                }
            cases.append(case)
    return cases


def run_calibration(cfg: Config) -> None:
    path = cfg.out / "calibration.json"
    conf = calibration_config(cfg)
    if path.exists():
        saved = _saved_json(path)
        if saved is not None and saved.get("config") == conf:
            _log("calibration: cached")
            return
    t0 = time.perf_counter()
    cases = calibrate(cfg.samples, cfg.seed)
    atomic_write_json(path, {"config": conf, "cases": cases})
    _log(f"calibration: {len(cases)} cases x {cfg.samples} samples in {time.perf_counter() - t0:.1f} s")


# ============================================================================ report helpers
def _fmt(v, spec: str = ".3f", none: str = "-") -> str:
    return none if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def _pct_ci(p, ci) -> str:
    if p is None:
        return "-"
    return f"{100 * p:.0f}% [{100 * ci[0]:.0f}, {100 * ci[1]:.0f}]"


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _image(path: Path, out: Path, alt: str) -> str:
    return f"![{alt}]({path.relative_to(out).as_posix()})"


def _figure(ncols: int = 1, size=(6.0, 4.0)):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, ncols, squeeze=False)[0]
    return fig, axes


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


# ============================================================================ report sections
def section_figures(cfg: Config, figdir: Path) -> tuple[list[str], dict]:
    lines = ["## Fig. 5 and Fig. 6 analogues: trajectories and pair distances (vo-mpc, noise x1)", ""]
    lines.append(
        f"One episode per scenario, seed {cfg.seed}, `vo-mpc` with options "
        f"`{json.dumps(cfg.options('vo-mpc'))}`. Solid lines: true paths; dotted: the straight-line "
        "references; discs drawn about every second. The distance plots show every pair's centre "
        "distance with the contact distance 2r = 0.2 m dashed (the paper's Fig. 6)."
    )
    lines.append("")
    outcome_rows, figs5, figs6, data = [], [], [], {}
    for scenario, cell in figure_cells(cfg):
        npz, meta = _episode_paths(cfg, cell)
        if not (npz.exists() and meta.exists()):
            outcome_rows.append([scenario, "not run yet", "", "", "", "", ""])
            continue
        saved = _saved_json(meta)
        if saved is None or not isinstance(saved.get("metrics"), dict):
            outcome_rows.append([scenario, "unreadable results file", "", "", "", "", ""])
            continue
        row = saved["metrics"]
        data[scenario] = row
        with np.load(npz) as f:
            log = {k: f[k] for k in f.files}
        title = f"vo-mpc on {scenario}, noise x1, seed {cfg.seed}"
        p2 = plotting.plot_trajectories(log, figdir / f"fig5_{scenario}_2d.png", title=title)
        p3 = plotting.plot_trajectories_3d(log, figdir / f"fig5_{scenario}_3d.png", title=title)
        pd = plotting.plot_pairwise_distances(log, figdir / f"fig6_{scenario}_distances.png", title=title)
        figs5.append((scenario, p2, p3))
        figs6.append((scenario, pd))
        outcome_rows.append(
            [
                scenario,
                "yes" if row["success"] else "**no**",
                "yes" if row["goal_reached"] else "no",
                _fmt(row["min_distance"]),
                _fmt(row["mean_time_to_goal"], ".2f"),
                _fmt(row.get("solve_ms_median"), ".2f"),
                f"{row.get('fallbacks', 0)} / {_fmt(row.get('max_slack'), '.3g')}",
            ]
        )
    header = [
        "scenario",
        "collision-free",
        "all goals",
        "min distance [m]",
        "mean time to goal [s]",
        "solve [ms/agent-step]",
        "fallbacks / max slack",
    ]
    lines += [_md_table(header, outcome_rows), ""]
    for scenario, p2, p3 in figs5:
        lines += [
            f"### {scenario}",
            "",
            _image(p2, cfg.out, f"{scenario} 2-D") + " " + _image(p3, cfg.out, f"{scenario} x-y-t"),
            "",
        ]
    if figs6:
        lines += ["### Pair distances (Fig. 6)", ""]
        lines += [_image(pd, cfg.out, f"{s} distances") for s, pd in figs6]
        lines.append("")
    return lines, data


def section_table(cfg: Config, store: CellStore, figdir: Path) -> tuple[list[str], list[dict]]:
    import vo_env

    radius = float(np.min(vo_env.make_scenario(cfg.scenario).radii))
    lines = [f"## Table II analogue: {cfg.scenario} under noise", ""]
    results: list[dict] = []
    rows_md = []
    for noise, policy, cell in table_cells(cfg):
        rows = store.rows(cell)
        status = store.status(cell)
        s = summarize(rows)
        ok_r = sum(r["min_distance"] is not None and r["min_distance"] >= radius for r in rows)
        paper = PAPER_TABLE.get(noise, {}).get(PAPER_COLUMN.get(policy, ""), None)
        max_slack = max((r.get("max_slack", 0.0) for r in rows), default=None)
        results.append(
            {
                "noise": noise,
                "policy": policy,
                "key": cell.key,
                "status": str(status),
                "complete": status.complete,
                "summary": s,
                "max_slack": max_slack,
                "paper": paper,
                "success_at_r": ok_r / len(rows) if rows else None,
            }
        )
        if not rows:
            rows_md.append([f"{noise:g}", policy, f"0/{cell.episodes}"] + ["-"] * 12)
            continue
        rows_md.append(
            [
                f"{noise:g}",
                policy,
                str(status),
                _pct_ci(s["success_rate"], s["success_ci95"]),
                "-" if paper is None else f"{100 * paper[0]:.0f}%",
                _fmt(s["min_distance"]),
                _fmt(s["min_distance_successful"]),
                "-" if paper is None else f"{paper[1]:.3f}",
                _fmt(s["mean_min_distance"]),
                _pct_ci(s["goal_rate"], s["goal_ci95"]),
                _fmt(s["mean_time_to_goal"], ".2f"),
                _fmt(s["solve_ms_median"], ".2f"),
                f"{100 * ok_r / len(rows):.0f}%",
                str(s["fallbacks_total"]),
                _fmt(max_slack, ".3g"),
            ]
        )
    header = [
        "noise",
        "planner",
        "episodes",
        "success [95% CI]",
        "paper success",
        "min dist all [m]",
        "min dist successful [m]",
        "paper min dist [m]",
        "mean min dist [m]",
        "goal rate [95% CI]",
        "mean time to goal [s]",
        "solve [ms/agent-step]",
        f"d_min >= r ({radius:g} m)",
        "fallbacks",
        "max slack",
    ]
    env_text = json.dumps(cfg.env_options(scenario=cfg.scenario))
    opts = {p: cfg.options(p) for p in cfg.policies if cfg.options(p)}
    lines += [
        f"Seeds {cfg.seed}..{cfg.seed + cfg.episodes - 1} per cell (the same seeds for every planner), "
        f"environment options `{env_text}`, policy options `{json.dumps(opts)}` (registry defaults "
        "otherwise). Success = no centre distance below r_i + r_j in the episode; goal rate = every "
        "agent within 0.1 m of its goal by the step limit; min distance is the smallest centre "
        "distance over all runs of the cell, and over the collision-free runs as the paper reports it.",
        "",
        _md_table(header, rows_md),
        "",
        "Paper's numbers (its Table II): 'paper success' / 'paper min dist' beside det-mpc are the "
        "paper's deterministic MPC; beside vo-mpc and vo-mpc-paper they are the paper's VO-MPC (the "
        "paper's method is the both-half-planes `vo-mpc-paper`; `vo-mpc` is the corrected one-sided "
        "form). The paper reports minimum distances of 0.112-0.148 m for its *successful* "
        "deterministic-MPC runs, below 2r = 0.2 m, so its collision test cannot have been d < 2r; "
        "the text under its Fig. 6 treats distances above the radius (0.1 m) as safe. The column "
        "'d_min >= r' gives our success rate under that reading, for comparison only.",
        "",
    ]
    partial = [r for r in results if not r["complete"]]
    if partial:
        lines += [
            f"**{len(partial)} of {len(results)} cells are incomplete** (episodes column); "
            "re-run the same command to finish them.",
            "",
        ]
    fig_path = plot_table(results, figdir / "table2.png", radius)
    if fig_path is not None:
        lines += [_image(fig_path, cfg.out, "Table II"), ""]
    return lines, results


def section_scenes(cfg: Config, store: CellStore) -> tuple[list[str], list[dict]]:
    cells = scene_cells(cfg)
    if not cells:
        return [], []
    lines = ["## Paper scenarios 1-3 and further scenes", ""]
    results: list[dict] = []
    rows_md = []
    for scene, noise, policy, cell in cells:
        rows = store.rows(cell)
        status = store.status(cell)
        s = summarize(rows)
        results.append({"scene": scene, "noise": noise, "policy": policy, "key": cell.key,
                        "status": str(status), "complete": status.complete, "summary": s})  # fmt: skip
        if not rows:
            rows_md.append([scene, f"{noise:g}", policy, f"0/{cell.episodes}"] + ["-"] * 6)
            continue
        rows_md.append(
            [
                scene,
                f"{noise:g}",
                policy,
                str(status),
                _pct_ci(s["success_rate"], s["success_ci95"]),
                _pct_ci(s["goal_rate"], s["goal_ci95"]),
                _fmt(s["min_distance"]),
                _fmt(s["mean_time_to_goal"], ".2f"),
                _fmt(s["solve_ms_median"], ".2f"),
                str(s["fallbacks_total"]),
            ]
        )
    header = ["scene", "noise", "planner", "episodes", "success [95% CI]", "goal rate [95% CI]",
              "min dist [m]", "mean time to goal [s]", "solve [ms/agent-step]", "fallbacks"]  # fmt: skip
    lines += [
        "The paper's scenarios 1-3 and the VO-MPC issue's further scenes, same seeds for every planner. "
        "Environment options per "
        "scene: " + "; ".join(f"{name} `{json.dumps(SCENES[name])}`" for name in cfg.scenes) + ".",
        "",
        _md_table(header, rows_md),
        "",
    ]
    partial = [r for r in results if not r["complete"]]
    if partial:
        lines += [f"**{len(partial)} of {len(results)} scene cells are incomplete**; re-run to finish.", ""]
    return lines, results


def plot_table(results: list[dict], path: Path, radius: float) -> Path | None:
    have = [r for r in results if r["summary"].get("episodes")]
    if not have:
        return None
    fig, (ax1, ax2) = _figure(2, size=(10.0, 4.0))
    policies = list(dict.fromkeys(r["policy"] for r in have))
    for i, policy in enumerate(policies):
        rs = sorted((r for r in have if r["policy"] == policy), key=lambda r: r["noise"])
        x = np.array([max(r["noise"], 1e-3) for r in rs]) * 2 ** (0.06 * (i - (len(policies) - 1) / 2))
        y = np.array([r["summary"]["success_rate"] for r in rs])
        ci = np.array([r["summary"]["success_ci95"] for r in rs]).T
        line = ax1.errorbar(x, 100 * y, yerr=100 * np.abs(ci - y), marker="o", capsize=3, label=policy)
        md = [r["summary"]["min_distance_successful"] for r in rs]
        md = np.array([np.nan if m is None else m for m in md])
        ax2.plot(x, md, marker="o", color=line[0].get_color(), label=f"{policy} (successful runs)")
        md_all = np.array(
            [np.nan if r["summary"]["min_distance"] is None else r["summary"]["min_distance"] for r in rs]
        )
        ax2.plot(x, md_all, marker="x", ls=":", color=line[0].get_color(), label=f"{policy} (all runs)")
    for col, style in (("det-mpc", "s"), ("vo-mpc", "D")):
        xs = sorted(PAPER_TABLE)
        ax1.plot(
            xs,
            [100 * PAPER_TABLE[n][col][0] for n in xs],
            ls="--",
            marker=style,
            mfc="none",
            color="0.4",
            label=f"paper {col}",
        )
        ax2.plot(
            xs,
            [PAPER_TABLE[n][col][1] for n in xs],
            ls="--",
            marker=style,
            mfc="none",
            color="0.4",
            label=f"paper {col}",
        )
    ax2.axhline(2 * radius, color="r", ls=":", lw=1.0, label=f"2r = {2 * radius:g} m")
    for ax in (ax1, ax2):
        ax.set_xscale("log", base=2)
        ax.set_xticks(NOISE_LEVELS, [f"{n:g} W" for n in NOISE_LEVELS])
        ax.set_xlabel("noise")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    ax1.set_ylabel("success rate [%] (95% Wilson CI)")
    ax1.set_ylim(-5, 105)
    ax2.set_ylabel("min centre distance [m]")
    ax1.set_title("collision-free episodes")
    ax2.set_title("minimum centre distance")
    return _save(fig, path)


def section_timing(cfg: Config, figdir: Path) -> tuple[list[str], list[dict]]:
    lines = [f"## Fig. 7 analogue: compute time of `{cfg.timing_policy}` versus team size", ""]
    found = []
    for _n, cell in timing_cells(cfg):
        path = _timing_path(cfg, cell)
        saved = _saved_json(path) if path.exists() else None
        if saved is not None:
            found.append(saved)
    lines.append(
        f"Circle swaps (agents on a circle of radius >= 4 m, each to the antipode, noise x1, seed "
        f"{cfg.seed}), {cfg.timing_steps} steps each (the agents meet in the centre at about 5 s = "
        "step 100). Wall time of the policy's `act` for the whole team (one call solves every agent's "
        "QP in turn, in one process) and that time divided by the number of live agents (the cost of "
        "one agent's planner, what a decentralised robot would pay). The median ignores the first "
        "step's set-up; p90 shows the tail. Compared with the sampling time dt = 50 ms."
    )
    lines.append("")
    if not found:
        return [*lines, "Not run yet.", ""], []
    rows = []
    for r in found:
        rows.append(
            [
                r["n_agents"],
                r["steps"],
                _fmt(r["agent_ms_median"], ".2f"),
                _fmt(r["agent_ms_p90"], ".2f"),
                _fmt(r["team_ms_median"], ".1f"),
                _fmt(r["team_ms_p90"], ".1f"),
                "yes" if r["agent_ms_p90"] < SAMPLING_TIME_MS else "**no**",
                "yes" if r["team_ms_p90"] < SAMPLING_TIME_MS else "no",
                "yes" if r["success"] else "no",
                _fmt(r["min_distance"]),
                "-" if not r.get("load_average") else f"{r['load_average'][0]:.1f}",
            ]
        )
    header = [
        "agents",
        "steps",
        "agent-step median [ms]",
        "agent-step p90 [ms]",
        "team step median [ms]",
        "team step p90 [ms]",
        "agent p90 < 50 ms",
        "team p90 < 50 ms",
        "collision-free",
        "min dist [m]",
        "load avg (1 min)",
    ]
    lines += [_md_table(header, rows), ""]
    n = np.array([r["n_agents"] for r in found], float)

    def series(key: str):
        med = np.array([r[f"{key}_median"] for r in found])
        p90 = np.array([r[f"{key}_p90"] for r in found])
        return med, np.vstack([np.zeros_like(med), p90 - med])

    path = plotting.plot_lines(
        n,
        {
            "per agent-step (median, bar to p90)": series("agent_ms"),
            "per team step (median, bar to p90)": series("team_ms"),
        },
        figdir / "fig7_compute_time.png",
        xlabel="number of agents",
        ylabel="policy wall time [ms]",
        title=f"{cfg.timing_policy}: compute time per step",
        hline=(SAMPLING_TIME_MS, "sampling time 50 ms"),
        logy=True,
    )
    lines += [_image(path, cfg.out, "compute time"), ""]
    return lines, found


def section_calibration(cfg: Config, figdir: Path) -> tuple[list[str], dict | None]:
    lines = ["## Calibration of the chance constraint (Lemma 1)", ""]
    path = cfg.out / "calibration.json"
    if not path.exists():
        return [*lines, "Not run yet.", ""], None
    data = _saved_json(path)
    if data is None or "cases" not in data or "config" not in data:
        return [*lines, f"Unreadable `{path.name}` (see the warning above); delete it to run it again.",
                ""], None  # fmt: skip
    cases = data["cases"]
    n = data["config"]["samples"]
    lines.append(
        f"For each geometry (relative position p_ij, combined radius r = {CAL_RADIUS} m, nominal relative "
        "velocity) the one-sided row is chosen by the side rule (`baselines.vo.geometry.choose_side`), "
        "and the "
        "mean of v_ij ~ N(mean, S) is placed exactly on its tightened boundary: mean = v_nom + (kappa - "
        "N.v_nom) N, so N.mean = kappa with kappa from `baselines.vo.geometry.kappa(N, S, delta)` (erfinv). "
        f"S = {np.array(CAL_COV).tolist()} (m/s)^2 (anisotropic). {n} samples per case (common random "
        "numbers for both kappas); counted: the half-plane violation N.v_ij <= 0 (should equal delta) "
        "and membership of the collision cone (`baselines.vo.geometry.in_cone`, should be <= delta). The "
        "same with the authors' code's kappa_erf = sqrt(2 N'SN) erf(1 - 2 delta). 'exact' is "
        "Phi(-kappa / sqrt(N'SN)). Brackets: 95% Wilson intervals."
    )
    lines.append("")
    rows, ok_half, ok_cone, erf_bad = [], 0, 0, 0
    for c in cases:
        a, b = c["erfinv"], c["erf"]
        d = c["delta"]
        h_ok = a["half_ci95"][0] <= d <= a["half_ci95"][1]
        c_ok = a["cone_ci95"][0] <= d
        ok_half += h_ok
        ok_cone += c_ok
        erf_bad += b["half_ci95"][0] > d
        rows.append(
            [
                c["geometry"],
                f"{d:g}",
                f"{a['kappa']:.3f}",
                f"{a['half_p']:.4f} [{a['half_ci95'][0]:.4f}, {a['half_ci95'][1]:.4f}]",
                f"{a['half_exact']:.4f}",
                f"{a['cone_p']:.4f} [{a['cone_ci95'][0]:.4f}, {a['cone_ci95'][1]:.4f}]",
                f"{b['kappa']:.3f}",
                f"{b['half_p']:.4f} [{b['half_ci95'][0]:.4f}, {b['half_ci95'][1]:.4f}]",
                f"{b['half_exact']:.4f}",
                f"{b['cone_p']:.4f}",
                "ok" if h_ok and c_ok else ("**check**" if not c_ok else "delta outside CI"),
            ]
        )
    header = [
        "geometry",
        "delta",
        "kappa [m/s]",
        "Pr(N.v <= 0)",
        "exact",
        "Pr(in cone)",
        "kappa_erf",
        "Pr(N.v <= 0), erf",
        "exact, erf",
        "Pr(in cone), erf",
        "erfinv verdict",
    ]
    lines += [_md_table(header, rows), ""]
    x_cross = float(brentq(lambda x: erf(x) - erfinv(x), 0.1, 0.95))
    erf_worse = sorted({c["delta"] for c in cases if c["erf"]["half_exact"] > c["delta"] + 1e-12})
    erf_safe = sorted({c["delta"] for c in cases if c["erf"]["half_exact"] <= c["delta"] + 1e-12})
    lines += [
        f"With erfinv, delta lies inside the 95% interval of the half-plane violation in {ok_half} of "
        f"{len(cases)} cases (about 5% of cases are expected outside by chance), and the cone-membership "
        f"probability is at most delta (within its interval) in {ok_cone} of {len(cases)}. With the "
        f"authors' erf the exact violation exceeds delta for delta in {erf_worse or 'none'} "
        f"({erf_bad} cases significantly so in the samples) and is below it for delta in "
        f"{erf_safe or 'none'}: erf(x) < erfinv(x) for x = 1 - 2 delta above {x_cross:.3f}, so the "
        f"authors' margin is too small (unsafe) for every delta below {(1 - x_cross) / 2:.3f} and "
        "happens to be slightly conservative above it.",
        "",
    ]
    p = plot_calibration(cases, figdir / "calibration.png")
    return [*lines, _image(p, cfg.out, "calibration"), ""], data


def plot_calibration(cases: list[dict], path: Path) -> Path:
    deltas = sorted({c["delta"] for c in cases})
    names = list(dict.fromkeys(c["geometry"] for c in cases))
    fig, axes = _figure(len(deltas), size=(4.2 * len(deltas), 4.0))
    x = np.arange(len(names))
    series = (
        ("erfinv", "half_p", "half_ci95", "Pr(N.v <= 0), erfinv", "o", -0.2),
        ("erfinv", "cone_p", "cone_ci95", "Pr(in cone), erfinv", "s", 0.0),
        ("erf", "half_p", "half_ci95", "Pr(N.v <= 0), authors' erf", "^", 0.2),
    )
    for ax, d in zip(axes, deltas, strict=True):
        cs = {c["geometry"]: c for c in cases if c["delta"] == d}
        for tag, key, ci_key, label, mk, dx in series:
            y = np.array([cs[nm][tag][key] for nm in names])
            ci = np.array([cs[nm][tag][ci_key] for nm in names]).T
            ax.errorbar(x + dx, y, yerr=np.abs(ci - y), marker=mk, ls="", capsize=3, label=label)
        ax.axhline(d, color="k", ls="--", lw=1.0, label=f"delta = {d:g}")
        ax.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
        ax.set_ylim(0, max(0.3, 1.6 * d))
        ax.set_title(f"delta = {d:g}")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("probability (95% Wilson CI)")
    axes[0].legend(fontsize=7, loc="upper left")
    return _save(fig, path)


def _finite_json(obj: Any) -> Any:
    """``obj`` with NaN / inf floats replaced by None (strict JSON)."""
    if isinstance(obj, dict):
        return {k: _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_json(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def build_report(cfg: Config, store: CellStore, info: dict, command: str, timings: dict) -> Path:
    figdir = cfg.out / "figures"
    lines = [
        "# Reproduction: chance-constrained velocity-obstacle receding-horizon planning",
        "",
        "Zhang, Ma, Cheng, Huang, Lee, *Receding Horizon Motion Planning for Multi-Agent Systems: A "
        "Velocity Obstacle Based Probabilistic Method*; implementation notes in docs/design.md.",
        "",
        f"- Generated: {info['date']}" + (" (**quick smoke run, not the paper's budget**)" * cfg.quick),
        f"- Command: `{command}`",
        f"- Machine: {info['cpu']}, {info['cores']} cores, load average {info['load_average']} at start "
        f"({info['platform']})",
        f"- Python {info['python']}, NumPy {info['numpy']}, git commit {info['git']}",
        f"- Settings: {cfg.episodes} episodes per Table II cell, base seed {cfg.seed}, {cfg.workers} "
        f"workers, step limit {cfg.max_steps or 'scenario default (300)'}, timing {cfg.timing_steps} "
        f"steps, calibration {cfg.samples} samples",
        "- Run time of this invocation by part: "
        + (", ".join(f"{k} {v:.1f} s" for k, v in timings.items()) or "nothing run (report only)"),
        "",
    ]
    summary: dict[str, Any] = {"info": info, "command": command}
    sec, summary["figures"] = section_figures(cfg, figdir)
    lines += sec
    sec, summary["table"] = section_table(cfg, store, figdir)
    lines += sec
    sec, summary["scenes"] = section_scenes(cfg, store)
    lines += sec
    sec, summary["timing"] = section_timing(cfg, figdir)
    lines += sec
    sec, calib = section_calibration(cfg, figdir)
    summary["calibration"] = calib["cases"] if calib else None
    lines += sec
    layout = textwrap.dedent(__doc__.split("Layout of ``--out``::", 1)[1]).strip("\n")
    lines += ["## Files", "", "```", layout, "```", ""]
    for rec in summary["timing"]:
        rec.pop("team_ms", None)
        rec.pop("live", None)
    for rec in (*summary["table"], *summary["scenes"]):
        rec["summary"].pop("seeds", None)
    atomic_write_json(cfg.out / "summary.json", _finite_json(summary))
    return atomic_write_text(cfg.out / "report.md", "\n".join(lines))


# ============================================================================ main
def main(argv=None) -> int:
    cfg = parse_args(argv)
    argv_text = sys.argv[1:] if argv is None else list(argv)
    command = " ".join(shlex.quote(a) for a in ["vo-env", "reproduce", *argv_text])
    info = machine_info()
    store = CellStore(cfg.out / "cells", meta={"git": info["git"], "date": info["date"]}, log=_log)
    timings: dict[str, float] = {}
    code = 0
    if not cfg.report_only:
        # fail fast on bad policy names or options, before any long run
        try:
            for policy in {
                *([cfg.timing_policy] if "timing" in cfg.parts else []),
                *(cfg.policies if "table" in cfg.parts else []),
                *(cfg.scene_policies if "scenes" in cfg.parts else []),
                "vo-mpc",
            }:
                EvalSpec(policy, {}, cfg.options(policy)).make_policy()
        except (ValueError, TypeError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        runners = {
            "calibration": run_calibration,
            "figures": run_figures,
            "timing": run_timing,
            "table": lambda c: store.run(
                [cell for _, _, cell in table_cells(c)], workers=c.workers, progress=c.progress, desc="table"
            ),
            "scenes": lambda c: store.run(
                [cell for *_, cell in scene_cells(c)], workers=c.workers, progress=c.progress, desc="scenes"
            ),
        }
        try:
            for part in ("calibration", "figures", "timing", "table", "scenes"):
                if part in cfg.parts:
                    t0 = time.perf_counter()
                    runners[part](cfg)
                    timings[part] = time.perf_counter() - t0
        except KeyboardInterrupt:
            print(
                "\ninterrupted: finished episodes are saved; run the same command again to resume",
                file=sys.stderr,
            )
            code = 130
        except (CellMismatchError, ResultsFileError) as exc:  # saved results that cannot be used
            print(f"error: {exc}", file=sys.stderr)
            return 2
    cfg.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        report = build_report(cfg, store, info, command, timings)
    except (CellMismatchError, ResultsFileError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    _log(f"report: {report} ({time.perf_counter() - t0:.1f} s)")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
