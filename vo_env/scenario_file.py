"""Load a scenario from a YAML or JSON file, validating every field.

Schema (keys not listed here are rejected)::

    name: crossing-demo            # optional, default: the file's stem
    description: "..."             # optional, free text
    dt: 0.05                       # optional, s
    reference_duration: 10         # optional, s
    max_steps: 300                 # optional
    goal_tolerance: 0.1            # optional, m
    reward: {progress: 1, collision: -10, effort: -0.001, goal: 10}   # optional, any subset
    agents:                        # required, at least one
      - {start: [-4, 0], goal: [4, 0], radius: 0.1}    # radius optional, default 0.1 m
    obstacles:                     # optional non-cooperative movers
      - {start: [2, 2], velocity: [-0.5, -0.5], radius: 0.2}   # radius optional, 0.2 m

Every error is a :class:`ScenarioFileError` whose message names the file and the field (or,
for text that is not UTF-8 or not YAML/JSON, the line). Numbers are finite and at most 10^6 in
magnitude (m, s, m/s; :mod:`vo_env.validation`); YAML's ``1e6`` is the number 10^6 (as in JSON
and YAML 1.2, not PyYAML's string); a key given twice in one mapping is an error; ``obstacles``
is a list (an empty ``obstacles:`` key is no obstacles). A static obstacle (velocity ``[0, 0]``)
may not cover a goal.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from vo_env import validation as check
from vo_env.scenarios import (
    DEFAULT_RADIUS,
    REWARD_WEIGHTS,
    RewardSpec,
    Scenario,
    first_contact,
    first_overlap,
    static_obstacle_mask,
)

TOP_KEYS = {"name", "description", "dt", "reference_duration", "max_steps", "goal_tolerance",
            "reward", "agents", "obstacles"}  # fmt: skip
AGENT_KEYS = {"start", "goal", "radius"}
OBSTACLE_KEYS = {"start", "velocity", "radius"}
DEFAULT_OBSTACLE_RADIUS = 0.2


#: The example scenario files shipped with the package (``vo-env scenarios`` lists them).
EXAMPLES_DIR = Path(__file__).resolve().parent / "scenario_files"


class ScenarioFileError(ValueError):
    """A scenario file could not be read or is malformed."""


class _YAMLLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # libyaml's parser when present
    """``yaml.safe_load`` plus: exponent floats without a dot (``1e6``), duplicate keys rejected."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: set[tuple[str, str]] = set()
        for key_node, _ in node.value:
            if isinstance(key_node, yaml.ScalarNode) and key_node.tag != "tag:yaml.org,2002:merge":
                key = (key_node.tag, key_node.value)
                if key in seen:
                    raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key_node.value!r}",
                                                            key_node.start_mark)  # fmt: skip
                seen.add(key)
        return super().construct_mapping(node, deep=deep)


#: Floats with an exponent but no dot (``1e6``, ``-2E-3``), which PyYAML would read as strings.
_EXPONENT_FLOAT = re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$")
_YAMLLoader.add_implicit_resolver("tag:yaml.org,2002:float", _EXPONENT_FLOAT, list("-+0123456789"))


def _json_object(pairs: list[tuple[str, Any]]) -> dict:
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        duplicate = next(k for k in keys if keys.count(k) > 1)
        raise ValueError(f"duplicate key {duplicate!r}")
    return dict(pairs)


