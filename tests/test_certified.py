"""The certified shield: backup geometry worked by hand, the certificate, and the shield's choices."""

from __future__ import annotations

import numpy as np
import pytest

import baselines.certified as certified_module
import vo_env
from baselines.certified import CertifiedShield
from baselines.lab.registry import make_policy, policy_names
from baselines.shield import ShieldedPolicy, VOShield
from baselines.vo.backup import (
    MIN_SIGMA,
    backup_input,
    backup_plans,
    certify,
    follow_backups,
    input_spread,
    neighbor_paths,
    relative_sigma,
    step_risk,
    stop_steps,
)
from baselines.vo.constraints import NeighborSet
from tests.test_shield import fake_env, scene_infos
from vo_env.noise import NoiseSpec

DT, A_MAX, R, MARGIN = 0.05, 5.0, 0.1, 0.05
STEPS = 40  # 2 s


def one_neighbor(state, radius=R, active=False) -> NeighborSet:
    """One host's neighbour set with a single, exactly known neighbour at ``state`` (4,)."""
    mean = np.asarray(state, dtype=float).reshape(1, 1, 1, 4).repeat(2, axis=2)
    return NeighborSet(ids=np.array([[1]]), valid=np.array([[True]]), mean=mean,
                       pos_cov=np.zeros((1, 1, 2, 2)), vel_cov=np.zeros((1, 1, 1, 2, 2)),
                       radii=np.array([[radius]]), active=np.array([[active]]))  # fmt: skip


def check(host, u, nb, n_directions=8):
    """The certificate of input ``u`` (2,) from ``host`` (4,) against ``nb``, noise-free."""
    x0 = np.asarray(host, dtype=float)[None]
    x1 = x0.copy()
    x1[:, :2] += DT * x0[:, 2:] + 0.5 * DT * DT * np.asarray(u)
    x1[:, 2:] += DT * np.asarray(u)
    paths = neighbor_paths(nb, STEPS, DT, A_MAX)
    sigma = relative_sigma(x0, nb, NoiseSpec.noiseless(), DT, STEPS, A_MAX)
    spread = input_spread(nb, STEPS, DT, A_MAX)
    return certify(x0, x1[:, None], np.array([R]), nb, paths, sigma, spread, 2.33, MARGIN, DT, A_MAX,
                   n_directions, flee_steps=8)  # fmt: skip


# ------------------------------------------------------------------------------ backup geometry
@pytest.mark.parametrize(("speed", "distance", "steps"), [(1.0, 0.1, 4), (2.0, 0.4, 8)])
def test_braking_backup_stops_where_worked_by_hand(speed, distance, steps):
    # full braking at 5 m/s^2 takes 0.25 m/s a step: v^2 / (2 a) = 0.1 m from 1 m/s, 0.4 m from 2 m/s
    path = backup_plans(np.array([0.0, 0.0, speed, 0.0]), 20, DT, A_MAX, n_directions=0)[0]
    assert path.shape == (21, 2)
    assert path[steps, 0] == pytest.approx(distance, abs=1e-12)
    assert np.allclose(path[steps:], path[steps])  # at rest from then on
    assert path[steps - 1, 0] < distance
    assert np.allclose(path[:, 1], 0.0)


def test_swerving_backups_brake_after_flee_steps_and_end_at_rest():
    paths = backup_plans(np.array([0.0, 0.0, 1.0, 0.0]), STEPS, DT, A_MAX, n_directions=8, flee_steps=8)
    assert paths.shape == (9, STEPS + 1, 2)
    assert np.allclose(paths[:, -1], paths[:, -2])  # every backup is at rest at the end
    up = paths[3]  # backup 0 brakes; backup 1 + c swerves along direction c of 8 (c = 2: +y)
    # 8 steps at 5 m/s^2 along +y: 0.5 a t^2 = 0.4 m at 0.4 s, then braking from 2 m/s adds 0.4 m
    assert up[8, 1] == pytest.approx(0.4, abs=1e-12)
    assert up[-1, 1] == pytest.approx(0.8, abs=1e-12)


