"""The cause of a contact onset from the telemetry before it (baselines.lab.contact_causes)."""

from __future__ import annotations

import pytest

import vo_env
from baselines.lab.contact_causes import CAUSES, ContactCauses, cause_counts
from baselines.lab.episodes import run_episode
from baselines.lab.registry import make_policy

NAMES = {"agent_0": 0, "agent_1": 1, "agent_2": 2}


def history(*steps):
    """ContactCauses (dt 0.1 s, window 0.3 s: 3 steps) fed the given per-step telemetry."""
    causes = ContactCauses(NAMES, dt=0.1, window=0.3)
    for step in steps:
        causes.record(step)
    return causes


def tele(status, certified=None, risk=0.0):
    out = {"status": status, "risk": risk}
    if certified is not None:
        out["certified"] = certified
    return out


def test_each_cause_from_the_window_before_the_onset():
    ok, soft = tele("pass", True, 0.01), tele("softened", True)
    causes = history(
        {"agent_0": tele("uncertified", False), "agent_1": ok},  # step 0: out of every window below
        {"agent_0": ok, "agent_1": ok},
        {"agent_0": ok, "agent_1": soft},
        {"agent_0": tele("backup", True), "agent_1": ok},
        {"agent_0": ok, "agent_1": ok},
        {"agent_0": ok, "agent_1": ok},
        {"agent_0": ok, "agent_1": ok},
    )
    log = [(7, 0, 1, "agent-agent"),  # actions 4-6: all met
           (6, 0, 3, "agent-mover"),  # actions 3-5 of agent 0 only: a backup
           (4, 0, 1, "agent-agent"),  # actions 1-3: agent 1 softened (before agent 0's backup)
           (4, 0, 3, "agent-static"),  # actions 1-3 of agent 0: the backup
           (1, 0, 1, "agent-agent")]  # action 0: agent 0 uncertified  # fmt: skip
    onsets = causes.classify(log, n_agents=3)
    assert [o.cause for o in onsets] == ["rows met", "backup", "softened", "backup", "uncertified"]
    assert onsets[0].risk == pytest.approx(6 * 0.01)  # two agents x three steps
    expected = {**dict.fromkeys(CAUSES, 0), "rows met": 1, "softened": 1, "uncertified": 1}
    assert cause_counts(onsets)["agent-agent"] == expected


def test_a_planners_softened_plan_counts_as_softened():
    """The VO-MPC reports its solver's status ("optimal" for a softened QP too): its slack and
    fallback flags decide."""
    met = {"status": "optimal", "slack": 0.0, "fallback": False}
    soft = {"status": "optimal", "slack": 0.4, "fallback": False}
    failed = {"status": "optimal", "slack": 0.0, "fallback": True}
    for other, cause in ((met, "rows met"), (soft, "softened"), (failed, "softened")):
        causes = history({"agent_0": met, "agent_1": other})
        assert causes.classify([(1, 0, 1, "agent-agent")], n_agents=3)[0].cause == cause
        # a mover (slot 3) is not an agent of the call: only agent 0's reports count
        assert causes.classify([(1, 0, 3, "agent-mover")], n_agents=3)[0].cause == "rows met"


def test_no_telemetry_without_a_shield():
    causes = history({"agent_0": {}, "agent_1": {}})
    assert causes.classify([(1, 0, 1, "agent-agent")], n_agents=3)[0].cause == "no telemetry"
    with pytest.raises(ValueError, match="window"):
        ContactCauses(NAMES, dt=0.1, window=0.0)


def test_a_replayed_collision_gets_its_onsets_classified():
    """The charge attack without a shield drives agents into each other: every onset is found
    (the env's count) and, with no shield telemetry, has no cause to report."""
    env = vo_env.parallel_env("circle", n_agents=4, noise_scale=1.0)
    causes = ContactCauses(env.agent_name_mapping, env.dt)
    row = run_episode(env, make_policy("charge"), seed=0, on_step=causes.record)
    found = causes.classify(env.stats.onset_log, env.scenario.n_agents)
    assert row["collisions"] > 0 and len(found) == row["collisions"]
    assert {o.cause for o in found} == {"no telemetry"}
    by_kind = {kind: sum(counts.values()) for kind, counts in cause_counts(found).items()}
    assert by_kind == {kind: n for kind, n in row["collisions_by_kind"].items() if n}
