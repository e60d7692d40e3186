"""The cell store's files: compressed cells, the DataFrame loader, file modes, committed results."""

from __future__ import annotations

import gzip
import json
import os
import re
import stat
import sys
from pathlib import Path

import pytest

from baselines.lab.evaluation import EvalSpec
from baselines.lab.experiments import Cell, CellStore, load_results
from vo_env.files import append_jsonl, atomic_write_json, atomic_write_text

ROOT = Path(__file__).resolve().parents[1]


def _cell(noise: float, episodes: int = 2) -> Cell:
    env = {"scenario": "paper1", "noise_scale": noise, "max_steps": 3}
    return Cell(EvalSpec("goal", env), episodes, seed=5, label="t")


def _row(episode: int, **metrics) -> dict:
    """An episode row with the keys every row must have (``ROW_KEYS``) and ``metrics``."""
    required = {"success": True, "goal_reached": False, "collisions": 0, "min_distance": None,
                "mean_time_to_goal": None}  # fmt: skip
    return {"episode": episode, "seed": 5 + episode, **required, **metrics}


@pytest.fixture
def store(tmp_path) -> CellStore:
    """Two hand-written cells (no episode run): noise 1 (episodes 1, 0, a duplicate 0, a torn
    last line) and noise 2 (episode 0)."""
    store = CellStore(tmp_path / "exp" / "cells", log=lambda _msg: None)
    one, two = _cell(1.0), _cell(2.0)
    for cell in (one, two):
        store.prepare(cell)
    append_jsonl(store.rows_path(one), _row(1, success=False, min_distance=0.15, time_to_goal=[1.0, 2.0]))
    append_jsonl(store.rows_path(one), _row(0, success=True, min_distance=0.25, time_to_goal=[3.0, None]))
    append_jsonl(store.rows_path(one), _row(0, success=False, min_distance=9.0))  # later copy: ignored
    with open(store.rows_path(one), "a", encoding="utf-8") as f:
        f.write('{"episode": 2, "succ')  # a write cut short
    append_jsonl(store.rows_path(two), _row(0, success=True, min_distance=0.5, fallbacks=3))
    return store


def test_load_results_gives_one_row_per_episode_with_settings_and_metrics(store):
    one, two = _cell(1.0), _cell(2.0)
    df = load_results(store.root.parent)  # the experiment folder (with cells/)
    assert list(df["cell"]) == sorted([one.key, one.key, two.key])  # by key, then episode
    assert df.columns[:3].tolist() == ["cell", "policy", "base_seed"]
    by_cell = {key: part for key, part in df.groupby("cell")}
    a, b = by_cell[one.key], by_cell[two.key]
    assert a["episode"].tolist() == [0, 1] and a["seed"].tolist() == [5, 6]
    assert a["success"].tolist() == [True, False]  # the first copy of episode 0, not the 9.0 one
    assert a["min_distance"].tolist() == [0.25, 0.15]
    assert a["time_to_goal"].tolist() == [[3.0, None], [1.0, 2.0]]  # per-agent lists stay lists
    assert a["env_options.noise_scale"].tolist() == [1.0, 1.0] and b["env_options.noise_scale"].item() == 2.0
    assert set(df["env_options.scenario"]) == {"paper1"} and set(df["env_options.max_steps"]) == {3}
    assert set(df["policy"]) == {"goal"} and set(df["base_seed"]) == {5}
    assert b["fallbacks"].item() == 3 and a["fallbacks"].isna().all()  # metrics a cell lacks: missing
    # the same rows the store gives (what the reports summarise), also from the folder of cells
    assert a[["episode", "success", "min_distance"]].to_dict("records") == [
        {k: r[k] for k in ("episode", "success", "min_distance")} for r in store.rows(one)
    ]
    assert load_results(store.root).equals(df)
    assert load_results(store.spec_path(two))["cell"].tolist() == [two.key]  # one cell


def test_compressed_cells_read_back_the_same(store):
    one, two = _cell(1.0), _cell(2.0)
    before = load_results(store.root)
    rows = {c.key: store.rows(c) for c in (one, two)}
    packed = store.compress()
    assert sorted(p.name for p in packed) == sorted(f"{c.key}.jsonl.gz" for c in (one, two))
    assert not list(store.root.glob("*.jsonl"))  # folded in, the plain files gone
    assert {c.key: store.rows(c) for c in (one, two)} == rows
    assert load_results(store.root).equals(before)
    lines = gzip.decompress(store.packed_path(one).read_bytes()).decode().splitlines()
    assert len(lines) == 3 and json.loads(lines[-1])["min_distance"] == 9.0  # verbatim; the torn tail dropped
    assert store.compress() == []  # nothing left to fold
    # new episodes go to a plain file beside the .gz; both are read, and folded together next time
    append_jsonl(store.rows_path(one), _row(2, success=True, min_distance=0.3))
    assert sorted(store.saved_rows(one)) == [0, 1, 2]
    assert load_results(store.root).query(f"cell == '{one.key}'")["episode"].tolist() == [0, 1, 2]
    store.compress()
    assert sorted(store.saved_rows(one)) == [0, 1, 2] and not store.rows_path(one).exists()


def test_a_compressed_cell_resumes(tmp_path):
    store = CellStore(tmp_path, log=lambda _msg: None)
    first = store.run([_cell(1.0, episodes=2)], progress=False)[_cell(1.0).key]
    store.compress()
    more = _cell(1.0, episodes=3)
    assert str(store.status(more)) == "2/3 (partial)"
    rows = store.run([more], progress=False)[more.key]
    assert [json.loads(line)["episode"] for line in store.rows_path(more).read_text().splitlines()] == [2]
    assert [r["episode"] for r in rows] == [0, 1, 2] and rows[:2] == first


