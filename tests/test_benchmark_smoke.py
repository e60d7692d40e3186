"""Smoke test of scripts/benchmark.py: it runs, and writes a sane JSON file. No timing assertions
(speed targets are the benchmark's business, never the tests')."""

from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "benchmark.py"
try:
    import mpe2  # noqa: F401

    HAVE_MPE2 = True
except ImportError:
    HAVE_MPE2 = False


def run_bench(tmp_path_factory, command: str, expect_in_stdout: str) -> dict:
    """Run ``benchmark.py COMMAND --out FILE`` in a subprocess; the JSON file it wrote."""
    out = tmp_path_factory.mktemp("bench") / "result.json"
    cmd = [sys.executable, str(SCRIPT), *command.split(), "--out", str(out)]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)  # a hang guard
    assert proc.returncode == 0, proc.stderr
    assert expect_in_stdout in proc.stdout  # the markdown table was printed
    assert out.exists()
    result = json.loads(out.read_text())
    assert result["benchmark"] == command.split()[0]
    assert result["date"]
    for key in ("cpu", "cores", "python", "numpy"):
        assert result["machine"][key]
    return result


def assert_finite(value, where: str = "result") -> None:
    """Every number in a JSON value is finite (NaN and inf have no place in a result file)."""
    if isinstance(value, dict):
        for k, v in value.items():
            assert_finite(v, f"{where}.{k}")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            assert_finite(v, f"{where}[{i}]")
    elif isinstance(value, float):
        assert math.isfinite(value), where


def assert_met_or_not(result: dict) -> None:
    """Targets are reported, never asserted: each has a verdict and a matching note."""
    assert result["targets"]
    for t in result["targets"]:
        assert t["met"] in (True, False, None)
        verdict = "not measured" if t["met"] is None else ("met" if t["met"] else "NOT met")
        assert any(note.startswith(f"Target {t['name']}:") and note.endswith(f": {verdict}.")
                   for note in result["notes"])  # fmt: skip


@pytest.fixture(scope="module")
def env_result(tmp_path_factory) -> dict:
    return run_bench(tmp_path_factory, "env --sizes 6 --steps 20 --repeats 1", "| circle6 | 6 |")


def _row(result: dict, scenario: str) -> dict:
    (row,) = [r for r in result["rows"] if r["scenario"] == scenario]
    return row


def test_env_benchmark_json(env_result):
    assert [r["scenario"] for r in env_result["rows"]] == ["circle6", "paper4"]
    row = _row(env_result, "circle6")
    assert row["n_agents"] == 6
    assert row["vo_env_steps_per_s"] > 0
    assert all(r > 0 for r in row["vo_env_runs"])
    assert env_result["table"].startswith("| scenario | N |")


@pytest.mark.skipif(not HAVE_MPE2, reason="mpe2 is not installed (pip install vo-env[bench])")
def test_env_benchmark_has_mpe2(env_result):
    for row in env_result["rows"]:
        assert row["mpe2_steps_per_s"] > 0
        assert row["ratio"] > 0


# ---------------------------------------------------------------------------- planner


@pytest.fixture(scope="module")
def planner_result(tmp_path_factory) -> dict:
    # CVXPY on paper4 only (--cvxpy-max-agents 0 skips it on circles): three fresh processes
    command = "planner --sizes 6 --steps 5 --cvxpy-steps 3 --cvxpy-max-agents 0"
    return run_bench(tmp_path_factory, command, "| circle6 | 6 |")


