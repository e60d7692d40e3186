"""The evaluation harness: serial, worker processes and Ray give identical episodes."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from baselines.lab.evaluation import EvalSpec, evaluate, summarize, wilson_interval

ROOT = Path(__file__).resolve().parents[1]
TIMING = {"solve_ms_median", "solve_ms_p90"}


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


SPEC = EvalSpec("vo-mpc", {"scenario": "paper1", "max_steps": 40, "noise_scale": 1.0})


def test_workers_give_the_serial_results():
    serial = evaluate(SPEC, 3, seed=5, workers=1, progress=False)
    parallel = evaluate(SPEC, 3, seed=5, workers=2, progress=False)
    assert _strip(serial) == _strip(parallel)
    assert [r["seed"] for r in serial] == [5, 6, 7]


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="Ray is not installed")
def test_ray_gives_the_serial_results():
    serial = evaluate(SPEC, 2, seed=1, workers=1, progress=False)
    on_ray = evaluate(SPEC, 2, seed=1, workers=2, backend="ray", progress=False)
    assert _strip(serial) == _strip(on_ray)


def test_worker_processes_use_one_blas_thread():
    """Each worker limits its BLAS to one thread (W workers on W cores would oversubscribe)."""
    code = ("import numpy, threadpoolctl\n"
            "from baselines.lab.evaluation import one_blas_thread\n"
            "one_blas_thread()\n"
            "blas = [p for p in threadpoolctl.threadpool_info() if p['user_api'] == 'blas']\n"
            "assert blas, 'NumPy reports no BLAS'\n"
            "print(sorted({p['num_threads'] for p in blas}))\n")  # fmt: skip
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root,
                         env={"OPENBLAS_NUM_THREADS": "2", "PATH": ""})  # fmt: skip
    assert out.stdout.strip() == "[1]"


def test_every_evaluation_path_limits_blas(monkeypatch):
    """Pool workers and Ray tasks call one_blas_thread; the serial path runs its episodes with one
    BLAS thread and gives the caller's setting back afterwards."""
    import threadpoolctl

    import baselines.lab.episodes as episodes
    import baselines.lab.evaluation as evaluation
    from baselines.lab.ray_backend import _run_chunk

    calls = []
    monkeypatch.setattr(evaluation, "one_blas_thread", lambda: calls.append("limit"))
    monkeypatch.setattr(episodes, "one_blas_thread", lambda: calls.append("limit"))
    tiny = EvalSpec("goal", {"scenario": "paper1", "max_steps": 3})
    evaluation._worker_init(tiny)
    _run_chunk(tiny, [])
    assert calls == ["limit", "limit"]
    monkeypatch.undo()  # the real limit for the serial path below

    def blas_threads() -> set[int]:
        return {p["num_threads"] for p in threadpoolctl.threadpool_info() if p["user_api"] == "blas"}

    before = blas_threads()
    seen = []
    real = evaluation.run_episode
    monkeypatch.setattr(evaluation, "run_episode", lambda *a: seen.append(blas_threads()) or real(*a))
    evaluate(tiny, 2, workers=1, progress=False)
    assert seen == [{1}, {1}]
    assert blas_threads() == before


def test_skip_and_on_result_support_resuming():
    seen = []
    rows = evaluate(EvalSpec("goal", {"scenario": "paper1", "max_steps": 10}), 4, skip={0, 2},
                    on_result=seen.append, progress=False)  # fmt: skip
    assert [r["episode"] for r in rows] == [1, 3] and len(seen) == 2


def test_wilson_interval():
    lo, hi = wilson_interval(100, 100)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(0.963, abs=1e-3)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-3)


def test_summary_keys_of_the_design_contract():
    rows = evaluate(EvalSpec("goal", {"scenario": "paper4"}), 2, progress=False)
    s = summarize(rows)
    for key in ("episodes", "success_rate", "goal_rate", "collision_rate", "min_distance",
                "mean_min_distance", "mean_time_to_goal", "solve_ms_median"):  # fmt: skip
        assert key in s
    assert s["success_rate"] == 0.0 and s["goal_rate"] == 1.0  # the PD tracker collides at the origin


def test_evaluate_script_writes_json(tmp_path):
    out = tmp_path / "e.json"
    cmd = ["--policy", "goal", "--scenario", "paper1", "--episodes", "2", "--max-steps", "20"]
    script = str(ROOT / "scripts/evaluate.py")
    proc = subprocess.run([sys.executable, script, *cmd, "--json", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert data["summary"]["episodes"] == 2 and len(data["episodes"]) == 2
    assert data["config"]["seed"] == 0 and "success rate" in proc.stdout


def test_evaluate_script_rejects_bad_input(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("agents: [{start: [0, 0]}]\n")
    proc = subprocess.run([sys.executable, str(ROOT / "scripts/evaluate.py"), "--policy", "goal",
                           "--scenario-file", str(bad), "--episodes", "1"],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 2 and "agents[0].goal" in proc.stderr and "Traceback" not in proc.stderr
    proc = subprocess.run([sys.executable, str(ROOT / "scripts/evaluate.py"), "--policy", "teleport",
                           "--episodes", "1"], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 2 and "unknown policy" in proc.stderr


def test_run_script_writes_plots(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "scripts/run.py"), "--policy", "vo-mpc", "--scenario",
                           "paper1", "--max-steps", "30", "--out", str(tmp_path), "--max-frames", "10"],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    for name in ("trajectories.png", "trajectories_3d.png", "distances.png", "animation.gif",
                 "episode.json", "trajectory.npz"):  # fmt: skip
        assert (tmp_path / name).stat().st_size > 0
