"""The Rerun views: colour scale, GHG accounting, what each message becomes, the saved recording."""

from __future__ import annotations

import math

import numpy as np
import pytest

from grid.ghg import GhgFactors, ghg_kg, ghg_t
from grid.protocol import messages as m
from grid.viewer import arrow_columns, blueprint, catalogue, colours, layout
from grid.viewer import views as v
from tests.mcap_fixtures import building_ids, rrd_content, rrd_entity_paths, rrd_indexes, rrd_verify, synthetic_run

ENV = dict(run_id="r1", sim_time_h=0.0)

#: A run's plots and spacing policy, as a scenario.json would give them.
_LAYOUT = layout.RunLayout(
    spacing_factor=3.0,
    same_kind_factor=1.0,
    design_radius_m=50.9,
    plots_m=(("b01", (0.0, 500.0, 0.0, 1000.0)), ("b02", (500.0, 1000.0, 0.0, 1000.0))),
)


def _applied(bid: str, period: int, **kw) -> m.Applied:
    base = dict(
        sender=bid,
        period=period,
        agent_id=bid,
        u_m3_per_h=10.0,
        wells=[],
        demand_gj=10.0,
        delivered_heat_gj=8.0,
        delivered_cold_gj=0.0,
        backup_gj=2.0,
        electricity_gj=2.0,
        q_s_gj=1.0,
        s_h=1,
        s_n=0,
        status="optimal",
        solve_ms=5.0,
        wall_time_ns=1_000 + period,
    )
    base.update(kw)
    return m.Applied(**ENV, **base)


@pytest.fixture()
def views():
    rec = blueprint.new_recording()  # no sink: logging goes nowhere, the buffers are inspected
    return v.GridViews(rec, send_blueprint=False)


def test_diverging_scale_runs_blue_white_red_and_clips():
    rgb = colours.diverging_rgb(np.array([[-100.0, -6.0, 0.0, 6.0, 100.0]]), 6.0)
    assert rgb.shape == (1, 5, 3) and rgb.dtype == np.uint8
    cold, neg, mid, pos, hot = rgb[0].astype(int)
    assert (cold == neg).all() and (hot == pos).all()  # clipped at the scale
    assert cold[2] > cold[0] and hot[0] > hot[2]  # blue end, red end
    assert mid.min() > 230  # near white at 0 K
    with pytest.raises(ValueError):
        colours.diverging_rgb(np.zeros(3), 0.0)


def test_ghg_accounting_is_the_runs_kpi_accounting():
    f = GhgFactors()
    for demand, backup, elec in [(10.0, 2.0, 1.5), (-8.0, 1.0, 0.5), (0.0, 0.0, 0.0)]:
        ates_kg, ref_kg = ghg_kg(demand, backup, elec, f)
        emitted_t, reference_t = ghg_t(demand, backup, elec, f)
        assert ates_kg == pytest.approx(1000 * emitted_t) and ref_kg == pytest.approx(1000 * reference_t)
    # heat from a 0.92 boiler on gas at 0.185 kg/kWh: 1 GJ = 277.8 kWh of heat
    _, ref_kg = ghg_kg(1.0, 0.0, 0.0, f)
    assert ref_kg == pytest.approx(1e9 / 3.6e6 / 0.92 * 0.185)


def test_ghg_factors_come_from_scenario_json(tmp_path):
    (tmp_path / "scenario.json").write_text('{"ghg": {"electricity_kg_co2_per_kwh": 0.5, "chiller_eer": 4}}')
    f = GhgFactors.from_run_dir(tmp_path)
    assert f.electricity_kg_co2_per_kwh == 0.5 and f.chiller_eer == 4.0 and f.gas_kg_co2_per_kwh == 0.185
    assert GhgFactors.from_run_dir(tmp_path / "missing") == GhgFactors()


def test_ghg_reduction_is_cumulative_per_period(views):
    # period 0: ATES delivers everything without electricity -> 100 %; period 1: all from backup -> 0 % saved
    views.log(_applied("b01", 0, delivered_heat_gj=10.0, backup_gj=0.0, electricity_gj=0.0))
    views.log(_applied("b02", 0, delivered_heat_gj=10.0, backup_gj=0.0, electricity_gj=0.0))
    assert views.buffered("kpi/ghg_reduction_pct") == []  # the period is still open
    views.log(_applied("b01", 1, delivered_heat_gj=0.0, backup_gj=10.0, electricity_gj=0.0))
    assert views.buffered("kpi/ghg_reduction_pct") == [(0, pytest.approx(100.0))]
    views._emit_ghg(before=None)
    # 3 equal reference periods-building, 2 of them fully saved
    assert views.buffered("kpi/ghg_reduction_pct")[-1] == (1, pytest.approx(100.0 * 2 / 3))
    _, ref_kg = ghg_kg(10.0, 0.0, 0.0)
    assert views.buffered("kpi/ghg_saved_t")[-1] == (1, pytest.approx(2 * ref_kg / 1000))


