"""baselines/vo/constraints.py: neighbour gathering against a plain loop; the speed-and-separation cap
and the slack urgency weights (hand-worked cases and properties)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import vo_env
from baselines.estimation.kalman import cv_horizon, cv_process_noise
from baselines.lab.registry import make_policy
from baselines.vo.constraints import NeighborSet, gather_neighbors, separation_speed_cap, urgency_weights
from vo_env.noise import NoiseSpec


def neighbours(positions: list[list[float]], radii: list[float], valid: list[bool] | None = None,
               ) -> NeighborSet:  # fmt: skip
    """One host's neighbour set (A = 1, K = len(positions), N = 0) at the given positions."""
    k = len(positions)
    mean = np.zeros((1, k, 1, 4))
    mean[0, :, 0, :2] = positions
    valid_arr = np.ones((1, k), bool) if valid is None else np.array([valid])
    return NeighborSet(
        ids=np.arange(k)[None], valid=valid_arr, mean=mean, pos_cov=np.broadcast_to(np.eye(2), (1, k, 2, 2)),
        vel_cov=np.zeros((1, k, 0, 2, 2)),
        radii=np.array([radii], float), active=valid_arr.copy(),
    )  # fmt: skip


def cap(positions, radii, vel, valid=None, braking=2.5, host_radius=0.1, floor=0.0) -> float:
    nb = neighbours(positions, radii, valid)
    out = separation_speed_cap(np.zeros((1, 2)), np.array([vel], float), np.array([host_radius]), nb, braking,
                               floor=floor)  # fmt: skip
    return float(out[0])


def weights(positions, radii, velocities, host_vel=(0.0, 0.0), urgency=0.3, urgency_time=0.0):
    nb = neighbours(positions, radii)
    nb.mean[0, :, 0, 2:] = velocities
    return urgency_weights(np.zeros((1, 2)), np.array([0.1]), nb, urgency, np.array([host_vel], float),
                           urgency_time)[0]  # fmt: skip


def test_hand_worked_urgency_weights():
    # gaps 2.0 m (0.3 / 2 -> floor 1) and 0.1 m (0.3 / 0.1 = 3); both at rest
    assert weights([[2.2, 0.0], [0.3, 0.0]], [0.1, 0.1], [[0, 0], [0, 0]]) == pytest.approx([1.0, 3.0])
    # the far one closes at 2 m/s: time to collision 2.0 / 2 = 1 s, so urgency_time 2 s -> weight 2
    w = weights([[2.2, 0.0], [0.3, 0.0]], [0.1, 0.1], [[-2, 0], [0, 0]], urgency_time=2.0)
    assert w == pytest.approx([2.0, 3.0])
    # the same closing speed from the host's own motion counts the same (relative velocity)
    w = weights([[2.2, 0.0]], [0.1], [[0, 0]], host_vel=(2.0, 0.0), urgency_time=2.0)
    assert w == pytest.approx([2.0])
    # receding, or passing wide of the host: never meets, so only the distance weight
    assert weights([[2.2, 0.0]], [0.1], [[2, 0]], urgency_time=2.0) == pytest.approx([1.0])
    assert weights([[2.2, 1.0]], [0.1], [[-2, 0]], urgency_time=2.0) == pytest.approx([1.0])
    # off (urgency_time 0): the closing neighbour is weighted by distance only
    assert weights([[2.2, 0.0]], [0.1], [[-2, 0]]) == pytest.approx([1.0])
    # capped at 20 however close in time
    assert weights([[0.21, 0.0]], [0.1], [[-50, 0]], urgency_time=2.0) == pytest.approx([20.0])


@settings(max_examples=60)
@given(st.floats(-4, 4), st.floats(-4, 4), st.floats(-3, 3), st.floats(-3, 3), st.floats(0.1, 5))
def test_urgency_time_only_raises_weights_within_bounds(px, py, vx, vy, urgency_time):
    if math.hypot(px, py) < 0.25:
        px += 1.0
    base = weights([[px, py]], [0.1], [[vx, vy]])
    timed = weights([[px, py]], [0.1], [[vx, vy]], urgency_time=urgency_time)
    assert np.all(timed >= base) and np.all((1.0 <= timed) & (timed <= 20.0))


@pytest.mark.parametrize(
    ("slack_urgency", "urgency_time", "weighted"),
    [(0.3, 2.0, True), (0.0, 2.0, True), (0.3, 0.0, True), (0.0, 0.0, False)],
)
def test_the_vo_mpc_weights_its_rows_when_either_urgency_is_on(slack_urgency, urgency_time, weighted):
    env = vo_env.parallel_env("paper4", noise_scale=1.0)
    policy = make_policy("vo-mpc", slack_urgency=slack_urgency, urgency_time=urgency_time)
    obs, infos = env.reset(seed=0)
    policy.reset(env, seed=0)
    policy.act(obs, infos)
    assert (policy._row_weights is not None) is weighted


