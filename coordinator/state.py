"""What the coordinator knows between two inputs: the state its transitions read and update.

The coordinator's period (docs/protocol.md) is a :class:`CoordinatorState`
plus transition functions, one per input it reacts to:

* :mod:`coordinator.inbox` — a plan, an applied, an aquifer state or a forecast came in;
* :mod:`coordinator.membership` — a liveliness token (agent or service) came or went,
  vanished agents are confirmed lost, the router link came back;
* :mod:`coordinator.permit_requests` — a permit request, and the aquifer's answer to a
  permit check it needed;
* :mod:`coordinator.period_start` — the clock goes out, the built wells and the field's
  forecast make the period's coupling set, the algorithm starts the period;
* :mod:`coordinator.rounds` — a round closed (every agent answered or its deadline passed):
  another round goes out, or the period is decided;
* :mod:`coordinator.decision` — the decided plans are measured and the ``Decision`` goes out;
* :mod:`coordinator.period_end` — the applied moves are booked, the period's record is
  kept, the run ends.

Each transition takes this state and one input and returns a
:class:`grid.protocol.outbox.Step` with the messages to publish, in order. A
transition updates the state it is given in place and hands it back in the
step: the state holds objects that keep their own state (the coordination
algorithm, the :class:`~coordinator.permits.PermitAuthority`, the coupling
cache and the model correction), and copying them each step would cost more
than the period. No transition reads a clock, touches a bus, sleeps or waits:
times, deadlines and the router link's condition are the driver's
(:class:`coordinator.cycle.Coordinator`) and come in as inputs.

:func:`envelope` and :func:`notice` build what every message of the
coordinator carries and the ``Notice`` the transitions send.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coordinator.algorithm import CoordinationAlgorithm, Interaction, PeriodContext
from coordinator.constraints import HeldState
from coordinator.correction import InteractionCorrection
from coordinator.forecast import PredictionScores
from coordinator.period import Decided, PeriodRecord
from coordinator.period_coupling import CouplingCache
from coordinator.permits import PermitAuthority, PredictedCheck
from grid.protocol import messages as m
from grid.protocol.outbox import Outgoing
from grid.protocol.scenario import Scenario

__all__ = [
    "SENDER",
    "Inbox",
    "Members",
    "CouplingMemory",
    "Ledger",
    "RoundFigures",
    "CouplingFigures",
    "PeriodInProgress",
    "CoordinatorState",
    "new_state",
    "envelope",
    "notice",
]

SENDER = "coordinator"


@dataclass
class Inbox:
    """The valid messages received and not yet forgotten."""

    #: (period, round) -> agent -> (plan, the driver's receive time [s])
    plans: dict[tuple[int, int], dict[str, tuple[m.Plan, float]]] = field(
        default_factory=lambda: collections.defaultdict(dict)
    )
    #: each agent's latest coordinated plan (what a substitute is made from)
    last_plan: dict[str, m.Plan] = field(default_factory=dict)
    applied: dict[int, dict[str, m.Applied]] = field(default_factory=lambda: collections.defaultdict(dict))
    aquifer: dict[int, m.AquiferState] = field(default_factory=dict)
    #: the aquifer's forecast for planning period k (sent after the state of period k - 1)
    forecasts: dict[int, m.Forecast] = field(default_factory=dict)
    #: plans made under local control (never an answer), per agent
    local_plans: collections.Counter[str] = field(default_factory=collections.Counter)


@dataclass
class Members:
    """Who is there: agents and services by their liveliness tokens, and the agents lost."""

    alive: set[str] = field(default_factory=set)
    services: set[str] = field(default_factory=set)
    #: the agents lost: agent, period, wall time [ns]
    lost: list[dict[str, Any]] = field(default_factory=list)
    #: agents whose tokens vanished while our router link was down (not lost)
    link_gone: set[str] = field(default_factory=set)
    #: agent -> (period, wall time [ns], monotonic time [s], link losses) of a vanished token, not yet confirmed
    pending_lost: dict[str, tuple[int, int, float, int]] = field(default_factory=dict)
    #: link losses already waited for (a newer one explains vanished tokens)
    losses_handled: int = 0
    aquifer_seen: bool = False


@dataclass
class CouplingMemory:
    """What the coupling set of the next period is made from."""

    #: the coupling set of the period (G of the built wells, corrected or from the forecast)
    interaction: Interaction | None = None
    #: G of every well the aquifer knows (active or not yet built), and the active set of this period
    raw_interaction: Interaction | None = None
    active_well_ids: tuple[str, ...] = ()
    correction: InteractionCorrection = field(default_factory=InteractionCorrection)
    #: the field's forecast in the coupling set (coordinator.forecast)
    forecast_on: bool = False
    #: the forecast's sensitivities and the period and wells they were made for
    sensitivity: tuple[int, tuple[str, ...], np.ndarray] | None = None
    forecast_figures: dict[str, Any] = field(
        default_factory=lambda: dict(used=0, missing=0, refreshed=0, static_columns=0)
    )
    #: each agent's storage loss factor A, from its plans
    loss_a: dict[str, float] = field(default_factory=dict)
    #: per agent, what its wells hold now from the measured flows and temperatures [GJ]
    held_now: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: the last decision's accepted energies (the next period's baseline) [GJ]
    last_accepted_gj: dict[str, list[float]] = field(default_factory=dict)
    #: the plans the last Decision was made from (what the held shares read: never a plan of
    #: the current period that arrived early, nor a late one of an earlier period)
    decided_plans: dict[str, m.Plan] = field(default_factory=dict)
    #: per period, the prediction its Decision made (well -> steps 1..H) [K]
    predictions: dict[int, dict[str, list[float]]] = field(default_factory=dict)
    #: the accepted plans measured against the coupling constraints (both always on)
    report_cache: CouplingCache = field(default_factory=CouplingCache)


@dataclass
class Ledger:
    """What the completed periods add up to."""

    #: per known agent, the applied B*u of every completed period (0 when none) [GJ]
    applied_energy: dict[str, list[float]] = field(default_factory=dict)
    cumulative_net_energy_gj: float = 0.0
    total_stage_cost: float = 0.0
    periods_completed: int = 0
    period_records: list[PeriodRecord] = field(default_factory=list)
    #: the records as dicts, made once each (the stats file is written every period: converting
    #: every record again each time was half the coordinator's time in periods without rounds)
    period_dicts: list[dict[str, Any]] = field(default_factory=list)
    #: the predictions scored so far, and each AquiferState's disturbances by well
    scores: PredictionScores | None = None
    simulated: dict[int, dict[str, float]] = field(default_factory=dict)
    #: well-periods over the limit in the states read into ``simulated``
    well_weeks_over: int = 0


@dataclass
class RoundFigures:
    """One round as the coordinator saw it (times in ms)."""

    round: int
    wall_ms: float
    max_solve_ms: float
    answered: list[str]
    missing: list[str]

    @property
    def overhead_ms(self) -> float | None:
        """Round wall time minus the slowest agent's solve time (complete rounds only)."""
        if self.missing or not self.answered:
            return None
        return max(0.0, self.wall_ms - self.max_solve_ms)

    def as_dict(self) -> dict[str, Any]:
        return dict(
            round=self.round,
            wall_ms=round(self.wall_ms, 3),
            max_solve_ms=round(self.max_solve_ms, 3),
            overhead_ms=None if self.overhead_ms is None else round(self.overhead_ms, 3),
            answered=self.answered,
            missing=self.missing,
        )


