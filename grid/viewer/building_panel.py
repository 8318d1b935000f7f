"""The buildings' panel of the views: each building's plans and applied periods, and the GHG KPIs.

Entities ``buildings/<quantity>`` (one instance per building),
``buildings/<id>/mode`` and ``.../solver_status``, ``wells/extract_temp_c``,
``kpi/outdoor_temp_c`` and the cumulative ``kpi/ghg_*``
(:data:`grid.viewer.catalogue.ENTITY_PATHS`).
"""

from __future__ import annotations

import operator
from collections import defaultdict
from typing import Any

from grid.ghg import GhgFactors, ghg_kg
from grid.protocol import messages as m
from grid.viewer.buffers import PERIOD, WALL, RecordingBuffer, Stamp, by_key
from grid.viewer.colours import MODE_COLORS, MODE_STATES
from grid.viewer.layout import building_mode

#: the per-building series of an Applied: entity quantity, Applied attribute
APPLIED_SERIES = (
    ("demand_gj", "demand_gj"),
    ("delivered_heat_gj", "delivered_heat_gj"),
    ("delivered_cold_gj", "delivered_cold_gj"),
    ("backup_gj", "backup_gj"),
    ("electricity_gj", "electricity_gj"),
    ("stored_energy_gj", "q_s_gj"),
    ("pump_flow_m3_per_h", "u_m3_per_h"),
    ("solve_ms", "solve_ms"),
    ("ground_energy_gj", "ground_energy_gj"),
    ("unmet_gj", "unmet_gj"),
    ("clamped_gj", "clamped_gj"),
    ("doublets", "doublets"),
)
#: an Applied's values of APPLIED_SERIES, in that order
_APPLIED_VALUES = operator.attrgetter(*(attr for _, attr in APPLIED_SERIES))


def extracted_per_well(msgs: list[m.Applied]) -> dict[str, tuple[str, list[int], list[int], list[float]]]:
    """Well id -> (kind, periods, wall times, extraction temperatures) of the wells that extracted."""
    drawn: dict[str, tuple[str, list[int], list[int], list[float]]] = {}
    for x in msgs:
        for w in x.wells:
            if w.extract_temp_c is None:
                continue
            got = drawn.get(w.well_id)
            if got is None:
                got = drawn[w.well_id] = (w.kind, [], [], [])
            got[1].append(x.period)
            got[2].append(x.wall_time_ns)
            got[3].append(w.extract_temp_c)
    return drawn