def test_hand_worked_caps():
    # straight ahead, centres 1 m apart, radii 0.1 + 0.1: gap 0.8 m -> sqrt(2 * 2.5 * 0.8) = 2 m/s
    assert cap([[1.0, 0.0]], [0.1], [1.0, 0.0]) == pytest.approx(2.0)
    # 45 degrees off the heading still counts as ahead (cos 0.707 > 0.5); 90 degrees does not
    d = 1.0 / math.sqrt(2.0)
    assert cap([[d, d]], [0.1], [1.0, 0.0]) == pytest.approx(2.0)
    assert cap([[0.0, 1.0]], [0.1], [1.0, 0.0]) == math.inf
    assert cap([[-1.0, 0.0]], [0.1], [1.0, 0.0]) == math.inf  # behind
    # the nearest neighbour ahead decides; an invalid (padding) slot never does
    assert cap([[2.0, 0.0], [0.7, 0.1], [0.3, 0.0]], [0.1, 0.1, 0.1], [1.0, 0.0], valid=[True, True, False]) \
        == pytest.approx(math.sqrt(2 * 2.5 * (math.hypot(0.7, 0.1) - 0.2)))  # fmt: skip
    # standing still: nothing is ahead; overlapping ahead: cap 0 (default), or the floor
    assert cap([[0.15, 0.0]], [0.1], [0.0, 0.0]) == math.inf
    assert cap([[0.15, 0.0]], [0.1], [1.0, 0.0]) == 0.0
    nb = neighbours([[0.15, 0.0]], [0.1])
    assert separation_speed_cap(np.zeros((1, 2)), np.array([[1.0, 0.0]]), np.array([0.1]), nb, 2.5)[0] == 0.0
    assert cap([[0.15, 0.0]], [0.1], [1.0, 0.0], floor=0.3) == 0.3


def test_sight_limit_caps_every_host_at_the_stopping_speed_of_its_sensing_range():
    """sight 2 m, radius 0.1: sqrt(2 * 2.5 * 1.8) = 3 m/s, standing still or with nothing in
    view; a nearer neighbour ahead still decides."""

    def sighted(positions, vel, valid=None, host_radius=0.1):
        nb = neighbours(positions, [0.1] * len(positions), valid)
        host_vel, host_r = np.array([vel], float), np.array([host_radius])
        speed = separation_speed_cap(np.zeros((1, 2)), host_vel, host_r, nb, 2.5, sight=2.0)
        return float(speed[0])

    assert sighted([[0.3, 0.0]], [0.0, 0.0]) == pytest.approx(3.0)  # standing still
    assert sighted([[0.0, 1.0]], [1.0, 0.0]) == pytest.approx(3.0)  # neighbour beside, not ahead
    assert sighted([[1.0, 0.0]], [1.0, 0.0], valid=[False]) == pytest.approx(3.0)  # empty slot
    assert sighted([[1.0, 0.0]], [1.0, 0.0]) == pytest.approx(2.0)  # the neighbour ahead is nearer
    assert sighted([[5.0, 0.0]], [1.0, 0.0], valid=[False], host_radius=1.5) == 0.0  # never NaN


@settings(max_examples=60, deadline=None)
@given(
    gap=st.floats(0.0, 5.0),
    braking=st.floats(0.1, 10.0),
    angle=st.floats(-1.0, 1.0),
    speed=st.floats(0.01, 5.0),
)
def test_cap_is_the_stopping_speed_of_the_gap(gap, braking, angle, speed):
    """Braking from the cap at ``braking`` stops exactly within the gap, for any heading
    within 60 degrees of the neighbour."""
    r = 0.2
    pos = [[(gap + 2 * r) * math.cos(angle), (gap + 2 * r) * math.sin(angle)]]
    v = cap(pos, [r], [speed, 0.0], braking=braking, host_radius=r)
    assert v**2 / (2 * braking) == pytest.approx(gap, rel=1e-9, abs=1e-12)


