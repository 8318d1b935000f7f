"""Every message of the platform, defined once (docs/protocol.md).

All processes import these classes; nothing builds message dicts by hand.
Each message is a pydantic model that

* carries the common envelope (``schema_version``, ``msg_type``, ``sender``,
  ``run_id``, ``period``, ``sim_time_h``, ``wall_time_ns``),
* is validated on receipt by :func:`decode` (types, ranges, and no NaN or
  infinity anywhere: ``allow_inf_nan=False``), which raises
  :class:`grid.errors.MessageError` on failure — the receiver drops the
  message, counts it and logs it, never crashes,
* exports its JSON Schema (:func:`json_schema`), which the recorder registers
  in the MCAP file, one schema per message type.

Wire format: UTF-8 JSON of :meth:`pydantic.BaseModel.model_dump_json`.
The key expressions are built by :class:`Keys`; the full contract is written
down in ``docs/protocol.md``.

Units are in the field names. Sign conventions: a pump flow ``u > 0`` charges
the doublet (cold well -> warm well), ``u < 0`` discharges; a well flow
``flow_m3_per_h > 0`` is injection into the aquifer, ``< 0`` extraction;
demand ``> 0`` is heat demand, ``< 0`` surplus heat to store.
"""

from __future__ import annotations

import base64
import json
import time
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from grid.errors import MessageError
from grid.protocol.local_problem import LocalProblem

#: Version of the message contract, the one written. Bumped on any incompatible change.
#: Version 1 and 2 messages are still decoded (version 1 sent ``InteractionReply`` dense; version 3
#: added the per-building keys and their messages, :class:`BuildingDecision`, :class:`BuildingRound`,
#: :class:`BuildingWells`, and the public :class:`DecisionSummary` and :class:`AquiferSummary`;
#: docs/protocol.md).
SCHEMA_VERSION: Literal[3] = 3

#: Root of every key expression: ``ates/<run_id>/...``.
KEY_ROOT = "ates"

_Id = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
_NonNeg = Annotated[float, Field(ge=0.0)]
_Binary = Annotated[int, Field(ge=0, le=1)]


class Message(BaseModel):
    """Common envelope of every message."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    #: The message type's name, also the MCAP schema name.
    TYPE: ClassVar[str] = ""

    schema_version: Literal[1, 2, 3] = SCHEMA_VERSION
    sender: _Id
    run_id: _Id
    period: Annotated[int, Field(ge=-1)] = Field(description="period index k (-1 before the first)")
    sim_time_h: _NonNeg = Field(description="simulated time at the start of the period [h]")
    wall_time_ns: Annotated[int, Field(ge=0)] = Field(default_factory=time.time_ns)

    def to_bytes(self) -> bytes:
        return self.model_dump_json().encode("utf-8")


# --------------------------------------------------------------------------- coordinator


class Clock(Message):
    """coordinator -> all: period k starts; who takes part."""

    TYPE: ClassVar[str] = "Clock"
    msg_type: Literal["Clock"] = "Clock"
    period_h: Annotated[float, Field(gt=0)]
    horizon: Annotated[int, Field(ge=1)]
    agents: list[_Id]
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
    rho: _NonNeg
    targets_gj: dict[_Id, list[float]] = Field(default_factory=dict)
    duals_gj: dict[_Id, list[float]] = Field(default_factory=dict)
    fix_binaries: bool = False
    primal_residual: _NonNeg = 0.0
    dual_residual: _NonNeg = 0.0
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
    accepted_u_m3_per_h: dict[_Id, float] = Field(description="first move each agent shall apply")
    accepted_energy_gj: dict[_Id, list[float]] = Field(default_factory=dict)
    missing_agents: list[_Id] = Field(default_factory=list, description="no plan by the deadline")
    primal_residual: _NonNeg = 0.0
    dual_residual: _NonNeg = 0.0
    coupling_feasible: bool = True
    fallback: bool = False
    note: str = Field(default="", max_length=512)
    max_planned_disturbance_k: _NonNeg = 0.0
    cumulative_net_energy_gj: float = 0.0
    binding: list[ConstraintReport] = Field(default_factory=list)
    algorithm: str = Field(default="", max_length=32)
    #: the accepted plans against the coupling constraints (exact model, docs/coordination.md)
    interaction_violation_k: _NonNeg = 0.0
    balance_violation_gj: _NonNeg = 0.0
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
    predicted_disturbance_k: dict[_Id, list[float]] = Field(default_factory=dict)
    #: per agent, the accepted pump flows over the horizon [m³/h] (the aquifer's next forecast
    #: carries the field forward with them)
    planned_flow_m3_per_h: dict[_Id, list[float]] = Field(default_factory=dict)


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
    agent_id: _Id
    round: Annotated[int, Field(ge=0)]
    rho: _NonNeg
    target_gj: list[float] | None = None
    dual_gj: list[float] | None = None
    fix_binaries: bool = False
    primal_residual: _NonNeg = 0.0
    dual_residual: _NonNeg = 0.0
    deadline_ms: Annotated[float, Field(gt=0)] = 5000.0
    want_problem: bool = False


class BuildingDecision(Message):
    """coordinator -> one building: its accepted move of period k (``coord/decision/<id>``)."""

    TYPE: ClassVar[str] = "BuildingDecision"
    msg_type: Literal["BuildingDecision"] = "BuildingDecision"
    agent_id: _Id
    rounds_used: Annotated[int, Field(ge=0)]
    accepted_u_m3_per_h: float = Field(description="the first move the building shall apply")
    accepted_energy_gj: list[float] = Field(default_factory=list, description="its accepted B*u over the horizon")
    #: its accepted pump flows over the horizon [m³/h]
    planned_flow_m3_per_h: list[float] = Field(default_factory=list)
    #: its own wells' predicted disturbance, steps h = 1..H [K] (as ``Decision.predicted_disturbance_k``)
    predicted_disturbance_k: dict[_Id, list[float]] = Field(default_factory=dict)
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
    primal_residual: _NonNeg = 0.0
    dual_residual: _NonNeg = 0.0
    coupling_feasible: bool = True
    fallback: bool = False
    algorithm: str = Field(default="", max_length=32)
    max_planned_disturbance_k: _NonNeg = 0.0
    #: the area's planned net stored energy after this period [GJ]
    cumulative_net_energy_gj: float = 0.0
    interaction_violation_k: _NonNeg = 0.0
    balance_violation_gj: _NonNeg = 0.0
    #: the area's planned net energy of each balancing window that ends inside the horizon [GJ]
    planned_window_net_gj: list[float] = Field(default_factory=list)
    least_violating: bool = False


# --------------------------------------------------------------------------- agents


class Plan(Message):
    """agent -> coordinator: the agent's MPC plan over the horizon."""

    TYPE: ClassVar[str] = "Plan"
    msg_type: Literal["Plan"] = "Plan"
    agent_id: _Id
    round: Annotated[int, Field(ge=0)]
    u_m3_per_h: list[float] = Field(min_length=1)
    energy_in_gj: list[float] = Field(min_length=1, description="B*u_k per step")
    q_s_gj: list[float] = Field(min_length=2, description="stored energy, N+1 values")
    demand_gj: list[float] = Field(min_length=1, description="forecast used")
    s_h: list[_Binary]
    s_n: list[_Binary]
    cost: float
    status: str = Field(max_length=64)
    solve_ms: _NonNeg
    solver_ms: _NonNeg = 0.0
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