def test_backup_input_is_the_plans_law_in_feedback():
    v = np.array([1.0, -0.2])
    assert np.allclose(backup_input(v, 0, 0, DT, A_MAX), [-A_MAX, 0.2 / DT])  # brake: stops y at once
    assert np.allclose(backup_input(v, 3, 3, DT, A_MAX, flee_steps=8), [0.0, A_MAX])  # swerving +y
    assert np.allclose(backup_input(v, 2, 3, DT, A_MAX, flee_steps=8), [A_MAX, A_MAX])  # 45 deg: the corner
    assert np.allclose(backup_input(v, 3, 8, DT, A_MAX, flee_steps=8), backup_input(v, 0, 0, DT, A_MAX))
    with pytest.raises(ValueError, match=r"backup must be in 0\.\.8"):
        backup_input(v, 9, 0, DT, A_MAX)


def test_stop_steps_counts_one_more_step_of_any_input():
    assert stop_steps(np.array([[1.0, 0.0]]), DT, A_MAX).tolist() == [6]  # (1 + 0.25) / 0.25 + 1
    assert stop_steps(np.array([[0.0, 0.0]]), DT, A_MAX).tolist() == [2]


def test_neighbor_models_constant_velocity_or_one_step_then_brake():
    passive = neighbor_paths(one_neighbor([1.0, 0.0, -1.0, 0.0]), 10, DT, A_MAX)[0, 0]
    assert np.allclose(passive[:, 0], 1.0 - DT * np.arange(1, 12))
    active = neighbor_paths(one_neighbor([1.0, 0.0, -1.0, 0.0], active=True), 10, DT, A_MAX)[0, 0]
    assert active[0, 0] == pytest.approx(0.95)  # one step at constant velocity
    assert active[-1, 0] == pytest.approx(0.95 - 0.1)  # then braking from 1 m/s: 0.1 m
    assert np.allclose(input_spread(one_neighbor([1, 0, -1, 0]), 10, DT, A_MAX), 0.0)
    spread = input_spread(one_neighbor([1, 0, -1, 0], active=True), 10, DT, A_MAX)[0, 0]
    assert spread[0] == pytest.approx(np.sqrt(2) * (0.5 * DT * DT * A_MAX + DT * A_MAX * DT))
    assert np.all(np.diff(spread) >= 0) and spread[-1] == spread[-2]  # grows until both stop


def test_relative_sigma_grows_with_time_and_noise():
    nb = one_neighbor([1.0, 0.0, 0.0, 0.0])
    nb.pos_cov[:] = 1e-4 * np.eye(2)
    nb.vel_cov[:] = 1e-3 * np.eye(2)
    x0 = np.zeros((1, 4))
    quiet = relative_sigma(x0, nb, NoiseSpec.noiseless(), DT, STEPS, A_MAX)[0, 0]
    noisy = relative_sigma(x0, nb, NoiseSpec.paper(scale=4.0), DT, STEPS, A_MAX)[0, 0]
    assert quiet[0] == pytest.approx(0.01 + DT * np.sqrt(1e-3))  # s_p + t s_v, no process noise
    assert np.all(np.diff(quiet) >= 0) and np.all(np.diff(noisy) >= 0)
    assert np.all(noisy > quiet)
    exact = one_neighbor([1.0, 0.0, 0.0, 0.0])
    assert np.all(relative_sigma(x0, exact, NoiseSpec.noiseless(), DT, STEPS, A_MAX) == MIN_SIGMA)