def test_vo_mpc_plans_respect_the_cap():
    """In a crowd (paper4 centre, noise 1) every plan obeys its cap, or the braking relaxation
    where the agent was faster than the cap."""
    env = vo_env.parallel_env("paper4", noise_scale=1.0)
    policy = make_policy("vo-mpc")
    seen = []
    original = policy._speed_caps

    def spy(x0, radius, nb):
        caps = original(x0, radius, nb)
        seen.append((x0.copy(), caps.copy()))
        return caps

    policy._speed_caps = spy
    obs, infos = env.reset(seed=0)
    policy.reset(env, 0)
    binding = 0
    for _ in range(120):
        actions = policy.act(obs, infos)
        x0, caps = seen[-1]
        for row, a in enumerate(obs):
            plan = policy.plans[env.agent_name_mapping[a]]
            if not np.isfinite(caps[row]):
                continue
            bound = np.maximum(caps[row], np.abs(x0[row, 2:]) - 0.9 * 0.25 * np.arange(1, 26)[:, None])
            assert np.all(np.abs(plan[1:, 2:]) <= bound + 1e-6)
            binding += int(np.abs(plan[1:, 2:]).max() > caps[row] - 1e-6)
        obs, _, _, _, infos = env.step(actions)
    assert binding > 0  # the cap was active somewhere, so the check above had teeth


def test_lookahead_ranks_a_fast_approaching_neighbour_before_a_near_receding_one():
    """Host at rest at the origin, one slot: A is 0.5 m away and leaving at 1 m/s, B 1.2 m away
    and coming straight at it at 2 m/s (contact in 0.5 s). By distance now A wins; within a 0.5 s
    look-ahead B comes to 0.2 m while A only goes away."""
    dt = 0.05
    Fk, Qk = cv_horizon(dt, cv_process_noise(dt, NoiseSpec.paper(1.0), 0.1), 2)
    means = np.array([[0.5, 0.0, 1.0, 0.0], [0.0, 1.2, 0.0, -2.0]])
    est = (np.zeros(2, int), np.array([1, 2]), means, np.broadcast_to(np.eye(4) * 1e-3, (2, 4, 4)))
    args = (np.array([0]), np.zeros((1, 2)), 2.0, 1, Fk, Qk, np.full(3, 0.1), np.ones(3, bool))
    assert gather_neighbors(est, *args).ids[0, 0] == 1
    assert gather_neighbors(est, *args, np.zeros((1, 2)), 0.5).ids[0, 0] == 2
    with pytest.raises(ValueError, match="host_vel"):
        gather_neighbors(est, *args, None, 0.5)


def test_passive_position_delta_inflates_only_toward_neighbours_that_do_not_avoid():
    """Mirror-image neighbours ahead, one active and one passive: the passive risk level changes
    only the passive neighbour's row, and a smaller one widens its cone, so the host's planned
    velocity misses that row by more."""
    from baselines.vo.constraints import VOConstraintBuilder

    nb = neighbours([[1.0, 0.3], [1.0, -0.3]], [0.1, 0.1])  # both ahead of the host
    nb.active[0, 1] = False
    host = np.zeros((1, 2, 4))
    host[0, :, 2] = [0.0, 0.5]  # the host at the origin, planned to move toward +x
    mean = np.repeat(nb.mean, 2, axis=2)
    nb = NeighborSet(ids=nb.ids, valid=nb.valid, mean=mean, pos_cov=nb.pos_cov * 0.01,
                     vel_cov=np.broadcast_to(np.eye(2) * 0.01, (1, 2, 1, 2, 2)), radii=nb.radii,
                     active=nb.active)  # fmt: skip
    rows = {}
    for ppd in (None, 0.01):
        builder = VOConstraintBuilder(NoiseSpec.paper(1.0), 0.05, passive_position_delta=ppd)
        builder.reset(1, 2)
        rows[ppd] = builder.rows(np.array([0]), host, np.array([0.1]), nb)
    for k in (0, 1):  # normals, right-hand sides of the active neighbour: unchanged
        assert np.array_equal(rows[None][k][0, 0], rows[0.01][k][0, 0])
    v = host[0, 1, 2:]
    deficit = {ppd: rows[ppd][1][0, 1, 0, 0] - rows[ppd][0][0, 1, 0, 0] @ v for ppd in rows}
    assert deficit[0.01] > deficit[None] + 0.02  # cone half-angle asin(r / d), r larger by ~0.1 m
    with pytest.raises(ValueError, match="passive_position_delta"):
        VOConstraintBuilder(NoiseSpec.paper(1.0), 0.05, passive_position_delta=1.0)


