"""Upgrade saved experiment cells to what the current code calls them.

A cell's key hashes its identity (:meth:`~baselines.lab.experiments.Cell.identity`), so a cell
recorded by an older vo-env is not found when its identity is written differently now, even if
it is the same experiment. Two such changes are known:

* Schema 1 (cells written before 2026-12-17) recorded a policy setting only while its option was
  on: ``braking_share`` only when non-zero, the barrier's three keys only with the barrier, and
  so on (:data:`SCHEMA1_OMITTED`). Schema 2 (:data:`CELL_SCHEMA`) records every setting, always.
* A setting added to ``Policy.settings()`` since then (:data:`SETTINGS_ADDED`) is missing from
  the cells recorded before it, which ran as its listed value does.

:func:`migrate` recomputes each cell's identity with the current code (from the saved policy,
options, environment options and seed). If it differs from the saved one, the cell is accepted
only if both agree once what they may differ in is left out (:func:`comparable_identity`): the
cell's settings still hold. It then writes the new spec, renames every file and folder named
after the old key (rows, episodes, timings, failure files) and replaces the old key in the text
files of the tree (summaries, reports). A cell whose settings changed since it was recorded is
left as it is and marked ``"stale"`` with the reason, so the store no longer asks to migrate
it; one whose policy cannot be built here (a missing model file) is left unmarked and named.
Learned policies are found by file name in ``models`` and must have the recorded content hash.

Example::

    report = migrate("results", models="models")
    print(report)  # 145 cells and 11 cached records migrated (schema 2), 2 stale, ...
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from baselines.lab.evaluation import EvalSpec
from baselines.lab.experiments import CELL_SCHEMA, Cell, canonical
from vo_env.files import atomic_write_json, atomic_write_text

__all__ = ["SCHEMA1_OMITTED", "SETTINGS_ADDED", "MigrationReport", "comparable_identity", "migrate",
           "schema1_identity"]  # fmt: skip

#: settings that schema 1 left out while off (None, False or 0)
SCHEMA1_OMITTED = (
    "braking_share",
    "barrier",
    "neighbor_lookahead",
    "passive_accel_psd",
    "passive_position_delta",
    "passive_time_horizon",
    "position_delta",
    "quiet_accel_psd",
    "sight_limit",
    "slack_urgency",
    "take_over_softened",
)
#: settings that schema 1 left out unless another one was on
_SCHEMA1_DEPENDENT = {
    "barrier_braking": "barrier",
    "barrier_delta": "barrier",
    "imm_switch_prob": "quiet_accel_psd",
    "sight_limit": "braking_share",
}
#: settings added to ``Policy.settings()`` after schema 2 began, each with the value that does
#: what the code did before the setting existed
SETTINGS_ADDED: dict[str, Any] = {
    "sight_limit": False,  # the VO-MPC's; the shield had it before
    "urgency_time": 0.0,
    "escape": False,
    "escape_from": "any",
}
_TEXT_SUFFIXES = {".json", ".md", ".yaml", ".yml", ".csv", ".txt"}


def _off(value: Any) -> bool:
    return value is None or value is False or (not isinstance(value, bool) and value == 0)


def _schema1_settings(settings: Any) -> Any:
    if not isinstance(settings, dict):
        return settings
    out = {k: _schema1_settings(v) for k, v in settings.items()}
    for key, needs in _SCHEMA1_DEPENDENT.items():
        if key in out and _off(out.get(needs)):
            del out[key]
    for key in SCHEMA1_OMITTED:
        if key in out and _off(out[key]):
            del out[key]
    return out


def _without_added(settings: Any) -> Any:
    if not isinstance(settings, dict):
        return settings
    out = {k: _without_added(v) for k, v in settings.items()}
    return {k: v for k, v in out.items() if not (k in SETTINGS_ADDED and v == SETTINGS_ADDED[k])}


def comparable_identity(identity: dict[str, Any]) -> dict[str, Any]:
    """What two code versions must agree on for a cell to be the same experiment: the identity
    with no schema number, the schema-1 omissions left out and :data:`SETTINGS_ADDED` at their
    listed values left out (applied to both sides)."""
    out = schema1_identity(identity)
    if "policy_settings" in out:
        out["policy_settings"] = _without_added(out["policy_settings"])
    return out


def schema1_identity(identity: dict[str, Any]) -> dict[str, Any]:
    """A cell identity as schema 1 wrote it (off settings left out, no schema number), compared
    the same way on both sides: a schema-1 identity is returned unchanged up to such keys."""
    out = {k: v for k, v in identity.items() if k != "schema"}
    if "policy_settings" in out:
        out["policy_settings"] = _schema1_settings(out["policy_settings"])
    return out


@dataclass
class MigrationReport:
    """What :func:`migrate` did (or, with ``dry_run``, would do)."""

    migrated: dict[str, str] = field(default_factory=dict)  # old key -> new key
    cells: int = 0  # spec files migrated (a key can be in several folders)
    caches: int = 0  # other files named after a cell (recorded episodes, timings) migrated
    stale: dict[str, str] = field(default_factory=dict)  # spec path -> reason
    unchecked: dict[str, str] = field(default_factory=dict)  # path -> why its policy was not built
    current: int = 0
    renamed: int = 0
    edited: int = 0

    def __str__(self) -> str:
        lines = [
            f"{self.cells} cells and {self.caches} cached records migrated (schema {CELL_SCHEMA}), "
            f"{len(self.stale)} stale, "
            f"{self.current} already current; {self.renamed} paths renamed, {self.edited} text files edited"
        ]
        lines += [f"  stale: {path}: {reason}" for path, reason in self.stale.items()]
        lines += [f"  not checked: {path}: {reason}" for path, reason in self.unchecked.items()]
        return "\n".join(lines)


def _differences(old: Any, new: Any, prefix: str = "") -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new)):
            out += _differences(old.get(k, "<missing>"), new.get(k, "<missing>"), f"{prefix}{k}.")
        return out
    return [] if old == new else [f"{prefix[:-1]}: {old!r} -> {new!r}"]


def _policy_name(label: str, models: Path) -> str:
    """The runnable name of a recorded policy label (``"ppo:x.zip"`` -> ``"ppo:MODELS/x.zip"``)."""
    kind, sep, name = label.partition(":")
    return f"{kind}:{models / name}" if sep else label


class _CannotBuild(Exception):
    """The cell's policy cannot be built here (a missing model file, an option it no longer takes)."""


