"""The default Rerun blueprint of a run and the recording stream of this application.

``rerun`` is imported only when a blueprint or a recording is made.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

from grid.viewer.catalogue import APP_ID, TIMELINE_WEEK

if TYPE_CHECKING:  # pragma: no cover
    import rerun as rr
    import rerun.blueprint as rrb


def _rr() -> Any:
    import rerun

    return rerun


#: The per-building views show at most this many buildings: beyond it (a city of 100) they
#: show an evenly spaced selection, named in each view's title ("12 of 100"), and the
#: city's aggregates stay in the KPI views (the recording holds every building's series:
#: the others are hidden by the view's ``visible_series``, listed in its legend).
MAX_BUILDINGS_SHOWN = 12


def shown_buildings(buildings: Iterable[str], limit: int = MAX_BUILDINGS_SHOWN) -> list[str]:
    """The buildings of the per-building views: all up to ``limit``, else ``limit`` evenly spaced ones."""
    bids = list(buildings)
    if len(bids) <= limit:
        return bids
    step = len(bids) / limit
    return [bids[int(k * step)] for k in range(limit)]


#: Names of the per-well views of the default blueprint (short: four plots share a row).
WELL_TEMP_VIEW = "Well T [°C]"
EXTRACT_TEMP_VIEW = "Drawn T [°C]"
RADIUS_VIEW = "R_th [m]"


class _Selection:
    """The buildings the per-building views show, and the views of one per-building or per-well entity."""

    def __init__(self, buildings: Iterable[str], well_buildings: Iterable[str]) -> None:
        import rerun.blueprint as rrb

        every = list(buildings)
        self.bids = shown_buildings(every)
        self.selected = len(self.bids) < len(every)
        #: "(12 of 100)" in the titles when the views show a selection
        self.of = f" ({len(self.bids)} of {len(every)})" if self.selected else ""
        self.no_legend = rrb.PlotLegend(visible=False)
        shown = set(self.bids)
        self.building_visible = [b in shown for b in every]
        self.well_visible = [b in shown for b in well_buildings]

    def per_building(self, quantity: str) -> list[str]:
        return [f"+ /buildings/{b}/{quantity}" for b in self.bids] or ["+ /buildings/**"]

    def one_entity(self, path: str, visible: list[bool], name: str, legend: bool) -> rrb.TimeSeriesView:
        import rerun as rr
        import rerun.blueprint as rrb

        overrides: dict[Any, Any] | None = None
        if self.selected and visible:
            overrides = {path: rr.SeriesLines.from_fields(visible_series=visible).visualizer()}
        return rrb.TimeSeriesView(
            name=name + self.of,
            origin=path,
            contents=[f"+ {path}"],
            overrides=overrides,
            plot_legend=rrb.PlotLegend(corner="RightTop") if legend and not self.selected else self.no_legend,
        )

    def series(self, name: str, quantity: str, legend: bool = False) -> rrb.TimeSeriesView:
        return self.one_entity(f"/buildings/{quantity}", self.building_visible, name, legend)

    def wells(self, name: str, quantity: str) -> rrb.TimeSeriesView:
        return self.one_entity(f"/wells/{quantity}", self.well_visible, name, False)


def _aquifer_column(no_legend: rrb.PlotLegend) -> rrb.Vertical:
    """The map and the grid KPIs (left)."""
    import rerun.blueprint as rrb

    return rrb.Vertical(
        # origin = parent of /aquifer/map, so a transform on /aquifer/map (y-flip) applies
        rrb.Spatial2DView(
            name="Aquifer ΔT [K], wells, spacing rings (x, y in m)", origin="/aquifer", contents=["+ /aquifer/map/**"]
        ),
        rrb.TimeSeriesView(
            name="Wells",
            contents=["+ /kpi/active_wells", "+ /kpi/pumping_wells"],
            plot_legend=rrb.PlotLegend(corner="LeftBottom"),
        ),
        rrb.TimeSeriesView(name="GHG reduction [%]", contents=["+ /kpi/ghg_reduction_pct"], plot_legend=no_legend),
        rrb.TimeSeriesView(
            name="Subsurface use, recovery eff. [-]",
            contents=["+ /kpi/subsurface_use_fraction", "+ /kpi/mean_recovery_efficiency"],
            plot_legend=rrb.PlotLegend(corner="LeftBottom"),
        ),
        row_shares=[3, 1, 1, 1],
        name="Aquifer and grid",
    )


def _buildings_grid(sel: _Selection) -> rrb.Grid:
    """The per-building and per-well series, 4 across."""
    import rerun.blueprint as rrb

    series, wells = sel.series, sel.wells
    return rrb.Grid(
        series("Demand [GJ] (+ heat, − cold)", "demand_gj"),
        series("Forecast demand [GJ]", "forecast_gj"),
        series("ATES heat [GJ]", "delivered_heat_gj"),
        series("ATES cold [GJ]", "delivered_cold_gj"),
        series("Backup [GJ]", "backup_gj"),
        series("Electricity [GJ]", "electricity_gj"),
        series("Ground [GJ]", "ground_energy_gj"),
        series("Stored [GJ]", "stored_energy_gj"),
        series("Pump flow [m³/h]", "pump_flow_m3_per_h"),
        wells(WELL_TEMP_VIEW, "well_temp_c"),
        wells(EXTRACT_TEMP_VIEW, "extract_temp_c"),
        wells(RADIUS_VIEW, "thermal_radius_m"),
        series("Solve [ms]", "solve_ms", legend=True),
        rrb.TimeSeriesView(
            name="Outdoor temperature [°C]", contents=["+ /kpi/outdoor_temp_c"], plot_legend=sel.no_legend
        ),
        series("Peak heating hour [GJ/h]", "heat_peak_gj_per_h"),
        series("Peak cooling hour [GJ/h]", "cool_peak_gj_per_h"),
        grid_columns=4,
        name="Buildings",
    )


def _coordinator_column() -> rrb.Vertical:
    """Rounds, residuals, the coupling constraints' figures and the tightest constraints."""
    import rerun.blueprint as rrb

    return rrb.Vertical(
        rrb.Horizontal(
            rrb.TimeSeriesView(
                name="Rounds per period", contents=["+ /coordinator/rounds_used", "+ /coordinator/missing_agents"]
            ),
            rrb.TimeSeriesView(
                name="Residuals",
                contents=[
                    "+ /coordinator/primal_residual",
                    "+ /coordinator/dual_residual",
                    "+ /coordinator/rounds/primal_residual",
                    "+ /coordinator/rounds/dual_residual",
                ],
            ),
        ),
        rrb.Horizontal(
            rrb.TimeSeriesView(
                name="Interaction ΔT [K]",
                contents=[
                    "+ /coordinator/max_disturbance_k",
                    "+ /aquifer/max_interaction_k",
                    "+ /coordinator/interaction_violation_k",
                ],
            ),
            rrb.TimeSeriesView(
                name="Energy balance [GJ]",
                contents=["+ /coordinator/net_energy_gj", "+ /coordinator/balance_violation_gj"],
            ),
        ),
        rrb.TimeSeriesView(
            name="Tightest constraints (|value| / limit; names in Events)", contents=["+ /coordinator/tightest"]
        ),
        name="Coordinator",
    )


