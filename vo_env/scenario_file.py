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

Every error is a :class:`ScenarioFileError` whose message names the file and the field.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from vo_env.scenarios import DEFAULT_RADIUS, REWARD_WEIGHTS, RewardSpec, Scenario

TOP_KEYS = {"name", "description", "dt", "reference_duration", "max_steps", "goal_tolerance",
            "reward", "agents", "obstacles"}  # fmt: skip
AGENT_KEYS = {"start", "goal", "radius"}
OBSTACLE_KEYS = {"start", "velocity", "radius"}
DEFAULT_OBSTACLE_RADIUS = 0.2


#: The example scenario files shipped with the package (``vo-env scenarios`` lists them).
EXAMPLES_DIR = Path(__file__).resolve().parent / "scenario_files"


class ScenarioFileError(ValueError):
    """A scenario file could not be read or is malformed."""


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
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        shipped = ", ".join(example_scenario_files())
        raise ScenarioFileError(
            f"{where}: cannot read scenario file ({exc.strerror or exc}); shipped examples: {shipped}"
        ) from None
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        elif path.suffix.lower() in (".yaml", ".yml"):
            data = yaml.safe_load(text)
        else:
            raise ScenarioFileError(f"{where}: unknown file type {path.suffix!r}; use .yaml, .yml or .json")
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise ScenarioFileError(f"{where}: not valid {path.suffix[1:].upper()}: {exc}") from None
    return scenario_from_dict(data, where, default_name=path.stem)


def scenario_from_dict(data: Any, where: str = "<scenario>", default_name: str = "scenario") -> Scenario:
    """Validate a parsed scenario mapping (see the module docstring) and build the Scenario."""

    def fail(field: str, msg: str) -> ScenarioFileError:
        return ScenarioFileError(f"{where}: {field}: {msg}")

    if not isinstance(data, dict):
        raise ScenarioFileError(f"{where}: the top level must be a mapping, got {type(data).__name__}")
    unknown = set(data) - TOP_KEYS
    if unknown:
        raise fail(sorted(unknown)[0], f"unknown key; allowed keys are {', '.join(sorted(TOP_KEYS))}")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise fail("name", f"must be a non-empty string, got {name!r}")
    if "description" in data and not isinstance(data["description"], str):
        raise fail("description", "must be a string")

    kwargs: dict[str, Any] = {}
    for key in ("dt", "reference_duration", "goal_tolerance"):
        if key in data:
            kwargs[key] = _positive(data[key], lambda m, k=key: fail(k, m))
    if "max_steps" in data:
        v = data["max_steps"]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise fail("max_steps", f"must be an integer >= 1, got {v!r}")
        kwargs["max_steps"] = v
    if "reward" in data:
        r = data["reward"]
        if not isinstance(r, dict):
            raise fail("reward", "must be a mapping")
        bad = set(r) - REWARD_WEIGHTS
        if bad:
            allowed = ", ".join(sorted(REWARD_WEIGHTS))
            raise fail(f"reward.{sorted(bad)[0]}", f"unknown key; allowed: {allowed}")
        kwargs["reward"] = RewardSpec(**{k: _number(v, lambda m, k=k: fail(f"reward.{k}", m))
                                         for k, v in r.items()})  # fmt: skip

    agents = data.get("agents")
    if agents is None:
        raise fail("agents", "missing; a scenario needs at least one agent")
    if not isinstance(agents, list) or not agents:
        raise fail("agents", "must be a non-empty list of {start, goal, radius}")
    starts, goals, radii = [], [], []
    for k, a in enumerate(agents):
        f = f"agents[{k}]"
        if not isinstance(a, dict):
            raise fail(f, "must be a mapping with start and goal")
        bad = set(a) - AGENT_KEYS
        if bad:
            raise fail(f"{f}.{sorted(bad)[0]}", f"unknown key; allowed: {', '.join(sorted(AGENT_KEYS))}")
        for key in ("start", "goal"):
            if key not in a:
                raise fail(f"{f}.{key}", "missing")
        starts.append(_point(a["start"], lambda m, f=f: fail(f"{f}.start", m)))
        goals.append(_point(a["goal"], lambda m, f=f: fail(f"{f}.goal", m)))
        radii.append(_positive(a.get("radius", DEFAULT_RADIUS), lambda m, f=f: fail(f"{f}.radius", m)))

    obstacles = data.get("obstacles", []) or []
    if not isinstance(obstacles, list):
        raise fail("obstacles", "must be a list of {start, velocity, radius}")
    ostarts, ovel, orad = [], [], []
    for k, o in enumerate(obstacles):
        f = f"obstacles[{k}]"
        if not isinstance(o, dict):
            raise fail(f, "must be a mapping with start and velocity")
        bad = set(o) - OBSTACLE_KEYS
        if bad:
            raise fail(f"{f}.{sorted(bad)[0]}", f"unknown key; allowed: {', '.join(sorted(OBSTACLE_KEYS))}")
        for key in ("start", "velocity"):
            if key not in o:
                raise fail(f"{f}.{key}", "missing")
        ostarts.append(_point(o["start"], lambda m, f=f: fail(f"{f}.start", m)))
        ovel.append(_point(o["velocity"], lambda m, f=f: fail(f"{f}.velocity", m)))
        orad.append(
            _positive(o.get("radius", DEFAULT_OBSTACLE_RADIUS), lambda m, f=f: fail(f"{f}.radius", m))
        )

    starts_a, radii_a = np.array(starts), np.array(radii)
    all_pos = np.vstack([starts_a, np.array(ostarts).reshape(-1, 2)])
    all_rad = np.concatenate([radii_a, np.array(orad)])
    d = np.linalg.norm(all_pos[:, None] - all_pos[None], axis=-1)
    clash = np.triu(d < all_rad[:, None] + all_rad[None], k=1)
    if clash.any():
        i, j = (int(v) for v in np.argwhere(clash)[0])
        n = len(starts)
        label = lambda e: f"agents[{e}]" if e < n else f"obstacles[{e - n}]"  # noqa: E731
        raise fail(f"{label(j)}.start", f"overlaps {label(i)} (centres {d[i, j]:.3f} m apart)")
    g = np.array(goals)
    dg = np.linalg.norm(g[:, None] - g[None], axis=-1)
    clash = np.triu(dg < radii_a[:, None] + radii_a[None], k=1)
    if clash.any():
        i, j = (int(v) for v in np.argwhere(clash)[0])
        raise fail(f"agents[{j}].goal", f"overlaps the goal of agents[{i}]")
    try:
        return Scenario(name, starts_a, g, radii_a, obstacle_starts=np.array(ostarts).reshape(-1, 2),
                        obstacle_velocities=np.array(ovel).reshape(-1, 2),
                        obstacle_radii=np.array(orad), **kwargs)  # fmt: skip
    except ValueError as exc:  # anything the Scenario itself rejects
        raise ScenarioFileError(f"{where}: {exc}") from None


def _number(v: Any, fail) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise fail(f"must be a finite number, got {v!r}")
    return float(v)


def _positive(v: Any, fail) -> float:
    x = _number(v, fail)
    if x <= 0:
        raise fail(f"must be positive, got {v!r}")
    return x


def _point(v: Any, fail) -> list[float]:
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise fail(f"must be a list of 2 numbers [x, y], got {v!r}")
    return [_number(c, fail) for c in v]
