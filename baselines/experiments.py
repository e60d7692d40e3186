"""Resumable experiment cells: one :class:`~baselines.evaluation.EvalSpec` x seeded episodes.

A *cell* is a policy with its options on an environment with its options, run for
``episodes`` episodes with base seed ``seed`` (episode ``e`` uses seed ``seed + e``, as in
:func:`baselines.evaluation.evaluate`). Every finished episode is appended, flushed, as one
JSON line to ``<root>/<key>.jsonl``; the cell's identity is stored beside it in
``<root>/<key>.spec.json``. Running a cell again skips the episodes already saved, so an
interrupted run (Ctrl-C, a killed session) resumes where it stopped, and a report can be
rebuilt from the files alone.

The key is readable and unique: ``<label>_<scenario>_<policy>_noise<s>_<hash>``, where the
hash covers the policy name, policy options, the policy's resolved settings (defaults
included, ``Policy.settings()``), environment options and base seed. A learned policy
``"ppo:PATH"`` is named by the model file's name and identified by its content hash, so the
same model gives the same cells in any checkout. Changing any option, or a
default of the code, therefore makes a new cell instead of mixing results. If a ``.spec.json`` exists
with a different identity (a hash collision or a hand-edited file) the cell is refused.

Example::

    store = CellStore("results/paper/cells")
    cells = [Cell(EvalSpec("vo-mpc", {"scenario": "paper4", "noise_scale": s}), 100, label="t")
             for s in (0.25, 1, 4)]
    results = store.run(cells, workers=2)  # {key: rows (episode < 100), sorted}
    for cell in cells:
        print(cell.key, store.status(cell))
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from baselines.evaluation import EvalSpec, evaluate
from vo_env.files import append_jsonl, atomic_write_json, read_jsonl

__all__ = [
    "Cell", "CellMismatchError", "CellStatus", "CellStore", "canonical", "policy_settings", "repair_jsonl",
]


def canonical(obj: Any) -> Any:
    """JSON-stable form of ``obj`` (sorted keys, tuples as lists, NumPy scalars as numbers,
    non-finite floats as the strings ``"inf"``, ``"-inf"``, ``"nan"``: strict JSON files)."""
    return _finite(json.loads(json.dumps(obj, sort_keys=True, default=_json_default)))


def _finite(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def _json_default(o: Any):
    if hasattr(o, "tolist"):
        return o.tolist()
    if hasattr(o, "item"):
        return o.item()
    return str(o)


@functools.lru_cache(maxsize=256)
def policy_settings(policy: str, options_json: str) -> dict[str, Any]:
    """The resolved settings of ``make_policy(policy, **options)`` (cached; options as JSON)."""
    return canonical(EvalSpec(policy, {}, json.loads(options_json)).make_policy().settings())


def _model_file(policy: str) -> Path | None:
    """The model file of a ``"kind:PATH"`` policy name (``ppo:models/x.zip``), else None."""
    kind, sep, path = policy.partition(":")
    return Path(path) if sep and kind and Path(path).is_file() else None


def _policy_label(policy: str) -> str:
    """``"ppo:/any/dir/x.zip"`` -> ``"ppo:x.zip"``: cells of a learned policy are identified by
    the model's name and content hash (``model_sha1``), not by where the checkout lies."""
    model = _model_file(policy)
    return policy if model is None else f"{policy.partition(':')[0]}:{model.name}"


@functools.lru_cache(maxsize=64)
def _file_sha1(path: str, mtime_ns: int) -> str:  # mtime_ns: re-hash a file that changed
    digest = hashlib.sha1()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]+", "-", text).strip("-") or "x"


def _noise_text(value: Any) -> str:
    try:
        return f"{float(value):g}"
    except (TypeError, ValueError):
        return _slug(str(value))


@dataclass(frozen=True)
class Cell:
    """``episodes`` seeded episodes of ``spec``; ``label`` prefixes the key (e.g. ``"table"``)."""

    spec: EvalSpec
    episodes: int
    seed: int = 0
    label: str = ""

    def identity(self) -> dict[str, Any]:
        """What the results depend on (everything but the episode count).

        Includes the policy's resolved settings (``Policy.settings()``) when it reports any, so
        that a changed default makes a new cell rather than mixing old and new results.
        """
        identity = {
            "policy": _policy_label(self.spec.policy),
            "policy_options": self.spec.policy_options,
            "env_options": self.spec.env_options,
            "seed": int(self.seed),
        }
        options = json.dumps(canonical(self.spec.policy_options), sort_keys=True)
        settings = policy_settings(self.spec.policy, options)
        if settings:
            identity["policy_settings"] = settings
        model = _model_file(self.spec.policy)
        if model is not None:
            identity["model_sha1"] = _file_sha1(str(model), model.stat().st_mtime_ns)
        return canonical(identity)

    @property
    def digest(self) -> str:
        text = json.dumps(self.identity(), sort_keys=True)
        return hashlib.sha1(text.encode()).hexdigest()[:10]

    @property
    def key(self) -> str:
        env = self.spec.env_options
        parts = [self.label] if self.label else []
        scenario = env.get("scenario") or Path(str(env.get("scenario_file", "scenario"))).stem
        if "n_agents" in env:
            scenario = f"{scenario}{env['n_agents']}"
        parts += [str(scenario), _policy_label(self.spec.policy)]
        if "noise_scale" in env:
            parts.append(f"noise{_noise_text(env['noise_scale'])}")
        return "_".join(_slug(p) for p in parts) + f"_{self.digest}"


