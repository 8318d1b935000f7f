"""The permit messages: a building's request and the authority's reply, and the permit check
the authority asks of the aquifer (docs/permits.md).

Imported through :mod:`grid.protocol.messages` (docs/protocol.md).
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    model_validator,
)

from grid.errors import MessageError
from grid.protocol.envelope import Id, Message, NonNeg

# --------------------------------------------------------------------------- permits


class PermitRequest(Message):
    """agent -> permit authority (coordinator): a doublet of this design volume on my plot.

    The volume is checked by the authority, not by the schema (a negative or
    non-finite volume gets a denial with the reason, not a silent drop).
    """

    TYPE: ClassVar[str] = "PermitRequest"
    msg_type: Literal["PermitRequest"] = "PermitRequest"
    agent_id: Id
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
    agent_id: Id
    request_no: Annotated[int, Field(ge=-1, le=10_000)] = -1
    granted: bool
    reason: str = Field(default="", max_length=256)
    warm_well_id: Id | None = None
    cold_well_id: Id | None = None
    warm_xy_m: tuple[float, float] | None = None
    cold_xy_m: tuple[float, float] | None = None
    #: design thermal radius of each well of the doublet [m]
    thermal_radius_m: NonNeg = 0.0
    #: the yearly volume the permit grants each well of the doublet [m³ per storage year]: the design
    #: volume its thermal radius comes from (0 in a denial)
    design_volume_m3: NonNeg = 0.0
    #: first period the doublet pumps (after the construction delay)
    active_from_period: Annotated[int, Field(ge=0)] = 0
    #: random sites tried before the grant (or all K before a denial)
    sites_tried: Annotated[int, Field(ge=0)] = 0


class PermitWell(BaseModel):
    """One well of a permit check: permitted (built or not yet) or a candidate."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    well_id: Id
    building_id: Id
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
    agent_id: Id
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
    agent_id: Id
    request_no: Annotated[int, Field(ge=0, le=10_000)]
    well_ids: list[Id] = Field(default_factory=list)
    max_disturbance_k: list[NonNeg] = Field(default_factory=list)
    added_k: list[float] = Field(default_factory=list)
    at_period: list[Annotated[int, Field(ge=0)]] = Field(default_factory=list)
    steps: Annotated[int, Field(ge=0)] = 0
    compute_ms: NonNeg = 0.0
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
