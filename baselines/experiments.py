"""Resumable experiment cells: one :class:`~baselines.evaluation.EvalSpec` x seeded episodes.

A *cell* is a policy with its options on an environment with its options, run for
``episodes`` episodes with base seed ``seed`` (episode ``e`` uses seed ``seed + e``, as in
:func:`baselines.evaluation.evaluate`). Every finished episode is appended, flushed, as one
JSON line to ``<root>/<key>.jsonl``; the cell's identity is stored beside it in
``<root>/<key>.spec.json``. Running a cell again skips the episodes already saved, so an
interrupted run (Ctrl-C, a killed session) resumes where it stopped, and a report can be
rebuilt from the files alone.

:meth:`CellStore.compress` folds the rows into ``<key>.jsonl.gz`` (a quarter of the size; what
is committed). Reading takes the compressed rows, then any plain ones, so a compressed cell
still resumes: new episodes are appended to ``<key>.jsonl`` beside it. :func:`load_results`
gives the episodes of an experiment folder as a pandas DataFrame.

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
    df = load_results("results/paper")  # one row per episode: settings + metrics (pandas)
"""

from __future__ import annotations

import functools
import gzip
import hashlib
import json
import math
import re
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

from baselines.evaluation import EvalSpec, evaluate
from vo_env.files import append_jsonl, atomic_write_bytes, atomic_write_json

if TYPE_CHECKING:
    import pandas

__all__ = [
    "Cell", "CellMismatchError", "CellStatus", "CellStore", "canonical", "load_results", "policy_settings",
    "repair_jsonl",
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


def _json_lines(path: Path, strict: bool = False) -> Iterator[tuple[int, dict]]:
    """``(line number, row)`` of a ``.jsonl`` or ``.jsonl.gz`` file of episode rows.

    A last line without its newline is a write cut short: taken if it parses, else ignored.
    Other lines that are not a JSON object with an ``episode`` index >= 0 are skipped, or with
    ``strict`` raise ValueError naming the file and line.
    """
    data = path.read_bytes()
    if path.name.endswith(".gz"):
        data = gzip.decompress(data)
    lines = data.split(b"\n")
    last = len(lines)  # lines[-1] is b"" when the file ends with a newline
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            if strict and number < last:
                why = f"{exc.msg}, column {exc.colno}" if isinstance(exc, json.JSONDecodeError) else str(exc)
                raise ValueError(f"{path}:{number}: not a JSON line ({why})") from None
            continue
        episode = row.get("episode") if isinstance(row, dict) else None
        if isinstance(episode, bool) or not isinstance(episode, int) or episode < 0:
            if strict:
                why = "not a JSON object" if not isinstance(row, dict) else f"'episode' is {episode!r}"
                raise ValueError(f"{path}:{number}: not an episode row ({why})")
            continue
        yield number, row


def _gzip(data: bytes) -> bytes:
    return gzip.compress(data, compresslevel=9, mtime=0)  # same rows, same bytes


@dataclass
class CellStore:
    """Saved cells under ``root``: ``<key>.jsonl`` (one row per episode), ``<key>.jsonl.gz`` (the
    same, compressed by :meth:`compress`) and ``<key>.spec.json``.

    ``meta`` is written into new spec files for the record (e.g. the git commit); it is not
    part of the identity and never compared.
    """

    root: Path
    meta: dict[str, Any] = field(default_factory=dict)
    log: Callable[[str], None] = print

    def __post_init__(self) -> None:
        self.root = Path(self.root)

    def rows_path(self, cell: Cell) -> Path:
        """Where new rows of the cell are appended."""
        return self.root / f"{cell.key}.jsonl"

    def packed_path(self, cell: Cell) -> Path:
        """The cell's compressed rows (read before :meth:`rows_path`)."""
        return self.root / f"{cell.key}.jsonl.gz"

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
        """All valid saved rows of the cell by episode index (first copy wins; compressed first)."""
        self.check_spec(cell)
        rows: dict[int, dict] = {}
        for path in (self.packed_path(cell), self.rows_path(cell)):
            if path.exists():
                for _, row in _json_lines(path):
                    rows.setdefault(row["episode"], row)
        return rows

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
            old = gzip.decompress(packed.read_bytes()) if packed.exists() else b""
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
    settings = _settings(path.stem, config)
    for i, row in enumerate(episodes):
        if not isinstance(row, dict):
            raise ValueError(f"{path}: episodes[{i}]: not an episode row (no JSON object)")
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

    Raises ValueError naming the file (and line) of a row that is not an episode, a spec file
    that does not parse, or rows without a spec file; a torn last line of a ``.jsonl`` (a write
    cut short) is left out, as the store leaves it out.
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