@dataclass
class CouplingFigures:
    """The accepted plans against the coupling constraints (K, GJ)."""

    disturbance_k: float
    violation_k: float
    violation_gj: float
    windows_gj: list[float]
    binding: list[m.ConstraintReport]
    feasible: bool = True


@dataclass
class PeriodInProgress:
    """The period being coordinated, from its clock to its record."""

    period: int
    agents: list[str]
    #: the held state taken before the forecast wait (the forecast's offsets and the coupling rows)
    held: HeldState | None = None
    #: set when the rounds start (coordinator.period_start.start_rounds)
    ctx: PeriodContext | None = None
    #: the round being collected (0: the plans answering the clock)
    round: int = 0
    rounds: list[RoundFigures] = field(default_factory=list)
    missing_all: set[str] = field(default_factory=set)
    decided: Decided | None = None
    decision: m.Decision | None = None
    coupling: CouplingFigures | None = None
    applied: dict[str, m.Applied] = field(default_factory=dict)
    stage_cost: float = 0.0


@dataclass
class CoordinatorState:
    """Everything the coordinator's transitions read and update (see the module doc)."""

    scenario: Scenario
    run_id: str
    keys: m.Keys
    algorithm: CoordinationAlgorithm
    permits: PermitAuthority
    periods_total: int
    #: the scenario's buildings
    known: set[str]
    #: each building its own round and decision (coord/round/<id>, coord/decision/<id>; docs/security.md)
    per_building_keys: bool
    inbox: Inbox = field(default_factory=Inbox)
    members: Members = field(default_factory=Members)
    coupling: CouplingMemory = field(default_factory=CouplingMemory)
    ledger: Ledger = field(default_factory=Ledger)
    #: the period being coordinated (-1 before the first clock)
    current_period: int = -1
    period: PeriodInProgress | None = None
    #: the valid permit requests received since the last decision, decided together in the order
    #: (period, building, request number) at the period's decision (coordinator.permit_requests)
    permit_requests: list[m.PermitRequest] = field(default_factory=list)
    #: (building, request number) announced by a plan that did not come within the driver's wait:
    #: never waited for again (coordinator.permit_requests.unarrived_permit_requests)
    permit_requests_missed: set[tuple[str, int]] = field(default_factory=set)
    #: a permit request waiting for the aquifer's answer to its check (coordinator.permit_requests)
    permit_query: PredictedCheck | None = None


def new_state(
    scenario: Scenario, run_id: str, algorithm: CoordinationAlgorithm, periods: int | None = None
) -> CoordinatorState:
    """The state before the first input: nobody alive yet, no period begun."""
    known = set(scenario.building_ids)
    c = scenario.coordination
    return CoordinatorState(
        scenario=scenario,
        run_id=run_id,
        keys=m.Keys(run_id),
        algorithm=algorithm,
        permits=PermitAuthority(scenario),
        periods_total=periods or scenario.periods,
        known=known,
        per_building_keys=scenario.security.per_building_keys,
        coupling=CouplingMemory(
            correction=InteractionCorrection(limit_k=c.interaction_limit_k), forecast_on=c.forecast_periods > 0
        ),
        ledger=Ledger(applied_energy={a: [] for a in sorted(known)}),
    )


def envelope(state: CoordinatorState, period: int) -> dict[str, Any]:
    """The fields every message of the coordinator carries, for period ``period``."""
    return dict(sender=SENDER, run_id=state.run_id, period=period, sim_time_h=max(period, 0) * state.scenario.period_h)


def notice(state: CoordinatorState, period: int, text: str, level: m.NoticeLevel = "warning") -> Outgoing:
    """A ``Notice`` of the coordinator (the driver logs it as it publishes it)."""
    return Outgoing(state.keys.notice(SENDER), m.Notice(**envelope(state, period), level=level, text=text[:1024]))
