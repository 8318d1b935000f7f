"""The aquifer's panel of the views: each period's state as KPIs, per-well and per-system series, and wells on the map.

Entities ``kpi/active_wells`` ... ``aquifer/step_ms``, ``wells/<quantity>``
(one instance per well), ``buildings/system_recovery_efficiency*``
(:data:`grid.viewer.catalogue.ENTITY_PATHS`); the wells on the map are
drawn by :class:`grid.viewer.map_panel.MapPanel`.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from grid.protocol import messages as m
from grid.viewer.buffers import PERIOD, WALL, RecordingBuffer
from grid.viewer.map_panel import MapPanel

log = logging.getLogger("grid.viewer.aquifer_panel")

#: per-well series from the aquifer: entity quantity, WellState attribute
WELL_SERIES = (
    ("well_temp_c", "temp_c"),
    ("thermal_radius_m", "thermal_radius_m"),
    ("recovery_efficiency", "recovery_efficiency"),
    ("recovery_efficiency_year", "recovery_efficiency_year"),
)

#: rows of one well or building system over a batch: (period, wall time, its state)
_Rows = list[tuple[int, int, Any]]


def rows_per_well_and_system(
    batch: list[m.AquiferState], built: list[list[Any]]
) -> tuple[dict[tuple[str, str], _Rows], dict[str, _Rows]]:
    """The batch's rows per well (building, well id) and per building system, in message order."""
    rows: dict[tuple[str, str], _Rows] = {}
    systems: dict[str, _Rows] = {}
    for x, ws in zip(batch, built):
        for w in ws:
            rows.setdefault((w.building_id, w.well_id), []).append((x.period, x.wall_time_ns, w))
        for sys_ in getattr(x, "systems", None) or ():
            systems.setdefault(sys_.building_id, []).append((x.period, x.wall_time_ns, sys_))
    return rows, systems


class AquiferPanel:
    """AquiferState batches into the buffer and onto the map."""

    def __init__(self, buf: RecordingBuffer, map_panel: MapPanel) -> None:
        self.buf = buf
        self.map = map_panel
        self._duplicate_wells_warned: set[str] = set()

    def built_wells(self, state: m.AquiferState) -> list[Any]:
        """The state's wells, each once (a well id listed twice is drawn once, with a warning)."""
        seen: set[str] = set()
        out = []
        for w in state.wells:
            if w.well_id in seen:
                if w.well_id not in self._duplicate_wells_warned:
                    self._duplicate_wells_warned.add(w.well_id)
                    log.warning(
                        "AquiferState of period %d lists well %s more than once; drawn once", state.period, w.well_id
                    )
                continue
            seen.add(w.well_id)
            out.append(w)
        return out

    def on_states(self, batch: list[m.AquiferState]) -> None:
        built = [self.built_wells(x) for x in batch]
        self._kpis(batch, built)
        rows, systems = rows_per_well_and_system(batch, built)
        for (bid, wid), got in rows.items():
            kind = got[0][2].kind
            for quantity, attr in WELL_SERIES:
                picked = [(k, t, getattr(w, attr, None)) for k, t, w in got]
                picked = [p for p in picked if p[2] is not None]  # efficiencies: once a cycle is complete
                if picked:
                    self.buf.well_series(
                        bid, wid, kind, quantity, [p[0] for p in picked], [p[1] for p in picked], [p[2] for p in picked]
                    )
        for bid, got in systems.items():
            for attr in ("recovery_efficiency", "recovery_efficiency_year"):
                picked = [(k, t, getattr(sys_, attr)) for k, t, sys_ in got if getattr(sys_, attr) is not None]
                if picked:
                    self.buf.bseries(
                        bid, f"system_{attr}", [p[0] for p in picked], [p[1] for p in picked], [p[2] for p in picked]
                    )
        for x, ws in zip(batch, built):
            self.map.map_wells(x, ws)

    def _kpis(self, batch: list[m.AquiferState], built: list[list[Any]]) -> None:
        """The states' city-wide series: wells, subsurface use, interaction, balance, step time, recovery."""
        buf = self.buf
        weeks, walls = list(map(PERIOD, batch)), list(map(WALL, batch))
        for path, name, values in (
            ("kpi/active_wells", "active wells", [len(w) for w in built]),
            ("kpi/pumping_wells", "pumping wells", [sum(1 for w in ws if w.flow_m3_per_h != 0.0) for ws in built]),
            ("kpi/subsurface_use_fraction", "subsurface use [-]", [x.subsurface_use_fraction for x in batch]),
            ("aquifer/max_interaction_k", "max interaction ΔT [K]", [x.max_interaction_disturbance_k for x in batch]),
            ("aquifer/energy_balance_error", "energy balance error", [x.energy_balance_error for x in batch]),
            ("aquifer/step_ms", "aquifer step [ms]", [x.step_ms for x in batch]),
        ):
            buf.extend(buf.series(path, name), weeks, walls, values)
        per_state = [
            (x.period, x.wall_time_ns, [w.recovery_efficiency for w in ws if w.recovery_efficiency is not None])
            for x, ws in zip(batch, built)
        ]
        effs = [(k, t, float(np.mean(e))) for k, t, e in per_state if e]
        if effs:
            buf.extend(
                buf.series("kpi/mean_recovery_efficiency", "mean recovery efficiency"),
                [e[0] for e in effs],
                [e[1] for e in effs],
                [e[2] for e in effs],
            )