# ------------------------------------------------------------------------------ the certificate
def test_braking_short_of_a_static_disc_is_certified_and_into_it_is_not():
    host = [0.0, 0.0, 1.0, 0.0]  # stops at x = 0.15 m after one coasting step
    far = check(host, [0.0, 0.0], one_neighbor([0.45, 0.0, 0.0, 0.0]), n_directions=0)
    assert far.certified.tolist() == [[True]] and far.backup.tolist() == [[0]]
    assert far.clearance[0, 0] == pytest.approx(0.45 - 0.15 - 2 * R - MARGIN, abs=1e-6)
    near = check(host, [0.0, 0.0], one_neighbor([0.35, 0.0, 0.0, 0.0]), n_directions=0)
    assert near.certified.tolist() == [[False]] and near.backup.tolist() == [[-1]]
    assert near.clearance[0, 0] == pytest.approx(0.35 - 0.15 - 2 * R - MARGIN, abs=1e-6)


def test_a_swerve_certifies_where_braking_cannot():
    host = [0.0, 0.0, 2.0, 0.0]  # braking stops at x = 0.5 m, 0.2 m short of the disc's centre
    obstacle = one_neighbor([0.7, 0.0, 0.0, 0.0])
    assert not check(host, [0.0, 0.0], obstacle, n_directions=0).certified[0, 0]
    swerve = check(host, [0.0, 0.0], obstacle, n_directions=8)
    assert swerve.certified[0, 0] and swerve.backup[0, 0] in (4, 6)  # 135 or 225 deg: brake in x, swerve in y


def test_following_a_backup_is_the_plan_and_the_feedback_law():
    x = np.array([[0.0, 0.0, 1.5, -0.5]])
    plans = backup_plans(x, STEPS, DT, A_MAX, n_directions=8, flee_steps=8)[0]  # (B, S+1, 2) from x
    for b in range(9):
        followed = follow_backups(x, np.array([b]), np.array([0]), STEPS - 1, DT, A_MAX, flee_steps=8)[0]
        assert np.allclose(followed, plans[b, 1:], atol=1e-12)
    # from step 3 of swerve 3 on: the same as stepping backup_input on the exact velocity
    state = x[0].copy()
    followed = follow_backups(x, np.array([3]), np.array([3]), 10, DT, A_MAX, flee_steps=8)[0]
    for t in range(11):
        u = backup_input(state[2:], 3, 3 + t, DT, A_MAX, flee_steps=8)
        state[:2] += DT * state[2:] + 0.5 * DT * DT * u
        state[2:] += DT * u
        assert np.allclose(followed[t], state[:2], atol=1e-12)


def test_a_pair_already_too_close_passes_while_it_gets_no_closer():
    host = [0.0, 0.0, 0.0, 0.0]
    nb = one_neighbor([0.24, 0.0, 0.0, 0.0])  # inside r_i + r_j + margin = 0.25, not touching
    assert check(host, [-A_MAX, 0.0], nb, n_directions=0).certified[0, 0]  # moving away
    assert not check(host, [A_MAX, 0.0], nb, n_directions=0).certified[0, 0]  # closing in


def test_toward_an_avoiding_agent_the_host_only_must_not_be_the_one_closing_in():
    host = [0.0, 0.0, 0.0, 0.0]
    state = [0.24, 0.0, -0.5, 0.0]  # too close already, and coming nearer
    agent, mover = one_neighbor(state, active=True), one_neighbor(state, active=False)
    assert check(host, [0.0, 0.0], agent, n_directions=0).certified[0, 0]  # it closes in, not the host
    assert not check(host, [0.0, 0.0], mover, n_directions=0).certified[0, 0]  # a mover keeps coming
    assert not check(host, [A_MAX, 0.0], agent, n_directions=0).certified[0, 0]  # the host closes in


def test_step_risk_is_the_gaussian_tail_of_the_gap():
    nb = one_neighbor([0.5, 0.0, 0.0, 0.0])
    paths = neighbor_paths(nb, 1, DT, A_MAX)
    sigma = np.full((1, 1, 2), 0.1)
    x1 = np.array([[0.0, 0.0, 0.0, 0.0]])
    # gap 0.3 m = 3 sigma: Phi(-3) = 1.35e-3
    assert step_risk(x1, np.array([R]), nb, paths, sigma)[0] == pytest.approx(1.3499e-3, rel=1e-3)


