"""Resumable experiment cells: one :class:`~baselines.lab.evaluation.EvalSpec` x seeded episodes.

A *cell* is a policy with its options on an environment with its options, run for
``episodes`` episodes with base seed ``seed`` (episode ``e`` uses seed ``seed + e``, as in
:func:`baselines.lab.evaluation.evaluate`). Every finished episode is appended, flushed, as one
JSON line to ``<root>/<key>.jsonl``; the cell's identity is stored beside it in
``<root>/<key>.spec.json``. Running a cell again skips the episodes already saved, so an
interrupted run (Ctrl-C, a killed session) resumes where it stopped, and a report can be
rebuilt from the files alone. A line that is not an episode row (:func:`read_rows`) is never
counted: it is named (file and line) when read and moved to ``<key>.jsonl.bad`` before the
next run of its cell, which then runs that episode again.

:meth:`CellStore.compress` folds the rows into ``<key>.jsonl.gz`` (a quarter of the size; what
is committed). Reading takes the compressed rows, then any plain ones, so a compressed cell
still resumes: new episodes are appended to ``<key>.jsonl`` beside it. :func:`load_results`
gives the episodes of an experiment folder as a pandas DataFrame.

The key is readable and unique: ``<label>_<scenario>_<policy>_noise<s>_<hash>``, where the
hash covers the cell schema (:data:`CELL_SCHEMA`), the policy name, policy options, the
policy's full resolved settings (every setting, defaults included, ``Policy.settings()``),
environment options and base seed. A learned policy
``"ppo:PATH"`` is named by the model file's name and identified by its content hash, so the
same model gives the same cells in any checkout. Changing any option, or a
default of the code, therefore makes a new cell instead of mixing results. If a ``.spec.json`` exists
with a different identity (a hash collision or a hand-edited file) the cell is refused. Cells
of an older schema are not read; :mod:`baselines.lab.migration` (``vo-env migrate``) upgrades
them.

Example::

    store = CellStore("results/paper/cells")
    cells = [Cell(EvalSpec("vo-mpc", {"scenario": "paper4", "noise_scale": s}), 100, label="t")
             for s in (0.25, 1, 4)]
    results = store.run(cells, workers=2)  # {key: rows (episode < 100), sorted}
    for cell in cells:
        print(cell.key, store.status(cell))
    df = load_results("results/paper")  # one row per episode: settings + metrics (pandas)
"""

from __future__ import annotations

import functools
import gzip
import hashlib
import json
import math
import re
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

from baselines.lab.evaluation import EvalSpec, evaluate
from vo_env.files import append_jsonl, atomic_write_bytes, atomic_write_json

if TYPE_CHECKING:
    import pandas

__all__ = [
    "BadLine",
    "Cell",
    "CellMismatchError",
    "CellStatus",
    "CellStore",
    "ResultsFileError",
    "canonical",
    "load_results",
    "policy_settings",
    "read_rows",
    "repair_jsonl",
    "row_problem",
]


#: The version of :meth:`Cell.identity`. 1: a policy setting was recorded only while its option
#: was on (cells written before 2026-12-17); 2: every setting, always, and this number.
CELL_SCHEMA = 2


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
            "schema": CELL_SCHEMA,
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
        return self.digest_of(self.identity())

    @staticmethod
    def digest_of(identity: dict[str, Any]) -> str:
        """The 10 hex digits of a cell identity that end its key."""
        return hashlib.sha1(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:10]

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


class ResultsFileError(ValueError):
    """A results file that cannot be read, or holds lines that are not episode rows (each named
    by file and line)."""


#: Keys every saved episode row has, and what each must be (the reports read them).
ROW_KEYS: dict[str, str] = {
    "episode": "index", "seed": "index", "success": "bool", "goal_reached": "bool", "collisions": "count",
    "min_distance": "distance", "mean_time_to_goal": "distance",
}  # fmt: skip
#: Keys checked when a row has them.
OPTIONAL_ROW_KEYS: dict[str, str] = {
    "solve_ms_median": "distance", "fallbacks": "count", "interventions": "count", "agent_steps": "count",
    "intervention_rate": "fraction", "max_slack": "distance", "steps": "count", "softened": "count",
}  # fmt: skip
_KIND_TEXT = {"index": "an integer >= 0", "count": "an integer >= 0", "bool": "true or false",
              "distance": "a finite number >= 0 or null", "fraction": "a number in [0, 1]"}  # fmt: skip