class WellFlow(BaseModel):
    """One well's applied flow in a period."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    well_id: _Id
    kind: Literal["warm", "cold"]
    flow_m3_per_h: float = Field(description="> 0 injection, < 0 extraction")
    inj_temp_c: Annotated[float, Field(ge=-5.0, le=100.0)]
    #: an extracting well: the temperature of the water it drew [°C] (None when not extracting)
    extract_temp_c: Annotated[float, Field(ge=-5.0, le=100.0)] | None = None


class Applied(Message):
    """agent -> aquifer, coordinator: what the agent applied in period k."""

    TYPE: ClassVar[str] = "Applied"
    msg_type: Literal["Applied"] = "Applied"
    agent_id: _Id
    u_m3_per_h: float
    wells: list[WellFlow]
    demand_gj: float
    delivered_heat_gj: _NonNeg
    delivered_cold_gj: _NonNeg
    backup_gj: _NonNeg
    electricity_gj: _NonNeg
    q_s_gj: float = Field(description="stored energy at the start of the period")
    energy_in_gj: float = Field(default=0.0, description="B*u applied this period (> 0 charges)")
    s_h: _Binary
    s_n: _Binary
    status: str = Field(max_length=64)
    solve_ms: _NonNeg
    local_only: bool = Field(default=False, description="applied without a coordinator decision")
    #: the period's cost under the agent's MPC weights (cost units)
    stage_cost: _NonNeg | None = None
    #: heat exchanged with the aquifer, rho_w c_w period_h |sum_ex |Q| T_ex - sum_in Q T_in| [GJ]
    ground_energy_gj: _NonNeg = 0.0
    #: energy the accepted move would have moved beyond what the building had (clamped away) [GJ]
    clamped_gj: _NonNeg = 0.0
    #: demand neither the ATES nor the backup (its capacity) met [GJ]
    unmet_gj: _NonNeg = 0.0
    #: active doublets this period (0: the conventional system alone)
    doublets: Annotated[int, Field(ge=0, le=100)] = 0
    #: temperature difference between the wells the agent's storage model used (measured) [K]
    model_delta_t_k: _NonNeg | None = None
    #: electricity of the backup chiller for the cold demand it served (backup_gj / EER) [GJ]; not
    #: part of ``electricity_gj`` (the GHG accounting prices the backup from ``backup_gj``)
    backup_electricity_gj: _NonNeg = 0.0
    #: volume the accepted move would have injected beyond the wells' yearly permit volumes [m³]
    clamped_volume_m3: _NonNeg = 0.0
    #: the heat pump's COP this period at the warm wells' temperatures (None without heating)
    cop: _NonNeg | None = None
    #: what the applied plan forecast for this period's demand [GJ] (None: no forecast recorded)
    forecast_gj: float | None = None
    #: backup that met demand the forecast did not foresee, min(backup, |demand| less the part the
    #: forecast shared with it) [GJ] (agents.forecast.unforeseen_gj)
    unplanned_backup_gj: _NonNeg = 0.0
    #: the period's mean outdoor temperature of the weather the demand model runs on [°C] (None: the
    #: model has no weather, or an older log)
    outdoor_temp_c: Annotated[float, Field(ge=-60.0, le=60.0)] | None = None
    #: the period's peak hour of heating / of cooling (the standard-profile model) [GJ/h]
    heat_peak_gj_per_h: _NonNeg | None = None
    cool_peak_gj_per_h: _NonNeg | None = None


NoticeLevel = Literal["debug", "info", "warning", "error"]


class Notice(Message):
    """any process -> log/viewer: a human-readable event (warnings, fallbacks)."""

    TYPE: ClassVar[str] = "Notice"
    msg_type: Literal["Notice"] = "Notice"
    level: NoticeLevel = "info"
    text: str = Field(max_length=1024)


# --------------------------------------------------------------------------- permits


class PermitRequest(Message):
    """agent -> permit authority (coordinator): a doublet of this design volume on my plot.

    The volume is checked by the authority, not by the schema (a negative or
    non-finite volume gets a denial with the reason, not a silent drop).
    """

    TYPE: ClassVar[str] = "PermitRequest"
    msg_type: Literal["PermitRequest"] = "PermitRequest"
    agent_id: _Id
    #: the building's own request counter (0, 1, ...): a repeated number is a duplicate
    request_no: Annotated[int, Field(ge=0, le=10_000)]
    #: volume each well of the doublet is designed to store per season [m³]
    design_volume_m3: Annotated[float, Field(allow_inf_nan=True)]
    #: sites the building asks for; None: the authority draws K random sites on the building's plot
    warm_xy_m: tuple[float, float] | None = None
    cold_xy_m: tuple[float, float] | None = None
    #: what each of the building's doublets (the new one included) is expected to move per storage
    #: year, from the building's own demand: in the storage season (cold -> warm well, for cooling)
    #: and in the recovery season (warm -> cold well, for heating) [m³]; None: the design volume in
    #: both (rule "predicted" checks the field with these; checked by the authority, like the volume)
    storage_volume_m3: Annotated[float, Field(allow_inf_nan=True)] | None = None
    recovery_volume_m3: Annotated[float, Field(allow_inf_nan=True)] | None = None


class PermitReply(Message):
    """permit authority -> agent: granted (with the sites and the well ids) or denied (with the reason)."""

    TYPE: ClassVar[str] = "PermitReply"
    msg_type: Literal["PermitReply"] = "PermitReply"
    agent_id: _Id
    request_no: Annotated[int, Field(ge=-1, le=10_000)] = -1
    granted: bool
    reason: str = Field(default="", max_length=256)
    warm_well_id: _Id | None = None
    cold_well_id: _Id | None = None
    warm_xy_m: tuple[float, float] | None = None
    cold_xy_m: tuple[float, float] | None = None
    #: design thermal radius of each well of the doublet [m]
    thermal_radius_m: _NonNeg = 0.0
    #: the yearly volume the permit grants each well of the doublet [m³ per storage year]: the design
    #: volume its thermal radius comes from (0 in a denial)
    design_volume_m3: _NonNeg = 0.0
    #: first period the doublet pumps (after the construction delay)
    active_from_period: Annotated[int, Field(ge=0)] = 0
    #: random sites tried before the grant (or all K before a denial)
    sites_tried: Annotated[int, Field(ge=0)] = 0


class PermitWell(BaseModel):
    """One well of a permit check: permitted (built or not yet) or a candidate."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    well_id: _Id
    building_id: _Id
    kind: Literal["warm", "cold"]
    x_m: float
    y_m: float
    #: the volume it stores per season in the design schedule [m³]
    volume_m3: Annotated[float, Field(gt=0.0, le=1e8)]
    #: first period it pumps
    active_from_period: Annotated[int, Field(ge=0)] = 0
    #: what its doublet is expected to move in the storage season (cold -> warm) and in the recovery
    #: season (warm -> cold) of each year [m³]; None: ``volume_m3``
    storage_volume_m3: Annotated[float, Field(ge=0.0, le=1e8)] | None = None
    recovery_volume_m3: Annotated[float, Field(ge=0.0, le=1e8)] | None = None


