"""The messages of a period: the clock, the rounds, the decision, the run's end (coordinator);
their per-building and public forms; the plans, applied moves and notices (agents).

Imported through :mod:`grid.protocol.messages` (docs/protocol.md).
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
)

from grid.protocol.envelope import Binary, Id, Message, NonNeg
from grid.protocol.local_problem import LocalProblem

# --------------------------------------------------------------------------- coordinator


class Clock(Message):
    """coordinator -> all: period k starts; who takes part."""

    TYPE: ClassVar[str] = "Clock"
    msg_type: Literal["Clock"] = "Clock"
    period_h: Annotated[float, Field(gt=0)]
    horizon: Annotated[int, Field(ge=1)]
    agents: list[Id]
    periods_total: Annotated[int, Field(ge=1)]
    want_problem: bool = Field(
        default=False, description="agents attach their local problem to the plan (centralized mode)"
    )


class Round(Message):
    """coordinator -> agents: a coordination round's targets and prices.

    ``targets_gj[agent]`` and ``duals_gj[agent]`` are per-step vectors over the
    horizon of the agent's net stored energy ``energy_in_gj`` (ADMM sharing
    form: the agent adds ``rho/2 * ||e - target + dual||^2``). With
    ``fix_binaries`` the agent keeps its last modes and solves the convex rest;
    with ``want_problem`` it attaches its local problem (standard form, with
    the binaries of its last MIQP answer) to the plan.
    """

    TYPE: ClassVar[str] = "Round"
    msg_type: Literal["Round"] = "Round"
    round: Annotated[int, Field(ge=0)]
    rho: NonNeg
    targets_gj: dict[Id, list[float]] = Field(default_factory=dict)
    duals_gj: dict[Id, list[float]] = Field(default_factory=dict)
    fix_binaries: bool = False
    primal_residual: NonNeg = 0.0
    dual_residual: NonNeg = 0.0
    deadline_ms: Annotated[float, Field(gt=0)] = 5000.0
    want_problem: bool = False


class ConstraintReport(BaseModel):
    """One coupling constraint's value against its limit (for the tightest few)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    name: str = Field(max_length=128)
    value: float
    limit: float
    unit: str = Field(max_length=16)


class Decision(Message):
    """coordinator -> all: the accepted plans of period k."""

    TYPE: ClassVar[str] = "Decision"
    msg_type: Literal["Decision"] = "Decision"
    rounds_used: Annotated[int, Field(ge=0)]
    accepted_u_m3_per_h: dict[Id, float] = Field(description="first move each agent shall apply")
    accepted_energy_gj: dict[Id, list[float]] = Field(default_factory=dict)
    missing_agents: list[Id] = Field(default_factory=list, description="no plan by the deadline")
    primal_residual: NonNeg = 0.0
    dual_residual: NonNeg = 0.0
    coupling_feasible: bool = True
    fallback: bool = False
    note: str = Field(default="", max_length=512)
    max_planned_disturbance_k: NonNeg = 0.0
    cumulative_net_energy_gj: float = 0.0
    binding: list[ConstraintReport] = Field(default_factory=list)
    algorithm: str = Field(default="", max_length=32)
    #: the accepted plans against the coupling constraints (exact model, docs/coordination.md)
    interaction_violation_k: NonNeg = 0.0
    balance_violation_gj: NonNeg = 0.0
    #: planned net energy of each balancing window that ends inside the horizon [GJ]
    planned_window_net_gj: list[float] = Field(default_factory=list)
    least_violating: bool = False
    #: sum of the accepted plans' local costs over the horizon (cost units), when known
    planned_cost: float | None = None
    #: the centralized optimum of the same period, when computed (coordination.compare_centralized)
    reference_cost: float | None = None
    #: per well, the disturbance this decision predicts for steps h = 1..H: value h predicts the
    #: well's ``disturbance_k`` in the AquiferState of period ``period + h - 1`` [K] (made before
    #: that state exists; docs/coordination.md, "Predictions from the field")
    predicted_disturbance_k: dict[Id, list[float]] = Field(default_factory=dict)
    #: per agent, the accepted pump flows over the horizon [m³/h] (the aquifer's next forecast
    #: carries the field forward with them)
    planned_flow_m3_per_h: dict[Id, list[float]] = Field(default_factory=dict)


class RunEnd(Message):
    """coordinator -> all: the run is over (processes may exit)."""

    TYPE: ClassVar[str] = "RunEnd"
    msg_type: Literal["RunEnd"] = "RunEnd"
    periods_completed: Annotated[int, Field(ge=0)]
    reason: str = Field(default="done", max_length=256)