def test_applied_becomes_per_building_series_and_states(views):
    views.log(_applied("b07", 3, s_h=0, s_n=1, demand_gj=-4.0, status="optimal", local_only=True))
    assert views.buffered_series("buildings/demand_gj", "b07") == [(3, -4.0)]
    assert views.buffered_series("buildings/pump_flow_m3_per_h", "b07") == [(3, 10.0)]
    assert views.buffered_series("buildings/stored_energy_gj", "b07") == [(3, 1.0)]
    assert views.buffered("buildings/b07/mode") == [(3, "cooling")]
    assert views.buffered("buildings/b07/solver_status") == [(3, "optimal (local only)")]
    assert views.buildings == ["b07"]


def test_modes_follow_the_binaries():
    assert [layout.building_mode(1, 0), layout.building_mode(0, 1), layout.building_mode(0, 0)] == [
        "heating",
        "cooling",
        "storing",
    ]


def test_wells_are_points_with_thermal_radius_and_kind_colour(views):
    wells = [
        m.WellState(
            well_id="b01-warm",
            building_id="b01",
            kind="warm",
            x_m=100,
            y_m=200,
            temp_c=16,
            thermal_radius_m=48.9,
            thermal_radius_field_m=40.0,
        ),
        m.WellState(well_id="w2", building_id="b02", kind="cold", x_m=300, y_m=200, temp_c=8, thermal_radius_m=0.0),
    ]
    views.log(
        m.AquiferState(
            sender="aquifer",
            period=2,
            wells=wells,
            subsurface_use_fraction=0.1,
            energy_balance_error=0.0,
            ambient_temp_c=12.0,
            **ENV,
        )
    )
    assert views.buffered("kpi/active_wells") == [(2, 2)]  # maps the queued batch
    rows = views.buf.rows["aquifer/map/wells"]
    assert rows.fields["positions"] == [(100, 200), (300, 200)]
    assert rows.fields["radii"] == [48.9, 1.0]  # a zero radius is drawn at 1 m
    assert rows.fields["colors"] == [colours.WARM_RGBA, colours.COLD_RGBA]
    assert rows.fields["labels"] == ["b01-warm", "b02 w2"]
    assert views.buffered("kpi/active_wells") == [(2, 2)]
    assert views.buffered("kpi/subsurface_use_fraction") == [(2, 0.1)]
    assert views.buffered_series("wells/well_temp_c", "b01-warm") == [(2, 16.0)]
    assert views.buffered_series("wells/thermal_radius_m", "b01-warm") == [(2, 48.9)]


def test_decision_gives_rounds_residuals_and_tightest_constraints(views):
    binding = [m.ConstraintReport(name=f"c{i}", value=float(i), limit=10.0, unit="K") for i in range(7)]
    views.log(
        m.Decision(
            sender="coord",
            period=4,
            rounds_used=3,
            accepted_u_m3_per_h={"b01": 1.0},
            primal_residual=0.2,
            dual_residual=0.1,
            binding=binding,
            **ENV,
        )
    )
    assert views.buffered("coordinator/rounds_used") == [(4, 3)]
    assert views.buffered("coordinator/primal_residual") == [(4, 0.2)]
    assert views.buffered("coordinator/tightest") == [(4, [0.6, 0.5, 0.4, 0.3, 0.2])]
    ((week, (text, level)),) = views.buffered("log/coordinator")
    assert week == 4 and "c6 6/10 K" in text and "c1" not in text and level == "INFO"


def test_round_residuals_carry_a_run_wide_round_index(views):
    def clock(k):
        return m.Clock(sender="coord", period=k, period_h=168.0, horizon=4, agents=["b01"], periods_total=9, **ENV)

    def rnd(k, r):
        return m.Round(sender="coord", period=k, round=r, rho=1.0, primal_residual=1.0 / r, **ENV)

    for msg in (clock(0), rnd(0, 1), rnd(0, 2), clock(1), rnd(1, 1)):
        views.log(msg)
    col = views.buf.columns["coordinator/rounds/primal_residual"]
    assert col.weeks == [0, 0, 1] and col.rounds == [1, 2, 3]


class _Spy:
    """A recording stream that also keeps what was logged with ``log`` and ``send_columns``."""

    def __init__(self, rec):
        self._rec = rec
        self.logged: list[tuple[str, tuple, bool]] = []
        self.sent: list[tuple[str, dict[str, list]]] = []

    def log(self, path, *archetypes, static=False):
        self.logged.append((path, archetypes, static))
        return self._rec.log(path, *archetypes, static=static)

    def send_columns(self, path, indexes, columns):
        indexes, columns = list(indexes), list(columns)
        got = {t.timeline_name(): t.as_arrow_array().to_pylist() for t in indexes}
        got.update({str(c.component_descriptor()): c.as_arrow_array().to_pylist() for c in columns})
        self.sent.append((path, got))
        return self._rec.send_columns(path, indexes=indexes, columns=columns)

    def __getattr__(self, name):
        return getattr(self._rec, name)


def _component(archetypes, name):
    for a in archetypes:
        batch = getattr(a, name, None)
        if batch is not None:
            return batch.as_arrow_array().to_pylist()
    raise KeyError(name)