def test_planner_benchmark_json(planner_result):
    assert_finite(planner_result)
    assert planner_result["table"].startswith("| scenario | N |")
    paper4, circle6 = planner_result["rows"]
    assert (paper4["scenario"], circle6["scenario"]) == ("paper4", "circle6")
    for row in (paper4, circle6):
        stats = row["fast"]
        assert stats["calls"] == 5
        assert stats["agent_ms_median"] >= 0 and stats["agent_ms_p90"] >= stats["agent_ms_median"]
        assert stats["team_ms_median"] >= 0
        assert row["fast_peak_rss_mib"] > 0
        assert row["completed"] and not row["errors"] and row["cvxpy_error"] is None
        assert row["collision_free"] in (True, False)
        assert row["all_goals"] is None  # cut at 5 steps: no verdict on the goals
    for path in ("cvxpy", "fast_same_steps"):
        assert paper4[path]["calls"] == 3 and paper4[path]["agent_ms_median"] >= 0
    assert paper4["ratio"] >= 0 and paper4["cvxpy"]["peak_rss_mib"] > 0
    assert circle6["cvxpy"] is None and circle6["ratio"] is None
    assert "not run" in planner_result["table"]
    assert_met_or_not(planner_result)
    by_name = {t["name"]: t for t in planner_result["targets"]}
    assert by_name["paper4 fast path"]["met"] is not None
    assert by_name["circle200 memory"]["met"] is None  # not run at these sizes
    # the figures say which DAQP build produced them (wheel tag of the installed distribution)
    from importlib.metadata import distribution

    wheel = distribution("daqp").read_text("WHEEL")
    tags = re.findall(r"^Tag: (\S+)$", wheel, flags=re.M)
    assert tags and planner_result["machine"]["daqp_build"] == ", ".join(tags)
    assert planner_result["machine"]["daqp_build"].startswith("cp3")


def test_planner_benchmark_times_the_vo_mpc_behind_the_certified_shield(tmp_path_factory):
    result = run_bench(
        tmp_path_factory, "planner --sizes --steps 4 --policy vo-mpc+certified", "| paper4 | 12 |"
    )
    (row,) = result["rows"]
    assert result["config"]["policy"] == "vo-mpc+certified"
    assert row["fast"]["calls"] == 4 and row["fast"]["agent_ms_median"] > 0 and row["completed"]
    assert row["cvxpy"] is None and "not run" in result["table"]  # no CVXPY path behind a shield
    assert 'make_policy("vo-mpc+certified")' in " ".join(result["notes"])


# ---------------------------------------------------------------------------- shield


@pytest.fixture(scope="module")
def shield_result(tmp_path_factory) -> dict:
    return run_bench(tmp_path_factory, "shield --episodes 1 --steps 20", "| one-step (M = 1) | paper4 |")


def test_shield_benchmark_json(shield_result):
    assert_finite(shield_result)
    assert [r["variant"] for r in shield_result["rows"]] == [
        "one-step",
        "one-step, no barrier",
        "predictive",
        "certified",
        "certified toward every neighbour",
    ]
    for row in shield_result["rows"]:
        assert row["shield"]["calls"] == 20
        assert row["shield"]["agent_ms_median"] >= 0 and row["goal"]["agent_ms_median"] >= 0
        # the QP solves are part of the filter's time, never more
        assert row["shield"]["agent_ms_median"] >= row["in_qp"]["agent_ms_median"] >= 0
        assert 0.0 <= row["outside_qp_share"] <= 1.0
        assert 0.0 <= row["intervention_rate"] <= 1.0
        assert 0.0 <= row["fallback_rate"] <= row["intervention_rate"]
        assert 0.0 <= row["success_rate"] <= 1.0
    assert_met_or_not(shield_result)


# ---------------------------------------------------------------------------- sweep


@pytest.fixture(scope="module")
def sweep_result(tmp_path_factory) -> dict:
    return run_bench(tmp_path_factory, "sweep --episodes 2 --steps 20", "| serial | 2 |")


def test_sweep_benchmark_json(sweep_result):
    assert_finite(sweep_result)
    rows = sweep_result["rows"]
    assert [r["workers"] for r in rows[:2]] == [1, 2]
    for row in rows:
        assert row["episodes"] == 2
        assert row["episodes_per_s"] > 0 and row["speedup"] > 0
        assert row["same_metrics_as_serial"] is True  # parallel runs give the serial run's episodes
    assert rows[0]["speedup"] == 1.0
    if importlib.util.find_spec("ray") is None:
        assert sweep_result["config"]["ray"] == "ray not installed"
        assert "ray not installed" in sweep_result["table"]
    else:  # a cold and a warm Ray cluster, both giving the serial run's episodes (checked above)
        assert [r["backend"] for r in rows] == ["local", "local", "ray", "ray-warm"]
        assert "warm cluster" in sweep_result["table"]
    assert_met_or_not(sweep_result)