# --------------------------------------------------------------------------- per-building and public forms
#
# Schema version 3: what is one building's travels on a key of its own
# (``coord/round/<id>``, ``coord/decision/<id>``, ``aquifer/wells/<id>``), which
# the access-control policy lets only that building (and the roles that need
# everything) receive; the public keys (``coord/summary``, ``aquifer/summary``)
# carry no figure of any one building (docs/security.md, "Who learns what").


class BuildingRound(Message):
    """coordinator -> one building: its target and dual of a coordination round (``coord/round/<id>``).

    ``target_gj`` / ``dual_gj`` are None when the round asks nothing of the
    building's energy (it repeats its plan, or re-solves with fixed binaries).
    """

    TYPE: ClassVar[str] = "BuildingRound"
    msg_type: Literal["BuildingRound"] = "BuildingRound"
    agent_id: Id
    round: Annotated[int, Field(ge=0)]
    rho: NonNeg
    target_gj: list[float] | None = None
    dual_gj: list[float] | None = None
    fix_binaries: bool = False
    primal_residual: NonNeg = 0.0
    dual_residual: NonNeg = 0.0
    deadline_ms: Annotated[float, Field(gt=0)] = 5000.0
    want_problem: bool = False


class BuildingDecision(Message):
    """coordinator -> one building: its accepted move of period k (``coord/decision/<id>``)."""

    TYPE: ClassVar[str] = "BuildingDecision"
    msg_type: Literal["BuildingDecision"] = "BuildingDecision"
    agent_id: Id
    rounds_used: Annotated[int, Field(ge=0)]
    accepted_u_m3_per_h: float = Field(description="the first move the building shall apply")
    accepted_energy_gj: list[float] = Field(default_factory=list, description="its accepted B*u over the horizon")
    #: its accepted pump flows over the horizon [m³/h]
    planned_flow_m3_per_h: list[float] = Field(default_factory=list)
    #: its own wells' predicted disturbance, steps h = 1..H [K] (as ``Decision.predicted_disturbance_k``)
    predicted_disturbance_k: dict[Id, list[float]] = Field(default_factory=dict)
    #: no plan of the building by the deadline: the move is its substitute's
    missing: bool = False
    coupling_feasible: bool = True
    fallback: bool = False
    algorithm: str = Field(default="", max_length=32)
    note: str = Field(default="", max_length=512)


class DecisionSummary(Message):
    """coordinator -> all (public, ``coord/summary``): period k is decided; the area's figures only.

    No building's move, energy, cost or well appears here; ``agents`` and
    ``missing`` are counts.
    """

    TYPE: ClassVar[str] = "DecisionSummary"
    msg_type: Literal["DecisionSummary"] = "DecisionSummary"
    rounds_used: Annotated[int, Field(ge=0)]
    agents: Annotated[int, Field(ge=0)] = Field(description="buildings given a move")
    missing: Annotated[int, Field(ge=0)] = Field(default=0, description="buildings without a plan by the deadline")
    primal_residual: NonNeg = 0.0
    dual_residual: NonNeg = 0.0
    coupling_feasible: bool = True
    fallback: bool = False
    algorithm: str = Field(default="", max_length=32)
    max_planned_disturbance_k: NonNeg = 0.0
    #: the area's planned net stored energy after this period [GJ]
    cumulative_net_energy_gj: float = 0.0
    interaction_violation_k: NonNeg = 0.0
    balance_violation_gj: NonNeg = 0.0
    #: the area's planned net energy of each balancing window that ends inside the horizon [GJ]
    planned_window_net_gj: list[float] = Field(default_factory=list)
    least_violating: bool = False


# --------------------------------------------------------------------------- agents


class Plan(Message):
    """agent -> coordinator: the agent's MPC plan over the horizon."""

    TYPE: ClassVar[str] = "Plan"
    msg_type: Literal["Plan"] = "Plan"
    agent_id: Id
    round: Annotated[int, Field(ge=0)]
    u_m3_per_h: list[float] = Field(min_length=1)
    energy_in_gj: list[float] = Field(min_length=1, description="B*u_k per step")
    q_s_gj: list[float] = Field(min_length=2, description="stored energy, N+1 values")
    demand_gj: list[float] = Field(min_length=1, description="forecast used")
    s_h: list[Binary]
    s_n: list[Binary]
    cost: float
    status: str = Field(max_length=64)
    solve_ms: NonNeg
    solver_ms: NonNeg = 0.0
    #: loss factor A of the agent's storage model (Q_s' = A Q_s + B u), dimensionless
    loss_a: Annotated[float, Field(ge=0.0, lt=1.0)] | None = None
    #: the plan's cost without the coordination term (cost units)
    local_cost: float | None = None
    #: the agent's local problem in standard form, when the coordinator asked for it
    problem: LocalProblem | None = None
    #: planned under local control (no coordinator): never an answer to a coordinator's round
    local_only: bool = Field(default=False, description="planned under local control, not for the coordinator")
    #: the demand forecast the plan was made on, one value per horizon step [GJ] (> 0 heat); None in
    #: logs written before forecasts (there ``demand_gj`` is the forecast, which was the actual demand)
    forecast_gj: list[float] | None = Field(default=None, min_length=1, description="demand forecast used [GJ]")
    #: the permit requests the building had sent when it planned (its next request number): the
    #: coordinator decides a period's requests only once it has every one its plans announce
    #: (coordinator.permit_requests); 0 in logs written before the field
    permit_requests_sent: Annotated[int, Field(ge=0, le=10_001)] = 0