def _value_ok(kind: str, v: Any) -> bool:
    if kind == "bool":
        return isinstance(v, bool)
    if kind in ("index", "count"):
        return isinstance(v, int) and not isinstance(v, bool) and v >= 0
    if v is None and kind == "distance":
        return True
    number = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    return number and v >= 0 and (kind != "fraction" or v <= 1)


def row_problem(row: Any) -> str | None:
    """Why ``row`` is not an episode row (:data:`ROW_KEYS`, :data:`OPTIONAL_ROW_KEYS`), or None."""
    if not isinstance(row, dict):
        return "not a JSON object"
    if not _value_ok("index", row.get("episode")):
        return f"'episode' is {row.get('episode')!r}"
    for key, kind in (*ROW_KEYS.items(), *OPTIONAL_ROW_KEYS.items()):
        if key not in row:
            if key in ROW_KEYS:
                return f"{key!r} is missing"
        elif not _value_ok(kind, row[key]):
            return f"{key!r} is {row[key]!r}, not {_KIND_TEXT[kind]}"
    return None


@dataclass(frozen=True)
class BadLine:
    """A line of a results file that is not an episode row: where it is, why, and its bytes."""

    path: Path
    number: int
    reason: str
    raw: bytes = b""

    def __str__(self) -> str:
        return f"{self.path}:{self.number}: {self.reason}"


def _file_bytes(path: Path) -> bytes:
    """The rows of a ``.jsonl`` (or the decompressed ``.jsonl.gz``) as bytes."""
    data = path.read_bytes()
    if not path.name.endswith(".gz"):
        return data
    try:
        return gzip.decompress(data)
    except (OSError, EOFError, zlib.error) as exc:
        raise ResultsFileError(f"{path}: not a readable gzip file ({exc}); move it away") from None


def read_rows(path: Path) -> tuple[list[tuple[int, dict]], list[BadLine]]:
    """``(line number, row)`` of the episode rows of a ``.jsonl`` / ``.jsonl.gz``, and the bad lines.

    A bad line is one that is not UTF-8, not JSON, or not an episode row (:func:`row_problem`:
    a required key missing, a value of the wrong type, NaN). A last line without its newline
    is a write cut short: taken if it is a good row, left out silently if it does not parse.
    Line numbers of a compressed file are those of its decompressed rows.
    """
    lines = _file_bytes(path).split(b"\n")
    last = len(lines)  # lines[-1] is b"" when the file ends with a newline
    good: list[tuple[int, dict]] = []
    bad: list[BadLine] = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line.decode("utf-8"))
        except UnicodeDecodeError as exc:
            if number < last:
                why = f"not UTF-8 text (byte {line[exc.start]:#04x} at column {exc.start + 1})"
                bad.append(BadLine(path, number, f"not a JSON line ({why})", line))
            continue
        except json.JSONDecodeError as exc:
            if number < last:
                bad.append(BadLine(path, number, f"not a JSON line ({exc.msg}, column {exc.colno})", line))
            continue
        problem = row_problem(row)
        if problem:
            bad.append(BadLine(path, number, f"not an episode row ({problem})", line))
        else:
            good.append((number, row))
    return good, bad


def bad_lines_error(bad: list[BadLine], limit: int = 20) -> ResultsFileError:
    """One error naming every bad line (the first ``limit`` of them, and how many more)."""
    text = "\n".join(map(str, bad[:limit]))
    if len(bad) > limit:
        text += f"\n... and {len(bad) - limit} more bad lines"
    return ResultsFileError(text + "\n(move the bad lines away, or let a run quarantine them)")


def _json_lines(path: Path, strict: bool = False) -> Iterator[tuple[int, dict]]:
    """``(line number, row)`` of the good rows of ``path``; with ``strict``, a
    :class:`ResultsFileError` naming every bad line instead."""
    good, bad = read_rows(path)
    if strict and bad:
        raise bad_lines_error(bad)
    yield from good


def _gzip(data: bytes) -> bytes:
    return gzip.compress(data, compresslevel=9, mtime=0)  # same rows, same bytes


