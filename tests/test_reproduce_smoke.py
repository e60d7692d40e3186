"""Smoke test of scripts/reproduce_paper.py: quick run, report, resumption, torn lines, calibration."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from baselines.lab.evaluation import EvalSpec, wilson_interval
from baselines.lab.experiments import Cell, CellMismatchError, CellStore, policy_settings, repair_jsonl
from baselines.vo_mpc import VOMPC

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "reproduce_paper.py"
Z999 = 3.2905  # two-sided 99.9%: 15 deterministic cases, keep chance failures out of the test


def _run(out: Path, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(SCRIPT), "--quick", "--out", str(out), "--workers", "1", "--quiet", *extra]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, f"exit {res.returncode}\nstdout:\n{res.stdout}\nstderr:\n{res.stderr}"
    return res


def _lines(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8").splitlines()


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    res = _run(out)
    return out, res


def test_report_and_figures(quick_run):
    out, _ = quick_run
    report = out / "report.md"
    assert report.is_file()
    text = report.read_text(encoding="utf-8")
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    # 4 scenarios x (2-D, 3-D, distances) + Table II + compute time + calibration
    assert len(images) >= 15, images
    for rel in images:
        assert not Path(rel).is_absolute(), rel
        path = out / rel
        assert path.is_file() and path.stat().st_size > 0, rel
    for needle in ("Table II", "paper success", "further scenes", "fast-swap", "Fig. 7", "Calibration",
                   "git commit", "UTC", "Command"):  # fmt: skip
        assert needle in text, needle
    assert (out / "summary.json").is_file()


def test_cells_written(quick_run):
    out, _ = quick_run
    rows = sorted((out / "cells").glob("table_*.jsonl"))
    specs = sorted((out / "cells").glob("table_*.spec.json"))
    assert len(rows) == 4 and len(specs) == 4  # 4 planners x 1 noise level in quick mode
    for path in rows:
        parsed = [json.loads(line) for line in _lines(path)]
        assert sorted(r["episode"] for r in parsed) == [0, 1]
        spec = json.loads(path.with_name(path.name.replace(".jsonl", ".spec.json")).read_text())
        assert spec["identity"]["env_options"]["scenario"] == "paper4"
    scenes = sorted((out / "cells").glob("scenes_*.jsonl"))
    assert len(scenes) == 4  # quick: crossing8 and fast-swap x vo-mpc, det-mpc x noise 1
    specs = [json.loads(p.with_name(p.name.replace(".jsonl", ".spec.json")).read_text()) for p in scenes]
    envs = [spec["identity"]["env_options"] for spec in specs]
    assert sorted({e["scenario"] for e in envs}) == ["circle", "crossing"]
    assert all(len(_lines(p)) == 2 for p in scenes)


def test_calibration_numbers(quick_run):
    out, _ = quick_run
    data = json.loads((out / "calibration.json").read_text())
    cases = data["cases"]
    assert len(cases) >= 12 and all(c["samples"] >= 2000 for c in cases)
    erf_unsafe = 0
    for c in cases:
        d, n, a = c["delta"], c["samples"], c["erfinv"]
        lo, hi = wilson_interval(a["half_count"], n, z=Z999)
        assert lo <= d <= hi, (c["geometry"], d, a["half_p"])
        assert abs(a["half_exact"] - d) < 1e-9
        assert a["cone_count"] <= a["half_count"]  # the cone lies inside the half-plane
        assert wilson_interval(a["cone_count"], n, z=Z999)[0] <= d, (c["geometry"], d, a["cone_p"])
        erf_unsafe += c["erf"]["half_exact"] > d
    assert erf_unsafe > 0  # the authors' erf violates delta somewhere (delta = 0.05, 0.1)


def test_rerun_resumes_and_tolerates_torn_line(quick_run):
    out, _ = quick_run
    rows = sorted((out / "cells").glob("table_*.jsonl"))
    counts = {p: len(_lines(p)) for p in rows}
    torn, shortened = rows[0], rows[1]
    with open(torn, "a", encoding="utf-8") as f:
        f.write('{"episode": 1, "success": tr')  # a write cut short by a kill
    kept = _lines(shortened)
    shortened.write_text("\n".join(kept[:-1]) + "\n", encoding="utf-8")  # one episode lost

    res = _run(out)
    log = res.stdout
    assert "table: 4 cells, 7 episodes cached, 1 to run" in log, log
    assert "figures: 4 recorded episodes, 4 cached, 0 to run" in log, log
    assert "timing: 2 team sizes, 2 cached, 0 to run" in log, log
    assert "scenes: 4 cells, 8 episodes cached, 0 to run" in log, log
    assert "calibration: cached" in log, log
    assert "torn last line" in log, log
    for path, n in counts.items():
        lines = _lines(path)
        assert len(lines) == n, path
        assert sorted(json.loads(line)["episode"] for line in lines) == [0, 1]

    res = _run(out, "--report-only")
    assert "to run" not in res.stdout
    assert {p: len(_lines(p)) for p in rows} == counts


def test_retime_runs_the_timing_part_again_and_only_it(quick_run):
    out, _ = quick_run
    timing = sorted((out / "timing").glob("*.json"))
    before = {p: json.loads(p.read_text())["identity"] for p in timing}
    stamps = {p: p.stat().st_mtime_ns for p in timing}
    res = _run(out, "--only", "timing,table", "--retime")
    assert "timing: 2 team sizes, 0 cached, 2 to run (--retime)" in res.stdout, res.stdout
    assert "table: 4 cells, 8 episodes cached, 0 to run" in res.stdout, res.stdout
    assert all(p.stat().st_mtime_ns > stamps[p] for p in timing)  # rewritten, same cells
    assert {p: json.loads(p.read_text())["identity"] for p in timing} == before


def test_spec_mismatch_is_refused(tmp_path):
    store = CellStore(tmp_path, log=lambda _msg: None)
    cell = Cell(EvalSpec("goal", {"scenario": "paper1", "noise_scale": 1.0, "max_steps": 3}), 1, label="t")
    other = Cell(EvalSpec("goal", {"scenario": "paper1", "noise_scale": 2.0, "max_steps": 3}), 1, label="t")
    assert cell.key != other.key  # options are part of the key
    assert store.prepare(cell) == set()
    spec = json.loads(store.spec_path(cell).read_text())
    spec["identity"]["policy_options"] = {"gain": 2}
    store.spec_path(cell).write_text(json.dumps(spec))
    with pytest.raises(CellMismatchError, match="different experiment"):
        store.prepare(cell)


def test_changed_default_makes_a_new_cell(monkeypatch):
    """A code default (not an option) that changes must not reuse the old cell's results."""
    spec = EvalSpec("vo-mpc", {"scenario": "paper4", "noise_scale": 1.0})
    before = Cell(spec, 1, label="t")
    settings = before.identity()["policy_settings"]
    assert settings["accel_psd"] == VOMPC().accel_psd and settings["mode"] == "one-sided"
    key = before.key
    original = VOMPC.settings
    monkeypatch.setattr(VOMPC, "settings", lambda self: {**original(self), "accel_psd": 1.0})
    policy_settings.cache_clear()
    try:
        assert Cell(spec, 1, label="t").key != key
    finally:
        monkeypatch.undo()
        policy_settings.cache_clear()
    assert Cell(spec, 1, label="t").key == key
    # a policy without settings keeps the plain identity (its saved cells stay valid)
    assert "policy_settings" not in Cell(EvalSpec("orca", {"scenario": "paper4"}), 1).identity()