def _current_identity(saved: dict[str, Any], models: Path) -> dict[str, Any]:
    """The current code's identity of a saved cell (raises :class:`_CannotBuild` why not)."""
    identity = saved["identity"]
    policy = _policy_name(identity["policy"], models)
    if ":" in identity["policy"] and not Path(policy.partition(":")[2]).is_file():
        raise _CannotBuild(f"model file {policy.partition(':')[2]} not found (pass models=)")
    spec = EvalSpec(policy, identity["env_options"], identity["policy_options"])
    try:
        return Cell(spec, 1, seed=identity["seed"]).identity()
    except Exception as exc:  # the policy no longer builds with these options
        raise _CannotBuild(f"the policy does not build now ({type(exc).__name__}: {exc})") from None


_KEY = re.compile(r".+_[0-9a-f]{10}$")


def _records(root: Path) -> list[tuple[Path, str]]:
    """The files under ``root`` that hold a cell identity, with their cell key: the stores'
    ``<key>.spec.json`` and the caches named after a cell (``episodes/<key>.json``,
    ``timing/<key>.json``: JSON objects with an ``identity``)."""
    out = []
    for path in sorted(root.rglob("*.json")):
        stem = path.name.removesuffix(".json").removesuffix(".spec")
        if not _KEY.fullmatch(stem):
            continue
        if path.name.endswith(".spec.json"):
            out.append((path, stem))
            continue
        try:
            saved = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue
        identity = saved.get("identity") if isinstance(saved, dict) else None
        if isinstance(identity, dict) and "policy" in identity:
            out.append((path, stem))
    return out


def migrate(
    root: str | Path = "results",
    models: str | Path = "models",
    dry_run: bool = False,
    log: Callable[[str], None] = lambda _text: None,
) -> MigrationReport:
    """Upgrade every schema-1 cell under ``root`` (see the module docstring); return the report.

    ``root`` is searched for ``cells/`` folders (or is one); renames and text edits cover the
    whole tree, so a summary beside the cells follows. Safe to run again: current cells are
    counted and left alone, and a run cut short is finished by the next one (a spec is written
    first and names the key it came from, ``migrated_from``; renames and text edits follow it).
    """
    root, models = Path(root), Path(models)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such folder")
    report = MigrationReport()
    rewritten: dict[Path, dict[str, Any]] = {}
    moves: dict[str, str] = {}  # old key -> new key, of this run and of earlier ones
    for path, key in _records(root):
        spec = path.name.endswith(".spec.json")
        try:
            saved = json.loads(path.read_text(encoding="utf-8"))
            identity, old_key = saved["identity"], saved["key"] if spec else key
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as exc:
            report.stale[str(path)] = f"not a cell spec file ({type(exc).__name__}: {exc})"
            continue
        try:
            new = _current_identity(saved, models)
        except _CannotBuild as exc:
            report.unchecked[str(path)] = str(exc)
            continue
        if new == identity:
            report.current += spec
            if spec and "migrated_from" in saved:  # finish the moves of a run cut short
                moves[saved["migrated_from"]] = saved["key"]
            continue
        differences = _differences(comparable_identity(identity), comparable_identity(new))
        if differences:
            reason = "settings changed since it was recorded: " + "; ".join(differences[:6])
            report.stale[str(path)] = reason
            if not dry_run and saved.get("stale") != reason:
                atomic_write_json(path, {**saved, "stale": reason})
            continue
        new_key = f"{old_key.rsplit('_', 1)[0]}_{Cell.digest_of(new)}"
        report.migrated[old_key] = new_key
        report.cells += spec
        report.caches += not spec
        target = path.with_name(path.name.replace(old_key, new_key))
        extra = {"key": new_key, "migrated_from": old_key} if spec else {}
        rewritten[target] = {**saved, "identity": new, **extra}
        log(f"{path}: {old_key} -> {new_key}")
    moves.update(report.migrated)
    if dry_run or not moves:
        return report
    for path, content in rewritten.items():
        atomic_write_json(path, canonical(content))
    old_keys = sorted(moves, key=len, reverse=True)
    for path in sorted(root.rglob("*"), key=lambda p: len(p.parts), reverse=True):  # deepest first
        name = path.name
        for old in old_keys:
            if old in name:
                target = path.with_name(name.replace(old, moves[old]))
                if target.exists():
                    if target in rewritten:  # the old record, already rewritten under the new key
                        path.unlink()
                        report.renamed += 1
                        break
                    raise FileExistsError(f"cannot rename {path}: {target} exists")
                path.rename(target)
                report.renamed += 1
                break
    for path in sorted(root.rglob("*")):
        if path.suffix not in _TEXT_SUFFIXES or not path.is_file() or path.name.endswith(".spec.json"):
            continue
        text = path.read_text(encoding="utf-8")
        edited = text
        for old in old_keys:
            edited = edited.replace(old, moves[old])
        if edited != text:
            atomic_write_text(path, edited)
            report.edited += 1
    return report
