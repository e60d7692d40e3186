"""Policies by name, as the command line spells them.

==================  =======================================================================
name                policy
==================  =======================================================================
goal                PD tracking of the reference, no avoidance
vo-mpc              chance-constrained VO-MPC, default (one-sided) constraint mode
vo-mpc-paper        the paper's Problem 2 as published (both half-planes, literal kappa)
det-mpc             deterministic MPC with position-level separating hyperplanes
orca                ORCA (pyrvo / RVO2)
random              uniform accelerations in the action box, seeded (attacks a shield)
charge              full acceleration toward the nearest measured neighbour (attacks a shield)
NAME+shield         any policy above behind the VO safety shield (e.g. ``goal+shield``,
                    ``charge+shield``); options go to the shield, ``base.X`` ones to the
                    policy behind it (``vo-mpc+certified`` with ``base.route=false``)
NAME+certified      the same behind the certified shield (backup plans; ``random+certified``)
ppo:PATH            a saved Stable-Baselines3 model (a pickle: see below)
ppo+shield:PATH     the same behind the shield
ppo+certified:PATH  the same behind the certified shield
==================  =======================================================================

.. warning::
    SB3 model files are pickles: loading one runs any code it holds. ``ppo:PATH`` loads the
    shipped models (``models/``, checked by SHA-256) and files you vouch for: ``--trust-model``
    on the command line, ``agents.sb3_policy.trust_model_file(PATH)`` in Python
    (:func:`agents.sb3_policy.check_model_trust`); any other file is refused before it is opened.

An option a policy does not take, or a bad value, is a ``ValueError`` naming the policy.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from baselines.goal import GoalTracking
from baselines.policy import Policy


def _vo_mpc(**kw):
    from baselines.vo_mpc import VOMPC

    return VOMPC(**kw)


def _vo_mpc_paper(**kw):
    """The paper's Problem 2 as published (:meth:`~baselines.vo.settings.VOSettings.paper`)."""
    from baselines.vo.settings import VOSettings
    from baselines.vo_mpc import VOMPC

    return VOMPC(VOSettings.paper(), **kw)


def _det_mpc(**kw):
    from baselines.det_mpc import DeterministicMPC

    return DeterministicMPC(**kw)


def _orca(**kw):
    from baselines.orca import ORCAPolicy

    return ORCAPolicy(**kw)


def _shielded(inner: Policy, suffix: str = "+shield", **kw) -> Policy:
    from baselines.shield import ShieldedPolicy, VOShield

    if suffix == CERTIFIED_SUFFIX:
        from baselines.certified import CertifiedShield

        return ShieldedPolicy(inner, CertifiedShield(**kw))
    return ShieldedPolicy(inner, VOShield(**kw))


def _ppo(path: str, suffix: str | None, **kw) -> Policy:
    from agents.sb3_policy import SB3Policy

    if (kw and not suffix) or any(k.startswith(BASE_PREFIX) for k in kw):
        raise ValueError(f"takes no options (ppo+shield: takes the shield's), got {', '.join(sorted(kw))}")
    policy = SB3Policy(path)
    return _shielded(policy, suffix, **kw) if suffix else policy


def _random(**kw):
    from baselines.attack import RandomPolicy

    return RandomPolicy(**kw)


def _charge(**kw):
    from baselines.attack import ChargePolicy

    return ChargePolicy(**kw)


#: The base policies; each is also available as ``NAME+shield`` and ``NAME+certified``.
POLICIES: dict[str, Callable[..., Policy]] = {
    "goal": lambda **kw: GoalTracking(**kw),
    "vo-mpc": _vo_mpc,
    "vo-mpc-paper": _vo_mpc_paper,
    "det-mpc": _det_mpc,
    "orca": _orca,
    "random": _random,
    "charge": _charge,
}
SHIELD_SUFFIX = "+shield"
#: Options of a shielded policy that start with this go to the policy behind the shield.
BASE_PREFIX = "base."
CERTIFIED_SUFFIX = "+certified"
_SUFFIXES = (SHIELD_SUFFIX, CERTIFIED_SUFFIX)


def policy_names() -> list[str]:
    """Every name :func:`make_policy` takes (``PATH`` stands for a model file)."""
    wrapped = [f"{name}{suffix}" for suffix in _SUFFIXES for name in POLICIES]
    return [*POLICIES, *wrapped, "ppo:PATH", *(f"ppo{suffix}:PATH" for suffix in _SUFFIXES)]


def _split(name: str) -> tuple[str, str | None]:
    """``(base, suffix)`` of a policy name: ``goal+certified`` -> ``("goal", "+certified")``."""
    for suffix in _SUFFIXES:
        if name.endswith(suffix):
            return name.removesuffix(suffix), suffix
    return name, None


def is_policy_name(name: str) -> bool:
    """True if :func:`make_policy` knows ``name`` (any path after ``ppo:`` / ``ppo+shield:`` / ...)."""
    if name.startswith(("ppo:", *(f"ppo{suffix}:" for suffix in _SUFFIXES))):
        return len(name.split(":", 1)[1]) > 0
    return _split(name)[0] in POLICIES


def make_policy(name: str, **options: Any) -> Policy:
    """Build the policy called ``name`` (see the module table) with ``options``.

    Raises ValueError for an unknown name, an option the policy does not take or a bad value
    (the message names the policy), a policy whose package is missing, and an untrusted model.
    """
    if not is_policy_name(name):
        raise ValueError(f"unknown policy {name!r}; known: {', '.join(policy_names())}")
    try:
        head, path = name.split(":", 1) if name.startswith("ppo") and ":" in name else (name, None)
        base, suffix = _split(head)
        if path is not None:
            return _ppo(path, suffix, **options)
        if suffix:
            inner = {k.removeprefix(BASE_PREFIX): v for k, v in options.items() if k.startswith(BASE_PREFIX)}
            outer = {k: v for k, v in options.items() if not k.startswith(BASE_PREFIX)}
            return _shielded(POLICIES[base](**inner), suffix, **outer)
        return POLICIES[name](**options)
    except ImportError as exc:
        raise ValueError(f"policy {name!r} is not available here: {exc}") from None
    except TypeError as exc:  # an option it does not take, or a value of the wrong type
        raise ValueError(f"policy {name!r}: bad option ({exc})") from None
    except ValueError as exc:
        if type(exc) is not ValueError or str(exc).startswith("policy "):
            raise  # its own kind (an untrusted model file) or already named
        raise ValueError(f"policy {name!r}: {exc}") from None
