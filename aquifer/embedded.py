"""Embedded backend: confined flow + heat transport on the structured grid.

Discretisation (cell-centred finite volumes, the MODFLOW 6 way; details and
the reasons in ``docs/aquifer.md``):

* **Flow**, per period, steady confined: ``sum_faces C (h_a - h_b) = Q_a``
  over the aquifer cells, constant heads in the outermost ring of cells
  (the boundary of :class:`aquifer.model.BoundarySpec`). Conductivity is
  fixed, so the matrix is factorised once (``splu``) and each period only
  solves for a new right-hand side; wells are source terms, so adding a well
  changes nothing but the right-hand side. Confining beds are impermeable.
* **Heat**, the ΔT = T - T_ambient field, implicit Euler, conservative:
  ``S/dt (θ' - θ) = - sum_faces [rho_w c_w F θ_upwind + G (θ_a - θ_b)] + sources``
  with S = c_aq V (thermal retardation), first-order upwind advection,
  G = face area x (lambda_bulk + rho_w c_w D_disp(q)) / distance (conduction
  plus the normal component of mechanical dispersion, cross terms dropped
  so that the matrix is an M-matrix: no over- or undershoot), injected water
  entering at its temperature, extracted water and water leaving through the
  constant-head ring leaving at the cell temperature, inflow through the
  ring entering at ambient temperature. Outer faces are insulated.
* The grid, the flow solver and the transport operator are in
  :mod:`aquifer.transport`; this module steps them period by period.
* A period of ``period_h`` is split into ``substeps`` equal steps. The
  transport matrix depends on the flow field only, so it is assembled (into
  a fixed sparsity pattern) and factorised or preconditioned once a period.

Model units inside: metre, day, joule, kelvin.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from aquifer import metrics as _metrics
from aquifer.attribution import AttributedWell, WindowedAttribution
from aquifer.linsolve import bicgstab_jacobi, dot
from aquifer.model import (
    HOURS_PER_DAY,
    TEMP_RANGE_C,
    AquiferSpec,
    Schedule,
    Well,
    validate_well,
)
from aquifer.transport import FlowSolver, Geometry, TransportOperator, build_geometry
from grid import physics
from grid.errors import ConfigError, require_finite, require_range
from grid.physics import PERIOD_H

__all__ = [
    "SteppingAquifer",
    "EmbeddedAquifer",
    "StepResult",
    "FlowSolver",
    "TransportOperator",
    "bicgstab_jacobi",
    "well_cells",
    "well_terms",
    "WellMetrics",
    "AquiferMetrics",
    "Geometry",
    "build_geometry",
    "DEFAULT_SUBSTEPS",
]

log = logging.getLogger(__name__)

#: Implicit steps per weekly period (see docs/aquifer.md, "time step").
DEFAULT_SUBSTEPS = 4
#: Deferred-correction passes of the TVD advection per substep.
DEFAULT_TVD_ITERATIONS = 1


# ---------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class StepResult:
    """State after one period.

    ``period``: 0-based index of the period just simulated; ``time_h``: time at
    its end. ``well_temp_c``: temperature of each well's cell(s) at the end of
    the period (its extraction temperature) [°C]. ``energy_balance_error``:
    |storage change - (well energy in - boundary energy out)| over the gross
    energy turnover of the period (cell-wise storage gains and losses plus
    the well and boundary terms, as MODFLOW's percent discrepancy counts
    them; energies relative to ambient).
    ``storage_change_j``, ``well_energy_in_j`` (injection minus extraction),
    ``boundary_energy_out_j`` (leaving through the constant-head ring) [J].
    """

    period: int
    time_h: float
    period_h: float
    well_temp_c: Mapping[str, float]
    well_flow_m3_per_h: Mapping[str, float]
    energy_balance_error: float
    storage_change_j: float
    well_energy_in_j: float
    boundary_energy_out_j: float
    substeps: int
    solver_iterations: int
    wall_time_s: float


@dataclass(frozen=True)
class WellMetrics:
    """Per-well metrics so far (energies c_w V |T - T_amb| in GJ).

    ``stored_volume_m3``: volume held (injection adds, extraction removes,
    never below 0); ``thermal_radius_volume_m``: R_th of that volume;
    ``thermal_radius_field_m``: radius of the zone around the well with at
    least half its mean injection ΔT; ``stored_energy_gj``: injected minus
    extracted energy; ``recovery_efficiency``: over all storage cycles whose
    recovery has begun; ``..._by_year`` per complete year from the first
    injection, ``..._by_season`` per storage cycle (see :mod:`aquifer.metrics`).
    """

    well_id: str
    building_id: str
    kind: str
    temp_c: float
    stored_volume_m3: float
    thermal_radius_volume_m: float
    thermal_radius_field_m: float
    injected_energy_gj: float
    extracted_energy_gj: float
    stored_energy_gj: float
    recovery_efficiency: float
    recovery_efficiency_by_year: tuple[float, ...]
    recovery_efficiency_by_season: tuple[float, ...]


@dataclass(frozen=True)
class AquiferMetrics:
    """Metrics after ``period`` periods; ``subsurface_use_fraction``: share of
    aquifer cells with |ΔT| > 0.5 K; ``disturbed_volume_m3``: their volume [m³]."""

    period: int
    wells: Mapping[str, WellMetrics]
    subsurface_use_fraction: float
    disturbed_volume_m3: float = 0.0


@dataclass
class _WellState:
    well: Well
    cells: np.ndarray  # model cell indices
    weights: np.ndarray  # flow fraction per cell (sums to 1)
    history_flow_m3_per_h: list[float] = field(default_factory=list)
    history_temp_in_c: list[float] = field(default_factory=list)  # injection temp (nan when not injecting)
    history_temp_out_c: list[float] = field(default_factory=list)  # mean cell temperature over the period
    history_period_h: list[float] = field(default_factory=list)


def well_cells(spec: AquiferSpec, geom: Geometry, well: Well) -> tuple[np.ndarray, np.ndarray]:
    """Cells a well screens and its flow split over them (by transmissivity)."""
    g = spec.grid
    i, j = g.column_of(well.x_m, well.y_m)
    top, bottom = well.screen_m(g)
    tops = g.layer_tops_m()
    cells, weights = [], []
    for k in g.aquifer_layers:
        lt, lb = tops[k], tops[k] - geom.dz[k]
        overlap = min(lt, top) - max(lb, bottom)
        if overlap > 1e-9:
            cells.append(geom.index(k, i, j))
            weights.append(overlap * spec.properties.hydraulic_conductivity_m_per_d)
    w = np.asarray(weights, dtype=float)
    return np.asarray(cells, dtype=np.int64), w / w.sum()


def well_terms(
    n: int, placed: list[tuple[np.ndarray, np.ndarray]], q_m3_per_d: list[float]
) -> tuple[np.ndarray, np.ndarray]:
    """Cell flows of wells: (water into each cell, water leaving each cell through
    wells at the cell temperature) [m³/d], from each well's (cells, weights)
    and its flow (> 0 injection)."""
    q_cell = np.zeros(n)
    sink = np.zeros(n)
    for (cells, weights), q in zip(placed, q_m3_per_d):
        np.add.at(q_cell, cells, q * weights)
        if q < 0:
            np.add.at(sink, cells, -q * weights)
    return q_cell, sink


# ---------------------------------------------------------------------------
# The stepping model
# ---------------------------------------------------------------------------


class SteppingAquifer:
    """What every stepping backend shares: the wells and their histories, input
    checks, the field and well-temperature views and the metrics.

    A backend sets ``_spec``, ``geom`` (:class:`Geometry`), ``theta`` (ΔT of
    every cell, embedded order: row 0 = south) [K], ``head`` [m], ``_wells``,
    ``period``, ``time_h`` and ``_max_balance_error``, and implements ``step``.
    """

    _spec: AquiferSpec
    geom: Geometry
    theta: np.ndarray
    head: np.ndarray
    _wells: dict[str, _WellState]
    period: int
    time_h: float
    _max_balance_error: float
    #: implicit time steps per period
    substeps: int
    #: which model produced the results ("embedded", "mf6")
    backend: str = ""

    def step(
        self,
        flows_m3_per_h: Mapping[str, float],
        inj_temp_c: Mapping[str, float] | None = None,
        period_h: float = PERIOD_H,
    ) -> StepResult:
        """Advance one period with the applied flows (> 0 injection) [m³/h] (the backend's)."""
        raise NotImplementedError

    # -- wells ------------------------------------------------------------
    def _register(self, well: Well) -> None:
        validate_well(self._spec.grid, well)
        if well.well_id in self._wells:
            raise ConfigError("well.well_id", well.well_id, "an id not used by another well")
        cells, weights = well_cells(self._spec, self.geom, well)
        self._wells[well.well_id] = _WellState(well=well, cells=cells, weights=weights)

    def add_well(self, well: Well, group: str | None = None) -> None:
        """Add a well between periods (only the flow right-hand side changes).

        With source attribution on, ``group`` labels the well's injections
        (default: the shared group ``""``); a new label starts as a zero part
        of the field, so the parts still add up to it.
        """
        if not isinstance(well, Well):
            raise ConfigError("well", well, "a Well")
        self._register(well)
        self._attribute_well(well.well_id, group or "")
        self._spec = dataclasses.replace(self._spec, wells=self._spec.wells + (well,), schedule=None)
        log.info(
            "well %s (%s, %s) added at (%.1f, %.1f) m before period %d",
            well.well_id,
            well.building_id,
            well.kind,
            well.x_m,
            well.y_m,
            self.period,
        )

    def _attribute_well(self, well_id: str, label: str) -> None:
        """Source attribution of a new well's injections to group ``label`` (a backend
        without attribution ignores it)."""

    def attributed_model(self) -> EmbeddedAquifer | None:
        """The embedded model holding this model's field split by source (the state the
        field's forecast starts from, :mod:`aquifer.forecast`), or None without attribution."""
        return None

    @property
    def spec(self) -> AquiferSpec:
        """The description with every well added so far (no schedule)."""
        return self._spec

    @property
    def wells(self) -> tuple[Well, ...]:
        return tuple(s.well for s in self._wells.values())

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        return self._spec.grid.extent_m

    @property
    def max_energy_balance_error(self) -> float:
        return self._max_balance_error

    def _end_period(
        self,
        flows: Mapping[str, float],
        temps: Mapping[str, float],
        temp_sum: Mapping[str, float],
        period_h: float,
        d_storage: float,
        e_well: float,
        e_bound: float,
        gross: float,
        iterations: int,
        t0: float,
    ) -> StepResult:
        """Close a period both backends stepped the same way: the balance error (relative to
        the gross energy turnover, at least 1 J), each well's history (``temp_sum``: the sum of
        its cell temperatures over the substeps, as dT), the :class:`StepResult`, the clock."""
        amb = self._spec.properties.ambient_temp_c
        err = abs(d_storage - (e_well - e_bound)) / max(gross, 1.0)
        self._max_balance_error = max(self._max_balance_error, err)
        well_temp = {}
        for wid, ws in self._wells.items():
            q_h = flows.get(wid, 0.0)
            ws.history_flow_m3_per_h.append(q_h)
            ws.history_temp_in_c.append(temps.get(wid, math.nan) if q_h > 0 else math.nan)
            ws.history_temp_out_c.append(amb + temp_sum[wid] / self.substeps)
            ws.history_period_h.append(period_h)
            well_temp[wid] = amb + float(np.dot(ws.weights, self.theta[ws.cells]))
        result = StepResult(
            period=self.period,
            time_h=self.time_h + period_h,
            period_h=period_h,
            well_temp_c=well_temp,
            well_flow_m3_per_h={wid: flows.get(wid, 0.0) for wid in self._wells},
            energy_balance_error=err,
            storage_change_j=d_storage,
            well_energy_in_j=e_well,
            boundary_energy_out_j=e_bound,
            substeps=self.substeps,
            solver_iterations=iterations,
            wall_time_s=time.perf_counter() - t0,
        )
        self.period += 1
        self.time_h += period_h
        return result

    def _check_inputs(
        self, flows_m3_per_h: Mapping[str, float], inj_temp_c: Mapping[str, float] | None
    ) -> tuple[dict[str, float], dict[str, float]]:
        flows: dict[str, float] = {}
        known = ", ".join(self._wells) or "(no wells)"
        for wid, q in flows_m3_per_h.items():
            if wid not in self._wells:
                raise ConfigError("flows_m3_per_h", wid, f"a well id of the model ({known})")
            flows[wid] = require_finite(f"flows_m3_per_h[{wid}]", q)
        temps: dict[str, float] = {}
        for wid, t in (inj_temp_c or {}).items():
            if wid not in self._wells:
                raise ConfigError("inj_temp_c", wid, f"a well id of the model ({known})")
            temps[wid] = require_range(f"inj_temp_c[{wid}]", t, *TEMP_RANGE_C)
        for wid, q in flows.items():
            if q > 0 and wid not in temps:
                raise ConfigError(
                    f"inj_temp_c[{wid}]",
                    None,
                    f"an injection temperature in [{TEMP_RANGE_C[0]:g}, {TEMP_RANGE_C[1]:g}] °C for an injecting well",
                )
        return flows, temps

    def run(self, schedule: Schedule | None = None) -> list[StepResult]:
        """Run every period of ``schedule`` (default: the spec's)."""
        schedule = schedule or self._spec.schedule
        if schedule is None:
            raise ConfigError("schedule", None, "a Schedule (none given and none in the spec)")
        out = []
        for k in range(schedule.n_periods):
            flows, temps = schedule.period(k)
            out.append(self.step(flows, temps, schedule.period_h))
        return out

    # -- state ------------------------------------------------------------
    def temperature_c(self) -> np.ndarray:
        """Temperature of every cell, shape (nlay, ny, nx), row 0 = south [°C]."""
        g = self.geom
        return self._spec.properties.ambient_temp_c + self.theta.reshape(g.nlay, g.ny, g.nx)

    def delta_t_field_k(self) -> np.ndarray:
        """T - T_ambient averaged over the aquifer layers (thickness-weighted), (ny, nx) [K]."""
        g = self.geom
        th = self.theta.reshape(g.nlay, g.ny, g.nx)
        w = np.where(g.aquifer_layer, g.dz, 0.0)
        return np.tensordot(w / w.sum(), th, axes=(0, 0))

    def cell_centres_m(self) -> tuple[np.ndarray, np.ndarray]:
        """(x of each column (nx,), y of each row (ny,)) [m]."""
        gr = self._spec.grid
        d = gr.cell_size_m
        return gr.x_min_m + (np.arange(gr.nx) + 0.5) * d, gr.y_min_m + (np.arange(gr.ny) + 0.5) * d

    def heads_m(self) -> np.ndarray:
        g = self.geom
        return self.head.reshape(g.nlay, g.ny, g.nx)

    def well_temperatures_c(self) -> dict[str, float]:
        amb = self._spec.properties.ambient_temp_c
        return {wid: amb + float(np.dot(ws.weights, self.theta[ws.cells])) for wid, ws in self._wells.items()}

    def well_history(self, well_id: str) -> dict[str, np.ndarray]:
        """Per-period flow [m³/h], injection temp [°C] (nan when not injecting),
        mean extraction-cell temp [°C] and period length [h] of a well."""
        if well_id not in self._wells:
            raise ConfigError("well_id", well_id, f"one of {', '.join(self._wells) or '(no wells)'}")
        ws = self._wells[well_id]
        return {
            "flow_m3_per_h": np.asarray(ws.history_flow_m3_per_h),
            "temp_in_c": np.asarray(ws.history_temp_in_c),
            "temp_out_c": np.asarray(ws.history_temp_out_c),
            "period_h": np.asarray(ws.history_period_h),
        }

    def metrics(self, periods_per_year: int = 52) -> AquiferMetrics:
        """Per-well metrics so far and the subsurface-use fraction."""
        spec = self._spec
        p = spec.properties
        amb = p.ambient_temp_c
        field2d = self.delta_t_field_k()
        xs, ys = self.cell_centres_m()
        temps_now = self.well_temperatures_c()
        wells = list(self._wells.values())
        out: dict[str, WellMetrics] = {}
        thresholds = []
        for ws in wells:
            h = self.well_history(ws.well.well_id)
            vol = h["flow_m3_per_h"] * h["period_h"]
            v_in = np.where(vol > 0, vol, 0.0)
            t_in = np.where(vol > 0, h["temp_in_c"], amb)
            thresholds.append(0.5 * (float(np.sum(np.abs(t_in - amb) * v_in) / v_in.sum()) if v_in.sum() > 0 else 0.0))
        # every well's zone against the other wells of its kind, in one pass
        radii = _metrics.thermal_radii_from_field(
            field2d,
            xs,
            ys,
            [(ws.well.x_m, ws.well.y_m) for ws in wells],
            signs=[ws.well.sign for ws in wells],
            thresholds_k=thresholds,
        )
        for ws, r_field in zip(wells, radii):
            w = ws.well
            h = self.well_history(w.well_id)
            vol = h["flow_m3_per_h"] * h["period_h"]  # m³ per period, signed
            v_in = np.where(vol > 0, vol, 0.0)
            v_out = np.where(vol < 0, -vol, 0.0)
            t_in = np.where(vol > 0, h["temp_in_c"], amb)
            t_out = h["temp_out_c"]
            e_in = _metrics.thermal_energy_gj(v_in, t_in, amb, p.water_heat_capacity_j_per_m3_k)
            e_out = _metrics.thermal_energy_gj(v_out, t_out, amb, p.water_heat_capacity_j_per_m3_k)
            stored_v = _metrics.stored_volume_m3(vol)
            length = w.screen_length_m(spec.grid)
            r_vol = physics.thermal_radius_m(
                stored_v, length, p.aquifer_heat_capacity_j_per_m3_k, p.water_heat_capacity_j_per_m3_k
            )
            out[w.well_id] = WellMetrics(
                well_id=w.well_id,
                building_id=w.building_id,
                kind=w.kind,
                temp_c=temps_now[w.well_id],
                stored_volume_m3=stored_v,
                thermal_radius_volume_m=r_vol,
                thermal_radius_field_m=float(r_field),
                injected_energy_gj=float(e_in.sum()),
                extracted_energy_gj=float(e_out.sum()),
                stored_energy_gj=float(e_in.sum() - e_out.sum()),
                recovery_efficiency=_metrics.efficiency_so_far(t_out, v_out, t_in, v_in, amb),
                recovery_efficiency_by_year=_metrics.efficiency_by_year(
                    t_out, v_out, t_in, v_in, amb, periods_per_year
                ),
                recovery_efficiency_by_season=_metrics.efficiency_by_season(t_out, v_out, t_in, v_in, amb),
            )
        aq_theta = self.theta.reshape(self.geom.nlay, -1)[self.geom.aquifer_layer]
        aq_volume = self.geom.volume.reshape(self.geom.nlay, -1)[self.geom.aquifer_layer]
        frac = _metrics.subsurface_use_fraction(aq_theta)
        disturbed = _metrics.disturbed_volume_m3(aq_theta, aq_volume)
        return AquiferMetrics(
            period=self.period, wells=out, subsurface_use_fraction=frac, disturbed_volume_m3=disturbed
        )


class EmbeddedAquifer(SteppingAquifer):
    """The aquifer advanced period by period with applied well flows.

    ``solver``: "krylov" (default; Jacobi-preconditioned BiCGSTAB started
    from the previous temperatures) or "direct" (SuperLU factorisation once
    a period, reused by the substeps). ``substeps``: implicit steps per
    period; ``rtol``: relative residual of the Krylov solves.
    ``attribution``: source groups of the wells (:meth:`set_attribution`);
    ``attribution_reach_m``: carry each group's part only on a window of the
    grid within this distance (plus a margin) of the group's wells
    (:mod:`aquifer.attribution`); None: on the whole grid.
    """

    backend = "embedded"

    def __init__(
        self,
        spec: AquiferSpec,
        *,
        substeps: int = DEFAULT_SUBSTEPS,
        solver: str = "krylov",
        advection: str = "tvd",
        tvd_iterations: int = DEFAULT_TVD_ITERATIONS,
        rtol: float = 1e-10,
        attribution: Mapping[str, str] | None = None,
        attribution_reach_m: float | None = None,
    ) -> None:
        if not isinstance(spec, AquiferSpec):
            raise ConfigError("spec", spec, "an AquiferSpec")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ConfigError("substeps", substeps, "an integer >= 1")
        if solver not in ("direct", "krylov"):
            raise ConfigError("solver", solver, "one of direct, krylov")
        if advection not in ("upstream", "tvd"):
            raise ConfigError("advection", advection, "one of upstream, tvd")
        if isinstance(tvd_iterations, bool) or not isinstance(tvd_iterations, int) or tvd_iterations < 1:
            raise ConfigError("tvd_iterations", tvd_iterations, "an integer >= 1")
        self.advection = advection
        self.tvd_iterations = tvd_iterations
        self._spec = spec
        self.substeps = substeps
        self.solver = solver
        self.rtol = require_range("rtol", rtol, 0.0, 1e-3, low_open=True)
        t0 = time.perf_counter()
        self.geom = build_geometry(spec)
        self._flow = FlowSolver(self.geom)
        self._op = TransportOperator(self.geom)
        log.debug("built %d cells, flow factorised in %.3f s", self.geom.n, time.perf_counter() - t0)
        self.theta = np.zeros(self.geom.n)  # ΔT [K]
        self.head = np.where(self.geom.chd, self.geom.chd_head, 0.0)
        self._wells: dict[str, _WellState] = {}
        self.period = 0
        self.time_h = 0.0
        self._max_balance_error = 0.0
        for w in spec.wells:
            self._register(w)
        self._attr_groups: tuple[str, ...] = ()
        self._attr_of: dict[str, int] = {}
        self._attr: np.ndarray | None = None
        self._win: WindowedAttribution | None = None
        self.attribution_reach_m = (
            None
            if attribution_reach_m is None
            else require_range("attribution_reach_m", attribution_reach_m, 0.0, None, low_open=True)
        )
        self.max_attribution_error_k = 0.0
        if attribution is not None:
            self.set_attribution(attribution)

    # -- source attribution ---------------------------------------------------
    def set_attribution(self, groups: Mapping[str, str]) -> None:
        """Carry the ΔT field split by where the heat came from.

        ``groups[well_id]`` labels each well's injections (e.g. building and
        kind); wells without a label share the group ``""``. Transport is
        linear in ΔT for a given flow field, so each group's part is the same
        implicit transport of that group's injections alone (same matrix,
        its own right-hand side; the TVD limiter, which is not linear, is
        evaluated on the summed field and split over the parts, see
        :meth:`TransportOperator.tvd_source_split`), so the parts add up to
        the field (``max_attribution_error_k``: the largest gap at a well,
        solver tolerance). The parts start at zero: call this before the
        first step.

        With ``attribution_reach_m`` (the model's argument) each group's part
        is carried only on a window of the grid around the group's wells
        (:class:`aquifer.attribution.WindowedAttribution`): exactly zero at
        the wells beyond the reach, linear in the groups;
        ``max_attribution_error_k`` then also holds the heat of parts that
        left their windows (see docs/aquifer.md).
        """
        if self.period:
            raise ConfigError("attribution", "after stepping", "set before the first period")
        labels = sorted(set(groups.values()) | {""})
        self._attr_groups = tuple(labels)
        self._attr_of = {wid: labels.index(groups.get(wid, "")) for wid in self._wells}
        if self.attribution_reach_m is None:
            self._attr = np.zeros((len(labels), self.geom.n))
            return
        xs, ys = self.cell_centres_m()
        self._win = WindowedAttribution(
            self._op, xs, ys, self.attribution_reach_m, self._attr_groups, self._attributed_wells(), solver=self.solver
        )

    def _attributed_wells(self) -> dict[str, AttributedWell]:
        return {
            wid: AttributedWell(ws.well.x_m, ws.well.y_m, ws.cells, ws.weights, self._attr_of[wid])
            for wid, ws in self._wells.items()
        }

    def _attribute_well(self, well_id: str, label: str) -> None:
        if self._attr is None and self._win is None:
            return
        if label not in self._attr_groups:
            self._attr_groups = self._attr_groups + (label,)
            if self._attr is not None:
                self._attr = np.vstack([self._attr, np.zeros((1, self.geom.n))])
        self._attr_of[well_id] = self._attr_groups.index(label)
        if self._win is not None:
            self._win.update(self._attr_groups, self._attributed_wells())

    def attributed_model(self) -> EmbeddedAquifer | None:
        """Itself when it carries the attribution, else None."""
        return self if self._attr is not None or self._win is not None else None

    def attributed_delta_t_k(self, well_id: str) -> dict[str, float]:
        """ΔT at a well [K] by source group (empty without attribution; with windows, only the
        groups whose window holds the well: every other group's part is exactly 0 there)."""
        if self._win is not None:
            held, values = self._win.at_well(well_id)
            return {self._attr_groups[int(g)]: float(v) for g, v in zip(held, values)}
        if self._attr is None:
            return {}
        ws = self._wells[well_id]
        parts = self._attr[:, ws.cells] @ ws.weights
        return {g: float(v) for g, v in zip(self._attr_groups, parts)}

    def _step_attribution(
        self,
        mat: sp.csr_matrix,
        s_dt: np.ndarray,
        flow: np.ndarray,
        flows: Mapping[str, float],
        temps: Mapping[str, float],
        amb: float,
    ) -> None:
        if self._win is not None:
            self._win.step(
                self._op,
                mat,
                s_dt,
                flow,
                flows,
                temps,
                amb,
                self.substeps,
                self.tvd_iterations if self.advection == "tvd" else 0,
                rtol=self.rtol,
            )
            self._record_attribution_gap(self._win.total())
            return
        if self._attr is None:
            return
        geom = self.geom
        src = np.zeros_like(self._attr)
        for wid, q_h in flows.items():
            if q_h > 0:
                ws = self._wells[wid]
                g = self._attr_of.get(wid, self._attr_groups.index(""))
                np.add.at(src[g], ws.cells, geom.rho_c_w * q_h * HOURS_PER_DAY * ws.weights * (temps[wid] - amb))
        lu = spla.splu(mat.tocsc(), permc_spec="MMD_AT_PLUS_A")
        parts = self._attr
        for _ in range(self.substeps):
            rhs = s_dt[None, :] * parts + src
            new = lu.solve(rhs.T).T
            for _ in range(self.tvd_iterations if self.advection == "tvd" else 0):
                new = lu.solve((rhs + self._op.tvd_source_split(flow, new)).T).T
            parts = new
        self._attr = parts
        self._record_attribution_gap(parts.sum(axis=0))

    def _record_attribution_gap(self, total: np.ndarray) -> None:
        gap = total - self.theta
        err = max((abs(float(gap[ws.cells] @ ws.weights)) for ws in self._wells.values()), default=0.0)
        self.max_attribution_error_k = max(self.max_attribution_error_k, err)

    # -- stepping ---------------------------------------------------------
    def step(
        self,
        flows_m3_per_h: Mapping[str, float],
        inj_temp_c: Mapping[str, float] | None = None,
        period_h: float = PERIOD_H,
    ) -> StepResult:
        """Advance one period with the applied flows (> 0 injection) [m³/h].

        Wells missing from ``flows_m3_per_h`` are idle. Returns the period's
        :class:`StepResult`; extraction temperature = flow-weighted mean
        temperature of the well's cells at the end of the period.
        """
        t0 = time.perf_counter()
        flows, temps = self._check_inputs(flows_m3_per_h, inj_temp_c)
        period_h = require_range("period_h", period_h, 0.0, 8760.0, low_open=True)
        geom = self.geom
        amb = self._spec.properties.ambient_temp_c
        n = geom.n
        placed = [(self._wells[wid].cells, self._wells[wid].weights) for wid in flows]
        q_cell, sink = well_terms(n, placed, [q * HOURS_PER_DAY for q in flows.values()])
        src = np.zeros(n)  # J/d: rho c Q θ_inj of injecting cells
        for wid, q_h in flows.items():
            if q_h > 0:
                ws = self._wells[wid]
                np.add.at(src, ws.cells, geom.rho_c_w * q_h * HOURS_PER_DAY * ws.weights * (temps[wid] - amb))
        head, flow, q_chd = self._flow.solve(q_cell)
        self.head = head
        sink_all = sink + np.maximum(-q_chd, 0.0)
        dt_d = period_h / HOURS_PER_DAY / self.substeps
        mat, s_dt = self._op.matrix(dt_d, flow, sink_all)
        iterations = 0
        solve = self._make_solver(mat)
        theta = self.theta
        d_storage = 0.0
        e_well = 0.0
        e_bound = 0.0
        gross = 0.0
        temp_sum = {wid: 0.0 for wid in self._wells}
        for _ in range(self.substeps):
            rhs = s_dt * theta + src
            new, its = solve(rhs, theta)
            iterations += its
            for _ in range(self.tvd_iterations if self.advection == "tvd" else 0):
                new, its = solve(rhs + self._op.tvd_source(flow, new), new)
                iterations += its
            ds = float(dot(geom.storage, new - theta))
            inj = float(src.sum()) * dt_d
            ext = float(dot(geom.rho_c_w * sink, new)) * dt_d
            bnd = float(dot(geom.rho_c_w * np.maximum(-q_chd, 0.0), new)) * dt_d
            d_storage += ds
            e_well += inj - ext
            e_bound += bnd
            # cell-wise storage turnover (MODFLOW-style 'storage in' + 'storage out'),
            # so a week without wells, where conduction only moves heat between
            # cells, is judged against the heat it moved, not against its ~0 net.
            gross += (
                float(dot(geom.storage, np.abs(new - theta))) + float(np.abs(src).sum()) * dt_d + abs(ext) + abs(bnd)
            )
            theta = new
            for wid, ws in self._wells.items():
                temp_sum[wid] += float(np.dot(ws.weights, theta[ws.cells]))
        self.theta = theta
        if self._attr is not None or self._win is not None:
            self._step_attribution(mat, s_dt, flow, flows, temps, amb)
        result = self._end_period(flows, temps, temp_sum, period_h, d_storage, e_well, e_bound, gross, iterations, t0)
        log.debug(
            "period %d: balance error %.2e, %d iterations, %.1f ms",
            result.period,
            result.energy_balance_error,
            iterations,
            1e3 * result.wall_time_s,
        )
        return result

    def _make_solver(self, mat: sp.csr_matrix) -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, int]]:
        if self.solver == "direct":
            lu = spla.splu(mat.tocsc(), permc_spec="MMD_AT_PLUS_A")
            return lambda rhs, x0: (lu.solve(rhs), 1)
        inv_diag = 1.0 / mat.diagonal()
        rtol = self.rtol
        return lambda rhs, x0: bicgstab_jacobi(mat, inv_diag, rhs, x0, rtol)