class BuildingPanel:
    """Plan and Applied batches into the buffer; the GHG of each period, emitted once it is complete."""

    def __init__(self, buf: RecordingBuffer, ghg: GhgFactors) -> None:
        self.buf = buf
        self.ghg = ghg
        self._styled: set[str] = set()
        self._mode_style: Any = None
        #: periods whose outdoor temperature is logged (every building's Applied carries the same)
        self._outdoor_periods: set[int] = set()
        # GHG accounting per period: period -> [reference kg, ates kg]
        self.ghg_pending: dict[int, list[float]] = defaultdict(lambda: [0.0, 0.0])
        self._ghg_pending_wall: dict[int, int] = {}
        self._ghg_ref_total_kg = 0.0
        self._ghg_ates_total_kg = 0.0

    def on_plans(self, batch: list[m.Plan]) -> None:
        for bid, msgs in by_key(batch, "agent_id").items():
            self.buf.bseries(
                bid, "plan_solve_ms", list(map(PERIOD, msgs)), list(map(WALL, msgs)), [x.solve_ms for x in msgs]
            )

    def on_applied(self, batch: list[m.Applied]) -> None:
        for bid, msgs in by_key(batch, "agent_id").items():
            self._applied_series(bid, msgs)
            self._applied_states(bid, msgs)
            for wid, (kind, k, t, temps) in extracted_per_well(msgs).items():
                self.buf.well_series(bid, wid, kind, "extract_temp_c", k, t, temps)
        pending, pending_wall, f = self.ghg_pending, self._ghg_pending_wall, self.ghg
        for x in batch:
            ates_kg, reference_kg = ghg_kg(x.demand_gj, x.backup_gj, x.electricity_gj, f)
            acc = pending[x.period]
            acc[0] += reference_kg
            acc[1] += ates_kg
            if x.wall_time_ns > pending_wall.get(x.period, 0):
                pending_wall[x.period] = x.wall_time_ns

    def _applied_series(self, bid: str, msgs: list[m.Applied]) -> None:
        """A building's per-building series of its Applied messages, and the area's outdoor temperature."""
        buf = self.buf
        weeks, walls = list(map(PERIOD, msgs)), list(map(WALL, msgs))
        # one pass over the messages for all the series (columns of the rows' values)
        series = zip(*map(_APPLIED_VALUES, msgs))
        for (quantity, _), values in zip(APPLIED_SERIES, series):
            buf.bseries(bid, quantity, weeks, walls, values)
        # what the plan forecast for the period, beside the actual demand (absent in older logs)
        fc = [(w, t, x.forecast_gj) for w, t, x in zip(weeks, walls, msgs) if x.forecast_gj is not None]
        if fc:
            buf.bseries(bid, "forecast_gj", [r[0] for r in fc], [r[1] for r in fc], [r[2] for r in fc])
        # the period's peak hours (standard-profile demand; absent in older logs and other models)
        for quantity in ("heat_peak_gj_per_h", "cool_peak_gj_per_h"):
            pk = [(w, t, getattr(x, quantity)) for w, t, x in zip(weeks, walls, msgs)]
            pk = [r for r in pk if r[2] is not None]
            if pk:
                buf.bseries(bid, quantity, [r[0] for r in pk], [r[1] for r in pk], [r[2] for r in pk])
        # the area's outdoor temperature: one value per period, from the first building that carries it
        for x in msgs:
            if x.outdoor_temp_c is not None and x.period not in self._outdoor_periods:
                self._outdoor_periods.add(x.period)
                buf.kscalar("kpi/outdoor_temp_c", "outdoor temperature [°C]", x, x.outdoor_temp_c)

    def _applied_states(self, bid: str, msgs: list[m.Applied]) -> None:
        """A building's mode and solver status lanes."""
        buf = self.buf
        weeks, walls = list(map(PERIOD, msgs)), list(map(WALL, msgs))
        mode_path = f"buildings/{bid}/mode"
        if mode_path not in self._styled:
            self._styled.add(mode_path)
            if self._mode_style is None:  # made once: the same for every building
                self._mode_style = buf.rr.StateConfiguration(values=list(MODE_STATES), colors=list(MODE_COLORS))
            buf.rec.log(mode_path, self._mode_style, static=True)
        buf.extend(buf.col(mode_path, "state"), weeks, walls, [building_mode(x.s_h, x.s_n) for x in msgs])
        buf.extend(
            buf.col(f"buildings/{bid}/solver_status", "state"),
            weeks,
            walls,
            [x.status + " (local only)" if x.local_only else x.status for x in msgs],
        )

    def emit_ghg(self, before: int | None) -> None:
        """GHG KPIs of every accumulated period before ``before`` (all of them with ``None``)."""
        buf = self.buf
        for period in sorted(self.ghg_pending):
            if before is not None and period >= before:
                break
            ref_kg, ates_kg = self.ghg_pending.pop(period)
            wall = self._ghg_pending_wall.pop(period)
            self._ghg_ref_total_kg += ref_kg
            self._ghg_ates_total_kg += ates_kg
            saved = self._ghg_ref_total_kg - self._ghg_ates_total_kg
            stamp = Stamp(period, wall)
            buf.kscalar("kpi/ghg_saved_t", "GHG saved [t CO2]", stamp, saved / 1000.0)
            buf.kscalar("kpi/ghg_reference_t", "reference GHG [t CO2]", stamp, self._ghg_ref_total_kg / 1000.0)
            if self._ghg_ref_total_kg > 0:
                buf.kscalar("kpi/ghg_reduction_pct", "GHG reduction [%]", stamp, 100.0 * saved / self._ghg_ref_total_kg)