def parse_scenario_text(data: bytes, suffix: str, where: str) -> Any:
    """The parsed contents of a scenario file's bytes (``suffix``: ``.json``, ``.yaml``, ``.yml``)."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise ScenarioFileError(
            f"{where}: line {line}: not UTF-8 text (byte {data[exc.start]:#04x} at offset {exc.start}); "
            "save the file as UTF-8"
        ) from None
    kind = suffix.lower()
    try:
        if kind == ".json":
            return json.loads(text, object_pairs_hook=_json_object)
        if kind in (".yaml", ".yml"):
            return yaml.load(text, Loader=_YAMLLoader)  # a SafeLoader subclass
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise ScenarioFileError(f"{where}: not valid {kind[1:].upper()}: {exc}") from None
    except ValueError as exc:  # a duplicate key in a JSON object
        raise ScenarioFileError(f"{where}: not valid JSON: {exc}") from None
    except RecursionError:
        raise ScenarioFileError(f"{where}: nested too deeply to be a scenario file") from None
    raise ScenarioFileError(f"{where}: unknown file type {suffix!r}; use .yaml, .yml or .json")


def example_scenario_files() -> dict[str, Path]:
    """The shipped example files by file name (``{"crossing.yaml": Path(...), ...}``)."""
    return {p.name: p for p in sorted(EXAMPLES_DIR.glob("*.yaml"))}


def resolve_scenario_path(path: str | Path) -> Path:
    """``path`` if it exists; else the shipped example of that name (``crossing`` or
    ``crossing.yaml``); else ``path`` unchanged, so that reading it reports the missing file."""
    path = Path(path)
    if path.exists() or path.parent != Path("."):
        return path
    examples = example_scenario_files()
    for name in (path.name, f"{path.name}.yaml"):
        if name in examples:
            return examples[name]
    return path


def load_scenario_file(path: str | Path) -> Scenario:
    """Read and validate a ``.yaml``/``.yml``/``.json`` scenario file.

    A bare name that is not a file here (``crossing.yaml``, ``crossing``) is looked up among
    the shipped examples (:func:`example_scenario_files`).
    """
    path = resolve_scenario_path(path)
    where = str(path)
    if path.suffix.lower() not in (".json", ".yaml", ".yml"):
        raise ScenarioFileError(f"{where}: unknown file type {path.suffix!r}; use .yaml, .yml or .json")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        shipped = ", ".join(example_scenario_files())
        raise ScenarioFileError(
            f"{where}: cannot read scenario file ({exc.strerror or exc}); shipped examples: {shipped}"
        ) from None
    return scenario_from_dict(parse_scenario_text(raw, path.suffix, where), where, default_name=path.stem)


def scenario_to_dict(scenario: Scenario, description: str | None = None) -> dict[str, Any]:
    """The scenario file contents (plain lists and floats) that load back to ``scenario``.

    Floats are written at full precision, so ``scenario_from_dict(scenario_to_dict(s))`` gives
    the same arrays: a saved scene replays exactly.
    """
    data: dict[str, Any] = {"name": scenario.name}
    if description:
        data["description"] = description
    data.update(
        dt=float(scenario.dt),
        reference_duration=float(scenario.reference_duration),
        max_steps=int(scenario.max_steps),
        goal_tolerance=float(scenario.goal_tolerance),
        reward={k: float(v) for k, v in vars(scenario.reward).items()},
        agents=[
            {"start": [float(c) for c in p], "goal": [float(c) for c in g], "radius": float(r)}
            for p, g, r in zip(scenario.starts, scenario.goals, scenario.radii, strict=True)
        ],
    )
    if scenario.n_obstacles:
        data["obstacles"] = [
            {"start": [float(c) for c in p], "velocity": [float(c) for c in v], "radius": float(r)}
            for p, v, r in zip(
                scenario.obstacle_starts, scenario.obstacle_velocities, scenario.obstacle_radii, strict=True
            )
        ]
    return data


def write_scenario_file(scenario: Scenario, path: str | Path, description: str | None = None) -> Path:
    """Write ``scenario`` as a YAML scenario file (atomically); the path."""
    from vo_env.files import atomic_write_text

    data = scenario_to_dict(scenario, description)
    text = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=120)
    return atomic_write_text(Path(path), text)


def scenario_from_dict(data: Any, where: str = "<scenario>", default_name: str = "scenario") -> Scenario:
    """Validate a parsed scenario mapping (see the module docstring) and build the Scenario."""

    def fail(field: str, msg: str) -> ScenarioFileError:
        return ScenarioFileError(f"{where}: {field}: {msg}")

    if not isinstance(data, dict):
        raise ScenarioFileError(f"{where}: the top level must be a mapping, got {type(data).__name__}")
    unknown = set(data) - TOP_KEYS
    if unknown:
        allowed = ", ".join(sorted(TOP_KEYS))
        raise fail(str(sorted(unknown, key=str)[0]), f"unknown key; allowed keys are {allowed}")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise fail("name", f"must be a non-empty string, got {name!r}")
    if "description" in data and not isinstance(data["description"], str):
        raise fail("description", "must be a string")

    kwargs: dict[str, Any] = {}
    for key, unit in (("dt", "s"), ("reference_duration", "s"), ("goal_tolerance", "m")):
        if key in data:
            kwargs[key] = _check(where, check.positive, key, data[key], unit=unit)
    if "max_steps" in data:
        kwargs["max_steps"] = _check(where, check.integer, "max_steps", data["max_steps"], minimum=1,
                                     maximum=check.MAX_STEPS)  # fmt: skip
    if "reward" in data:
        r = data["reward"]
        if not isinstance(r, dict):
            raise fail("reward", "must be a mapping")
        bad = set(r) - REWARD_WEIGHTS
        if bad:
            allowed = ", ".join(sorted(REWARD_WEIGHTS))
            raise fail(f"reward.{sorted(bad, key=str)[0]}", f"unknown key; allowed: {allowed}")
        weights = {k: _check(where, check.number, f"reward.{k}", v, maximum=check.MAX_WEIGHT)
                   for k, v in r.items()}  # fmt: skip
        kwargs["reward"] = RewardSpec(**weights)

    agents = data.get("agents")
    if agents is None:
        raise fail("agents", "missing; a scenario needs at least one agent")
    if not isinstance(agents, list) or not agents:
        raise fail("agents", "must be a non-empty list of {start, goal, radius}")
    if len(agents) > check.MAX_AGENTS:
        raise fail("agents", f"{len(agents)} agents; at most {check.MAX_AGENTS} are supported")
    starts, goals, radii = [], [], []
    for a in _entries(fail, "agents", agents, AGENT_KEYS, ("start", "goal")):
        starts.append(a["start"])
        goals.append(a["goal"])
        radii.append(a.get("radius", DEFAULT_RADIUS))
    starts_a = _points(where, "agents[{}].start", starts)
    g = _points(where, "agents[{}].goal", goals)
    radii_a = _radii(where, "agents[{}].radius", radii)

    obstacles = data.get("obstacles", [])
    if obstacles is None:  # an empty `obstacles:` key
        obstacles = []
    if not isinstance(obstacles, list):
        raise fail("obstacles", f"must be a list of {{start, velocity, radius}}, got {obstacles!r}")
    if len(obstacles) > check.MAX_AGENTS:
        raise fail("obstacles", f"{len(obstacles)} obstacles; at most {check.MAX_AGENTS} are supported")
    ostarts, ovel, orad = [], [], []
    for o in _entries(fail, "obstacles", obstacles, OBSTACLE_KEYS, ("start", "velocity")):
        ostarts.append(o["start"])
        ovel.append(o["velocity"])
        orad.append(o.get("radius", DEFAULT_OBSTACLE_RADIUS))
    ostarts_a = _points(where, "obstacles[{}].start", ostarts)
    ovel_a = _points(where, "obstacles[{}].velocity", ovel)
    orad_a = _radii(where, "obstacles[{}].radius", orad)

    n = len(starts)
    all_pos = np.vstack([starts_a, ostarts_a])
    overlap = first_overlap(all_pos, np.concatenate([radii_a, orad_a]))
    if overlap is not None:
        i, j = overlap
        label = lambda e: f"agents[{e}]" if e < n else f"obstacles[{e - n}]"  # noqa: E731
        apart = float(np.hypot(*(all_pos[i] - all_pos[j])))
        raise fail(f"{label(j)}.start", f"overlaps {label(i)} (centres {apart:.3f} m apart)")
    overlap = first_overlap(g, radii_a)
    if overlap is not None:
        raise fail(f"agents[{overlap[1]}].goal", f"overlaps the goal of agents[{overlap[0]}]")
    static = np.flatnonzero(static_obstacle_mask(ovel_a))
    blocked = first_contact(g, radii_a, ostarts_a[static], orad_a[static])
    if blocked is not None:
        i, k = blocked[0], int(static[blocked[1]])
        raise fail(f"agents[{i}].goal", f"lies on the static obstacle obstacles[{k}] (velocity [0, 0]); "
                   "an agent could never reach it")  # fmt: skip
    try:
        return Scenario(name, starts_a, g, radii_a, obstacle_starts=ostarts_a, obstacle_velocities=ovel_a,
                        obstacle_radii=orad_a, **kwargs)  # fmt: skip
    except ValueError as exc:  # anything the Scenario itself rejects
        raise ScenarioFileError(f"{where}: {exc}") from None


def _check(where: str, test, field: str, value: Any, **limits: Any) -> Any:
    """``test(field, value, **limits)`` (a :mod:`vo_env.validation` check), its error naming the file."""
    try:
        return test(field, value, **limits)
    except ValueError as exc:
        raise ScenarioFileError(f"{where}: {exc}") from None


def _point(where: str, field: str, v: Any) -> list[float]:
    """``[x, y]``: two finite numbers within ``MAX_MAGNITUDE`` (m or m/s)."""
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise ScenarioFileError(f"{where}: {field}: must be a list of 2 numbers [x, y], got {v!r}")
    return [_check(where, check.number, f"{field}[{c}]", x) for c, x in enumerate(v)]


_PLAIN = (int, float)  # what a parser gives for a number (bool is neither: type(True) is bool)


def _floats(values: list) -> np.ndarray:
    """``values`` as floats; an int too large for a float becomes inf (then checked per entry)."""
    try:
        return np.array(values, dtype=float)
    except OverflowError:
        return np.full(np.shape(np.array(values, dtype=object)), np.inf)


def _entries(fail, label: str, entries: list, allowed: set[str], required: tuple[str, ...]) -> list[dict]:
    """The mappings of the list ``label`` (``agents``, ``obstacles``), each with only ``allowed``
    keys and every ``required`` one; else ``fail(...)`` naming the entry and the key."""
    for k, entry in enumerate(entries):
        where = f"{label}[{k}]"
        if not isinstance(entry, dict):
            raise fail(where, f"must be a mapping with {' and '.join(required)}")
        bad = set(entry) - allowed
        if bad:
            raise fail(
                f"{where}.{sorted(bad, key=str)[0]}", f"unknown key; allowed: {', '.join(sorted(allowed))}"
            )
        for key in required:
            if key not in entry:
                raise fail(f"{where}.{key}", "missing")
    return entries


def _points(where: str, field: str, values: list) -> np.ndarray:
    """(n, 2) array of ``[x, y]`` entries; ``field.format(k)`` names entry k in an error.

    Plain lists of plain numbers are checked at once; anything else, one entry at a time.
    """
    if all(type(v) is list and len(v) == 2 and type(v[0]) in _PLAIN and type(v[1]) in _PLAIN
           for v in values):  # fmt: skip
        arr = _floats(values).reshape(-1, 2)
        if np.isfinite(arr).all() and (not arr.size or np.abs(arr).max() <= check.MAX_MAGNITUDE):
            return arr
    checked = [_point(where, field.format(k), v) for k, v in enumerate(values)]
    return np.array(checked, dtype=float).reshape(-1, 2)


def _radii(where: str, field: str, values: list) -> np.ndarray:
    """(n,) array of radii > 0 (m), checked as :func:`_points` checks points."""
    if all(type(v) in _PLAIN for v in values):
        arr = _floats(values)
        if np.isfinite(arr).all() and (not arr.size or (arr.min() > 0 and arr.max() <= check.MAX_MAGNITUDE)):
            return arr
    checked = [_check(where, check.positive, field.format(k), v, unit="m") for k, v in enumerate(values)]
    return np.array(checked, dtype=float)
