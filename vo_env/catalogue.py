"""The named scene families: one catalogue, used by the env, the registry and every command.

``SCENARIOS[name] = (builder(rng, **options), uses_rng)``; :func:`make_scenario` builds one.
The families themselves live in :mod:`vo_env.scenarios` and :mod:`vo_env.stress`.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from vo_env.scenarios import PAPER_LAYOUTS, Scenario, circle, crossing, movers, paper, random_pairs
from vo_env.stress import stress, stress_limits


def _paper_builder(name: str, rng: np.random.Generator, **options) -> Scenario:
    return paper(name, **options)


#: Builders take (rng, **options) and return a Scenario.
ScenarioBuilder = Callable[..., Scenario]

SCENARIOS: dict[str, tuple[ScenarioBuilder, bool]] = {
    # name: (builder(rng, **options), uses_rng)
    **{key: (partial(_paper_builder, key), False) for key in PAPER_LAYOUTS},
    "circle": (lambda rng, **o: circle(**o), False),
    "random": (lambda rng, **o: random_pairs(rng=rng, **o), True),
    "crossing": (lambda rng, **o: crossing(**o), False),
    "movers": (lambda rng, **o: movers(rng=rng, **o), True),
    "stress": (stress, True),
}


#: Families whose scene comes from a generator of its own, seeded by the reset seed, so that the
#: env's noise stream for a seed is the same as a scenario file of that scene gets (exact replays).
OWN_SCENE_STREAM = frozenset({"stress"})
_SCENE_STREAM_KEY = 0x5CE2E


def scene_generator(name: str, seed: int | None, env_rng: np.random.Generator) -> np.random.Generator:
    """The generator a seeded family draws its scene from at ``reset(seed)``.

    ``env_rng`` itself for most families (their scene and noise share one stream); for
    :data:`OWN_SCENE_STREAM`, a generator of its own keyed by ``seed`` (or, with no seed, by one
    draw from ``env_rng``).
    """
    if name not in OWN_SCENE_STREAM:
        return env_rng
    entropy = int(seed) if seed is not None else int(env_rng.integers(2**63))
    return np.random.default_rng([_SCENE_STREAM_KEY, entropy])


def scenario_limits(name: str, **options) -> tuple[int, int] | None:
    """(most agents, most obstacles) of a family whose team size changes with the seed, else None.

    The environment sizes its agent list and state space by these (``stress`` only).
    """
    if name != "stress":
        return None
    return stress_limits(**options)


def make_scenario(name: str, rng: np.random.Generator | None = None, **options) -> Scenario:
    """Build the named scenario; ``options`` go to its builder (``n_agents``, ``dt`` ...)."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(sorted(SCENARIOS))}")
    builder, _ = SCENARIOS[name]
    try:
        return builder(rng if rng is not None else np.random.default_rng(0), **options)
    except TypeError as exc:
        raise ValueError(f"scenario {name!r}: bad option ({exc})") from None


def scenario_uses_rng(name: str) -> bool:
    return SCENARIOS[name][1]


#: Named scenes: a family with fixed options, as the comparison (``vo-env compare``), the paper
#: reproduction (``vo-env reproduce``) and the docs call them; name -> env options.
NAMED_SCENES: dict[str, dict[str, Any]] = {
    "paper1": {"scenario": "paper1"},
    "paper2": {"scenario": "paper2"},
    "paper3": {"scenario": "paper3"},
    "circle6": {"scenario": "circle", "n_agents": 6},
    "crossing8": {"scenario": "crossing", "n_agents": 8},
    "movers6": {"scenario": "movers", "n_agents": 6},
    "circle24": {"scenario": "circle", "n_agents": 24},
    "mixed-radii": {"scenario": "circle", "n_agents": 8, "radii": [0.1, 0.25, 0.15, 0.2] * 2},
    # 2.4 m/s over 6 m is a 2.5 s reference; the default limit (1.5 x reference = 3.75 s) leaves
    # 1.25 s for the swerve and the stop, so the agent that gives way arrives after the end.
    # 150 steps = 7.5 s = reference + 5 s, the slack every 10 s paper scenario has.
    "fast-swap": {"scenario": "circle", "n_agents": 2, "speed": 2.4, "circle_radius": 3.0, "max_steps": 150},
}


def named_scenes(*names: str) -> dict[str, dict[str, Any]]:
    """``{name: env options}`` for the given :data:`NAMED_SCENES` (ValueError naming unknown ones)."""
    unknown = [n for n in names if n not in NAMED_SCENES]
    if unknown:
        raise ValueError(f"unknown named scene(s) {', '.join(unknown)}; known: {', '.join(NAMED_SCENES)}")
    return {n: dict(NAMED_SCENES[n]) for n in names}
