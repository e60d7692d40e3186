"""Behaviour lock: fixed episodes must produce exactly the recorded trajectories.

Each case runs a policy for a few dozen steps with noise on and hashes the true agent states
(rounded to 1e-6 m and m/s, so a reordered floating-point sum does not count as a change, a
changed decision does). A refactor that is meant to preserve behaviour must keep every hash;
a change that is meant to alter behaviour updates the file on purpose::

    python -m tests.test_trajectory_hashes --update      # rewrites tests/data/trajectory_hashes.json
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

import vo_env
from baselines.lab.registry import make_policy

UPDATE_COMMAND = "python -m tests.test_trajectory_hashes --update"
HASH_FILE = Path(__file__).parent / "data" / "trajectory_hashes.json"

#: name -> (scenario, env options, policy, policy options, seed, steps)
CASES: dict[str, tuple[str, dict, str, dict, int, int]] = {
    "paper4/vo-mpc": ("paper4", {"noise_scale": 1.0}, "vo-mpc", {}, 3, 60),
    "paper4/vo-mpc-cvxpy": ("paper4", {"noise_scale": 1.0}, "vo-mpc", {"solver": "cvxpy"}, 3, 12),
    "paper4/vo-mpc-paper": ("paper4", {"noise_scale": 1.0}, "vo-mpc-paper", {}, 5, 40),
    "circle6/det-mpc": ("circle", {"n_agents": 6, "noise_scale": 1.0}, "det-mpc", {}, 1, 40),
    "movers6/goal+shield": ("movers", {"n_agents": 6, "noise_scale": 1.0}, "goal+shield", {}, 2, 60),
    "circle6/goal+shield-predictive": (
        "circle",
        {"n_agents": 6, "noise_scale": 1.0},
        "goal+shield",
        {"horizon": 10},
        4,
        40,
    ),
    "stress/vo-mpc": ("stress", {"noise_scale": 1.0, "difficulty": 0.3}, "vo-mpc", {}, 7, 40),
    "stress/goal+shield": ("stress", {"noise_scale": 4.0}, "goal+shield", {}, 11, 60),
    "crossing8/orca": ("crossing", {"n_agents": 8, "noise_scale": 1.0}, "orca", {}, 0, 40),
}


def trajectory_hash(case: str) -> str:
    """SHA-256 (hex, 16 characters) of the rounded agent states of ``case``'s episode."""
    scenario, env_options, policy_name, policy_options, seed, steps = CASES[case]
    env = vo_env.parallel_env(scenario, **env_options)
    policy = make_policy(policy_name, **policy_options)
    observations, infos = env.reset(seed=seed)
    policy.reset(env, seed=seed)
    digest = hashlib.sha256()
    for _ in range(steps):
        if not env.agents:
            break
        actions = policy.act(observations, infos)
        observations, _, _, _, infos = env.step(actions)
        observations = {a: observations[a] for a in env.agents}
        infos = {a: infos[a] for a in env.agents}
        rounded = np.round(env.world.x, 6) + 0.0  # + 0.0: -0.0 and 0.0 hash alike
        digest.update(rounded.tobytes())
    return digest.hexdigest()[:16]


def recorded() -> dict[str, str]:
    return json.loads(HASH_FILE.read_text()) if HASH_FILE.exists() else {}


@pytest.mark.parametrize("case", sorted(CASES))
def test_trajectory_matches_recorded_hash(case):
    expected = recorded().get(case)
    assert expected is not None, f"no recorded hash for {case!r}: run {UPDATE_COMMAND}"
    assert trajectory_hash(case) == expected, f"{case}: the trajectory changed"


def test_hash_detects_a_changed_decision():
    """The hash is sensitive: the same case with a different seed hashes differently."""
    case = "movers6/goal+shield"
    original = CASES[case]
    try:
        CASES[case] = (*original[:4], original[4] + 1, original[5])
        assert trajectory_hash(case) != recorded()[case]
    finally:
        CASES[case] = original


if __name__ == "__main__":
    if "--update" not in sys.argv[1:]:
        raise SystemExit(f"usage: {UPDATE_COMMAND}")
    hashes = {case: trajectory_hash(case) for case in sorted(CASES)}
    HASH_FILE.write_text(json.dumps(hashes, indent=2) + "\n")
    print(json.dumps(hashes, indent=2))