@pytest.fixture(scope="module")
def batched_result(tmp_path_factory) -> dict:
    command = ("batched --n-agents 3 --worlds 1 4 --vmas-worlds 2 --seconds 0.05 --train-timesteps 96 "
               "--train-worlds 2 --torch-threads 1 2 --train-net-arch 8")  # fmt: skip
    return run_bench(tmp_path_factory, command, "| BatchedEnv | 4 |")


def test_batched_benchmark_json(batched_result):
    assert_finite(batched_result)
    rows = batched_result["rows"]
    vmas = importlib.metadata.version("vmas")  # in the lock's bench extra
    assert [(r["env"], r["worlds"]) for r in rows] == [
        ("ParallelEnv", 1),
        ("BatchedEnv", 1),
        ("BatchedEnv", 4),
        ("its 24 Gaussian draws per agent-step alone", 4),  # 4 neighbour slots + process + own
        (f"VMAS {vmas} simple_spread", 2),
        (f"VMAS {vmas} navigation", 2),
    ]
    assert [t["name"] for t in batched_result["targets"]][:2] == ["batched env", "batched env vs VMAS"]
    assert all(r["agent_steps_per_s"] > 0 for r in rows) and rows[0]["ratio"] == 1.0
    runs = batched_result["training"]
    assert [(r["kind"], r["threads"]) for r in runs] == [("parallel", 1), ("batched", 1), ("parallel", 2),
                                                         ("batched", 2)]  # fmt: skip
    assert all(r["slots"] == 6 and r["net_arch"] == [8] for r in runs)
    assert all(0 < r["real_steps"] <= r["slot_steps"] for r in runs if r["kind"] == "batched")
    assert_met_or_not(batched_result)


# ---------------------------------------------------------------------------- registry


def test_registry_lists_every_benchmark_and_all():
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--help"], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    for name in ("env", "batched", "planner", "shield", "sweep", "all"):
        assert name in proc.stdout


def test_all_builds_default_arguments_of_every_benchmark(monkeypatch):
    """``all`` runs each benchmark with its defaults: those must parse (no run here: too slow)."""
    from baselines.lab.commands import benchmark as module

    assert list(module.BENCHMARKS) == ["env", "batched", "planner", "shield", "sweep", "load"]
    for bench in module.BENCHMARKS.values():
        args = module.default_args(bench)
        assert vars(args)
    assert module.default_args(module.BENCHMARKS["planner"]).sizes == [50, 100, 200]


def _load_script(monkeypatch):
    from baselines.lab.commands import benchmark

    return benchmark


def test_out_may_name_a_directory_and_a_bad_one_fails_before_the_run(monkeypatch, tmp_path):
    """``--out DIR`` (existing, or ending in a slash) writes DIR/<name>.json; an --out whose
    directory cannot be created stops before the benchmark runs (not after a long run)."""
    module = _load_script(monkeypatch)
    calls = []

    def quick(args):
        calls.append(args)
        return module.BenchResult(data={"rows": []}, table="| t |")

    bench = module.Benchmark("quick", "a test benchmark", quick, ())
    assert module.run_benchmark(bench, None, tmp_path) == tmp_path / "quick.json"
    assert json.loads((tmp_path / "quick.json").read_text())["benchmark"] == "quick"
    fresh = f"{tmp_path / 'new'}/"
    assert module.run_benchmark(bench, None, fresh) == tmp_path / "new" / "quick.json"
    assert module.run_benchmark(bench, None, str(tmp_path / "f.json")) == tmp_path / "f.json"
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(SystemExit, match="cannot create directory"):
        module.run_benchmark(bench, None, str(blocker / "sub" / "x.json"))
    assert len(calls) == 3  # the bad --out never ran the benchmark