@dataclass
class CellStore:
    """Saved cells under ``root``: ``<key>.jsonl`` (one row per episode), ``<key>.jsonl.gz`` (the
    same, compressed by :meth:`compress`) and ``<key>.spec.json``.

    ``meta`` is written into new spec files for the record (e.g. the git commit); it is not
    part of the identity and never compared.

    Lines that are not episode rows (:func:`read_rows`: not UTF-8, not JSON, a key missing, a
    wrong type, NaN) are never counted: reading names each (file and line) through ``log``
    once, and :meth:`prepare` (before a run) moves them to ``<key>.jsonl.bad``, so the run
    replaces those episodes.
    """

    root: Path
    meta: dict[str, Any] = field(default_factory=dict)
    log: Callable[[str], None] = print

    def __post_init__(self) -> None:
        self.root = Path(self.root)
        self._reported: set[tuple[str, int]] = set()

    def quarantine_path(self, cell: Cell) -> Path:
        """Where :meth:`prepare` moves the cell's bad lines (not read as rows)."""
        return self.root / f"{cell.key}.jsonl.bad"

    def rows_path(self, cell: Cell) -> Path:
        """Where new rows of the cell are appended."""
        return self.root / f"{cell.key}.jsonl"

    def packed_path(self, cell: Cell) -> Path:
        """The cell's compressed rows (read before :meth:`rows_path`)."""
        return self.root / f"{cell.key}.jsonl.gz"

    def spec_path(self, cell: Cell) -> Path:
        return self.root / f"{cell.key}.spec.json"

    def old_schema_specs(self) -> list[Path]:
        """The spec files in the store written under an older :data:`CELL_SCHEMA` (not read),
        leaving out those the migration marked stale (their settings no longer hold)."""
        old = []
        for path in sorted(self.root.glob("*.spec.json")):
            try:
                saved = json.loads(path.read_text(encoding="utf-8"))
                schema = saved["identity"].get("schema", 1)
            except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, AttributeError):
                continue  # check_spec names an unreadable spec when its cell is run
            if schema != CELL_SCHEMA and "stale" not in saved:
                old.append(path)
        return old

    # ------------------------------------------------------------------ reading
    def check_spec(self, cell: Cell) -> None:
        """Raise :class:`CellMismatchError` if the saved spec is not this cell's."""
        path = self.spec_path(cell)
        if not path.exists():
            return
        try:
            saved = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise CellMismatchError(f"{path}: unreadable spec file ({exc}); move it away") from None
        if not isinstance(saved, dict) or saved.get("identity") != cell.identity():
            saved = saved if isinstance(saved, dict) else {}
            raise CellMismatchError(
                f"{path} describes a different experiment than the cell {cell.key}:\n"
                f"  saved:   {json.dumps(saved.get('identity'), sort_keys=True)}\n"
                f"  current: {json.dumps(cell.identity(), sort_keys=True)}\n"
                "refusing to mix results; move the old files away or change the options"
            )

    def saved_rows(self, cell: Cell) -> dict[int, dict]:
        """All valid saved rows of the cell by episode index (first copy wins; compressed first).

        Bad lines are left out, each named once through ``log``.
        """
        self.check_spec(cell)
        rows: dict[int, dict] = {}
        for path in (self.packed_path(cell), self.rows_path(cell)):
            if path.exists():
                good, bad = read_rows(path)
                for line in bad:
                    if (str(line.path), line.number) not in self._reported:
                        self._reported.add((str(line.path), line.number))
                        moved_to = self.quarantine_path(cell).name
                        self.log(f"warning: {line}; not counted (the next run of the cell moves it to "
                                 f"{moved_to} and runs the episode again)")  # fmt: skip
                for _, row in good:
                    rows.setdefault(row["episode"], row)
        return rows

    def quarantine(self, cell: Cell) -> list[BadLine]:
        """Move the cell's bad lines to :meth:`quarantine_path` (appended, as they were); return them.

        Each file is rewritten atomically without them (a compressed one recompressed).
        """
        moved: list[BadLine] = []
        for path in (self.packed_path(cell), self.rows_path(cell)):
            if not path.exists():
                continue
            _, bad = read_rows(path)
            if not bad:
                continue
            drop = {line.number for line in bad}
            lines = _file_bytes(path).split(b"\n")
            kept = b"".join(line + b"\n" for k, line in enumerate(lines, 1) if line.strip() and k not in drop)
            with open(self.quarantine_path(cell), "ab") as f:
                f.write(b"".join(line.raw.rstrip(b"\n") + b"\n" for line in bad))
            atomic_write_bytes(path, _gzip(kept) if path.name.endswith(".gz") else kept)
            moved += bad
        if moved:
            self.log(f"note: moved {len(moved)} bad line(s) to {self.quarantine_path(cell)}: "
                     + "; ".join(map(str, moved[:5])) + (" ..." if len(moved) > 5 else ""))  # fmt: skip
        return moved

    def rows(self, cell: Cell) -> list[dict]:
        """Saved rows of episodes ``0 .. cell.episodes - 1``, sorted by episode."""
        saved = self.saved_rows(cell)
        return [saved[e] for e in sorted(saved) if e < cell.episodes]

    def status(self, cell: Cell) -> CellStatus:
        saved = self.saved_rows(cell)
        done = sum(e < cell.episodes for e in saved)
        return CellStatus(done, cell.episodes, len(saved) - done)

    # ------------------------------------------------------------------ storing
    def compress(self) -> list[Path]:
        """Fold every ``<key>.jsonl`` under ``root`` into ``<key>.jsonl.gz``; return the ``.gz`` files.

        The lines are kept as they are (the rows read back unchanged), appended to what the
        ``.gz`` already holds; a torn last line is dropped. Safe to interrupt (the ``.gz`` is
        replaced atomically before the plain file goes; a row in both is read once), but not
        to run while a run writes to the same folder.
        """
        out = []
        for plain in sorted(self.root.glob("*.jsonl")):
            packed = plain.with_name(plain.name + ".gz")
            old = _file_bytes(packed) if packed.exists() else b""
            if old and not old.endswith(b"\n"):
                old += b"\n"
            data = plain.read_bytes()
            cut = data.rfind(b"\n") + 1
            body, tail = data[:cut], data[cut:]
            if tail.strip():
                try:
                    json.loads(tail)
                    body += tail + b"\n"  # a complete last row that only lacks its newline
                except (json.JSONDecodeError, UnicodeDecodeError):
                    pass  # torn: dropped, as prepare() would before appending
            atomic_write_bytes(packed, _gzip(old + body))
            plain.unlink()
            out.append(packed)
        return out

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
        self.quarantine(cell)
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
        old = self.old_schema_specs()
        if old and missing:
            self.log(f"note: {len(old)} cell(s) in {self.root} have an older schema and are not read; "
                     f"`vo-env migrate {self.root}` upgrades those whose settings still hold")  # fmt: skip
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