@dataclass(frozen=True)
class CellStatus:
    """How far a cell is: ``done`` of ``requested`` episodes saved (``extra`` beyond that)."""

    done: int
    requested: int
    extra: int = 0

    @property
    def complete(self) -> bool:
        return self.done >= self.requested

    def __str__(self) -> str:
        text = f"{self.done}/{self.requested}" + ("" if self.complete else " (partial)")
        return text + (f" (+{self.extra} saved beyond)" if self.extra else "")


class CellMismatchError(RuntimeError):
    """A cell's saved ``.spec.json`` describes a different experiment."""


def repair_jsonl(path: str | Path) -> bool:
    """Cut a torn last line (no trailing newline) so that the next append starts cleanly.

    Returns True if something was cut. Without this, a row appended after an interrupted
    write would be glued to the partial line and lost.
    """
    path = Path(path)
    if not path.exists():
        return False
    data = path.read_bytes()
    if not data or data.endswith(b"\n"):
        return False
    cut = data.rfind(b"\n") + 1  # 0 if the only line is torn
    with open(path, "r+b") as f:
        f.truncate(cut)
    return True


@dataclass
class CellStore:
    """Saved cells under ``root``: ``<key>.jsonl`` (one row per episode) and ``<key>.spec.json``.

    ``meta`` is written into new spec files for the record (e.g. the git commit); it is not
    part of the identity and never compared.
    """

    root: Path
    meta: dict[str, Any] = field(default_factory=dict)
    log: Callable[[str], None] = print

    def __post_init__(self) -> None:
        self.root = Path(self.root)

    def rows_path(self, cell: Cell) -> Path:
        return self.root / f"{cell.key}.jsonl"

    def spec_path(self, cell: Cell) -> Path:
        return self.root / f"{cell.key}.spec.json"

    # ------------------------------------------------------------------ reading
    def check_spec(self, cell: Cell) -> None:
        """Raise :class:`CellMismatchError` if the saved spec is not this cell's."""
        path = self.spec_path(cell)
        if not path.exists():
            return
        try:
            saved = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise CellMismatchError(f"{path}: unreadable spec file ({exc}); move it away") from None
        if saved.get("identity") != cell.identity():
            raise CellMismatchError(
                f"{path} describes a different experiment than the cell {cell.key}:\n"
                f"  saved:   {json.dumps(saved.get('identity'), sort_keys=True)}\n"
                f"  current: {json.dumps(cell.identity(), sort_keys=True)}\n"
                "refusing to mix results; move the old files away or change the options"
            )

    def saved_rows(self, cell: Cell) -> dict[int, dict]:
        """All valid saved rows of the cell by episode index (first copy wins)."""
        self.check_spec(cell)
        rows: dict[int, dict] = {}
        for row in read_jsonl(self.rows_path(cell)):
            e = row.get("episode")
            if isinstance(e, int) and e >= 0 and e not in rows:
                rows[e] = row
        return rows

    def rows(self, cell: Cell) -> list[dict]:
        """Saved rows of episodes ``0 .. cell.episodes - 1``, sorted by episode."""
        saved = self.saved_rows(cell)
        return [saved[e] for e in sorted(saved) if e < cell.episodes]

    def status(self, cell: Cell) -> CellStatus:
        saved = self.saved_rows(cell)
        done = sum(e < cell.episodes for e in saved)
        return CellStatus(done, cell.episodes, len(saved) - done)

    # ------------------------------------------------------------------ running
    def prepare(self, cell: Cell) -> set[int]:
        """Check or write the spec file, repair a torn tail; return the episodes already done."""
        self.check_spec(cell)
        if not self.spec_path(cell).exists():
            atomic_write_json(
                self.spec_path(cell),
                {
                    "key": cell.key,
                    "identity": cell.identity(),
                    "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                    "meta": canonical(self.meta),
                },
            )
        if repair_jsonl(self.rows_path(cell)):
            self.log(f"note: dropped a torn last line in {self.rows_path(cell)}")
        return set(self.saved_rows(cell))

    def run(
        self,
        cells: Iterable[Cell],
        workers: int = 1,
        progress: bool = True,
        desc: str = "episodes",
    ) -> dict[str, list[dict]]:
        """Run the missing episodes of every cell; return ``{key: rows}`` (see :meth:`rows`).

        One progress bar counts all missing episodes of all cells. Rows are saved as they
        finish, so an exception or Ctrl-C loses at most the episodes in flight.
        """
        from tqdm.auto import tqdm

        cells = list(cells)
        todo: list[tuple[Cell, set[int]]] = []
        cached = missing = 0
        for cell in cells:
            done = self.prepare(cell)
            n_done = sum(e < cell.episodes for e in done)
            cached += n_done
            missing += cell.episodes - n_done
            if n_done < cell.episodes:
                todo.append((cell, done))
        self.log(f"{desc}: {len(cells)} cells, {cached} episodes cached, {missing} to run")
        bar = tqdm(total=missing, desc=desc, disable=not progress or missing == 0, dynamic_ncols=True)
        try:
            for cell, done in todo:
                bar.set_postfix_str(cell.key, refresh=True)
                path = self.rows_path(cell)

                def save(row: dict, path: Path = path) -> None:
                    append_jsonl(path, row)
                    bar.update(1)

                evaluate(
                    cell.spec,
                    cell.episodes,
                    seed=cell.seed,
                    workers=workers,
                    skip=done,
                    on_result=save,
                    progress=False,
                )
        finally:
            bar.close()
        return {cell.key: self.rows(cell) for cell in cells}
