"""Why a contact happened: the shield's telemetry of the agents involved, just before it.

Replaying a failing episode with :class:`ContactCauses` watching gives, for every contact onset
(a pair of entities starting to touch), what the agents in it reported over the preceding
``window`` seconds, summed up in one cause (the first that applies):

==================  ===========================================================================
``uncertified``     some involved agent took a step outside the certificate (``certified``
                    False: no certified action and no stored backup that still held)
``softened``        some involved agent could not meet every row: a shield's status
                    ``softened`` or ``brake``, a ``fallback``, or a reported ``slack`` above
                    :data:`~baselines.policy.SOFTENED_SLACK` (a planner's softened plan)
``backup``          some involved agent was executing a stored backup
``rows met``        every step of every involved agent met its rows (and its certificate, if
                    the shield has one): the contact came from what the model leaves out (the
                    Gaussian tail allowed by ``delta``, a neighbour not behaving as modelled)
``no telemetry``    the policy reports no shield status (no shield)
==================  ===========================================================================

``risk`` of an onset is the sum of the ``risk`` the involved agents reported over the window
(the certified shield's union-bound contact probability; 0 without one).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

from baselines.policy import is_softened

CAUSES = ("uncertified", "softened", "backup", "rows met", "no telemetry")
#: Seconds before an onset whose telemetry decides its cause.
WINDOW = 1.0


class _Report(NamedTuple):
    """One agent's telemetry of one step, as the causes read it."""

    status: str | None  # None: the policy reports no status
    certified: bool | None  # None: no certificate
    risk: float
    softened: bool  # :func:`~baselines.policy.is_softened`


@dataclass(frozen=True)
class Onset:
    """One contact onset: env step, the agent, the other entity slot (agents first), its kind
    (:data:`vo_env.metrics.COLLISION_KINDS`), its cause (:data:`CAUSES`) and the risk reported."""

    step: int
    agent: int
    other: int
    kind: str
    cause: str
    risk: float


class ContactCauses:
    """Collects a policy's per-step telemetry (pass :meth:`record` as ``run_episode(on_step=...)``)
    and classifies the onsets of the env's episode (:meth:`classify`).

    Args:
        agent_index: agent name -> agent slot (``env.agent_name_mapping``).
        dt: the env's step (s); window: seconds of telemetry before an onset that count.
    """

    def __init__(self, agent_index: dict[str, int], dt: float, window: float = WINDOW) -> None:
        if not window > 0:
            raise ValueError(f"window must be a positive number of seconds, got {window!r}")
        self.agent_index = dict(agent_index)
        self.window_steps = max(1, round(window / dt))
        #: per step: agent slot -> its report
        self.history: list[dict[int, _Report]] = []

    def record(self, telemetry: dict[str, dict[str, Any]]) -> None:
        """One step's ``policy.last_info``."""
        step = {}
        for a, t in telemetry.items():
            step[self.agent_index[a]] = _Report(t.get("status"), t.get("certified"),
                                                float(t.get("risk", 0.0)), is_softened(t))  # fmt: skip
        self.history.append(step)

    def classify(self, onset_log: list[tuple[int, int, int, str]], n_agents: int) -> list[Onset]:
        """The cause of each onset of ``onset_log`` (:attr:`vo_env.metrics.EpisodeStats.onset_log`).

        The onset at env step ``t`` followed the actions of step ``t - 1`` (0-based in
        :attr:`history`); the window is the ``window_steps`` actions up to that one.
        """
        out = []
        for step, agent, other, kind in onset_log:
            involved = [agent] + ([other] if other < n_agents else [])
            reports = [rec[i] for rec in self.history[max(0, step - self.window_steps) : step]
                       for i in involved if i in rec]  # fmt: skip
            out.append(Onset(int(step), int(agent), int(other), kind, _cause(reports),
                             sum(r.risk for r in reports)))  # fmt: skip
        return out


def _cause(reports: list[_Report]) -> str:
    """The first cause of :data:`CAUSES` that the window's reports show."""
    if not reports or all(r.status is None for r in reports):
        return "no telemetry"
    if any(r.certified is False for r in reports):
        return "uncertified"
    if any(r.softened for r in reports):
        return "softened"
    if any(r.status == "backup" for r in reports):
        return "backup"
    return "rows met"


def cause_counts(onsets: list[Onset]) -> dict[str, dict[str, int]]:
    """kind -> cause -> number of onsets (every cause listed, zeros included)."""
    counts: dict[str, dict[str, int]] = {}
    for o in onsets:
        counts.setdefault(o.kind, dict.fromkeys(CAUSES, 0))[o.cause] += 1
    return counts
