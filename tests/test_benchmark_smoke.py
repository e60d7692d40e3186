"""Smoke test of scripts/benchmark.py: it runs, and writes a sane JSON file. No timing assertions
(speed targets are the benchmark's business, never the tests')."""

from __future__ import annotations

import json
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


@pytest.fixture(scope="module")
def env_result(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("bench") / "env.json"
    args = [*"env --sizes 6 --steps 20 --repeats 1 --out".split(), str(out)]
    cmd = [sys.executable, str(SCRIPT), *args]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "| circle6 | 6 |" in proc.stdout  # the markdown table was printed
    assert out.exists()
    return json.loads(out.read_text())


def _row(result: dict, scenario: str) -> dict:
    (row,) = [r for r in result["rows"] if r["scenario"] == scenario]
    return row


def test_env_benchmark_json(env_result):
    assert env_result["benchmark"] == "env"
    assert env_result["date"]
    machine = env_result["machine"]
    for key in ("cpu", "cores", "python", "numpy"):
        assert machine[key]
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


def test_registry_lists_env_and_all():
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--help"], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    assert "env" in proc.stdout and "all" in proc.stdout