class PermitCheck(Message):
    """permit authority (coordinator) -> aquifer, the payload of a query on ``aquifer/permit_check``:
    would this candidate doublet keep every well's disturbance under the limit?

    The aquifer carries its attributed field forward ``years`` with every well of ``wells``
    and ``candidates`` on the design schedule (``aquifer.permit_check``) and answers with a
    ``PermitCheckReply``.
    """

    TYPE: ClassVar[str] = "PermitCheck"
    msg_type: Literal["PermitCheck"] = "PermitCheck"
    agent_id: _Id
    request_no: Annotated[int, Field(ge=0, le=10_000)]
    #: the asked doublet (its two wells, of ``agent_id``)
    candidates: list[PermitWell] = Field(min_length=1, max_length=8)
    #: every permitted well (pre-placed, built and not yet built)
    wells: list[PermitWell] = Field(default_factory=list, max_length=4000)
    #: how far ahead [years]
    years: Annotated[int, Field(ge=1, le=20)] = 5
    #: periods per forecast step (one implicit step each)
    periods_per_step: Annotated[int, Field(ge=1, le=13)] = 4


class PermitCheckReply(Message):
    """aquifer -> permit authority: per well, the largest predicted disturbance over the years asked.

    ``max_disturbance_k[w]``: the largest |sum of the other buildings' opposite-kind parts| at
    ``well_ids[w]`` (as ``WellState.disturbance_k`` measures it) at the end of any step [K];
    ``added_k[w]``: how much the candidates raise that maximum [K]; ``at_period[w]``: the
    period whose end holds it. The wells are the candidates and the permitted wells within
    the thermal reach of a candidate (all wells without a reach). ``error``: why no
    prediction was made (the lists are then empty).
    """

    TYPE: ClassVar[str] = "PermitCheckReply"
    msg_type: Literal["PermitCheckReply"] = "PermitCheckReply"
    agent_id: _Id
    request_no: Annotated[int, Field(ge=0, le=10_000)]
    well_ids: list[_Id] = Field(default_factory=list)
    max_disturbance_k: list[_NonNeg] = Field(default_factory=list)
    added_k: list[float] = Field(default_factory=list)
    at_period: list[Annotated[int, Field(ge=0)]] = Field(default_factory=list)
    steps: Annotated[int, Field(ge=0)] = 0
    compute_ms: _NonNeg = 0.0
    error: str = Field(default="", max_length=256)

    @model_validator(mode="after")
    def _shapes(self) -> PermitCheckReply:
        n = len(self.well_ids)
        if not len(self.max_disturbance_k) == len(self.added_k) == len(self.at_period) == n:
            raise MessageError(
                f"{len(self.max_disturbance_k)} max_disturbance_k, {len(self.added_k)} added_k and "
                f"{len(self.at_period)} at_period for {n} well_ids"
            )
        return self