# ============================================================================ loading
_SETTINGS = ("env_options", "policy_options", "policy_settings")  # identity parts, dotted columns


def _flat(prefix: str, value: Any, out: dict[str, Any]) -> dict[str, Any]:
    if isinstance(value, dict):
        for k, v in value.items():
            _flat(f"{prefix}.{k}", v, out)
    else:
        out[prefix] = value
    return out


def _settings(cell: str, identity: dict[str, Any]) -> dict[str, Any]:
    """The columns of a cell's identity: ``cell``, ``policy``, ``base_seed``, dotted options."""
    out: dict[str, Any] = {"cell": cell, "policy": identity.get("policy"), "base_seed": identity.get("seed")}
    for name in _SETTINGS:
        for k, v in (identity.get(name) or {}).items():
            _flat(f"{name}.{k}", v, out)
    if "model_sha1" in identity:
        out["model_sha1"] = identity["model_sha1"]
    return out


def _cell_records(spec: Path) -> Iterator[dict[str, Any]]:
    """Settings + metrics of each saved episode of the cell described by ``spec`` (as the store reads)."""
    try:
        saved = json.loads(spec.read_text(encoding="utf-8"))
        key, identity = saved["key"], saved["identity"]
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as exc:
        raise ValueError(f"{spec}: not a cell spec file ({type(exc).__name__}: {exc})") from None
    settings = _settings(key, identity)
    rows: dict[int, dict] = {}
    for path in (spec.with_name(f"{key}.jsonl.gz"), spec.with_name(f"{key}.jsonl")):
        if path.exists():
            for _, row in _json_lines(path, strict=True):
                rows.setdefault(row["episode"], row)
    for e in sorted(rows):
        yield {**settings, **{k: v for k, v in rows[e].items() if k not in settings}}