# ------------------------------------------------------------------------------ the shield
def run(policy_name, scenario="paper4", seed=0, steps=120, **options):
    env = vo_env.parallel_env(scenario, noise_scale=1.0)
    policy = make_policy(policy_name, **options)
    observations, infos = env.reset(seed=seed)
    policy.reset(env, seed=seed)
    log = []
    for _ in range(steps):
        if not env.agents:
            break
        stored = dict(policy.shield._backups)
        actions = policy.act(observations, infos)
        log.append(
            (dict(policy.shield.last_info), stored, {a: infos[a]["state"].copy() for a in infos}, actions)
        )
        observations, _, _, _, infos = env.step(actions)
        observations = {a: observations[a] for a in env.agents}
        infos = {a: infos[a] for a in env.agents}
    return env, policy, log


@pytest.fixture(scope="module")
def paper4_run():
    return run("goal+certified", steps=140, certify_agents=True)  # every mechanism: agents certified too


def test_every_applied_action_is_certified_or_says_it_is_not(paper4_run):
    env, _policy, log = paper4_run
    statuses = set()
    for info, _stored, _states, _actions in log:
        for a, i in info.items():
            statuses.add(i["status"])
            assert i["certified"] == (i["status"] != "uncertified"), (a, i)
            assert i["backup"] == (i["status"] == "backup"), (a, i)
            assert i["fallback"] == (i["status"] in ("softened", "backup", "uncertified")), (a, i)
    assert statuses <= {"pass", "projected", "softened", "certified", "backup", "uncertified"}
    assert {"pass", "projected", "certified"} <= statuses  # the scene makes the shield work
    assert env.episode_summary()["collisions"] == 0


@pytest.mark.parametrize("continuation_clear", [True, False])
def test_a_stored_backup_runs_only_while_it_is_certified(monkeypatch, continuation_clear):
    """Nothing fresh certifies (forced): the stored backup is executed in feedback if its rest is
    still clear, else the shield says it is outside its guarantee (``uncertified``)."""
    real = certified_module.check_paths

    def forced(host, *args):  # fresh candidates (B backups each) fail; a continuation (B = 1) as given
        result = real(host, *args)
        ok = np.full_like(result.certified, continuation_clear and host.shape[2] == 1)
        return result._replace(certified=ok)

    monkeypatch.setattr(certified_module, "check_paths", forced)
    shield = CertifiedShield(certify_agents=True)
    shield.reset(fake_env(2, NoiseSpec.noiseless()))
    infos = scene_infos([[0.0, 0.0, 1.0, 0.5], [1.0, 0.0, -1.0, 0.0]])
    shield._backups[0] = (3, 2)  # swerving +y, at its step 2
    actions = shield.filter({"agent_0": np.zeros(2), "agent_1": np.zeros(2)}, infos)
    info = shield.last_info["agent_0"]
    if continuation_clear:
        assert info["status"] == "backup" and info["backup"] and info["certified"] and info["fallback"]
        expected = backup_input(
            np.array([1.0, 0.5]), 3, 2, DT, A_MAX, shield.n_directions, shield._flee_steps
        )
        assert np.allclose(actions["agent_0"], expected) and expected[1] == A_MAX
        assert shield._backups[0] == (3, 3)
    else:
        assert info["status"] == "uncertified" and not info["backup"] and not info["certified"]
        assert info["fallback"] and 0 not in shield._backups