# --------------------------------------------------------------------------- aquifer


class WellState(BaseModel):
    """One well as the aquifer sees it after a period."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    well_id: _Id
    building_id: _Id
    kind: Literal["warm", "cold"]
    x_m: float
    y_m: float
    temp_c: float
    flow_m3_per_h: float = 0.0
    stored_volume_m3: float = 0.0
    thermal_radius_m: _NonNeg = 0.0
    thermal_radius_field_m: _NonNeg = 0.0
    #: signed recovery efficiency over the storage cycles so far (negative: water given back on the
    #: wrong side of ambient), and over the last full year of operation
    recovery_efficiency: float | None = None
    recovery_efficiency_year: float | None = None
    #: simulated |ΔT| at this well from other buildings' wells of the opposite kind [K]
    disturbance_k: _NonNeg = 0.0


class SystemState(BaseModel):
    """One building's ATES system (all its doublets) as the aquifer sees it."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    building_id: _Id
    doublets: Annotated[int, Field(ge=0)]
    #: signed recovery efficiency of the system (warm and cold wells together), so far and last full year
    recovery_efficiency: float | None = None
    recovery_efficiency_year: float | None = None


class AquiferState(Message):
    """aquifer -> all: state after advancing period k."""

    TYPE: ClassVar[str] = "AquiferState"
    msg_type: Literal["AquiferState"] = "AquiferState"
    wells: list[WellState]
    subsurface_use_fraction: Annotated[float, Field(ge=0.0, le=1.0)]
    energy_balance_error: _NonNeg
    ambient_temp_c: float
    step_ms: _NonNeg = 0.0
    max_interaction_disturbance_k: _NonNeg = Field(
        default=0.0,
        description="largest simulated ΔT at any well caused by other buildings' opposite wells",
    )
    #: True when max_interaction_disturbance_k comes from the heat-transport field (source
    #: attribution); False when it is the linear estimate sum |G| * stored energy
    disturbance_from_field: bool = False
    systems: list[SystemState] = Field(default_factory=list)
    #: a ``Forecast`` for the next period follows this state (the coordinator waits for it)
    forecast_follows: bool = False
    disturbed_subsurface_m3: _NonNeg | None = Field(
        default=None,
        description="volume of the aquifer cells with |ΔT| > 0.5 K (relative to ambient) at the end of "
        "the period [m³]; None from an aquifer that does not report it",
    )


class BuildingWells(Message):
    """aquifer -> one building: its wells after advancing period k (``aquifer/wells/<id>``)."""

    TYPE: ClassVar[str] = "BuildingWells"
    msg_type: Literal["BuildingWells"] = "BuildingWells"
    agent_id: _Id
    wells: list[WellState] = Field(default_factory=list)
    system: SystemState | None = None
    ambient_temp_c: float

    @model_validator(mode="after")
    def _own(self) -> BuildingWells:
        others = sorted({w.building_id for w in self.wells} - {self.agent_id})
        if others or (self.system is not None and self.system.building_id != self.agent_id):
            raise MessageError(f"wells or system of {others or [self.system.building_id]} in {self.agent_id}'s message")  # type: ignore[union-attr]
        return self


