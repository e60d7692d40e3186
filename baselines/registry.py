"""Policies by name, as the command line spells them.

==================  =======================================================================
name                policy
==================  =======================================================================
goal                PD tracking of the reference, no avoidance
vo-mpc              chance-constrained VO-MPC, default (one-sided) constraint mode
vo-mpc-paper        the paper's Problem 2 as published (both half-planes, literal kappa)
det-mpc             deterministic MPC with position-level separating hyperplanes
orca                ORCA (pyrvo / RVO2)
goal+shield         the goal tracker behind the VO safety shield
ppo:PATH            a saved Stable-Baselines3 model (a pickle: see below)
ppo+shield:PATH     the same behind the shield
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


#: The paper's Problem 2 as published (only erf -> erfinv corrected): both half-planes, the
#: host-only kappa, the untruncated cone, full responsibility, no radius inflation, no speed cap,
#: one Kalman filter per neighbour, the K nearest neighbours.
PAPER_LITERAL = {
    "mode": "paper",
    "kappa_cov": "paper",
    "time_horizon": float("inf"),
    "safety_margin": 0.0,
    "position_uncertainty": False,
    "responsibility": 1.0,
    "braking_share": 0.0,
    "quiet_accel_psd": None,  # one CV Kalman filter per neighbour, as in the paper
    "passive_accel_psd": None,
    "passive_position_delta": None,
    "neighbor_lookahead": 0.0,  # the K nearest neighbours
}


def _vo_mpc_paper(**kw):
    from baselines.vo_mpc import VOMPC

    return VOMPC(**{**PAPER_LITERAL, **kw})


def _det_mpc(**kw):
    from baselines.det_mpc import DeterministicMPC

    return DeterministicMPC(**kw)


def _orca(**kw):
    from baselines.orca import ORCAPolicy

    return ORCAPolicy(**kw)


def _shielded(inner: Policy, **kw) -> Policy:
    from baselines.shield import ShieldedPolicy, VOShield

    return ShieldedPolicy(inner, VOShield(**kw))


def _ppo(path: str, shield: bool, **kw) -> Policy:
    from agents.sb3_policy import SB3Policy

    if kw and not shield:
        raise ValueError(f"takes no options (ppo+shield: takes the shield's), got {', '.join(sorted(kw))}")
    policy = SB3Policy(path)
    return _shielded(policy, **kw) if shield else policy


POLICIES: dict[str, Callable[..., Policy]] = {
    "goal": lambda **kw: GoalTracking(**kw),
    "vo-mpc": _vo_mpc,
    "vo-mpc-paper": _vo_mpc_paper,
    "det-mpc": _det_mpc,
    "orca": _orca,
    "goal+shield": lambda **kw: _shielded(GoalTracking(), **kw),
}


def policy_names() -> list[str]:
    return [*POLICIES, "ppo:PATH", "ppo+shield:PATH"]


def make_policy(name: str, **options: Any) -> Policy:
    """Build the policy called ``name`` (see the module table) with ``options``.

    Raises ValueError for an unknown name, an option the policy does not take or a bad value
    (the message names the policy), a policy whose package is missing, and an untrusted model.
    """
    if not name.startswith(("ppo:", "ppo+shield:")) and name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; known: {', '.join(policy_names())}")
    try:
        if name.startswith("ppo:"):
            return _ppo(name[4:], shield=False, **options)
        if name.startswith("ppo+shield:"):
            return _ppo(name[len("ppo+shield:") :], shield=True, **options)
        return POLICIES[name](**options)
    except ImportError as exc:
        raise ValueError(f"policy {name!r} is not available here: {exc}") from None
    except TypeError as exc:  # an option it does not take, or a value of the wrong type
        raise ValueError(f"policy {name!r}: bad option ({exc})") from None
    except ValueError as exc:
        if type(exc) is not ValueError or str(exc).startswith("policy "):
            raise  # its own kind (an untrusted model file) or already named
        raise ValueError(f"policy {name!r}: {exc}") from None