def test_a_bad_row_is_named_by_file_and_line(store, tmp_path):
    path = store.rows_path(_cell(2.0))
    with open(path, "a", encoding="utf-8") as f:
        f.write('{"episode": 1, "success": tr\n')  # line 2: not JSON (and not the last line)
        f.write(json.dumps(_row(2)) + "\n")
    with pytest.raises(ValueError, match=re.escape(f"{path}:2: not a JSON line")):
        load_results(store.root)
    lines = path.read_text().splitlines()
    path.write_text("\n".join([lines[0], lines[2], '{"success": true}', "[1, 2]"]) + "\n")
    with pytest.raises(ValueError, match=re.escape(f"{path}:3: not an episode row ('episode' is None)")):
        load_results(store.root)
    path.write_text("\n".join([lines[0], lines[2], "[1, 2]"]) + "\n")
    with pytest.raises(ValueError, match=re.escape(f"{path}:3: not an episode row (not a JSON object)")):
        load_results(store.root)
    # in a compressed cell the line number is the line of the decompressed rows
    path.write_text("\n".join([lines[0], lines[2], '{"episode": -1}']) + "\n")
    store.compress()
    packed = store.packed_path(_cell(2.0))
    with pytest.raises(ValueError, match=re.escape(f"{packed}:3: not an episode row")):
        load_results(store.root)
    assert sorted(store.saved_rows(_cell(2.0))) == [0, 2]  # the store itself skips such lines, as before
    # rows without their spec file, and a folder without results
    orphan = store.root / "t_paper1_goal_noise3_0123456789.jsonl"
    append_jsonl(orphan, _row(0))
    with pytest.raises(ValueError, match=re.escape(f"{orphan}: no spec file")):
        load_results(store.root)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no cells"):
        load_results(tmp_path / "empty")


def test_load_results_reads_evaluate_json_files(tmp_path):
    config = {"policy": "vo-mpc", "env_options": {"scenario": "paper4", "noise_scale": 4.0},
              "policy_options": {"neighbor_lookahead": 0}, "episodes": 2, "seed": 100}  # fmt: skip
    episodes = [_row(0, success=True), _row(1, success=False)]
    atomic_write_json(tmp_path / "paper4_noise4.json", dict(summary={}, episodes=episodes, config=config))
    df = load_results(tmp_path)
    assert df["cell"].tolist() == ["paper4_noise4"] * 2 and df["success"].tolist() == [True, False]
    assert df["policy_options.neighbor_lookahead"].tolist() == [0, 0]
    assert df["base_seed"].tolist() == [100, 100] and df["env_options.noise_scale"].tolist() == [4.0, 4.0]
    atomic_write_json(tmp_path / "other.json", {"cases": []})
    with pytest.raises(ValueError, match=re.escape(f"{tmp_path / 'other.json'}: neither a cell nor")):
        load_results(tmp_path)


def test_load_results_without_pandas_says_what_to_install(store, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas raises ImportError
    with pytest.raises(ImportError, match=re.escape('pip install "vo-env[lab]"')):
        load_results(store.root)


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)], ids=oct)
def test_result_files_are_written_with_the_umask_mode(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        written = [atomic_write_text(tmp_path / "r.md", "x\n"), atomic_write_json(tmp_path / "s.json", {})]
        written.append(atomic_write_text(tmp_path / "r.md", "again\n"))  # replacing keeps the rule
        store = CellStore(tmp_path / "cells", log=lambda _msg: None)
        cell = _cell(1.0)
        store.prepare(cell)
        append_jsonl(store.rows_path(cell), _row(0))
        written += [store.spec_path(cell), *store.compress()]
    finally:
        os.umask(old)
    modes = {p.name: oct(stat.S_IMODE(p.stat().st_mode)) for p in written}
    assert modes == {p.name: oct(mode) for p in written}
    assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]  # no temporary file left


def test_committed_paper_cells_are_the_reports_cells():
    """results/paper/cells holds the cells report.md / summary.json use, compressed, and no others."""
    summary = ROOT / "results" / "paper" / "summary.json"
    if not summary.is_file():
        pytest.skip("no committed paper results")
    data = json.loads(summary.read_text(encoding="utf-8"))
    used = {r["key"] for r in (*data["table"], *data["scenes"])}
    cells = ROOT / "results" / "paper" / "cells"
    have = {p.name.removesuffix(".spec.json") for p in cells.glob("*.spec.json")}
    assert used - have == set(), "cells of the report are missing"
    assert have - used == set(), "cells no report uses (superseded settings?): delete them"
    assert all((cells / f"{key}.jsonl.gz").is_file() for key in used)
    assert not [p for p in (ROOT / "results").rglob("*") if p.is_file() and p.stat().st_mode & 0o111]


def test_rows_with_non_finite_values_are_written_as_null_and_read_back_as_good(tmp_path):
    """What the writer writes, the reader accepts: a NaN or infinite metric becomes null, so the
    row is neither quarantined nor rerun on every resume."""
    from baselines.lab.experiments import read_rows

    path = tmp_path / "cell.jsonl"
    append_jsonl(path, _row(0, max_slack=float("nan"), solve_ms_p90=float("inf"),
                            path_length=[1.0, float("nan")]))  # fmt: skip
    assert "NaN" not in path.read_text() and "Infinity" not in path.read_text()
    good, bad = read_rows(path)
    assert bad == [] and len(good) == 1
    row = good[0][1]
    assert row["max_slack"] is None and row["solve_ms_p90"] is None and row["path_length"] == [1.0, None]