def _evaluate_records(path: Path) -> Iterator[dict[str, Any]]:
    """Settings + metrics of each episode of a ``scripts/evaluate.py --json`` file."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        config, episodes = data["config"], data["episodes"]
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as exc:
        raise ValueError(
            f"{path}: neither a cell nor a scripts/evaluate.py --json file ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(config, dict) or not isinstance(episodes, list):
        raise ResultsFileError(f"{path}: 'config' must be an object and 'episodes' a list")
    settings = _settings(path.stem, config)
    bad = [f"{path}: episodes[{i}]: not an episode row ({problem})" for i, row in enumerate(episodes)
           if (problem := row_problem(row))]  # fmt: skip
    if bad:
        more = f"\n... and {len(bad) - 20} more" if len(bad) > 20 else ""
        raise ResultsFileError("\n".join(bad[:20]) + more)
    for row in episodes:
        yield {**settings, **{k: v for k, v in row.items() if k not in settings}}


def _result_files(path: Path) -> tuple[list[Path], list[Path]]:
    """The spec files and evaluate.py JSON files that ``path`` stands for."""
    if path.is_file():
        name = path.name
        for suffix in (".spec.json", ".jsonl.gz", ".jsonl"):
            if name.endswith(suffix):
                spec = path.with_name(name[: -len(suffix)] + ".spec.json")
                if not spec.is_file():
                    raise ValueError(f"{path}: no spec file {spec.name} beside it")
                return [spec], []
        return [], [path]
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such file or folder")
    if (path / "cells").is_dir():
        path = path / "cells"
    specs = sorted(path.glob("*.spec.json"))
    for rows in sorted([*path.glob("*.jsonl"), *path.glob("*.jsonl.gz")]):
        spec = rows.with_name(rows.name.removesuffix(".gz").removesuffix(".jsonl") + ".spec.json")
        if not spec.is_file():
            raise ValueError(f"{rows}: no spec file {spec.name} beside it")
    others = sorted(p for p in path.glob("*.json") if not p.name.endswith(".spec.json"))
    if not specs and not others:
        raise ValueError(f"{path}: no cells (<key>.spec.json) and no scripts/evaluate.py --json files")
    return specs, others


def load_results(path: str | Path) -> pandas.DataFrame:
    """The saved episodes of an experiment as a pandas DataFrame, one row per episode.

    ``path`` is an experiment folder with a ``cells/`` folder (``results/paper``,
    ``results/compare``), a folder of cells, one cell's ``.spec.json`` / ``.jsonl`` /
    ``.jsonl.gz``, or a folder of (or one) ``scripts/evaluate.py --json`` file
    (``results/paper/seeds100-199``). A cell's rows are those the store reads (compressed, then
    plain; the first copy of an episode; every saved episode, also beyond a run's count), sorted
    by cell key and episode.

    Columns: the settings, ``cell`` (the key, or the evaluate file's name), ``policy``,
    ``base_seed`` (the cell's seed; episode ``e`` ran with seed ``base_seed + e``),
    ``env_options.<name>``, ``policy_options.<name>``, ``policy_settings.<name>`` (nested
    settings dotted: ``policy_settings.shield.horizon``; evaluate files have none) and
    ``model_sha1`` for learned policies; then the per-episode metrics as saved (``episode``,
    ``seed``, ``success``, ``min_distance``, ...; per-agent lists stay lists). Settings a cell
    does not have are missing (NaN). Needs pandas (``pip install "vo-env[lab]"``).

    Raises :class:`ResultsFileError` (a ValueError) naming the file and line of every row that
    is not an episode row (:func:`read_rows`: not UTF-8, not JSON, a key of :data:`ROW_KEYS`
    missing, a wrong type, NaN), and ValueError for a spec file that does not parse or rows
    without a spec file; a torn last line of a ``.jsonl`` (a write cut short) is left out, as
    the store leaves it out.
    """
    try:
        import pandas as pd
    except ImportError as exc:
        raise ImportError(f'load_results needs pandas: pip install "vo-env[lab]" ({exc})') from exc

    specs, others = _result_files(Path(path))
    records = [r for spec in specs for r in _cell_records(spec)]
    records += [r for other in others for r in _evaluate_records(other)]
    seen = list(dict.fromkeys(k for r in records for k in r))  # every column, in first-seen order
    settings = ["cell", "policy", "base_seed"]
    settings += [k for name in _SETTINGS for k in seen if k.startswith(f"{name}.")]
    settings += ["model_sha1"] if "model_sha1" in seen else []
    metrics = sorted((k for k in seen if k not in settings), key=lambda k: k != "episode")  # episode first
    return pd.DataFrame.from_records(records, columns=settings + metrics)