def test_field_is_placed_in_world_metres_with_a_legend(tmp_path):
    rec = blueprint.new_recording()
    out = tmp_path / "field.rrd"
    rec.save(str(out))
    spy = _Spy(rec)
    views = v.GridViews(spy)
    arr = np.zeros((10, 20), dtype=np.float32)
    arr[0, 0] = 3.0  # row 0 is y_min
    views.log(m.AquiferField.from_array(arr, (0.0, 1000.0, -500.0, 0.0), sender="aquifer", period=0, **ENV))
    assert views.buffered("aquifer/delta_t_max_k") == [(0, 3.0)]
    assert views.field_extent_m == (0.0, 1000.0, -500.0, 0.0)
    views.flush()
    ((_, placement, _),) = [x for x in spy.logged if x[0] == "aquifer/map/field" and not x[2]]
    # pixel (c, r) -> (x_min + c * 50 m, y_min + r * 50 m): 20 x 10 cells over 1000 m x 500 m
    assert _component(placement, "translation") == [[0.0, -500.0, 0.0]]
    assert _component(placement, "scale") == [[50.0, 50.0, 1.0]]
    ((_, image),) = [x for x in spy.sent if x[0] == "aquifer/map/field"]
    assert image["week"] == [0]
    ((fmt,),) = image["Image:format"]
    assert (fmt["width"], fmt["height"]) == (20, 10)
    ((buffer,),) = image["Image:buffer"]
    pixels = np.frombuffer(bytes(buffer), dtype=np.uint8).reshape(10, 20, 3)
    assert tuple(pixels[0, 0]) == tuple(colours.diverging_rgb(np.array(3.0), colours.DEFAULT_FIELD_SCALE_K))
    assert tuple(pixels[5, 5]) == tuple(colours.diverging_rgb(np.array(0.0), colours.DEFAULT_FIELD_SCALE_K))
    # the map is y-flipped (north up); the colour bar then runs from -scale at y_min to +scale at y_max
    ((_, flip, static),) = [x for x in spy.logged if x[0] == "aquifer/map"]
    assert static and _component(flip, "scale") == [[1.0, -1.0, 1.0]]
    ((_, bar, _),) = [x for x in spy.logged if x[0] == "aquifer/map/legend"]
    bar_pixels = np.frombuffer(bytes(_component(bar, "buffer")[0]), dtype=np.uint8).reshape(-1, 3)
    assert bar_pixels[0][2] > bar_pixels[0][0] and bar_pixels[-1][0] > bar_pixels[-1][2]  # blue at y_min, red at y_max
    ((_, legend, static),) = [x for x in spy.logged if x[0] == "aquifer/map/legend_labels"]
    labels, positions = _component(legend, "labels"), _component(legend, "positions")
    assert static and labels[0] == "+6.0 K" and labels[-1] == "-6.0 K"
    assert positions[0][1] == pytest.approx(0.0) and positions[-1][1] == pytest.approx(-500.0)
    views.close()
    rec.disconnect()
    rrd_verify(out)
    paths = rrd_entity_paths(out)
    assert {"/aquifer/map", "/aquifer/map/field", "/aquifer/map/legend", "/aquifer/map/legend_labels"} <= paths


def test_a_whole_run_makes_a_verified_recording_with_every_entity(tmp_path):
    rec = blueprint.new_recording()
    out = tmp_path / "run.rrd"
    rec.save(str(out))
    views = v.GridViews(rec)
    n = views.log_many(msg for _, msg in synthetic_run(buildings=4, periods=3, max_rounds=2))
    views.close()
    rec.disconnect()
    assert n > 50 and views.counts["Applied"] == 12
    rrd_verify(out)
    paths = rrd_entity_paths(out)
    expected = {
        "/aquifer/map/field",
        "/aquifer/map/wells",
        "/aquifer/map/reach",
        "/kpi/active_wells",
        "/kpi/ghg_reduction_pct",
        "/kpi/subsurface_use_fraction",
        "/coordinator/rounds_used",
        "/coordinator/primal_residual",
        "/coordinator/tightest",
        "/log/permits",
        "/log/run",
    }
    expected |= {
        f"/buildings/{q}"
        for q in (
            "demand_gj",
            "delivered_heat_gj",
            "delivered_cold_gj",
            "backup_gj",
            "stored_energy_gj",
            "pump_flow_m3_per_h",
            "solve_ms",
        )
    }
    expected |= {"/wells/well_temp_c", "/wells/thermal_radius_m"}
    for b in building_ids(4):
        expected |= {f"/buildings/{b}/mode", f"/buildings/{b}/solver_status"}  # state lanes: one per building
    assert expected <= paths, sorted(expected - paths)
    assert paths == {"/" + p for p in views.entities}
    # one series per building in the multi-instance entities, named by the building
    content = rrd_content(out)
    assert content["/buildings/demand_gj"]["SeriesLines:names"]["static"][-1] == building_ids(4)
    rows = content["/buildings/demand_gj"]["Scalars:scalars"]["temporal"]
    assert [dict((k, t) for k, t in row[:-1])["week"] for row in rows] == [0, 1, 2]
    assert all(len(row[-1]) == 4 for row in rows)