def test_without_certify_agents_only_neighbours_that_do_not_avoid_are_certified_against():
    """Two agents of the call closing head-on too fast for any backup: with ``certify_agents``
    no backup certifies (``uncertified``); without it, agents of the call are
    left to the filter's reciprocal rows, so the actions are the one-step filter's, certified."""
    infos = scene_infos([[0.0, 0.0, 2.0, 0.0], [0.5, 0.0, -2.0, 0.0]])
    proposals = {"agent_0": np.array([5.0, 0.0]), "agent_1": np.array([-5.0, 0.0])}
    results = {}
    for name, shield in (("filter", VOShield()), ("all", CertifiedShield(certify_agents=True)),
                         ("passive", CertifiedShield(certify_agents=False))):  # fmt: skip
        shield.reset(fake_env(2, NoiseSpec.noiseless()))
        results[name] = (shield.filter(dict(proposals), infos), shield.last_info)
    for a in proposals:
        assert np.array_equal(results["passive"][0][a], results["filter"][0][a])
        assert results["passive"][1][a]["certified"]
    assert not any(results["all"][1][a]["certified"] for a in proposals)


def beside_a_disc(certify_agents, host, disc_x, monkeypatch=None, row=None):
    """A certified shield reset for one agent at ``host`` (4,) and the env-like infos of a
    static disc (r = 0.1 m) at ``(disc_x, 0)``; with ``row`` = (g (2,), h), that one VO row
    replaces the filter's rows when the shield certifies (the choices are then known by hand)."""
    if row is not None:
        real_certify = CertifiedShield._certify

        def with_row(self, *args):
            self.last_rows = {"g": np.array([[row[0]]], dtype=float), "h": np.array([[row[1]]], dtype=float)}
            return real_certify(self, *args)

        monkeypatch.setattr(CertifiedShield, "_certify", with_row)
    shield = CertifiedShield(certify_agents=certify_agents)
    env = fake_env(1, NoiseSpec.noiseless())
    env.scenario.n_obstacles = 1
    shield.reset(env)
    infos = scene_infos([host])
    infos["agent_0"]["neighbors"] = {"ids": np.array([1]), "states": np.array([[disc_x, 0.0, 0.0, 0.0]]),
                                     "radii": np.array([0.1]), "is_agent": np.array([False]),
                                     "active": np.array([False])}  # fmt: skip
    return shield, infos


def test_without_certify_agents_a_static_disc_is_still_certified_against():
    """A host at 2 m/s 0.3 m short of a static disc: nothing stops it in time, with or without
    ``certify_agents`` (the disc is not an agent of the call)."""
    for certify_agents in (True, False):
        shield, infos = beside_a_disc(certify_agents, [0.0, 0.0, 2.0, 0.0], 0.5)
        shield.filter({"agent_0": np.array([5.0, 0.0])}, infos)
        assert not shield.last_info["agent_0"]["certified"], certify_agents


@pytest.mark.parametrize("certify_agents", [True, False])
def test_without_certify_agents_a_softened_choice_violates_the_rows_least(monkeypatch, certify_agents):
    """The filter's action is not certified, every searched candidate is, and none meets the row
    (forced: ``u_x >= 100``): toward agents left to the rows, the choice is the least violation
    (``u_x = a_max``); certifying toward everyone, the candidate nearest the proposal."""
    real_check = certified_module.check_paths

    def forced(plans, *args):  # the filter's action (C = 1) fails, the searched candidates pass
        result = real_check(plans, *args)
        return result._replace(certified=np.full_like(result.certified, plans.shape[1] > 1))

    monkeypatch.setattr(certified_module, "check_paths", forced)
    shield, infos = beside_a_disc(certify_agents, [0.0] * 4, 1.5, monkeypatch, row=([1.0, 0.0], 100.0))
    u = shield.filter({"agent_0": np.array([-A_MAX, 0.0])}, infos)["agent_0"]
    assert shield.last_info["agent_0"]["status"] == "softened" and shield.last_info["agent_0"]["certified"]
    assert u[0] == pytest.approx(-A_MAX if certify_agents else A_MAX)


