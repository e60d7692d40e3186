"""One validation layer for numbers, flags and paths: the env, scenario files and the CLI share it.

Every check returns the value in its canonical type (``float``, ``int``, ``bool``) or raises
``ValueError`` whose message starts with the field's name and says what was expected and what
was given (``"dt must be a positive number (s), got -1"``). The ``cli_*`` factories turn the
same checks into ``argparse`` types, so a bad flag is ``error: argument --seed: must be an
integer >= 0, got '-1'`` with exit status 2, never a traceback.

What counts as a number: ``int``, ``float`` and NumPy integer/float scalars, finite. Booleans,
complex numbers, strings (also ``"1e6"``) and ``None`` are not numbers; a flag is ``True`` or
``False`` only (not ``"no"``, not ``1``).

Limits (so that a huge input is a named error, not an hour-long run or an out-of-memory crash):
physical magnitudes (coordinates, radii, speeds, durations, accelerations) are at most
:data:`MAX_MAGNITUDE` in SI units, episodes at most :data:`MAX_STEPS` steps, and the noise scale
at most :data:`MAX_NOISE_SCALE`; a scenario has at most :data:`MAX_AGENTS` agents.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
from collections.abc import Callable, Iterable
from numbers import Integral, Real
from pathlib import Path
from typing import Any

import numpy as np

#: Largest coordinate (m), radius (m), speed (m/s), duration (s) or acceleration (m/s^2) accepted.
MAX_MAGNITUDE = 1e6
#: Most steps an episode may have (explicit ``max_steps``, or derived from dt and the reference).
MAX_STEPS = 10_000_000
#: Largest noise scale s (x the paper's covariances; s = 10^4: 22 m/s measurement noise).
MAX_NOISE_SCALE = 1e4
#: Largest magnitude of a reward weight.
MAX_WEIGHT = 1e6
#: Most agents (and, separately, obstacles) of one scenario.
MAX_AGENTS = 1_000_000
#: Most neighbour slots of an observation or a planner.
MAX_NEIGHBORS = 1000
#: Most steps of a look-ahead (the env's reference horizon, a planner's or the shield's horizon).
MAX_HORIZON = 10_000

__all__ = [
    "MAX_AGENTS", "MAX_HORIZON", "MAX_MAGNITUDE", "MAX_NEIGHBORS", "MAX_NOISE_SCALE", "MAX_STEPS",
    "MAX_WEIGHT", "choice", "cli_float", "cli_int", "flag", "integer", "is_number", "number", "option_value",
    "output_dir",
    "output_file", "positive", "real_array",
]  # fmt: skip


def all_finite(arr: np.ndarray) -> bool:
    """True when every entry of the float array ``arr`` is finite.

    A finite sum proves it (any inf or NaN entry makes the sum inf or NaN); only a non-finite
    sum (which a huge finite array can also give) is checked entry by entry. One reduction
    instead of two on the common path.
    """
    return math.isfinite(float(arr.sum())) or bool(np.isfinite(arr).all())


def is_number(value: Any) -> bool:
    """True for a real number (int, float, NumPy int/float), False for bool, complex, str, None..."""
    if isinstance(value, (bool, np.bool_)):
        return False
    return isinstance(value, (Real, np.integer, np.floating))


def _unit(unit: str) -> str:
    return f" ({unit})" if unit else ""


def _fmt(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def _range_text(minimum: float | None, maximum: float | None, open_min: bool, open_max: bool = False) -> str:
    low = None if minimum is None else f"{'>' if open_min else '>='} {_fmt(minimum)}"
    high = None if maximum is None else f"{'<' if open_max else '<='} {_fmt(maximum)}"
    return " and ".join(t for t in (low, high) if t)


def _number_problem(value: Any, minimum: float | None, maximum: float | None, open_min: bool,
                    unit: str, open_max: bool = False, shown: str | None = None) -> str | None:  # fmt: skip
    """Why ``value`` is not a finite number in the range (``shown``: how to quote it), or None."""
    try:
        x = float(value) if is_number(value) else math.nan
    except OverflowError:  # an int beyond the float range
        x = math.inf
    ok = (
        math.isfinite(x)
        and (minimum is None or (x > minimum if open_min else x >= minimum))
        and (maximum is None or (x < maximum if open_max else x <= maximum))
    )
    if ok:  # the message is only built for a problem
        return None
    bounds = _range_text(minimum, maximum, open_min, open_max)
    want = f"a finite number{' ' + bounds if bounds else ''}{_unit(unit)}"
    return f"must be {want}, got {shown or repr(value)}"


def number(name: str, value: Any, *, minimum: float | None = None, maximum: float | None = MAX_MAGNITUDE,
           open_min: bool = False, unit: str = "") -> float:  # fmt: skip
    """``value`` as a float: a finite real number in ``[minimum, maximum]`` (``(minimum, ..`` with
    ``open_min``); ``maximum`` defaults to :data:`MAX_MAGNITUDE`, ``minimum`` to ``-maximum``."""
    if minimum is None and maximum is not None:
        minimum = -maximum
    problem = _number_problem(value, minimum, maximum, open_min, unit)
    if problem:
        raise ValueError(f"{name} {problem}")
    return float(value)


def positive(name: str, value: Any, *, maximum: float | None = MAX_MAGNITUDE, unit: str = "") -> float:
    """``value`` as a float > 0 (and <= ``maximum``)."""
    return number(name, value, minimum=0.0, maximum=maximum, open_min=True, unit=unit)


def _integer_problem(value: Any, minimum: int | None, maximum: int | None,
                     shown: str | None = None) -> str | None:  # fmt: skip
    is_int = not isinstance(value, (bool, np.bool_)) and isinstance(value, (Integral, np.integer))
    if is_int and (minimum is None or value >= minimum) and (maximum is None or value <= maximum):
        return None
    bounds = _range_text(minimum, maximum, False)
    return f"must be an integer{' ' + bounds if bounds else ''}, got {shown or repr(value)}"


def integer(name: str, value: Any, *, minimum: int | None = None, maximum: int | None = None) -> int:
    """``value`` as an int (not a bool, not a float such as 2.0) in ``[minimum, maximum]``."""
    problem = _integer_problem(value, minimum, maximum)
    if problem:
        raise ValueError(f"{name} {problem}")
    return int(value)


def flag(name: str, value: Any) -> bool:
    """``value`` as a bool: ``True`` or ``False`` (NumPy's too), nothing else."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def choice(name: str, value: Any, choices: Iterable[Any]) -> Any:
    """``value`` if it is one of ``choices``."""
    options = tuple(choices)
    same = (value is c or (isinstance(value, type(c)) and not isinstance(value, bool) and value == c)
            for c in options)  # fmt: skip
    if not any(same):
        raise ValueError(f"{name} must be one of {', '.join(map(repr, options))}; got {value!r}")
    return value


def real_array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float array of ``shape`` if it holds finite real numbers only.

    Booleans, complex numbers and strings are refused, not converted (``np.asarray(x, float)``
    would turn ``True`` into 1.0, ``"1"`` into 1.0 and ``1+2j`` into 1.0).
    """
    if isinstance(value, (list, tuple)):
        for x in value:
            if isinstance(x, (bool, np.bool_)):
                raise ValueError(f"{name} holds a boolean ({x!r}), not a number: {value!r}")
            if isinstance(x, (complex, np.complexfloating)):
                raise ValueError(f"{name} holds a complex number ({x!r}), not a real one: {value!r}")
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError):
        raise ValueError(f"{name} is not numeric: {value!r}") from None
    kind = arr.dtype.kind
    if kind == "b":
        raise ValueError(f"{name} holds booleans, not numbers: {value!r}")
    if kind == "c":
        raise ValueError(f"{name} holds complex numbers, not real ones: {value!r}")
    if kind not in "fiu":
        raise ValueError(f"{name} is not numeric: {value!r}")
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    arr = arr.astype(float)
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf: {arr}")
    return arr


# ------------------------------------------------------------------------------ the CLI
def option_value(text: str) -> Any:
    """The value of a ``KEY=VALUE`` command-line option: JSON if it parses (``0.1``, ``true``,
    ``[1, 2]``), else the text itself (``one-sided``)."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def cli_int(minimum: int | None = None, maximum: int | None = None) -> Callable[[str], int]:
    """An argparse ``type``: an integer flag value in ``[minimum, maximum]``."""

    def parse(text: str) -> int:
        try:
            value: Any = int(text)
        except ValueError:
            value = text  # reported below as not an integer
        problem = _integer_problem(value, minimum, maximum, shown=repr(text))
        if problem:
            raise argparse.ArgumentTypeError(problem)
        return value

    parse.__name__ = "integer"
    return parse


def cli_float(minimum: float | None = None, maximum: float | None = MAX_MAGNITUDE, open_min: bool = False,
              open_max: bool = False, unit: str = "") -> Callable[[str], float]:  # fmt: skip
    """An argparse ``type``: a finite number flag value in the range (``open_max``: < maximum)."""

    def parse(text: str) -> float:
        try:
            value: Any = float(text)
        except ValueError:
            value = text  # reported below as not a number
        problem = _number_problem(value, minimum, maximum, open_min, unit, open_max, shown=repr(text))
        if problem:
            raise argparse.ArgumentTypeError(problem)
        return float(value)

    parse.__name__ = "number"
    return parse


def _probe_dir(name: str, directory: Path) -> None:
    """Create ``directory`` (and parents) and a temporary file in it; ValueError if that fails."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{name}: cannot create directory {directory} ({exc.strerror or exc})") from None
    try:
        fd, tmp = tempfile.mkstemp(prefix=".write-test.", dir=directory)
    except OSError as exc:
        raise ValueError(f"{name}: cannot write in {directory} ({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(tmp)


def output_file(name: str, path: str | Path) -> Path:
    """``path`` as a Path, once a file can be written there (its folder is created if missing).

    For a check before any work: a results file that cannot be written is an error now, not
    after the run. Raises ValueError naming ``name`` (``"--json"``) and the reason.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{name}: {path} is a directory, not a file")
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"{name}: cannot write {path}: permission denied")
    _probe_dir(name, path.parent)
    return path


def output_dir(name: str, path: str | Path) -> Path:
    """``path`` as a Path, once it is a folder files can be written in (created if missing)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{name}: {path} is a file, not a folder")
    _probe_dir(name, path)
    return path