def test_data_lives_on_the_messages_own_timelines(tmp_path):
    rec = blueprint.new_recording()
    out = tmp_path / "t.rrd"
    rec.save(str(out))
    views = v.GridViews(rec, send_blueprint=False)  # the blueprint store has its own timelines
    views.log_many(msg for _, msg in synthetic_run(buildings=2, periods=2, max_rounds=1, seed=3))
    views.close()
    rec.disconnect()
    assert rrd_indexes(out) == {"week", "wall_time", "coord_round"}  # no log_time / log_tick


def _views_of(container):
    for part in container.contents:
        if hasattr(part, "kind") and hasattr(part, "grid_columns"):  # a container
            yield from _views_of(part)
        else:
            yield part


def test_blueprint_shows_every_building_at_once():
    bp = blueprint.default_blueprint(["b01", "b02"])
    views = list(_views_of(bp.root_container))
    by_name = {str(view.name): view for view in views}
    demand = next(view for name, view in by_name.items() if name.startswith("Demand"))
    assert list(demand.contents) == ["+ /buildings/demand_gj"]
    assert not demand.visualizer_overrides  # every building's line is visible
    kinds = {type(view).__name__ for view in views}
    assert {"Spatial2DView", "TimeSeriesView", "StateTimelineView", "TextLogView"} <= kinds
    origins = {str(view.origin) for view in views}
    assert "/aquifer" in origins  # the parent of the y-flipped /aquifer/map


def test_documented_entity_paths_cover_what_is_logged():
    documented = {p for p, _ in catalogue.ENTITY_PATHS}
    views = v.GridViews(blueprint.new_recording(), send_blueprint=False, layout=_LAYOUT)
    views.log_many(msg for _, msg in synthetic_run(buildings=2, periods=3, max_rounds=2))
    views._emit_ghg(before=None)
    assert {
        "aquifer/map/plots",
        "aquifer/map/spacing_opposite",
        "wells/extract_temp_c",
        "buildings/demand_gj",
        "buildings/b01/mode",
    } <= views.entities
    for path in views.entities:
        generic = path
        parts = path.split("/")
        if parts[0] == "buildings" and len(parts) == 3:  # buildings/<b>/<state>
            parts[1] = "<b>"
            generic = "/".join(parts)
        assert generic in documented, path
        assert parts[0] in catalogue.ROOTS


# --------------------------------------------------------------------------- the live view's consumer loop


def test_live_view_logs_valid_samples_drops_invalid_ones_and_ends_after_run_end(tmp_path):
    import queue

    from grid.runtime.proc import StopFlag
    from grid.viewer.live_view import run_view

    inbox: queue.Queue = queue.Queue()
    items = list(synthetic_run("live1", buildings=2, periods=2))
    for key, msg in items[:5]:
        inbox.put((key, msg.to_bytes()))
    inbox.put(("ates/live1/agents/b01/plan", b"{not json"))  # invalid: dropped and counted
    inbox.put(("ates/live1/agents/b01/plan", items[0][1].to_bytes()))  # a PermitRequest on a Plan key
    inbox.put(("ates/live1/something/else", b"x"))  # not a message key: ignored
    for key, msg in items[5:]:
        inbox.put((key, msg.to_bytes()))
    rrd = tmp_path / "recording.rrd"
    stats = run_view(inbox, StopFlag(), "live1", rrd, linger_s=0.2, stats_file=str(tmp_path / "live.json"))
    assert stats.logged == len(items) and stats.ignored == 1
    assert stats.dropped_invalid == {"ates/live1/agents/b01/plan": 2}
    saved = __import__("json").loads((tmp_path / "live.json").read_text())
    assert saved["logged"] == len(items) and saved["dropped_invalid"] == {"ates/live1/agents/b01/plan": 2}
    rrd_verify(rrd)
    assert {"/buildings/demand_gj", "/buildings/b02/mode"} <= rrd_entity_paths(rrd)


def test_compacting_a_broken_rrd_keeps_the_original(tmp_path):
    from grid.viewer.live_view import compact_rrd

    bad = tmp_path / "recording.rrd"
    bad.write_bytes(b"not an rrd at all")
    assert compact_rrd(bad, timeout_s=20.0) is False
    assert bad.read_bytes() == b"not an rrd at all"
    assert not (tmp_path / "recording.rrd.optimizing").exists()


def test_field_placement_is_logged_again_only_when_the_grid_changes():
    spy = _Spy(blueprint.new_recording())
    views = v.GridViews(spy, send_blueprint=False)
    for k, extent in enumerate([(0.0, 100.0, 0.0, 100.0)] * 3 + [(0.0, 200.0, 0.0, 100.0)]):
        views.log(m.AquiferField.from_array(np.zeros((4, 4)), extent, sender="aquifer", period=k, **ENV))
    views.flush()
    placements = [
        _component(arch, "scale") for path, arch, static in spy.logged if path == "aquifer/map/field" and not static
    ]
    assert placements == [[[25.0, 25.0, 1.0]], [[50.0, 25.0, 1.0]]]
    ((_, images),) = [x for x in spy.sent if x[0] == "aquifer/map/field"]
    assert images["week"] == [0, 1, 2, 3]  # every snapshot, one column