class WellFlow(BaseModel):
    """One well's applied flow in a period."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    well_id: Id
    kind: Literal["warm", "cold"]
    flow_m3_per_h: float = Field(description="> 0 injection, < 0 extraction")
    inj_temp_c: Annotated[float, Field(ge=-5.0, le=100.0)]
    #: an extracting well: the temperature of the water it drew [°C] (None when not extracting)
    extract_temp_c: Annotated[float, Field(ge=-5.0, le=100.0)] | None = None


class Applied(Message):
    """agent -> aquifer, coordinator: what the agent applied in period k."""

    TYPE: ClassVar[str] = "Applied"
    msg_type: Literal["Applied"] = "Applied"
    agent_id: Id
    u_m3_per_h: float
    wells: list[WellFlow]
    demand_gj: float
    delivered_heat_gj: NonNeg
    delivered_cold_gj: NonNeg
    backup_gj: NonNeg
    electricity_gj: NonNeg
    q_s_gj: float = Field(description="stored energy at the start of the period")
    energy_in_gj: float = Field(default=0.0, description="B*u applied this period (> 0 charges)")
    s_h: Binary
    s_n: Binary
    status: str = Field(max_length=64)
    solve_ms: NonNeg
    local_only: bool = Field(default=False, description="applied without a coordinator decision")
    #: the period's cost under the agent's MPC weights (cost units)
    stage_cost: NonNeg | None = None
    #: heat exchanged with the aquifer, rho_w c_w period_h |sum_ex |Q| T_ex - sum_in Q T_in| [GJ]
    ground_energy_gj: NonNeg = 0.0
    #: energy the accepted move would have moved beyond what the building had (clamped away) [GJ]
    clamped_gj: NonNeg = 0.0
    #: demand neither the ATES nor the backup (its capacity) met [GJ]
    unmet_gj: NonNeg = 0.0
    #: active doublets this period (0: the conventional system alone)
    doublets: Annotated[int, Field(ge=0, le=100)] = 0
    #: temperature difference between the wells the agent's storage model used (measured) [K]
    model_delta_t_k: NonNeg | None = None
    #: electricity of the backup chiller for the cold demand it served (backup_gj / EER) [GJ]; not
    #: part of ``electricity_gj`` (the GHG accounting prices the backup from ``backup_gj``)
    backup_electricity_gj: NonNeg = 0.0
    #: volume the accepted move would have injected beyond the wells' yearly permit volumes [m³]
    clamped_volume_m3: NonNeg = 0.0
    #: the heat pump's COP this period at the warm wells' temperatures (None without heating)
    cop: NonNeg | None = None
    #: what the applied plan forecast for this period's demand [GJ] (None: no forecast recorded)
    forecast_gj: float | None = None
    #: backup that met demand the forecast did not foresee, min(backup, |demand| less the part the
    #: forecast shared with it) [GJ] (agents.forecast.unforeseen_gj)
    unplanned_backup_gj: NonNeg = 0.0
    #: the period's mean outdoor temperature of the weather the demand model runs on [°C] (None: the
    #: model has no weather, or an older log)
    outdoor_temp_c: Annotated[float, Field(ge=-60.0, le=60.0)] | None = None
    #: the period's peak hour of heating / of cooling (the standard-profile model) [GJ/h]
    heat_peak_gj_per_h: NonNeg | None = None
    cool_peak_gj_per_h: NonNeg | None = None


NoticeLevel = Literal["debug", "info", "warning", "error"]


class Notice(Message):
    """any process -> log/viewer: a human-readable event (warnings, fallbacks)."""

    TYPE: ClassVar[str] = "Notice"
    msg_type: Literal["Notice"] = "Notice"
    level: NoticeLevel = "info"
    text: str = Field(max_length=1024)