def test_braking_share_option():
    assert "braking_share" in make_policy("vo-mpc").settings()
    assert make_policy("vo-mpc", braking_share=0.0).settings()["braking_share"] == 0.0
    assert make_policy("vo-mpc-paper").braking_share == 0.0
    for bad in (-0.1, 1.5, float("nan"), True):
        with pytest.raises(ValueError, match="braking_share"):
            make_policy("vo-mpc", braking_share=bad)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 12),
    k_max=st.integers(1, 6),
    horizon=st.integers(1, 8),
    lookahead=st.sampled_from([0.0, 0.5, 2.0]),
)
def test_gather_neighbors_matches_a_plain_loop(seed, n, k_max, horizon, lookahead):
    """Per host: the k_max tracked targets within the sensing radius that come closest within
    ``lookahead`` s (0: the nearest now), closest first, each predicted with F^k m and
    F^k c F^k' + Q_k (the blocks the rows use); empty slots invalid."""
    rng = np.random.default_rng(seed)
    dt, radius = 0.05, 2.0
    Fk, Qk = cv_horizon(dt, cv_process_noise(dt, NoiseSpec.paper(1.0), 0.1), horizon)
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j and rng.random() < 0.7]
    obs = np.array([i for i, _ in pairs], dtype=int)
    tgt = np.array([j for _, j in pairs], dtype=int)
    means = np.hstack([rng.uniform(-2.5, 2.5, (len(pairs), 2)), rng.normal(size=(len(pairs), 2))])
    root = rng.normal(size=(len(pairs), 4, 4)) * 0.1
    covs = root @ root.transpose(0, 2, 1) + 1e-3 * np.eye(4)
    hosts = rng.permutation(n)[: max(1, n // 2)]
    host_pos = rng.uniform(-2.5, 2.5, (len(hosts), 2))
    host_vel = rng.normal(size=(len(hosts), 2))
    radii, active = rng.uniform(0.1, 0.3, n), rng.random(n) < 0.5
    nb = gather_neighbors((obs, tgt, means, covs), hosts, host_pos, radius, k_max, Fk, Qk, radii, active,
                          host_vel, lookahead)  # fmt: skip
    for a, host in enumerate(hosts.tolist()):
        near = []
        for t in np.flatnonzero(obs == host):
            if np.linalg.norm(means[t, :2] - host_pos[a]) > radius:
                continue
            p, w = means[t, :2] - host_pos[a], means[t, 2:] - host_vel[a]  # neighbour relative to host
            t_min = float(np.clip(-(p @ w) / (w @ w), 0, lookahead))  # when it comes closest
            times = [0.0] if lookahead == 0 else [0.0, lookahead, t_min]
            near.append((min(np.linalg.norm(p + s * w) for s in times), t))
        near = sorted(near)[:k_max]
        assert nb.valid[a].sum() == len(near) and not nb.valid[a, len(near) :].any()
        for slot, (_d, t) in enumerate(near):
            assert nb.ids[a, slot] == tgt[t]
            assert nb.radii[a, slot] == radii[tgt[t]] and nb.active[a, slot] == active[tgt[t]]
            for k in range(horizon + 1):
                np.testing.assert_allclose(nb.mean[a, slot, k], Fk[k] @ means[t], rtol=1e-12, atol=1e-12)
                full = Fk[k] @ covs[t] @ Fk[k].T + Qk[k]
                got = nb.pos_cov[a, slot] if k == 0 else nb.vel_cov[a, slot, k - 1]
                want = full[:2, :2] if k == 0 else full[2:, 2:]
                np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)


def test_passive_time_horizon_keeps_a_movers_cone_and_leaves_agents_rows_alone():
    """A disc 1.5 m dead ahead of a host planned at 1 m/s: contact in (1.5 - 0.2) / 1 = 1.3 s.
    Cones truncated at 0.5 s allow that velocity (the row holds); a 2 s passive horizon forbids
    it when the disc does not avoid, and changes nothing when it is an agent that does."""
    from baselines.vo.constraints import VOConstraintBuilder

    host = np.zeros((1, 2, 4))
    host[0, :, 2] = 1.0
    margin = {}
    for active in (True, False):
        nb = neighbours([[1.5, 0.0]], [0.1])
        nb = NeighborSet(ids=nb.ids, valid=nb.valid, mean=np.repeat(nb.mean, 2, axis=2),
                         pos_cov=nb.pos_cov * 0, vel_cov=np.zeros((1, 1, 1, 2, 2)), radii=nb.radii,
                         active=np.array([[active]]))  # fmt: skip
        for pth in (None, 2.0):
            builder = VOConstraintBuilder(NoiseSpec.noiseless(), 0.05, time_horizon=0.5,
                                          passive_time_horizon=pth)  # fmt: skip
            builder.reset(1, 1)
            normals, rhs = builder.rows(np.array([0]), host, np.array([0.1]), nb)
            margin[active, pth] = float(normals[0, 0, 0, 0] @ host[0, 1, 2:] - rhs[0, 0, 0, 0])  # >= 0 holds
    assert margin[True, None] >= 0 and margin[False, None] >= 0
    assert margin[True, 2.0] == margin[True, None]
    assert margin[False, 2.0] < 0  # the planner must turn or slow for the disc that will not
    with pytest.raises(ValueError, match="passive_time_horizon must be > 0"):
        VOConstraintBuilder(NoiseSpec.noiseless(), 0.05, passive_time_horizon=0.0)