def _snapshot(views: v.GridViews) -> dict:
    views._emit_ghg(before=None)
    cols = {p: (c.weeks, c.walls, c.values, c.rounds) for p, c in views.buf.columns.items()}
    rows = {p: (r.weeks, r.walls, r.lengths, r.fields) for p, r in views.buf.rows.items()}
    # the rows the multi-instance series would send (periods, wall times, values by instance; NaN as None)
    multi = {p: [a.tolist() for a in x.take(None)] for p, x in views.buf.multi.items()}
    multi = {p: (k, t, [[None if math.isnan(c) else c for c in r] for r in d]) for p, (k, t, d) in multi.items()}
    return {"columns": cols, "rows": rows, "multi": multi, "buildings": views.buildings, "wells": views.wells}


def test_batched_mapping_equals_one_message_at_a_time():
    """Plans, Applied and AquiferState are mapped in batches; draining after every message gives the same."""
    items = [msg for _, msg in synthetic_run(buildings=3, periods=4, max_rounds=2, seed=5)]
    one_by_one = v.GridViews(blueprint.new_recording(), send_blueprint=False)
    for msg in items:
        one_by_one.log(msg)
        one_by_one._drain()
    batched = v.GridViews(blueprint.new_recording(), send_blueprint=False)
    batched.log_many(items)
    assert _snapshot(batched) == _snapshot(one_by_one)
    assert batched.counts == one_by_one.counts and batched.counts["Applied"] == 12


def test_fast_columns_equal_rerun_archetype_columns():
    """flush() builds scalar and time columns as Arrow arrays itself; they equal what the archetype API builds."""
    import pyarrow as pa
    import rerun as rr

    values = [0.5, -1.0, 2.25]
    weeks, walls = [3, 4, 5], [1_797_174_002_971_451_602, 1_797_174_002_971_451_700, 1_797_174_002_971_452_000]
    ours = rr.ComponentColumn(rr.Scalars.descriptor_scalars(), arrow_columns.ArrowBatch(pa.array(np.array(values))))
    (theirs,) = list(rr.Scalars.columns(scalars=np.array(values)))
    assert ours.component_descriptor() == theirs.component_descriptor()
    assert ours.as_arrow_array().equals(theirs.as_arrow_array())
    week, wall = arrow_columns.time_columns(weeks, walls)
    ref_week = rr.TimeColumn(catalogue.TIMELINE_WEEK, sequence=weeks)
    ref_wall = rr.TimeColumn(catalogue.TIMELINE_WALL, timestamp=np.array(walls, dtype="datetime64[ns]"))
    assert (week.timeline_name(), wall.timeline_name()) == (ref_week.timeline_name(), ref_wall.timeline_name())
    assert week.as_arrow_array().equals(ref_week.as_arrow_array())
    assert wall.as_arrow_array().equals(ref_wall.as_arrow_array())


def test_packed_rows_keep_values_and_colour_bytes():
    xy = arrow_columns.packed("positions", [(1.0, 2.0), (3.5, -4.0)])
    assert xy.dtype == np.float32 and xy.tolist() == [[1.0, 2.0], [3.5, -4.0]]
    rgba = arrow_columns.packed("colors", [colours.WARM_RGBA, colours.COLD_RGBA])
    assert rgba.dtype == np.uint8 and rgba.tolist() == [list(colours.WARM_RGBA), list(colours.COLD_RGBA)]
    assert arrow_columns.packed("labels", ["a", "b"]) == ["a", "b"]
    assert arrow_columns.packed("colors", [(1, 2, 3), (1, 2, 3, 4)]) == [(1, 2, 3), (1, 2, 3, 4)]


# --------------------------------------------------------------------------- wells built during the run, permits


def _well(wid: str, bid: str, kind: str, x: float, y: float, **kw) -> m.WellState:
    return m.WellState(well_id=wid, building_id=bid, kind=kind, x_m=x, y_m=y, temp_c=12.0, **kw)


def _state(period: int, wells: list[m.WellState], **kw) -> m.AquiferState:
    return m.AquiferState(
        sender="aquifer",
        period=period,
        wells=wells,
        subsurface_use_fraction=0.0,
        energy_balance_error=0.0,
        ambient_temp_c=12.0,
        wall_time_ns=10_000 + period,
        **ENV,
        **kw,
    )


def _rows_by_week(spy: _Spy, path: str, component: str) -> dict[int, list]:
    """What ``send_columns`` gave Rerun for ``path``: week -> that row's instances of ``component``."""
    out: dict[int, list] = {}
    for sent_path, got in spy.sent:
        if sent_path == path:
            for week, row in zip(got["week"], got[component]):
                assert week not in out, f"{path}: two rows at week {week}"
                out[week] = row
    return out


def _latest_at(rows: dict[int, list], week: int) -> list | None:
    """The row Rerun shows at ``week`` (the latest one at or before it), None before the first."""
    before = [k for k in rows if k <= week]
    return rows[max(before)] if before else None