def _states_row(sel: _Selection) -> rrb.Horizontal:
    """The state timelines (mode, solver status, coordination) and the Events log."""
    import rerun.blueprint as rrb

    return rrb.Horizontal(
        rrb.StateTimelineView(name="Mode" + sel.of, origin="/buildings", contents=sel.per_building("mode")),
        rrb.StateTimelineView(
            name="Solver status" + sel.of, origin="/buildings", contents=sel.per_building("solver_status")
        ),
        rrb.Vertical(
            rrb.StateTimelineView(name="Coordination", contents=["+ /coordinator/status"]),
            rrb.TextLogView(
                name="Events",
                origin="/log",
                columns=rrb.TextLogColumns(
                    text_log_columns=[
                        rrb.encodings.TextLogColumn("LogLevel"),
                        rrb.encodings.TextLogColumn("Body"),
                        rrb.encodings.TextLogColumn("EntityPath", visible=False),
                    ]
                ),
            ),
            row_shares=[1, 3.5],
        ),
        column_shares=[3, 1.7, 5.3],
        name="States and events",
    )


def default_blueprint(buildings: Iterable[str] = (), well_buildings: Iterable[str] = ()) -> rrb.Blueprint:
    """The layout a new user sees: aquifer map and KPIs, buildings, coordinator.

    Everything is visible at once on a 1920x1080 window (no tabs): the map and
    the grid KPIs on the left; to the right, the per-building series (4x3:
    energies, then well temperatures, extraction temperatures and thermal
    radii in views of their own) next to the coordinator's plots, and below
    them the state timelines (mode, solver status, coordination) and the
    Events log.

    A per-building series is one entity per quantity, ``buildings/<quantity>``,
    with every building as an instance in the order of ``buildings``; a
    per-well one is ``wells/<quantity>``, with every well as an instance,
    ``well_buildings`` naming each well's building in instance order. Each
    view shows one such entity; with more buildings than
    :data:`MAX_BUILDINGS_SHOWN`, an override of ``SeriesLines.visible_series``
    shows the selected buildings' lines (wells) only, and the title says so.
    The state timelines stay one entity per building, listed by id.
    :class:`GridViews` re-sends the blueprint when a building or a well appears.
    A building has the same colour in every building plot, so only one of them
    ("Solve time", whose upper part is empty) shows the legend, and only
    when it shows every building (the legend lists the hidden series too).
    """
    import rerun.blueprint as rrb

    sel = _Selection(buildings, well_buildings)
    return rrb.Blueprint(
        rrb.Horizontal(
            _aquifer_column(sel.no_legend),
            rrb.Vertical(
                rrb.Horizontal(_buildings_grid(sel), _coordinator_column(), column_shares=[3.6, 2]),
                _states_row(sel),
                row_shares=[1.2, 1],
            ),
            column_shares=[1, 3.4],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIMELINE_WEEK, state="collapsed"),
        collapse_panels=False,
    )


def new_recording(recording_id: str | None = None) -> rr.RecordingStream:
    """A recording stream of this application, with log time/tick off."""
    rerun_sdk = _rr()
    rec: rr.RecordingStream = rerun_sdk.RecordingStream(APP_ID, recording_id=recording_id)
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    return rec