class AquiferSummary(Message):
    """aquifer -> all (public, ``aquifer/summary``): the area's aquifer after advancing period k.

    The area's figures only: no well's or building's temperature, flow, volume
    or position.
    """

    TYPE: ClassVar[str] = "AquiferSummary"
    msg_type: Literal["AquiferSummary"] = "AquiferSummary"
    #: wells built and in the model, and buildings with at least one active doublet
    wells: Annotated[int, Field(ge=0)]
    systems: Annotated[int, Field(ge=0)] = 0
    subsurface_use_fraction: Annotated[float, Field(ge=0.0, le=1.0)]
    energy_balance_error: _NonNeg
    ambient_temp_c: float
    step_ms: _NonNeg = 0.0
    #: the largest simulated ΔT at any well from other buildings' opposite wells (which well: not said) [K]
    max_interaction_disturbance_k: _NonNeg = 0.0
    disturbance_from_field: bool = False
    #: volume of the aquifer cells with |ΔT| > 0.5 K [m³]
    disturbed_subsurface_m3: _NonNeg | None = None


class ForecastSource(BaseModel):
    """One source group's part of the forecast field at one well."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    well: Annotated[int, Field(ge=0)] = Field(description="index into Forecast.well_ids")
    building_id: _Id
    kind: Literal["warm", "cold"]
    part_k: list[float] = Field(min_length=1, description="ΔT this group brings to the well, steps h = 1..H [K]")


class Forecast(Message):
    """aquifer -> coordinator: the field carried forward H periods under the latest accepted plans.

    Sent after the state of period ``period - 1``, for planning period ``period``. Step h
    (1..H) of every series is the end of period ``period + h - 1``. ``disturbance_k[w]``
    is the free response at well ``well_ids[w]``: |sum of the other buildings' opposite-kind
    parts| (what ``WellState.disturbance_k`` will measure if every building pumps as in
    the baseline); ``sources`` hold those parts one by one (aquifer.forecast).
    """

    TYPE: ClassVar[str] = "Forecast"
    msg_type: Literal["Forecast"] = "Forecast"
    steps: Annotated[int, Field(ge=1, le=520)]
    baseline_period: Annotated[int, Field(ge=-1)] = Field(
        description="the Decision whose accepted plans were carried forward (-1: none, every well idle)"
    )
    well_ids: list[_Id]
    disturbance_k: list[list[float]] = Field(description="per well, the free response at steps 1..H [K]")
    sources: list[ForecastSource] = Field(default_factory=list)
    compute_ms: _NonNeg = 0.0

    @model_validator(mode="after")
    def _shapes(self) -> Forecast:
        if len(self.disturbance_k) != len(self.well_ids):
            raise MessageError(f"disturbance_k has {len(self.disturbance_k)} rows for {len(self.well_ids)} wells")
        for row in self.disturbance_k:
            if len(row) != self.steps:
                raise MessageError(f"a disturbance_k row has {len(row)} values, steps is {self.steps}")
        for src in self.sources:
            if src.well >= len(self.well_ids) or len(src.part_k) != self.steps:
                raise MessageError(f"source of {src.building_id}:{src.kind}: well {src.well} or length out of range")
        return self


class AquiferField(Message):
    """aquifer -> viewer: a snapshot of the temperature disturbance field.

    ``data_b64`` holds ``ny * nx`` little-endian float32 values of
    T - T_ambient [K], row-major with row 0 at ``y_min``.
    """

    TYPE: ClassVar[str] = "AquiferField"
    msg_type: Literal["AquiferField"] = "AquiferField"
    nx: Annotated[int, Field(ge=1, le=4096)]
    ny: Annotated[int, Field(ge=1, le=4096)]
    extent_m: tuple[float, float, float, float] = Field(description="x_min, x_max, y_min, y_max")
    data_b64: str

    @classmethod
    def from_array(
        cls, delta_t_k: np.ndarray, extent_m: tuple[float, float, float, float], **envelope: Any
    ) -> AquiferField:
        arr = np.ascontiguousarray(delta_t_k, dtype="<f4")
        if arr.ndim != 2:
            raise MessageError(f"field must be 2-D, got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise MessageError("field holds NaN or infinite values")
        return cls(
            ny=arr.shape[0],
            nx=arr.shape[1],
            extent_m=(float(extent_m[0]), float(extent_m[1]), float(extent_m[2]), float(extent_m[3])),
            data_b64=base64.b64encode(arr.tobytes()).decode("ascii"),
            **envelope,
        )

    def to_array(self) -> np.ndarray:
        raw = base64.b64decode(self.data_b64)
        if len(raw) != 4 * self.nx * self.ny:
            raise MessageError(f"field data has {len(raw)} bytes, expected {4 * self.nx * self.ny}")
        return np.frombuffer(raw, dtype="<f4").reshape(self.ny, self.nx)


class InteractionReply(Message):
    """aquifer (queryable) -> coordinator: interaction coefficients, sparse.

    G[j, i] = temperature change at well ``well_ids[j]`` per GJ stored at well
    ``well_ids[i]`` [K/GJ], in coordinate form: ``g_k_per_gj[n]`` is
    G[``rows[n]``, ``cols[n]``]; every coefficient not listed is exactly zero
    (the wells beyond the thermal reach). The schema rejects arrays of
    different lengths, indices outside ``well_ids``, non-finite values and a
    (row, col) pair listed twice. :meth:`g_dense_k_per_gj` and
    :meth:`g_sparse_k_per_gj` give the matrix.

    Schema version 1 sent G dense (``g_k_per_gj`` a list of ``len(well_ids)``
    rows, no ``rows`` / ``cols``); that form is still accepted and converted on
    validation, so old logs replay (docs/protocol.md).
    """

    TYPE: ClassVar[str] = "InteractionReply"
    msg_type: Literal["InteractionReply"] = "InteractionReply"
    well_ids: list[_Id]
    building_ids: list[_Id]
    kinds: list[Literal["warm", "cold"]]
    rows: list[Annotated[int, Field(ge=0)]] = Field(
        default_factory=list, description="index j into well_ids of the well whose temperature changes"
    )
    cols: list[Annotated[int, Field(ge=0)]] = Field(
        default_factory=list, description="index i into well_ids of the well that stores the energy"
    )
    g_k_per_gj: list[float] = Field(
        default_factory=list, description="G[rows[n], cols[n]]: K at well j per GJ stored at well i (nonzeros)"
    )

    @model_validator(mode="before")
    @classmethod
    def _dense_v1(cls, data: Any) -> Any:
        """The dense form of schema version 1 (``g_k_per_gj[j][i]``) to coordinates."""
        if not isinstance(data, dict):
            return data
        g = data.get("g_k_per_gj")
        if not isinstance(g, list) or not g or not isinstance(g[0], list):
            return data
        if "rows" in data or "cols" in data:
            raise MessageError("g_k_per_gj: a dense matrix (list of rows) given with rows / cols")
        ids = data.get("well_ids")
        w = len(ids) if isinstance(ids, list) else -1
        if len(g) != w or any(not isinstance(row, list) or len(row) != w for row in g):
            raise MessageError(f"g_k_per_gj: the dense form is not {w} x {w} (one row and column per well)")
        if any(type(x) not in (int, float) for row in g for x in row):  # no strings, booleans or nulls
            raise MessageError("g_k_per_gj: the dense form holds an entry that is not a number")
        try:
            dense = np.array(g, dtype=float)
        except (TypeError, ValueError, OverflowError) as exc:
            raise MessageError(f"g_k_per_gj: the dense form is not a matrix of numbers ({exc})") from None
        if dense.shape != (w, w):
            raise MessageError(f"g_k_per_gj: the dense form has shape {dense.shape}, not {w} x {w}")
        j, i = np.nonzero(dense)  # NaN counts as nonzero: the float validation rejects it
        return {**data, "rows": j.tolist(), "cols": i.tolist(), "g_k_per_gj": dense[j, i].tolist()}

    @field_validator("rows", "cols")
    @classmethod
    def _index_in_range(cls, v: list[int], info: ValidationInfo) -> list[int]:
        ids = info.data.get("well_ids")
        if ids is not None and v and max(v) >= len(ids):
            raise MessageError(f"{info.field_name}: index {max(v)} outside the {len(ids)} well_ids")
        return v

    @field_validator("g_k_per_gj")
    @classmethod
    def _coordinates(cls, v: list[float], info: ValidationInfo) -> list[float]:
        rows, cols = info.data.get("rows"), info.data.get("cols")
        if rows is None or cols is None:  # their own errors are reported
            return v
        if not len(rows) == len(cols) == len(v):
            raise MessageError(
                f"g_k_per_gj: rows, cols and g_k_per_gj must have equal lengths, got {len(rows)}, {len(cols)}, {len(v)}"
            )
        if v:
            pairs = np.asarray(rows, dtype=np.int64) * (max(cols) + 1) + np.asarray(cols, dtype=np.int64)
            uniq, counts = np.unique(pairs, return_counts=True)
            if len(uniq) != len(pairs):
                dup = int(uniq[np.argmax(counts > 1)])
                jj, ii = divmod(dup, max(cols) + 1)
                raise MessageError(f"g_k_per_gj: (row, col) = ({jj}, {ii}) listed more than once")
        return v

    @classmethod
    def from_matrix(
        cls,
        g_k_per_gj: Any,
        *,
        well_ids: list[str],
        building_ids: list[str],
        kinds: list[str],
        **envelope: Any,
    ) -> InteractionReply:
        """The reply of G (a dense array or a scipy.sparse matrix, wells x wells): its nonzeros."""
        import scipy.sparse as sps

        w = len(well_ids)
        if sps.issparse(g_k_per_gj):
            coo = sps.coo_matrix(g_k_per_gj)
            coo.sum_duplicates()
            shape, j, i, v = coo.shape, coo.row, coo.col, np.asarray(coo.data, dtype=float)
            nz = v != 0.0
            j, i, v = j[nz], i[nz], v[nz]
        else:
            g = np.asarray(g_k_per_gj, dtype=float)
            if w == 0 and g.size == 0:
                g = g.reshape(0, 0)
            shape = g.shape
            j, i = np.nonzero(g)
            v = g[j, i]
        if shape != (w, w):
            raise MessageError(f"g_k_per_gj: shape {shape}, expected {w} x {w} (one row and column per well)")
        if not np.all(np.isfinite(v)):
            raise MessageError("g_k_per_gj: NaN or infinite coefficients")
        return cls(
            well_ids=list(well_ids),
            building_ids=list(building_ids),
            kinds=list(kinds),  # type: ignore[arg-type]  # validated by the model
            rows=[int(x) for x in j],
            cols=[int(x) for x in i],
            g_k_per_gj=[float(x) for x in v],
            **envelope,
        )

    @property
    def n_wells(self) -> int:
        return len(self.well_ids)

    def g_dense_k_per_gj(self) -> np.ndarray:
        """G as a dense ``wells x wells`` array [K/GJ] (zeros where no coefficient is listed)."""
        w = self.n_wells
        g = np.zeros((w, w))
        if self.g_k_per_gj:
            g[np.asarray(self.rows, dtype=np.intp), np.asarray(self.cols, dtype=np.intp)] = self.g_k_per_gj
        return g

    def g_sparse_k_per_gj(self) -> Any:
        """G as a ``scipy.sparse.csr_matrix`` [K/GJ]."""
        import scipy.sparse as sps

        w = self.n_wells
        return sps.csr_matrix(
            (
                np.asarray(self.g_k_per_gj, dtype=float),
                (np.asarray(self.rows, dtype=np.intp), np.asarray(self.cols, dtype=np.intp)),
            ),
            shape=(w, w),
        )


# --------------------------------------------------------------------------- registry

AnyMessage = Annotated[
    Clock
    | Round
    | Decision
    | RunEnd
    | Plan
    | Applied
    | Notice
    | PermitRequest
    | PermitReply
    | AquiferState
    | AquiferField
    | Forecast
    | InteractionReply
    | PermitCheck
    | PermitCheckReply
    | BuildingRound
    | BuildingDecision
    | DecisionSummary
    | BuildingWells
    | AquiferSummary,
    Field(discriminator="msg_type"),
]

#: message type name -> class
MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls
    for cls in (
        Clock,
        Round,
        Decision,
        RunEnd,
        Plan,
        Applied,
        Notice,
        PermitRequest,
        PermitReply,
        AquiferState,
        AquiferField,
        Forecast,
        InteractionReply,
        PermitCheck,
        PermitCheckReply,
        BuildingRound,
        BuildingDecision,
        DecisionSummary,
        BuildingWells,
        AquiferSummary,
    )
}

_ADAPTER: TypeAdapter[Any] = TypeAdapter(AnyMessage)


def decode(payload: bytes | bytearray | memoryview | str, expected: type[Message] | None = None) -> Message:
    """Parse and validate one message; raise :class:`MessageError` if invalid.

    With ``expected`` the message must be of that type.
    """
    try:
        if isinstance(payload, (bytearray, memoryview)):
            payload = bytes(payload)
        msg = _ADAPTER.validate_json(payload)
    except ValidationError as exc:
        raise invalid_message(exc) from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise MessageError(f"not a JSON message: {exc}") from None
    if expected is not None and not isinstance(msg, expected):
        raise MessageError(f"expected {expected.TYPE}, got {msg.TYPE}")
    decoded: Message = msg
    return decoded


def decode_on_key(key: str, payload: bytes | bytearray | memoryview | str, run_id: str | None = None) -> Message:
    """:func:`decode` a sample received on ``key``: it must be of the type the key carries
    (:func:`expected_type`) and, with ``run_id``, of that run; else :class:`MessageError`."""
    msg = decode(payload)
    want = expected_type(key)
    if want is not None and msg.TYPE != want:
        raise MessageError(f"{msg.TYPE} on a key that carries {want}")
    if run_id is not None and msg.run_id != run_id:
        raise MessageError(f"run_id {msg.run_id!r} is not this run's")
    return msg


def invalid_message(exc: ValidationError) -> MessageError:
    """The :class:`MessageError` of a failed validation: where, and why (its first error)."""
    first = exc.errors()[0]
    where = ".".join(str(p) for p in first.get("loc", ())) or "message"
    return MessageError(f"invalid message at {where}: {first.get('msg')}")


def json_schema(message_type: str | type[Message]) -> dict[str, Any]:
    """The JSON Schema of one message type (registered in MCAP files)."""
    cls = MESSAGE_TYPES[message_type] if isinstance(message_type, str) else message_type
    schema = cls.model_json_schema()
    schema.setdefault("title", cls.TYPE)
    return schema


def json_schema_bytes(message_type: str | type[Message]) -> bytes:
    return json.dumps(json_schema(message_type), sort_keys=True).encode("utf-8")


class Keys:
    """The key expressions of one run (``ates/<run_id>/...``); see docs/protocol.md."""

    def __init__(self, run_id: str) -> None:
        self.run_id = run_id
        self.root = f"{KEY_ROOT}/{run_id}"

    @property
    def all(self) -> str:
        return f"{self.root}/**"

    @property
    def clock(self) -> str:
        return f"{self.root}/clock"

    @property
    def round(self) -> str:
        return f"{self.root}/coord/round"

    @property
    def decision(self) -> str:
        return f"{self.root}/coord/decision"

    def round_of(self, agent_id: str) -> str:
        """One building's targets and duals (``BuildingRound``)."""
        return f"{self.root}/coord/round/{agent_id}"

    @property
    def round_all(self) -> str:
        return f"{self.root}/coord/round/*"

    def decision_of(self, agent_id: str) -> str:
        """One building's accepted move (``BuildingDecision``)."""
        return f"{self.root}/coord/decision/{agent_id}"

    @property
    def decision_all(self) -> str:
        return f"{self.root}/coord/decision/*"

    @property
    def decision_summary(self) -> str:
        """The public summary of a period's decision (``DecisionSummary``)."""
        return f"{self.root}/coord/summary"

    @property
    def run_end(self) -> str:
        return f"{self.root}/coord/end"

    def alive(self, agent_id: str) -> str:
        return f"{self.root}/agents/{agent_id}/alive"

    @property
    def alive_all(self) -> str:
        return f"{self.root}/agents/*/alive"

    def plan(self, agent_id: str) -> str:
        return f"{self.root}/agents/{agent_id}/plan"

    @property
    def plan_all(self) -> str:
        return f"{self.root}/agents/*/plan"

    def applied(self, agent_id: str) -> str:
        return f"{self.root}/agents/{agent_id}/applied"

    @property
    def applied_all(self) -> str:
        return f"{self.root}/agents/*/applied"

    def notice(self, sender: str) -> str:
        return f"{self.root}/notice/{sender}"

    @property
    def aquifer_state(self) -> str:
        return f"{self.root}/aquifer/state"

    def wells_of(self, agent_id: str) -> str:
        """One building's wells after a step (``BuildingWells``)."""
        return f"{self.root}/aquifer/wells/{agent_id}"

    @property
    def wells_all(self) -> str:
        return f"{self.root}/aquifer/wells/*"

    @property
    def aquifer_summary(self) -> str:
        """The public summary of the aquifer after a step (``AquiferSummary``)."""
        return f"{self.root}/aquifer/summary"

    @property
    def aquifer_field(self) -> str:
        return f"{self.root}/aquifer/field"

    @property
    def aquifer_forecast(self) -> str:
        return f"{self.root}/aquifer/forecast"

    @property
    def aquifer_interaction(self) -> str:
        return f"{self.root}/aquifer/interaction"

    @property
    def aquifer_permit_check(self) -> str:
        """Queried by the permit authority with a ``PermitCheck``; answered with a ``PermitCheckReply``."""
        return f"{self.root}/aquifer/permit_check"

    def permit_request(self, agent_id: str) -> str:
        return f"{self.root}/permits/{agent_id}/request"

    def permit_reply(self, agent_id: str) -> str:
        return f"{self.root}/permits/{agent_id}/reply"

    @property
    def permit_request_all(self) -> str:
        return f"{self.root}/permits/*/request"

    @property
    def permit_reply_all(self) -> str:
        return f"{self.root}/permits/*/reply"

    @property
    def notice_all(self) -> str:
        return f"{self.root}/notice/*"

    def service_alive(self, service: str) -> str:
        """Liveliness token of a service process: ``coord``, ``aquifer``, ``recorder``, ``live_view``."""
        return f"{self.root}/{service}/alive"

    @property
    def services_alive(self) -> str:
        """Every service's liveliness token (``ates/<run>/*/alive``; agents' tokens are one level deeper)."""
        return f"{self.root}/*/alive"

    def claim(self, agent_id: str, nonce: str) -> str:
        """A replica's claim on a building id (``--id auto``)."""
        return f"{self.root}/claims/{agent_id}/{nonce}"

    def claims(self, agent_id: str) -> str:
        return f"{self.root}/claims/{agent_id}/*"