def test_a_well_built_mid_run_is_on_the_map_from_then_on_and_only_once(tmp_path):
    rec = blueprint.new_recording()
    out = tmp_path / "late.rrd"
    rec.save(str(out))
    spy = _Spy(rec)
    views = v.GridViews(spy, layout=_LAYOUT)
    items = [msg for _, msg in synthetic_run(buildings=3, periods=5, late_from_period=2)]
    late_positions = {
        (round(w.x_m, 1), round(w.y_m, 1))
        for x in items
        if x.TYPE == "AquiferState"
        for w in x.wells
        if w.building_id == "b03"
    }
    assert len(late_positions) == 2
    views.log_many(items)
    views.close()
    rec.disconnect()
    rrd_verify(out)
    wells = _rows_by_week(spy, "aquifer/map/wells", "Points2D:positions")
    labels = _rows_by_week(spy, "aquifer/map/well_labels", "Points2D:labels")
    rings = _rows_by_week(spy, "aquifer/map/spacing_opposite", "Ellipses2D:centers")
    assert sorted(wells) == [0, 1, 2, 3, 4]
    for week in range(5):
        shown = [(round(x, 1), round(y, 1)) for x, y in _latest_at(wells, week)]
        assert len(shown) == len(set(shown)), (week, shown)  # no well twice
        assert (late_positions <= set(shown)) == (week >= 2), (week, shown)
        assert not (late_positions & set(shown)) or week >= 2
        names = _latest_at(labels, week)
        assert ("b03-warm" in names) == (week >= 2) and len(names) == len(set(names)) == len(shown)
        centers = [(round(x, 1), round(y, 1)) for x, y in _latest_at(rings, week)]
        assert (late_positions <= set(centers)) == (week >= 2) and len(centers) == len(shown)
    assert sorted(labels) == sorted(rings) == [0, 2]  # labels and rings only when the set changes


def test_a_well_listed_twice_is_drawn_and_counted_once(views, caplog):
    w = _well("b01-warm", "b01", "warm", 100.0, 100.0, thermal_radius_m=30.0)
    with caplog.at_level("WARNING", logger="grid.viewer.aquifer_panel"):
        views.log(_state(0, [w, w, _well("b01-cold", "b01", "cold", 300.0, 100.0)]))
        assert views.buffered("kpi/active_wells") == [(0, 2)]
    assert views.buf.rows["aquifer/map/wells"].fields["positions"] == [(100.0, 100.0), (300.0, 100.0)]
    assert views.buffered_series("wells/well_temp_c", "b01-warm") == [(0, 12.0)]
    assert "b01-warm" in caplog.text


def test_spacing_rings_use_the_policy_and_the_granted_design_radius():
    views = v.GridViews(blueprint.new_recording(), send_blueprint=False, layout=_LAYOUT)
    views.log(
        m.PermitReply(
            sender="coord",
            period=0,
            agent_id="b01",
            request_no=0,
            granted=True,
            warm_well_id="b01-warm",
            cold_well_id="b01-cold",
            warm_xy_m=(100.0, 100.0),
            cold_xy_m=(300.0, 100.0),
            thermal_radius_m=40.0,
            active_from_period=1,
            **ENV,
        )
    )
    views.log(
        _state(
            1,
            [
                _well("b01-warm", "b01", "warm", 100.0, 100.0),
                _well("b01-cold", "b01", "cold", 300.0, 100.0),
                _well("x-warm", "b09", "warm", 900.0, 900.0),
            ],
        )
    )  # no reply seen: the scenario's design R_th
    views._drain()
    opp, same = views.buf.rows["aquifer/map/spacing_opposite"], views.buf.rows["aquifer/map/spacing_same"]
    assert opp.weeks == [1] and opp.fields["centers"] == [(100.0, 100.0), (300.0, 100.0), (900.0, 900.0)]
    assert opp.fields["half_sizes"] == [(120.0, 120.0), (120.0, 120.0), (pytest.approx(152.7), pytest.approx(152.7))]
    # around a warm well the ring of the cold-well rule (cold colour), around a cold well the warm colour
    assert [c[:3] for c in opp.fields["colors"]] == [
        colours.COLD_RGBA[:3],
        colours.WARM_RGBA[:3],
        colours.COLD_RGBA[:3],
    ]
    assert same.fields["half_sizes"][:2] == [(40.0, 40.0)] * 2  # d_same = 1
    assert [c[:3] for c in same.fields["colors"]] == [
        colours.WARM_RGBA[:3],
        colours.COLD_RGBA[:3],
        colours.WARM_RGBA[:3],
    ]


def test_without_the_scenario_there_are_no_rings_or_plots(views, tmp_path):
    assert layout.RunLayout.from_run_dir(tmp_path) == layout.RunLayout()
    views.log(_state(0, [_well("b01-warm", "b01", "warm", 100.0, 100.0, thermal_radius_m=30.0)]))
    views.flush()
    assert "aquifer/map/wells" in views.entities
    assert not {"aquifer/map/spacing_opposite", "aquifer/map/spacing_same", "aquifer/map/plots"} & views.entities


