"""The aquifer's messages: the state after a period (full, per building and public), the field
snapshot, the forecast and the interaction coefficients.

Imported through :mod:`grid.protocol.messages` (docs/protocol.md).
"""

from __future__ import annotations

import base64
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationInfo,
    field_validator,
    model_validator,
)

from grid.errors import MessageError
from grid.protocol.envelope import Id, Message, NonNeg

# --------------------------------------------------------------------------- aquifer


class WellState(BaseModel):
    """One well as the aquifer sees it after a period."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    well_id: Id
    building_id: Id
    kind: Literal["warm", "cold"]
    x_m: float
    y_m: float
    temp_c: float
    flow_m3_per_h: float = 0.0
    stored_volume_m3: float = 0.0
    thermal_radius_m: NonNeg = 0.0
    thermal_radius_field_m: NonNeg = 0.0
    #: signed recovery efficiency over the storage cycles so far (negative: water given back on the
    #: wrong side of ambient), and over the last full year of operation
    recovery_efficiency: float | None = None
    recovery_efficiency_year: float | None = None
    #: simulated |ΔT| at this well from other buildings' wells of the opposite kind [K]
    disturbance_k: NonNeg = 0.0


class SystemState(BaseModel):
    """One building's ATES system (all its doublets) as the aquifer sees it."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    building_id: Id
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
    energy_balance_error: NonNeg
    ambient_temp_c: float
    step_ms: NonNeg = 0.0
    max_interaction_disturbance_k: NonNeg = Field(
        default=0.0,
        description="largest simulated ΔT at any well caused by other buildings' opposite wells",
    )
    #: True when max_interaction_disturbance_k comes from the heat-transport field (source
    #: attribution); False when it is the linear estimate sum |G| * stored energy
    disturbance_from_field: bool = False
    systems: list[SystemState] = Field(default_factory=list)
    #: a ``Forecast`` for the next period follows this state (the coordinator waits for it)
    forecast_follows: bool = False
    disturbed_subsurface_m3: NonNeg | None = Field(
        default=None,
        description="volume of the aquifer cells with |ΔT| > 0.5 K (relative to ambient) at the end of "
        "the period [m³]; None from an aquifer that does not report it",
    )


class BuildingWells(Message):
    """aquifer -> one building: its wells after advancing period k (``aquifer/wells/<id>``)."""

    TYPE: ClassVar[str] = "BuildingWells"
    msg_type: Literal["BuildingWells"] = "BuildingWells"
    agent_id: Id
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
    energy_balance_error: NonNeg
    ambient_temp_c: float
    step_ms: NonNeg = 0.0
    #: the largest simulated ΔT at any well from other buildings' opposite wells (which well: not said) [K]
    max_interaction_disturbance_k: NonNeg = 0.0
    disturbance_from_field: bool = False
    #: volume of the aquifer cells with |ΔT| > 0.5 K [m³]
    disturbed_subsurface_m3: NonNeg | None = None


class ForecastSource(BaseModel):
    """One source group's part of the forecast field at one well."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    well: Annotated[int, Field(ge=0)] = Field(description="index into Forecast.well_ids")
    building_id: Id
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
    well_ids: list[Id]
    disturbance_k: list[list[float]] = Field(description="per well, the free response at steps 1..H [K]")
    sources: list[ForecastSource] = Field(default_factory=list)
    compute_ms: NonNeg = 0.0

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
    well_ids: list[Id]
    building_ids: list[Id]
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