#: Which message type travels on which key (pattern with the run root removed).
KEY_TYPES: dict[str, str] = {
    "clock": "Clock",
    "coord/round": "Round",
    "coord/decision": "Decision",
    "coord/round/*": "BuildingRound",
    "coord/decision/*": "BuildingDecision",
    "coord/summary": "DecisionSummary",
    "coord/end": "RunEnd",
    "agents/*/plan": "Plan",
    "agents/*/applied": "Applied",
    "notice/*": "Notice",
    "permits/*/request": "PermitRequest",
    "permits/*/reply": "PermitReply",
    "aquifer/state": "AquiferState",
    "aquifer/wells/*": "BuildingWells",
    "aquifer/summary": "AquiferSummary",
    "aquifer/field": "AquiferField",
    "aquifer/forecast": "Forecast",
    "aquifer/interaction": "InteractionReply",
    "aquifer/permit_check": "PermitCheckReply",
}


def expected_type(key: str) -> str | None:
    """The message type expected on ``key`` (a full key under ``ates/<run>/``)."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != KEY_ROOT:
        return None
    rest = parts[2:]
    for pattern, type_name in KEY_TYPES.items():
        pat = pattern.split("/")
        if len(pat) == len(rest) and all(p == "*" or p == r for p, r in zip(pat, rest)):
            return type_name
    return None