def test_run_layout_comes_from_the_runs_scenario_json(tmp_path):
    import json

    from grid.protocol.scenario import load_scenario

    sc = load_scenario("city-smoke")
    (tmp_path / "scenario.json").write_text(json.dumps(sc.to_dict()))
    lay = layout.RunLayout.from_run_dir(tmp_path)
    assert lay.spacing_factor == sc.buildings.spacing_factor and lay.same_kind_factor == sc.buildings.same_kind_factor
    assert lay.design_radius_m == pytest.approx(sc.design_radius_m)
    assert [bid for bid, _ in lay.plots_m] == sc.building_ids
    assert [box for _, box in lay.plots_m] == [tuple(s.plot_m) for s in sc.sites]
    (tmp_path / "scenario.json").write_text("{not json")
    assert layout.RunLayout.from_run_dir(tmp_path) == layout.RunLayout()


def test_plots_are_drawn_as_closed_rectangles(tmp_path):
    spy = _Spy(blueprint.new_recording())
    views = v.GridViews(spy, send_blueprint=False, layout=_LAYOUT)
    views.log(
        m.Clock(sender="coord", period=0, period_h=168.0, horizon=4, agents=["b01", "b02"], periods_total=4, **ENV)
    )
    ((_, plots, static),) = [x for x in spy.logged if x[0] == "aquifer/map/plots"]
    strips = _component(plots, "strips")
    assert static and _component(plots, "labels") == ["b01", "b02"]
    assert strips[0] == [[0.0, 0.0], [500.0, 0.0], [500.0, 1000.0], [0.0, 1000.0], [0.0, 0.0]]
    ((_, (policy, _)),) = [row for row in views.buffered("log/run") if "spacing policy" in row[1][0]]
    assert "d = 3" in policy and "d_same = 1" in policy and "153 m (opposite kind)" in policy


def test_permit_requests_grants_and_denials_show_in_the_event_log(views):
    views.log(m.PermitRequest(sender="b03", period=0, agent_id="b03", request_no=0, design_volume_m3=100_000.0, **ENV))
    views.log(
        m.PermitReply(
            sender="coord",
            period=0,
            agent_id="b03",
            request_no=0,
            granted=False,
            reason="no site among 40 tried keeps the spacing policy",
            sites_tried=40,
            **ENV,
        )
    )
    views.log(
        m.PermitRequest(
            sender="b03",
            period=6,
            agent_id="b03",
            request_no=1,
            design_volume_m3=80_000.0,
            warm_xy_m=(700.0, 450.0),
            cold_xy_m=(790.0, 285.0),
            **ENV,
        )
    )
    views.log(
        m.PermitReply(
            sender="coord",
            period=6,
            agent_id="b03",
            request_no=1,
            granted=True,
            warm_well_id="b03-2-warm",
            cold_well_id="b03-2-cold",
            warm_xy_m=(705.15, 446.91),
            cold_xy_m=(792.26, 285.38),
            thermal_radius_m=50.917,
            active_from_period=8,
            sites_tried=1,
            **ENV,
        )
    )
    (w0, (ask, l0)), (w1, (denied, l1)), (w2, (ask2, _)), (w3, (granted, l3)) = views.buffered("log/permits")
    assert [w0, w1, w2, w3] == [0, 0, 6, 6]
    assert "b03" in ask and "100000 m³" in ask and "request 0" in ask and l0 == "INFO"
    assert "denied" in denied and "no site among 40 tried" in denied and "40 sites tried" in denied and l1 == "WARN"
    assert "80000 m³" in ask2 and "(700, 450) m" in ask2 and "(790, 285) m" in ask2
    assert l3 == "INFO" and "granted" in granted and "request 1" in granted
    assert "b03-2-warm at (705, 447) m" in granted and "b03-2-cold at (792, 285) m" in granted
    assert "R_th 51 m" in granted and "pumps from period 8" in granted and "1 site tried" in granted


def test_extraction_temperatures_ground_energy_and_doublets_are_logged(views):
    wells = [
        m.WellFlow(well_id="b01-warm", kind="warm", flow_m3_per_h=-50.0, inj_temp_c=12.0, extract_temp_c=15.5),
        m.WellFlow(well_id="b01-cold", kind="cold", flow_m3_per_h=50.0, inj_temp_c=8.0),
        m.WellFlow(well_id="b01-2-warm", kind="warm", flow_m3_per_h=-50.0, inj_temp_c=12.0, extract_temp_c=14.0),
    ]
    views.log(_applied("b01", 3, wells=wells, ground_energy_gj=280.9, unmet_gj=1.5, doublets=2))
    views.log(_applied("b01", 4, wells=wells[:1], ground_energy_gj=0.0, doublets=2))
    assert views.buffered_series("wells/extract_temp_c", "b01-warm") == [(3, 15.5), (4, 15.5)]
    assert views.buffered_series("wells/extract_temp_c", "b01-2-warm") == [(3, 14.0)]
    assert views.buffered_series("wells/extract_temp_c", "b01-cold") == []  # injecting: nothing drawn
    assert views.buffered_series("buildings/ground_energy_gj", "b01") == [(3, 280.9), (4, 0.0)]
    assert views.buffered_series("buildings/unmet_gj", "b01") == [(3, 1.5), (4, 0.0)]
    assert views.buffered_series("buildings/doublets", "b01") == [(3, 2), (4, 2)]


