"""Cell identity schema 2 (every setting, always) and the migration of schema-1 cells."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from baselines.lab.evaluation import EvalSpec
from baselines.lab.experiments import CELL_SCHEMA, Cell, CellStore
from baselines.lab.migration import _policy_name, comparable_identity, migrate, schema1_identity
from baselines.shield import VOShield
from baselines.vo_mpc import VOMPC
from vo_env.files import append_jsonl, atomic_write_json

ROOT = Path(__file__).resolve().parents[1]
ENV = {"scenario": "paper1", "noise_scale": 1.0, "max_steps": 3}


def _schema1_cell(folder: Path, cell: Cell, edit=None) -> str:
    """Write ``cell`` as schema 1 wrote it (spec + one row); return its schema-1 key."""
    identity = schema1_identity(cell.identity())
    if edit is not None:
        edit(identity)
    key = f"{cell.key.rsplit('_', 1)[0]}_{Cell.digest_of(identity)}"
    atomic_write_json(folder / f"{key}.spec.json", {"key": key, "identity": identity, "meta": {}})
    append_jsonl(folder / f"{key}.jsonl", {"episode": 0, "seed": cell.seed, "success": True,
                                          "goal_reached": False, "collisions": 0, "min_distance": 0.5,
                                          "mean_time_to_goal": None})  # fmt: skip
    return key


@pytest.mark.parametrize("make", [VOMPC, VOShield], ids=["VOMPC", "VOShield"])
def test_settings_name_every_setting_whatever_is_switched_on(make):
    plain = make(braking_share=0.0, slack_urgency=0.0, neighbor_lookahead=0.0, take_over_softened=False)
    busy = make(braking_share=0.3, slack_urgency=0.2, neighbor_lookahead=1.0, take_over_softened=True,
                passive_position_delta=0.05, passive_time_horizon=2.0, quiet_accel_psd=1.0,
                passive_accel_psd=0.5, barrier=make is VOMPC)  # fmt: skip
    assert set(plain.settings()) == set(busy.settings())
    assert plain.settings() != busy.settings()


def test_the_schema1_view_leaves_out_what_schema1_left_out():
    shield = {"braking_share": 0.0, "sight_limit": True, "barrier": False, "barrier_braking": 0.8,
              "barrier_delta": 0.01, "quiet_accel_psd": None, "imm_switch_prob": 0.02, "delta": 0.1,
              "slack_urgency": 0.3}  # fmt: skip
    identity = {"schema": 2, "policy": "goal+shield", "policy_settings": {"policy": {}, "shield": shield}}
    assert schema1_identity(identity) == {
        "policy": "goal+shield",
        "policy_settings": {"policy": {}, "shield": {"delta": 0.1, "slack_urgency": 0.3}},
    }
    on = {**shield, "braking_share": 0.4, "barrier": True, "quiet_accel_psd": 1.0}
    kept = schema1_identity({"policy_settings": on})["policy_settings"]
    assert set(kept) == set(on)  # everything kept once the option it depends on is on


def test_a_schema1_folder_migrates_and_the_store_reads_it(tmp_path):
    cells = tmp_path / "exp" / "cells"
    cells.mkdir(parents=True)
    vo = Cell(EvalSpec("vo-mpc", ENV), 1, seed=3, label="t")
    shielded = Cell(EvalSpec("goal+shield", ENV), 1, seed=3, label="t")
    old_vo, old_shielded = _schema1_cell(cells, vo), _schema1_cell(cells, shielded)

    def old_default(identity):  # recorded when the braking share was 0.7
        identity["policy_settings"]["braking_share"] = 0.7

    changed = Cell(EvalSpec("vo-mpc", {**ENV, "noise_scale": 2.0}), 1, seed=3, label="t")
    old_changed = _schema1_cell(cells, changed, old_default)
    (tmp_path / "exp" / "episodes").mkdir()
    atomic_write_json(tmp_path / "exp" / "episodes" / f"{old_vo}.json",
                      {"identity": schema1_identity(vo.identity()), "metrics": {}})  # fmt: skip
    (tmp_path / "exp" / "episodes" / f"{old_vo}.npz").write_bytes(b"arrays")
    (tmp_path / "exp" / "summary.json").write_text(json.dumps({"keys": [old_vo, old_shielded]}))

    store = CellStore(cells, log=lambda _text: None)
    assert store.saved_rows(vo) == {}  # schema 1 is not read ...
    assert len(store.old_schema_specs()) == 3  # ... and the store knows it

    dry = migrate(tmp_path, dry_run=True)
    assert (dry.cells, dry.caches) == (2, 1) and not store.spec_path(vo).exists()

    report = migrate(tmp_path)
    assert report.migrated == {old_vo: vo.key, old_shielded: shielded.key}
    assert (report.cells, report.caches, report.current) == (2, 1, 0)
    assert list(report.stale) == [str(cells / f"{old_changed}.spec.json")]
    assert "braking_share: 0.7 -> 0.5" in report.stale[str(cells / f"{old_changed}.spec.json")]
    for cell in (vo, shielded):
        spec = json.loads(store.spec_path(cell).read_text())
        assert spec["identity"] == cell.identity() and spec["identity"]["schema"] == CELL_SCHEMA
        assert list(store.saved_rows(cell)) == [0]  # the rows moved with the spec
    assert not list(cells.glob(f"{old_vo}*")) and not list(cells.glob(f"{old_shielded}*"))
    episodes = tmp_path / "exp" / "episodes"
    assert json.loads((episodes / f"{vo.key}.json").read_text())["identity"] == vo.identity()
    assert (episodes / f"{vo.key}.npz").read_bytes() == b"arrays"
    assert json.loads((tmp_path / "exp" / "summary.json").read_text()) == {"keys": [vo.key, shielded.key]}
    # the changed cell stays where it is, marked, and no longer counts as waiting for migration
    stale = json.loads((cells / f"{old_changed}.spec.json").read_text())
    assert "braking_share" in stale["stale"] and store.old_schema_specs() == []
    again = migrate(tmp_path)
    assert (again.cells, again.caches, again.current, again.renamed, again.edited) == (0, 0, 2, 0, 0)
    # a run cut short before its renames and edits: the next run finishes them
    store.rows_path(vo).rename(cells / f"{old_vo}.jsonl")
    (tmp_path / "exp" / "summary.json").write_text(json.dumps({"keys": [old_vo]}))
    finish = migrate(tmp_path)
    assert (finish.cells, finish.renamed, finish.edited) == (0, 1, 1)
    assert list(store.saved_rows(vo)) == [0]
    assert json.loads((tmp_path / "exp" / "summary.json").read_text()) == {"keys": [vo.key]}


def test_a_learned_policy_cell_needs_its_model(tmp_path):
    model = ROOT / "models" / "ppo_mix_hold.zip"
    if not model.is_file():
        pytest.skip("no shipped model")
    cell = Cell(EvalSpec(f"ppo:{model}", ENV), 1, label="t")
    key = _schema1_cell(tmp_path, cell)
    blind = migrate(tmp_path, models=tmp_path / "nowhere")  # named, not marked stale
    assert "not found" in blind.unchecked[str(tmp_path / f"{key}.spec.json")] and not blind.stale
    assert migrate(tmp_path, models=model.parent).migrated == {key: cell.key}


def _drop_setting(identity: dict, name: str) -> dict:
    """``identity`` as recorded before the setting ``name`` existed (the shield's nested too)."""
    out = json.loads(json.dumps(identity))
    settings = out["policy_settings"]
    settings.get("shield", settings).pop(name)
    return out


def test_a_setting_added_since_is_filled_in_with_the_value_that_did_what_the_cell_did(tmp_path):
    """A schema-2 cell recorded before a setting of SETTINGS_ADDED existed migrates when the
    current code runs the setting at its listed value, and is stale when it runs it otherwise:
    the shield's urgency_time is 0 (as before it existed), the VO-MPC's 2 s."""
    shielded = Cell(EvalSpec("goal+shield", ENV), 1, seed=3, label="t")
    planner = Cell(EvalSpec("vo-mpc", ENV), 1, seed=3, label="t")
    keys = []
    for cell in (shielded, planner):
        identity = _drop_setting(cell.identity(), "urgency_time")
        keys.append(f"{cell.key.rsplit('_', 1)[0]}_{Cell.digest_of(identity)}")
        atomic_write_json(tmp_path / f"{keys[-1]}.spec.json", {"key": keys[-1], "identity": identity})
    report = migrate(tmp_path)
    assert report.migrated == {keys[0]: shielded.key}
    assert "urgency_time: '<missing>' -> 2.0" in report.stale[str(tmp_path / f"{keys[1]}.spec.json")]
    with_key = shielded.identity()
    assert comparable_identity(with_key) == comparable_identity(_drop_setting(with_key, "urgency_time"))
    assert comparable_identity(planner.identity()) != comparable_identity(
        _drop_setting(planner.identity(), "urgency_time")
    )


def test_committed_cells_are_what_the_current_code_computes():
    """Every committed cell has the current schema and the identity the code gives it now: a
    changed default would otherwise orphan them silently (re-run: ``vo-env migrate``)."""
    folders = [ROOT / "results" / name / "cells" for name in ("paper", "compare")]
    specs = [p for folder in folders for p in folder.glob("*.spec.json")]
    if not specs:
        pytest.skip("no committed results")
    for path in specs:
        saved = json.loads(path.read_text(encoding="utf-8"))
        identity = saved["identity"]
        policy = _policy_name(identity["policy"], ROOT / "models")
        cell = Cell(EvalSpec(policy, identity["env_options"], identity["policy_options"]), 1,
                    seed=identity["seed"])  # fmt: skip
        assert identity == cell.identity(), path.name
        assert path.name == f"{saved['key'].rsplit('_', 1)[0]}_{cell.digest}.spec.json"
