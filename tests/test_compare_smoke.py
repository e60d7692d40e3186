"""scripts/compare.py end to end with a tiny budget; a re-run reuses the saved episodes."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_compare_quick_is_resumable(tmp_path):
    cmd = [sys.executable, str(ROOT / "scripts/compare.py"), "--quick", "--scenarios", "circle6",
           "--policies", "goal,goal+shield", "--workers", "1", "--quiet", "--out", str(tmp_path)]  # fmt: skip
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    report = (tmp_path / "report.md").read_text()
    assert "`goal+shield`" in report and "figures/shield_interventions.png" in report
    assert "| `goal+shield` (M=10) |" in report  # the predictive shield, by default beside the one-step
    assert (tmp_path / "figures/shield_interventions.png").stat().st_size > 0
    assert len(list((tmp_path / "cells").glob("*.jsonl"))) == 3
    second = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0 and "6 episodes cached, 0 to run" in second.stdout + second.stderr


def test_compare_rejects_bad_shield_horizons(tmp_path):
    for bad in ("0", "1,x"):
        cmd = [sys.executable, str(ROOT / "scripts/compare.py"), "--quick", "--shield-horizons", bad,
               "--out", str(tmp_path)]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 2 and "--shield-horizons" in proc.stderr and "Traceback" not in proc.stderr


def test_compare_rejects_a_missing_model(tmp_path):
    cmd = [sys.executable, str(ROOT / "scripts/compare.py"), "--quick", "--models",
           str(tmp_path / "none.zip"), "--scenarios", "circle6", "--out", str(tmp_path)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