def test_signed_recovery_efficiencies_of_wells_and_systems_are_logged(views):
    w = _well("b01-warm", "b01", "warm", 100.0, 100.0, recovery_efficiency=-0.25, recovery_efficiency_year=0.4)
    views.log(
        _state(
            5,
            [w],
            systems=[
                m.SystemState(building_id="b01", doublets=1, recovery_efficiency=-0.1),
                m.SystemState(building_id="b02", doublets=0),
            ],
        )
    )
    assert views.buffered_series("wells/recovery_efficiency", "b01-warm") == [(5, -0.25)]
    assert views.buffered_series("wells/recovery_efficiency_year", "b01-warm") == [(5, 0.4)]
    assert views.buffered_series("buildings/system_recovery_efficiency", "b01") == [(5, -0.1)]
    assert views.buffered_series("buildings/system_recovery_efficiency", "b02") == []
    assert views.buffered("kpi/mean_recovery_efficiency") == [(5, -0.25)]


def _matches(filters: list[str], path: str) -> bool:
    """Rerun's include filters of the default blueprint: exact paths or a ``/**`` subtree."""
    path = "/" + path
    for f in filters:
        f = f.removeprefix("+ ")
        if f == path or (f.endswith("/**") and (path + "/").startswith(f[:-2])):
            return True
    return False


def test_blueprint_has_separate_well_temperature_extraction_and_radius_views():
    views = v.GridViews(blueprint.new_recording(), send_blueprint=False)
    views.log_many(msg for _, msg in synthetic_run(buildings=3, periods=4, late_from_period=2))
    views._drain()
    bp = blueprint.default_blueprint(views.buildings)
    by_name = {str(view.name): list(view.contents) for view in _views_of(bp.root_container)}
    temps = by_name[blueprint.WELL_TEMP_VIEW]
    drawn = by_name[blueprint.EXTRACT_TEMP_VIEW]
    radii = by_name[blueprint.RADIUS_VIEW]
    kinds = {"well_temp_c": temps, "extract_temp_c": drawn, "thermal_radius_m": radii}
    per_well = [p for p in views.entities if p.startswith("wells/")]
    assert {p.split("/")[1] for p in per_well} >= set(kinds)
    for path in per_well:
        quantity = path.split("/")[1]
        for name, filters in kinds.items():
            # each per-well entity is in the view of its quantity and in no other of the three
            assert _matches(filters, path) == (name == quantity), (path, name)
    assert not any(_matches(radii, p) for p in views.entities if not p.startswith("wells/thermal_radius_m"))
    assert len(by_name) == len(list(_views_of(bp.root_container)))  # view names are unique


def test_the_forecast_is_drawn_beside_the_demand_when_the_applied_carries_it():
    def run(with_forecast: bool):
        views = v.GridViews(blueprint.new_recording(), send_blueprint=False, layout=_LAYOUT)
        msgs = []
        for _, msg in synthetic_run(buildings=2, periods=3, max_rounds=1):
            if with_forecast and isinstance(msg, m.Applied):
                msg = msg.model_copy(update=dict(forecast_gj=0.8 * msg.demand_gj))
            msgs.append(msg)
        views.log_many(msgs)
        views._emit_ghg(before=None)  # maps the queued messages
        return views.entities

    assert "buildings/forecast_gj" in run(True)
    assert "buildings/forecast_gj" not in run(False)  # a log from before forecasts


def test_outdoor_temperature_and_peak_hours_are_in_the_recording(tmp_path):
    rec = blueprint.new_recording()
    out = tmp_path / "weather.rrd"
    rec.save(str(out))
    views = v.GridViews(rec, layout=_LAYOUT)
    msgs = []
    for _, msg in synthetic_run(buildings=2, periods=3, max_rounds=1):
        if isinstance(msg, m.Applied):
            msg = msg.model_copy(
                update=dict(
                    forecast_gj=0.8 * msg.demand_gj,
                    outdoor_temp_c=5.0 + msg.period,
                    heat_peak_gj_per_h=1.5,
                    cool_peak_gj_per_h=0.5,
                )
            )
        msgs.append(msg)
    views.log_many(msgs)
    views.close()
    rec.disconnect()
    rrd_verify(out)
    paths = rrd_entity_paths(out)
    new = {"/kpi/outdoor_temp_c", "/buildings/heat_peak_gj_per_h", "/buildings/cool_peak_gj_per_h"}
    assert new | {"/buildings/forecast_gj", "/buildings/demand_gj"} <= paths
    documented = {p for p, _ in catalogue.ENTITY_PATHS}
    assert {p.lstrip("/") for p in new} <= documented
    # one outdoor temperature per period (every building carries the same), the value sent
    rows = rrd_content(out)["/kpi/outdoor_temp_c"]["Scalars:scalars"]["temporal"]
    by_week = [(dict((k, t) for k, t in row[:-1])["week"], row[-1]) for row in rows]
    assert [w for w, _ in by_week] == [0, 1, 2]
    assert [list(x) for _, x in by_week] == [[5.0], [6.0], [7.0]]
    # the blueprint shows them
    bp_views = {str(view.name) for view in _views_of(blueprint.default_blueprint(["b01", "b02"]).root_container)}
    assert {"Outdoor temperature [°C]", "Peak heating hour [GJ/h]", "Peak cooling hour [GJ/h]"} <= bp_views
