"""PettingZoo registry ids for the built-in scenes, registered when :mod:`vo_env` is imported.

Every scene ``NAME`` of :data:`vo_env.catalogue.SCENARIOS` gets ``vo_env/NAME-v0`` in both of
PettingZoo's registries (PettingZoo >= 1.28; older releases have no registry and nothing is
registered)::

    import pettingzoo
    import vo_env  # registers the ids

    env = pettingzoo.make("parallel", "vo_env/paper4-v0", noise_scale=4.0)
    aec = pettingzoo.make("aec", "vo_env/circle-v0", n_agents=8, max_cycles=200)

Keyword arguments are the environment's options (:class:`vo_env.env.VOParallelEnv`). The
registry's ``max_cycles`` is the environment's ``max_steps``. The version suffix is bumped
(and the bump recorded in the changelog) whenever a scene's behaviour changes for the same
seed and options.
"""

from __future__ import annotations

from typing import Any

from vo_env.aec import env as aec_env
from vo_env.catalogue import SCENARIOS
from vo_env.env import VOParallelEnv

__all__ = ["ENV_VERSION", "NAMESPACE", "env_id", "make_aec", "make_parallel", "register_envs"]

#: The registry namespace of vo-env's environments.
NAMESPACE = "vo_env"
#: The version of every built-in scene's id (``-v0``).
ENV_VERSION = 0


def env_id(scene: str) -> str:
    """The registry id of a built-in scene, e.g. ``env_id("paper4") == "vo_env/paper4-v0"``."""
    return f"{NAMESPACE}/{scene}-v{ENV_VERSION}"


def _options(max_cycles: int | None, options: dict[str, Any]) -> dict[str, Any]:
    """The env's options with the registry's ``max_cycles`` given as ``max_steps``."""
    if max_cycles is None:
        return options
    if options.get("max_steps") not in (None, max_cycles):
        raise ValueError(
            f"max_cycles={max_cycles!r} and max_steps={options['max_steps']!r} disagree: "
            "they are the same option (the registry calls it max_cycles); pass one of them"
        )
    return {**options, "max_steps": max_cycles}


def make_parallel(scenario: str, max_cycles: int | None = None, **options: Any) -> VOParallelEnv:
    """The ParallelEnv of a built-in scene, as the registry creates it."""
    return VOParallelEnv(scenario, **_options(max_cycles, options))


def make_aec(scenario: str, max_cycles: int | None = None, **options: Any):
    """The AEC version of :func:`make_parallel`: :func:`vo_env.env` (actions checked per agent)."""
    return aec_env(scenario, **_options(max_cycles, options))


def register_envs() -> list[str]:
    """Register ``vo_env/NAME-v0`` for every built-in scene in both registries; the ids registered.

    Idempotent (an id already registered is left as it is); returns ``[]`` on a PettingZoo
    without a registry.
    """
    import pettingzoo

    register = getattr(pettingzoo, "register", None)
    if register is None:
        return []
    registries = {"parallel": pettingzoo.parallel_registry, "aec": pettingzoo.aec_registry}
    makers = {"parallel": f"{__name__}:make_parallel", "aec": f"{__name__}:make_aec"}
    ids = []
    for scene in SCENARIOS:
        for kind, registry in registries.items():
            if env_id(scene) not in registry:
                register(kind, env_id(scene), makers[kind], kwargs={"scenario": scene})
        ids.append(env_id(scene))
    return ids