def test_repair_jsonl(tmp_path):
    path = tmp_path / "x.jsonl"
    path.write_text('{"episode": 0}\n{"episo', encoding="utf-8")
    assert repair_jsonl(path)
    assert path.read_text(encoding="utf-8") == '{"episode": 0}\n'
    assert not repair_jsonl(path)


def test_learned_policy_cells_are_named_by_model_content_not_location(tmp_path):
    """The same model file in two checkouts gives the same cell; a retrained one a new cell."""
    model = Path(__file__).resolve().parents[1] / "models" / "ppo_circle6.zip"
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    shutil.copy(model, a / model.name)
    shutil.copy(model, b / model.name)
    env = {"scenario": "circle", "n_agents": 6, "noise_scale": 1.0}
    cell_a = Cell(EvalSpec(f"ppo:{a / model.name}", env), 1, label="cmp")
    cell_b = Cell(EvalSpec(f"ppo:{b / model.name}", env), 1, label="cmp")
    assert cell_a.key == cell_b.key
    assert str(tmp_path) not in cell_a.key and "ppo-circle6.zip" in cell_a.key.replace("_", "-")
    assert cell_a.identity()["policy"] == "ppo:ppo_circle6.zip"
    with open(b / model.name, "ab") as fh:  # a different model under the same name
        fh.write(b"\0")
    assert Cell(EvalSpec(f"ppo:{b / model.name}", env), 1, label="cmp").key != cell_a.key
