"""Escape plans of the VO-MPC: the candidates, the clearance score and the planner's use of them."""

from __future__ import annotations

import numpy as np
import pytest

import vo_env
from baselines.lab.episodes import run_episode
from baselines.lab.registry import make_policy
from baselines.shield import VOShield
from baselines.vo.constraints import NeighborSet
from baselines.vo.escape import ESCAPE_SPEED, choose_escape, escape_candidates, predicted_clearance
from baselines.vo_mpc import VOMPC
from vo_env.dynamics import DoubleIntegrator

DT, U_MAX, N = 0.05, 5.0, 25


def _one_neighbour(track: np.ndarray, radius: float) -> NeighborSet:
    """One host, one neighbour following ``track`` (N+1, 4)."""
    return NeighborSet(ids=np.array([[1]]), valid=np.array([[True]]), mean=track[None, None],
                       pos_cov=np.zeros((1, 1, 2, 2)), vel_cov=np.zeros((1, 1, N, 2, 2)),
                       radii=np.array([[radius]]), active=np.array([[False]]))  # fmt: skip


def test_candidates_follow_the_dynamics_brake_to_rest_and_flee_to_the_escape_speed():
    x0 = np.array([[0.0, 0.0, 1.0, 0.0]])
    x, u = escape_candidates(x0, N, DT, U_MAX, n_directions=4)
    assert x.shape == (1, 5, N + 1, 4) and u.shape == (1, 5, N, 2)
    dyn = DoubleIntegrator(DT)
    for c in range(5):
        for k in range(N):
            np.testing.assert_allclose(
                x[0, c, k + 1], dyn.step(x[0, c, k][None], u[0, c, k][None])[0], atol=1e-12
            )
    assert np.abs(u).max() <= U_MAX + 1e-12
    # brake: 1 m/s at 5 m/s^2 stops after 0.2 s (4 steps), 0.1 m further on, and stays there
    np.testing.assert_allclose(x[0, 0, 4:, 2:], 0.0, atol=1e-12)
    np.testing.assert_allclose(x[0, 0, -1, :2], [0.1, 0.0], atol=1e-12)
    # flee backwards (theta = pi): brakes, reverses, stops accelerating at the escape speed
    back = x[0, 3]
    assert back[-1, 2] == pytest.approx(-ESCAPE_SPEED, abs=U_MAX * DT)
    assert np.all(np.linalg.norm(back[:, 2:], axis=1) <= ESCAPE_SPEED + U_MAX * DT + 1e-12)


def test_clearance_is_the_smallest_predicted_surface_gap():
    # a static disc of radius 0.2 m at (1, 0); the host (radius 0.1 m) passes at y = 0.5 m
    track = np.tile([1.0, 0.0, 0.0, 0.0], (N + 1, 1))
    px = np.linspace(-0.5, 2.0, N + 1)  # passes x = 1 exactly (step 0.1 m)
    host = np.stack([px, np.full(N + 1, 0.5)], axis=-1)[None, None]  # (1, 1, N+1, 2)
    gap = predicted_clearance(host, np.array([0.1]), _one_neighbour(track, 0.2))
    assert gap.shape == (1, 1) and gap[0, 0] == pytest.approx(0.5 - 0.3)
    # an empty slot never counts
    nb = _one_neighbour(track, 0.2)
    nb.valid[:] = False
    assert predicted_clearance(host, np.array([0.1]), nb)[0, 0] == np.inf


def test_the_best_candidate_dodges_a_mover_head_on():
    # host at rest, a 0.2 m mover coming at 1.5 m/s from 1 m ahead: braking in place is struck,
    # the best flee direction clears it
    mover = np.zeros((N + 1, 4))
    mover[:, 0] = 1.0 - 1.5 * DT * np.arange(N + 1)
    mover[:, 2] = -1.5
    x, _ = escape_candidates(np.zeros((1, 4)), N, DT, U_MAX)
    gap = predicted_clearance(x[..., :2], np.array([0.2]), _one_neighbour(mover, 0.2))[0]
    assert gap[0] < 0 < gap.max()  # brake: struck; some escape: clear


