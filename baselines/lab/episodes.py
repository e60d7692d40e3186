"""One seeded episode of a policy on an env, with the policy's telemetry (used by every command).

Episode ``e`` of a run with base seed ``S`` is reset with seed ``S + e``: any episode can be
replayed alone, and serial and parallel runs give identical per-episode metrics.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from baselines.policy import SOFTENED_SLACK


def run_episode(
    env, policy, seed: int, log_markers: bool = False, on_step: Callable[[dict], None] | None = None
) -> dict[str, Any]:
    """One seeded episode. Returns the env's episode metrics plus policy telemetry.

    ``on_step``, if given, is called after each ``policy.act`` with the policy's telemetry of
    that step (``policy.last_info``: agent name -> dict; empty if it reports none).

    Telemetry: ``solve_ms_median`` / ``solve_ms_p90`` (policy wall time per agent per step,
    ms), ``interventions`` and ``intervention_rate`` (when the policy reports ``intervened``),
    ``fallbacks`` (steps x agents where the policy reported a fallback), ``max_slack``,
    ``softened`` (steps x agents whose constraints were softened: slack > 1e-6), and when the
    policy reports ``certified`` (the certified shield) ``backups`` (steps x agents executing a
    stored backup) and ``uncertified`` (steps x agents outside the certificate).
    """
    observations, infos = env.reset(seed=seed)
    policy.reset(env, seed=seed)
    per_agent_ms: list[float] = []
    interventions = fallbacks = softened = agent_steps = backups = uncertified = 0
    reports_intervention = reports_certificate = False
    max_slack = 0.0
    while env.agents:
        t0 = time.perf_counter()
        actions = policy.act(observations, infos)
        elapsed = time.perf_counter() - t0
        live = len(observations)
        per_agent_ms.append(1e3 * elapsed / max(live, 1))
        agent_steps += live
        tele = policy.last_info
        if on_step is not None:
            on_step(tele or {})
        if tele:
            flags = [t.get("intervened") for t in tele.values()]
            if any(f is not None for f in flags):
                reports_intervention = True
                interventions += sum(bool(f) for f in flags)
                if log_markers and env.episode_log is not None:
                    mark = np.zeros(env.scenario.n_agents, dtype=bool)
                    for a, t in tele.items():
                        mark[env.agent_name_mapping[a]] = bool(t.get("intervened"))
                    env.episode_log.mark("shield_intervened", mark)
            if any("certified" in t for t in tele.values()):
                reports_certificate = True
                backups += sum(bool(t.get("backup")) for t in tele.values())
                uncertified += sum(t.get("certified") is False for t in tele.values())
            fallbacks += sum(bool(t.get("fallback")) for t in tele.values())
            slacks = [float(t.get("slack", 0.0)) for t in tele.values()]
            max_slack = max([max_slack, *slacks])
            softened += sum(x > SOFTENED_SLACK for x in slacks)
        observations, _, _, _, infos = env.step(actions)
        # PettingZoo returns the agents that just finished too; act only for live ones
        live_agents = env.agents
        if len(observations) != len(live_agents):
            observations = {a: observations[a] for a in live_agents}
            infos = {a: infos[a] for a in live_agents}
    row = env.episode_summary()
    row["seed"] = int(seed)
    ms = np.asarray(per_agent_ms)
    row["solve_ms_median"] = float(np.median(ms)) if len(ms) else None
    row["solve_ms_p90"] = float(np.percentile(ms, 90)) if len(ms) else None
    row["agent_steps"] = agent_steps
    row["fallbacks"] = fallbacks
    row["max_slack"] = max_slack
    row["softened"] = softened
    if reports_intervention:
        row["interventions"] = interventions
        row["intervention_rate"] = interventions / max(agent_steps, 1)
    if reports_certificate:
        row["backups"] = backups
        row["uncertified"] = uncertified
    return row


def one_blas_thread():
    """Limit this process's BLAS (OpenBLAS/MKL) to one thread, from now on; as a context
    manager (``with one_blas_thread():``), only inside the block.

    W workers on W cores, each with a multi-threaded BLAS, oversubscribe the machine (NumPy's
    OpenBLAS uses every core for the planner's larger products by default). Worker processes
    call it once; the serial path of :func:`evaluate` and the timing of ``reproduce_paper.py``
    use the block form, so the caller's process gets its setting back.
    """
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")
