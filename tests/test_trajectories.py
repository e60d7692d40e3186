"""Behaviour lock: fixed episodes must replay the recorded trajectories.

Each case runs a policy for a few dozen steps with noise on and compares the true states of
every entity, step by step, with the recorded ones (``tests/data/trajectories.npz``) to
:data:`TOLERANCE`. The tolerance is far above the platform's rounding (the VO-MPC's QPs end at
solver tolerances, so another CPU's SIMD or BLAS kernels move its trajectories by up to a few
1e-6 m over 60 steps) and far below a changed decision (millimetres to metres). A refactor that
is meant to preserve behaviour must keep every case; a change that is meant to alter behaviour
records them again on purpose::

    python -m tests.test_trajectories --update      # rewrites tests/data/trajectories.npz
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import vo_env
from baselines.lab.registry import make_policy

UPDATE_COMMAND = "python -m tests.test_trajectories --update"
RECORD_FILE = Path(__file__).parent / "data" / "trajectories.npz"
#: m and m/s: the largest allowed difference of any state entry from the record.
TOLERANCE = 1e-4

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


def trajectory(case: str) -> np.ndarray:
    """(steps, entities, 4) true states of ``case``'s episode after each step."""
    scenario, env_options, policy_name, policy_options, seed, steps = CASES[case]
    env = vo_env.parallel_env(scenario, **env_options)
    policy = make_policy(policy_name, **policy_options)
    observations, infos = env.reset(seed=seed)
    policy.reset(env, seed=seed)
    states = []
    for _ in range(steps):
        if not env.agents:
            break
        actions = policy.act(observations, infos)
        observations, _, _, _, infos = env.step(actions)
        observations = {a: observations[a] for a in env.agents}
        infos = {a: infos[a] for a in env.agents}
        states.append(np.array(env.world.x, dtype=float))
    return np.stack(states)


def _key(case: str) -> str:
    return case.replace("/", "__")


def recorded() -> dict[str, np.ndarray]:
    if not RECORD_FILE.exists():
        return {}
    with np.load(RECORD_FILE) as data:
        return {case: data[_key(case)] for case in CASES if _key(case) in data.files}


def difference(case: str, states: np.ndarray, expected: np.ndarray) -> str | None:
    """What differs between a replay and its record (None: the same to :data:`TOLERANCE`)."""
    if states.shape != expected.shape:
        return f"{case}: shape {states.shape}, recorded {expected.shape}"
    gap = np.abs(states - expected).max(axis=(1, 2))
    if gap.max() <= TOLERANCE:
        return None
    first = int(np.argmax(gap > TOLERANCE))
    return f"{case}: the trajectory changed from step {first + 1} on (largest difference {gap.max():.3g})"


@pytest.mark.parametrize("case", sorted(CASES))
def test_trajectory_matches_record(case):
    expected = recorded().get(case)
    assert expected is not None, f"no recorded trajectory for {case!r}: run {UPDATE_COMMAND}"
    problem = difference(case, trajectory(case), expected)
    assert problem is None, problem


def test_record_detects_a_changed_decision():
    """The check is sensitive: the same case with another seed differs by far more than the tolerance."""
    case = "movers6/goal+shield"
    scenario, env_options, policy_name, policy_options, seed, steps = CASES[case]
    try:
        CASES[case] = (scenario, env_options, policy_name, policy_options, seed + 1, steps)
        other = trajectory(case)
    finally:
        CASES[case] = (scenario, env_options, policy_name, policy_options, seed, steps)
    expected = recorded()[case]
    assert np.abs(other - expected).max() > 1000 * TOLERANCE
    assert difference(case, other, expected) is not None
    assert difference(case, expected + 0.5 * TOLERANCE, expected) is None


if __name__ == "__main__":
    if "--update" not in sys.argv[1:]:
        raise SystemExit(f"usage: {UPDATE_COMMAND}")
    records = {_key(case): trajectory(case) for case in sorted(CASES)}
    np.savez_compressed(RECORD_FILE, **records)
    print("\n".join(f"{k}: {v.shape}" for k, v in records.items()))