@pytest.mark.parametrize("certify_agents", [True, False])
def test_without_certify_agents_an_uncertified_step_keeps_the_rows_if_it_can(monkeypatch, certify_agents):
    """Nothing certifies and no backup is stored; the least-risk candidate (forced: braking)
    breaks the row ``u_x >= 1``: toward agents left to the rows, the least risk among the
    candidates that keep it (the first blend, ``u_x = 1.5``); certifying toward everyone, braking."""
    real_check = certified_module.check_paths

    def forced(plans, *args):  # nothing certified; risk 10 for the filter's action, c for candidate c
        result = real_check(plans, *args)
        risk = np.full((1, 1), 10.0) if plans.shape[1] == 1 else np.arange(plans.shape[1], dtype=float)[None]
        return result._replace(certified=np.zeros_like(result.certified), risk=risk)

    monkeypatch.setattr(certified_module, "check_paths", forced)
    shield, infos = beside_a_disc(certify_agents, [0.0] * 4, -1.5, monkeypatch, row=([1.0, 0.0], 1.0))
    u = shield.filter({"agent_0": np.array([2.0, 0.0])}, infos)["agent_0"]
    assert shield.last_info["agent_0"]["status"] == "uncertified"
    assert np.allclose(u, [0.0, 0.0] if certify_agents else [1.5, 0.0])


def test_risk_telemetry_accumulates(paper4_run):
    _env, _policy, log = paper4_run
    spent: dict[str, float] = {}
    for info, *_ in log:
        for a, i in info.items():
            assert 0.0 <= i["risk"] and np.isfinite(i["risk"])
            assert i["risk_spent"] == pytest.approx(spent.get(a, 0.0) + i["risk"])
            spent[a] = i["risk_spent"]
    assert max(spent.values()) > 0.0


def test_certified_shield_is_deterministic():
    _e1, _p1, first = run("random+certified", scenario="movers", seed=4, steps=40)
    _e2, _p2, second = run("random+certified", scenario="movers", seed=4, steps=40)
    for (i1, _, _, a1), (i2, _, _, a2) in zip(first, second, strict=True):
        assert {a: i["status"] for a, i in i1.items()} == {a: i["status"] for a, i in i2.items()}
        for a in a1:
            assert np.array_equal(a1[a], a2[a])


def test_registry_names_settings_and_errors():
    assert "goal+certified" in policy_names() and "ppo+certified:PATH" in policy_names()
    policy = make_policy("charge+certified", grid=5)
    assert isinstance(policy, ShieldedPolicy) and isinstance(policy.shield, CertifiedShield)
    assert policy.name == "charge+certified"
    assert policy.settings()["shield"]["certify"] == {"backup_time": 2.0, "flee_time": 0.4, "n_directions": 8,
                                                      "grid": 5, "certify_agents": False}  # fmt: skip
    with pytest.raises(ValueError, match="horizon must be 1"):
        CertifiedShield(horizon=10)
    with pytest.raises(ValueError, match="grid"):
        CertifiedShield(grid=1)
    with pytest.raises(ValueError, match="flee_time"):
        CertifiedShield(flee_time=3.0)
    with pytest.raises(ValueError, match="n_directions"):
        CertifiedShield(n_directions=2.5)
    with pytest.raises(ValueError, match="certify_agents"):
        CertifiedShield(certify_agents="no")


def test_episode_rows_count_backups_and_uncertified_steps():
    """run_episode counts, from the certified shield's telemetry, the agent-steps executing a
    backup and those outside the certificate; a shield without a certificate reports neither."""
    from baselines.lab.episodes import run_episode

    seen = {"backup": 0, "uncertified": 0}

    def count(tele):
        seen["backup"] += sum(bool(t["backup"]) for t in tele.values())
        seen["uncertified"] += sum(not t["certified"] for t in tele.values())

    env = vo_env.parallel_env("movers", noise_scale=1.0)
    row = run_episode(env, make_policy("goal+certified"), seed=2, on_step=count)
    assert (row["backups"], row["uncertified"]) == (seen["backup"], seen["uncertified"])
    assert seen["uncertified"] > 0  # this seed has one such step
    plain = run_episode(vo_env.parallel_env("movers", noise_scale=1.0), make_policy("goal+shield"), seed=2)
    assert "backups" not in plain and "uncertified" not in plain and "interventions" in plain