def test_clearance_among_counts_only_the_chosen_neighbours():
    # an avoiding agent overlapping the host's path at 0.5 m, a passive disc 1 m off: among the
    # passive ones only, the gap is the disc's
    host = np.zeros((1, 1, N + 1, 2))
    tracks = np.zeros((2, N + 1, 4))
    tracks[0, :, 0] = 0.5
    tracks[1, :, 1] = 1.0
    nb = NeighborSet(ids=np.array([[1, 2]]), valid=np.array([[True, True]]), mean=tracks[None],
                     pos_cov=np.zeros((1, 2, 2, 2)), vel_cov=np.zeros((1, 2, N, 2, 2)),
                     radii=np.array([[0.3, 0.2]]), active=np.array([[True, False]]))  # fmt: skip
    radius = np.array([0.3])
    assert predicted_clearance(host, radius, nb)[0, 0] == pytest.approx(0.5 - 0.6)
    assert predicted_clearance(host, radius, nb, among=~nb.active)[0, 0] == pytest.approx(1.0 - 0.5)
    assert predicted_clearance(host, radius, nb, among=np.zeros((1, 2), bool))[0, 0] == np.inf


def test_choose_escape_replaces_only_plans_predicted_to_touch():
    inputs = np.array([[5.0, 0.0], [0.0, 5.0], [-5.0, 0.0]])
    plan_u = np.array([0.0, 4.0])
    assert choose_escape(0.05, np.array([0.3, 0.4, 0.5]), inputs, plan_u) is None  # the plan is clear
    # clear candidates: the one whose first input is nearest the plan's, not the clearest
    assert choose_escape(-0.1, np.array([0.3, 0.1, 0.5]), inputs, plan_u) == 1
    # none clear: the largest clearance, only if it beats the plan's
    assert choose_escape(-0.1, np.array([-0.3, -0.05, -0.2]), inputs, plan_u) == 1
    assert choose_escape(-0.1, np.array([-0.3, -0.15, -0.2]), inputs, plan_u) is None


def test_escape_is_the_planners_option_only():
    assert VOMPC().settings()["escape"] is False
    assert VOMPC(escape=True).settings()["escape"] is True
    with pytest.raises(ValueError, match="escape=True is the VO-MPC's"):
        VOShield(escape=True)
    with pytest.raises(ValueError, match="escape"):
        VOMPC(escape="yes")
    assert VOMPC().settings()["escape_from"] == "any"
    assert VOMPC(escape=True, escape_from="passive").settings()["escape_from"] == "passive"
    with pytest.raises(ValueError, match="escape_from must be one of 'any', 'passive', 'with_passive'"):
        VOMPC(escape=True, escape_from="movers")


def _circle_actions(policy, steps: int = 80) -> tuple[list[np.ndarray], int]:
    """Every action of the first ``steps`` of circle12 seed 0 (noise 1), and the escapes taken."""
    env = vo_env.parallel_env("circle", n_agents=12, noise_scale=1.0)
    observations, infos = env.reset(seed=0)
    policy.reset(env, 0)
    actions, escapes = [], 0
    for _ in range(steps):
        act = policy.act(observations, infos)
        actions.append(np.concatenate([act[a] for a in sorted(act)]))
        escapes += sum(bool(info.get("escape")) for info in policy.last_info.values())
        observations, _, _, _, infos = env.step(act)
    return actions, escapes


def test_escapes_with_passive_leave_a_crowd_of_agents_to_its_rows():
    """In a circle swap of agents only, escapes from any touch start (and change the actions);
    with ``escape_from="with_passive"`` no host has a passive neighbour, so none starts and the
    actions are the planner's without escapes, bit for bit."""
    plain, none = _circle_actions(make_policy("vo-mpc"))
    anyway, started = _circle_actions(make_policy("vo-mpc", escape=True))
    beside, beside_started = _circle_actions(make_policy("vo-mpc", escape=True, escape_from="with_passive"))
    assert none == 0 and started > 0 and beside_started == 0
    assert any(not np.array_equal(a, b) for a, b in zip(anyway, plain, strict=True))
    assert all(np.array_equal(a, b) for a, b in zip(beside, plain, strict=True))


@pytest.mark.parametrize("escape_from", ["any", "passive", "with_passive"])
def test_a_parked_agent_escapes_a_mover_group_that_struck_it_before(escape_from):
    """Tuning seed 489 (4 agents, 5 movers): a group of three movers at 1.2-1.3 m/s converges on
    a slow agent; without escapes its rows are infeasible from 0.6 m and it is struck. The
    movers do not avoid, so escapes from passive neighbours only are started by them too."""
    env = vo_env.parallel_env("stress", noise_scale=1.0)
    plain = run_episode(env, make_policy("vo-mpc"), 489)
    escaping = make_policy("vo-mpc", escape=True, escape_from=escape_from)
    result = run_episode(env, escaping, 489)
    assert plain["collisions_by_kind"]["agent-mover"] > 0
    assert result["success"] and result["agents_at_goal"] == result["n_agents"]
