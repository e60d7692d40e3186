"""The braking-distance barrier rows (baselines.vo.constraints) and the shield's use of them."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from baselines.shield import VOShield
from baselines.vo.constraints import NeighborSet, braking_barrier_rows
from tests.test_shield import A_MAX, fake_env, scene_infos
from vo_env.noise import NoiseSpec


def one_neighbour(state, radius=0.2, active=False, pos_var=0.0, vel_var=0.0) -> NeighborSet:
    mean = np.zeros((1, 1, 2, 4))
    mean[0, 0, :] = state
    return NeighborSet(ids=np.array([[1]]), valid=np.array([[True]]), mean=mean,
                       pos_cov=np.eye(2)[None, None] * pos_var, vel_cov=np.eye(2)[None, None, None] * vel_var,
                       radii=np.array([[radius]]), active=np.array([[active]]))  # fmt: skip


def rows(host, nb, braking=4.0, dt=0.0, q=0.0, margin=0.0, responsibility=0.5):
    host = np.asarray(host, float)[None]
    n, rhs = braking_barrier_rows(host[:, :2], host[:, 2:], np.array([0.2]), nb, braking, dt, q, margin,
                                  responsibility)  # fmt: skip
    return n[0, 0], rhs[0, 0]


def test_hand_worked_passive_row():
    """Mover 2 m ahead closing at 1 m/s, radii 0.2 + 0.2: gap 1.6 m, v_x <= sqrt(2 4 1.6) - 1."""
    n, rhs = rows([0, 0, 0, 0], one_neighbour([2.0, 0, -1.0, 0]))
    np.testing.assert_allclose(n, [-1.0, 0.0])
    np.testing.assert_allclose(rhs, 1.0 - np.sqrt(12.8))  # -v_x >= 1 - 3.578: v_x <= 2.578 m/s


def test_hand_worked_reciprocal_row():
    """Two agents closing at 2 m/s, gap 1.6: the pair may close at sqrt(4 4 1.6) = 5.06 m/s;
    the host's half of the slack 3.06 lets it go from -1 to -1 - 1.53 along n."""
    n, rhs = rows([0, 0, 1.0, 0], one_neighbour([2.0, 0, -1.0, 0], active=True))
    np.testing.assert_allclose(rhs, -1.0 + 0.5 * (2.0 - np.sqrt(25.6)))


def test_uncertainty_tightens_the_row_and_the_step_ahead_uses_the_velocities():
    base = rows([0, 0, 0, 0], one_neighbour([2.0, 0, -1.0, 0]))[1]
    noisy = rows([0, 0, 0, 0], one_neighbour([2.0, 0, -1.0, 0], pos_var=0.01, vel_var=0.04), q=2.0)[1]
    # gap 1.6 - 2 * 0.1 = 1.4, neighbour velocity toward the host 1 + 2 * 0.2 = 1.4
    np.testing.assert_allclose(noisy, 1.4 - np.sqrt(8 * 1.4))
    assert noisy > base
    ahead = rows([0, 0, 0, 0], one_neighbour([2.0, 0, -1.0, 0]), dt=0.1)[1]  # gap 1.5 a step ahead
    np.testing.assert_allclose(ahead, 1.0 - np.sqrt(12.0))


def test_empty_slots_never_bind():
    nb = one_neighbour([2.0, 0, -1.0, 0])
    nb.valid[:] = False
    assert rows([0, 0, 0, 0], nb)[1] == -np.inf


@given(
    gap=st.floats(0.0, 5.0), speed=st.floats(-5.0, 5.0), braking=st.floats(0.5, 5.0),
    angle=st.floats(0.0, 2 * np.pi),
)  # fmt: skip
def test_a_passive_row_holds_exactly_when_braking_stops_short(gap, speed, braking, angle):
    """Static neighbour: the row holds iff the closing speed c obeys c^2 / (2 braking) <= gap."""
    direction = np.array([np.cos(angle), np.sin(angle)])  # host -> neighbour
    centre = direction * (0.4 + gap)
    host_v = speed * direction  # positive: toward the neighbour
    n, rhs = rows([0, 0, *host_v], one_neighbour([*centre, 0, 0]), braking=braking)
    holds = n @ host_v >= rhs - 1e-9
    stops_short = speed <= 0 or speed**2 / (2 * braking) <= gap + 1e-9
    assert holds == stops_short or abs(speed**2 / (2 * braking) - gap) < 1e-6


def test_the_shield_barrier_acts_where_the_truncated_cone_does_not():
    """A mover 0.3 m (surface) away closing at 2 m/s on a host at rest: the 0.05 s cone does not
    bind yet, the barrier demands escape faster than one step allows: full input away, softened."""
    noise = NoiseSpec.noiseless()
    states = [[0.0, 0.0, 0.0, 0.0], [0.5, 0.0, -2.0, 0.0]]
    infos = scene_infos(states)
    infos["agent_0"]["neighbors"]["active"] = np.array([False])
    u_prop = np.zeros(2)
    plain = VOShield(time_horizon=0.05, braking_share=0.0, barrier=False)
    plain.reset(fake_env(2, noise))
    assert plain.filter({"agent_0": u_prop}, {"agent_0": infos["agent_0"]})["agent_0"] is u_prop
    shield = VOShield(time_horizon=0.05, braking_share=0.0)  # the barrier is on by default
    shield.reset(fake_env(2, noise))
    u = shield.filter({"agent_0": u_prop}, {"agent_0": infos["agent_0"]})["agent_0"]
    np.testing.assert_allclose(u, [-A_MAX, 0.0], atol=1e-6)
    assert shield.last_info["agent_0"]["status"] == "softened"
    assert shield.settings()["barrier"] is True and plain.settings()["barrier"] is False


def test_barrier_options_are_checked():
    with pytest.raises(ValueError, match="barrier_braking"):
        VOShield(barrier=True, barrier_braking=0.0)
    with pytest.raises(ValueError, match="barrier_delta"):
        VOShield(barrier=True, barrier_delta=0.7)
    with pytest.raises(ValueError, match="one-step"):
        VOShield(barrier=True, horizon=10)
    assert not VOShield(horizon=10).barrier and VOShield().barrier


def test_the_vo_mpc_barrier_adds_one_row_per_neighbour_and_step_and_keeps_the_swap_safe():
    """barrier=True adds a row per neighbour and step; the 2.4 m/s head-on swap stays
    collision-free with every agent home and no fallback."""
    import vo_env
    from baselines.lab.evaluation import run_episode
    from baselines.lab.registry import make_policy
    from vo_env.scenarios import circle

    plain, barrier = make_policy("vo-mpc"), make_policy("vo-mpc", barrier=True)
    assert barrier.rows_per_neighbor == plain.rows_per_neighbor + 1
    assert barrier.settings()["barrier"] is True and plain.settings()["barrier"] is False
    env = vo_env.parallel_env(circle(2, speed=2.4, circle_radius=3.0), noise_scale=1.0)
    row = run_episode(env, barrier, 0)
    assert row["success"] and row["goal_reached"] and row["fallbacks"] == 0


@pytest.mark.parametrize("options", [{"barrier_braking": 1.5}, {"barrier_delta": 0.0}, {"barrier": "yes"}])
def test_vo_mpc_barrier_options_are_checked(options):
    from baselines.lab.registry import make_policy

    with pytest.raises(ValueError, match=next(iter(options))):
        make_policy("vo-mpc", **options)
