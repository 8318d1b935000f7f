"""What the aquifer service knows between two messages: :class:`ServiceState`.

The service's logic is this state plus pure transitions on it
(:mod:`aquifer.service_inputs` for a message, :mod:`aquifer.period_end` for the
period's end, :mod:`aquifer.service_forecast` for the forecast,
:mod:`aquifer.service_queries` for a query). The state holds the stepping
model; the transitions step it and add wells to it, and update the state in
place. None of them touches a bus, a clock or a thread: the driver
(:class:`aquifer.service.AquiferService`) moves the messages and passes in the
times it observed.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from aquifer.forecast import Forecaster
from aquifer.interaction import SparseInteraction
from grid.protocol import messages as m
from grid.protocol.checks import MessageChecks
from grid.protocol.scenario import BuildingSite, Scenario

#: the aquifer's sender name on every message
SENDER = "aquifer"

#: the fields of :class:`ServiceState` a checkpoint holds (besides the model)
CHECKPOINTED = (
    "stepped",
    "forecasted",
    "wells_of",
    "active_from",
    "wells_added",
    "step_ms",
    "idle_wells",
    "max_simulated_disturbance_k",
    "max_linear_estimate_k",
    "disturbance_from_field",
    "clock_agents",
    "interaction",
    "g_abs",
)


@dataclass
class ServiceState:
    """The aquifer service's state: the model, the period's inputs so far, the wells, the counters."""

    sc: Scenario
    run_id: str
    keys: m.Keys
    #: the stepping model (aquifer.embedded.EmbeddedAquifer or aquifer.mf6_live.Mf6Aquifer)
    model: Any
    checks: MessageChecks
    site_of: dict[str, BuildingSite]
    #: building -> its well ids (pre-placed, then every granted permit)
    wells_of: collections.defaultdict[str, set[str]]
    #: well id -> the first period it may pump
    active_from: dict[str, int]
    #: period -> building -> its Applied
    applied: collections.defaultdict[int, dict[str, m.Applied]] = field(
        default_factory=lambda: collections.defaultdict(dict)
    )
    #: period -> when its first Applied arrived (the driver's clock) [s]
    first_applied_t: dict[int, float] = field(default_factory=dict)
    #: period -> its Decision and when it arrived (the driver's clock) [s]
    decisions: dict[int, tuple[m.Decision, float]] = field(default_factory=dict)
    clock_agents: list[str] = field(default_factory=list)
    #: the last period stepped (-1 before the first)
    stepped: int = -1
    #: the last period whose forecast was made (sent, or None when it could not be)
    forecasted: int = -1
    coord_alive: bool = False
    coord_seen: bool = False
    ended: bool = False
    #: an early RunEnd came while the coordinator was alive: final once it has gone
    end_pending: bool = False
    dropped_invalid: collections.Counter[str] = field(default_factory=collections.Counter)
    step_ms: list[float] = field(default_factory=list)
    forecast_ms: list[float] = field(default_factory=list)
    #: made on the first forecast
    forecaster: Forecaster | None = None
    #: period -> the buildings that did not apply (their wells idle)
    idle_wells: dict[int, list[str]] = field(default_factory=dict)
    wells_added: list[dict[str, Any]] = field(default_factory=list)
    #: the interaction reply of the wells added so far (recomputed when they change)
    interaction: m.InteractionReply | None = None
    #: |G| of ``interaction``, dense [K/GJ]
    g_abs: np.ndarray | None = None
    #: the sparse, incremental coefficients (aquifer.interaction_reach_factor > 0)
    sparse: SparseInteraction | None = None
    interaction_columns_computed: int = 0
    #: the time spent computing interaction coefficients (the driver's clock) [s]
    interaction_s: float = 0.0
    max_simulated_disturbance_k: float = 0.0
    max_linear_estimate_k: float = 0.0
    disturbance_from_field: bool = False
    permit_checks: int = 0
    permit_check_ms: list[float] = field(default_factory=list)


def new_state(scenario: Scenario, run_id: str, model: Any) -> ServiceState:
    """The state of a service that has stepped nothing yet, on ``model`` with its pre-placed wells."""
    wells_of: collections.defaultdict[str, set[str]] = collections.defaultdict(set)
    for w in model.wells:
        wells_of[w.building_id].add(w.well_id)
    return ServiceState(
        sc=scenario,
        run_id=run_id,
        keys=m.Keys(run_id),
        model=model,
        checks=MessageChecks(scenario, run_id),
        site_of={s.building_id: s for s in scenario.sites},
        wells_of=wells_of,
        active_from={w.well_id: 0 for w in model.wells},
    )


def env(state: ServiceState, period: int) -> dict[str, Any]:
    """The envelope of an aquifer message of ``period``."""
    return dict(sender=SENDER, run_id=state.run_id, period=period, sim_time_h=max(period, 0) * state.sc.period_h)
