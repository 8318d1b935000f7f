"""The Rerun views: colour scale, GHG accounting, what each message becomes, the saved recording."""

from __future__ import annotations

import numpy as np
import pytest

from grid import messages as m
from grid import views as v
from grid.kpis import ghg_t

from tests.mcap_fixtures import building_ids, rrd_entity_paths, rrd_indexes, rrd_verify, synthetic_run

ENV = dict(run_id="r1", sim_time_h=0.0)


def _applied(bid: str, period: int, **kw) -> m.Applied:
    base = dict(sender=bid, period=period, agent_id=bid, u_m3_per_h=10.0, wells=[], demand_gj=10.0,
                delivered_heat_gj=8.0, delivered_cold_gj=0.0, backup_gj=2.0, electricity_gj=2.0, q_s_gj=1.0,
                s_h=1, s_n=0, status="optimal", solve_ms=5.0, wall_time_ns=1_000 + period)
    base.update(kw)
    return m.Applied(**ENV, **base)


@pytest.fixture()
def views():
    rec = v.new_recording()  # no sink: logging goes nowhere, the buffers are inspected
    return v.GridViews(rec, send_blueprint=False)


def test_diverging_scale_runs_blue_white_red_and_clips():
    rgb = v.diverging_rgb(np.array([[-100.0, -6.0, 0.0, 6.0, 100.0]]), 6.0)
    assert rgb.shape == (1, 5, 3) and rgb.dtype == np.uint8
    cold, neg, mid, pos, hot = rgb[0].astype(int)
    assert (cold == neg).all() and (hot == pos).all()  # clipped at the scale
    assert cold[2] > cold[0] and hot[0] > hot[2]  # blue end, red end
    assert mid.min() > 230  # near white at 0 K
    with pytest.raises(ValueError):
        v.diverging_rgb(np.zeros(3), 0.0)


def test_ghg_accounting_is_the_runs_kpi_accounting():
    f = v.GhgFactors()
    for demand, backup, elec in [(10.0, 2.0, 1.5), (-8.0, 1.0, 0.5), (0.0, 0.0, 0.0)]:
        ates_kg, ref_kg = v.ghg_kg(demand, backup, elec, f)
        emitted_t, reference_t = ghg_t(demand, backup, elec, f)
        assert ates_kg == pytest.approx(1000 * emitted_t) and ref_kg == pytest.approx(1000 * reference_t)
    # heat from a 0.92 boiler on gas at 0.185 kg/kWh: 1 GJ = 277.8 kWh of heat
    _, ref_kg = v.ghg_kg(1.0, 0.0, 0.0, f)
    assert ref_kg == pytest.approx(1e9 / 3.6e6 / 0.92 * 0.185)


def test_ghg_factors_come_from_scenario_json(tmp_path):
    (tmp_path / "scenario.json").write_text('{"ghg": {"electricity_kg_co2_per_kwh": 0.5, "chiller_eer": 4}}')
    f = v.GhgFactors.from_run_dir(tmp_path)
    assert f.electricity_kg_co2_per_kwh == 0.5 and f.chiller_eer == 4.0 and f.gas_kg_co2_per_kwh == 0.185
    assert v.GhgFactors.from_run_dir(tmp_path / "missing") == v.GhgFactors()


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
    _, ref_kg = v.ghg_kg(10.0, 0.0, 0.0)
    assert views.buffered("kpi/ghg_saved_t")[-1] == (1, pytest.approx(2 * ref_kg / 1000))


def test_applied_becomes_per_building_series_and_states(views):
    views.log(_applied("b07", 3, s_h=0, s_n=1, demand_gj=-4.0, status="optimal", local_only=True))
    assert views.buffered("buildings/b07/demand_gj") == [(3, -4.0)]
    assert views.buffered("buildings/b07/pump_flow_m3_per_h") == [(3, 10.0)]
    assert views.buffered("buildings/b07/stored_energy_gj") == [(3, 1.0)]
    assert views.buffered("buildings/b07/mode") == [(3, "cooling")]
    assert views.buffered("buildings/b07/solver_status") == [(3, "optimal (local only)")]
    assert views.buildings == ["b07"]


def test_modes_follow_the_binaries():
    assert [v.building_mode(1, 0), v.building_mode(0, 1), v.building_mode(0, 0)] == ["heating", "cooling", "storing"]


def test_wells_are_points_with_thermal_radius_and_kind_colour(views):
    wells = [
        m.WellState(well_id="b01-warm", building_id="b01", kind="warm", x_m=100, y_m=200, temp_c=16,
                    thermal_radius_m=48.9, thermal_radius_field_m=40.0),
        m.WellState(well_id="w2", building_id="b02", kind="cold", x_m=300, y_m=200, temp_c=8,
                    thermal_radius_m=0.0),
    ]
    views.log(m.AquiferState(sender="aquifer", period=2, wells=wells, subsurface_use_fraction=0.1,
                             energy_balance_error=0.0, ambient_temp_c=12.0, **ENV))
    assert views.buffered("kpi/active_wells") == [(2, 2)]  # maps the queued batch
    rows = views._rows["aquifer/map/wells"]
    assert rows.fields["positions"] == [(100, 200), (300, 200)]
    assert rows.fields["radii"] == [48.9, 1.0]  # a zero radius is drawn at 1 m
    assert rows.fields["colors"] == [v.WARM_RGBA, v.COLD_RGBA]
    assert rows.fields["labels"] == ["b01-warm", "b02 w2"]
    assert views.buffered("kpi/active_wells") == [(2, 2)]
    assert views.buffered("kpi/subsurface_use_fraction") == [(2, 0.1)]
    assert views.buffered("buildings/b01/wells/b01-warm/temp_c") == [(2, 16.0)]


def test_decision_gives_rounds_residuals_and_tightest_constraints(views):
    binding = [m.ConstraintReport(name=f"c{i}", value=float(i), limit=10.0, unit="K") for i in range(7)]
    views.log(m.Decision(sender="coord", period=4, rounds_used=3, accepted_u_m3_per_h={"b01": 1.0},
                         primal_residual=0.2, dual_residual=0.1, binding=binding, **ENV))
    assert views.buffered("coordinator/rounds_used") == [(4, 3)]
    assert views.buffered("coordinator/primal_residual") == [(4, 0.2)]
    assert views.buffered("coordinator/tightest") == [(4, [0.6, 0.5, 0.4, 0.3, 0.2])]
    (week, (text, level)), = views.buffered("log/coordinator")
    assert week == 4 and "c6 6/10 K" in text and "c1" not in text and level == "INFO"


def test_round_residuals_carry_a_run_wide_round_index(views):
    def clock(k):
        return m.Clock(sender="coord", period=k, period_h=168.0, horizon=4, agents=["b01"], periods_total=9, **ENV)

    def rnd(k, r):
        return m.Round(sender="coord", period=k, round=r, rho=1.0, primal_residual=1.0 / r, **ENV)

    for msg in (clock(0), rnd(0, 1), rnd(0, 2), clock(1), rnd(1, 1)):
        views.log(msg)
    col = views._columns["coordinator/rounds/primal_residual"]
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
    rec = v.new_recording()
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
    (_, placement, _), = [x for x in spy.logged if x[0] == "aquifer/map/field" and not x[2]]
    # pixel (c, r) -> (x_min + c * 50 m, y_min + r * 50 m): 20 x 10 cells over 1000 m x 500 m
    assert _component(placement, "translation") == [[0.0, -500.0, 0.0]]
    assert _component(placement, "scale") == [[50.0, 50.0, 1.0]]
    (_, image), = [x for x in spy.sent if x[0] == "aquifer/map/field"]
    assert image["week"] == [0]
    (fmt,), = image["Image:format"]
    assert (fmt["width"], fmt["height"]) == (20, 10)
    (buffer,), = image["Image:buffer"]
    pixels = np.frombuffer(bytes(buffer), dtype=np.uint8).reshape(10, 20, 3)
    assert tuple(pixels[0, 0]) == tuple(v.diverging_rgb(np.array(3.0), v.DEFAULT_FIELD_SCALE_K))
    assert tuple(pixels[5, 5]) == tuple(v.diverging_rgb(np.array(0.0), v.DEFAULT_FIELD_SCALE_K))
    # the map is y-flipped (north up); the colour bar then runs from -scale at y_min to +scale at y_max
    (_, flip, static), = [x for x in spy.logged if x[0] == "aquifer/map"]
    assert static and _component(flip, "scale") == [[1.0, -1.0, 1.0]]
    (_, bar, _), = [x for x in spy.logged if x[0] == "aquifer/map/legend"]
    bar_pixels = np.frombuffer(bytes(_component(bar, "buffer")[0]), dtype=np.uint8).reshape(-1, 3)
    assert bar_pixels[0][2] > bar_pixels[0][0] and bar_pixels[-1][0] > bar_pixels[-1][2]  # blue at y_min, red at y_max
    (_, legend, static), = [x for x in spy.logged if x[0] == "aquifer/map/legend_labels"]
    labels, positions = _component(legend, "labels"), _component(legend, "positions")
    assert static and labels[0] == "+6.0 K" and labels[-1] == "-6.0 K"
    assert positions[0][1] == pytest.approx(0.0) and positions[-1][1] == pytest.approx(-500.0)
    views.close()
    rec.disconnect()
    rrd_verify(out)
    paths = rrd_entity_paths(out)
    assert {"/aquifer/map", "/aquifer/map/field", "/aquifer/map/legend", "/aquifer/map/legend_labels"} <= paths


def test_a_whole_run_makes_a_verified_recording_with_every_entity(tmp_path):
    rec = v.new_recording()
    out = tmp_path / "run.rrd"
    rec.save(str(out))
    views = v.GridViews(rec)
    n = views.log_many(msg for _, msg in synthetic_run(buildings=4, periods=3, max_rounds=2))
    views.close()
    rec.disconnect()
    assert n > 50 and views.counts["Applied"] == 12
    rrd_verify(out)
    paths = rrd_entity_paths(out)
    expected = {"/aquifer/map/field", "/aquifer/map/wells", "/aquifer/map/reach", "/kpi/active_wells",
                "/kpi/ghg_reduction_pct", "/kpi/subsurface_use_fraction", "/coordinator/rounds_used",
                "/coordinator/primal_residual", "/coordinator/tightest", "/log/permits", "/log/run"}
    for b in building_ids(4):
        expected |= {f"/buildings/{b}/{q}" for q in ("demand_gj", "delivered_heat_gj", "delivered_cold_gj",
                                                      "backup_gj", "stored_energy_gj", "pump_flow_m3_per_h",
                                                      "mode", "solver_status", "solve_ms")}
    assert expected <= paths, sorted(expected - paths)
    assert paths == {"/" + p for p in views.entities}


def test_data_lives_on_the_messages_own_timelines(tmp_path):
    rec = v.new_recording()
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
    bp = v.default_blueprint(["b01", "b02"])
    views = list(_views_of(bp.root_container))
    by_name = {str(view.name): view for view in views}
    demand = next(view for name, view in by_name.items() if name.startswith("Demand"))
    assert list(demand.contents) == ["+ /buildings/b01/demand_gj", "+ /buildings/b02/demand_gj"]
    kinds = {type(view).__name__ for view in views}
    assert {"Spatial2DView", "TimeSeriesView", "StateTimelineView", "TextLogView"} <= kinds
    origins = {str(view.origin) for view in views}
    assert "/aquifer" in origins  # the parent of the y-flipped /aquifer/map


def test_documented_entity_paths_cover_what_is_logged():
    documented = {p for p, _ in v.ENTITY_PATHS}
    views = v.GridViews(v.new_recording(), send_blueprint=False)
    views.log_many(msg for _, msg in synthetic_run(buildings=2, periods=3, max_rounds=2))
    views._emit_ghg(before=None)
    for path in views.entities:
        generic = path
        parts = path.split("/")
        if parts[0] == "buildings":
            parts[1] = "<b>"
            if len(parts) > 3 and parts[2] == "wells":
                parts[3] = "<w>"
            generic = "/".join(parts)
        assert generic in documented, path
        assert parts[0] in v.ROOTS


# --------------------------------------------------------------------------- the live view's consumer loop


def test_live_view_logs_valid_samples_drops_invalid_ones_and_ends_after_run_end(tmp_path):
    import queue

    from grid.live_view import run_view
    from grid.proc import StopFlag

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
    assert "/buildings/b02/demand_gj" in rrd_entity_paths(rrd)


def test_compacting_a_broken_rrd_keeps_the_original(tmp_path):
    from grid.live_view import compact_rrd

    bad = tmp_path / "recording.rrd"
    bad.write_bytes(b"not an rrd at all")
    assert compact_rrd(bad, timeout_s=20.0) is False
    assert bad.read_bytes() == b"not an rrd at all"
    assert not (tmp_path / "recording.rrd.optimizing").exists()


def test_field_placement_is_logged_again_only_when_the_grid_changes():
    spy = _Spy(v.new_recording())
    views = v.GridViews(spy, send_blueprint=False)
    for k, extent in enumerate([(0.0, 100.0, 0.0, 100.0)] * 3 + [(0.0, 200.0, 0.0, 100.0)]):
        views.log(m.AquiferField.from_array(np.zeros((4, 4)), extent, sender="aquifer", period=k, **ENV))
    views.flush()
    placements = [_component(arch, "scale") for path, arch, static in spy.logged
                  if path == "aquifer/map/field" and not static]
    assert placements == [[[25.0, 25.0, 1.0]], [[50.0, 25.0, 1.0]]]
    (_, images), = [x for x in spy.sent if x[0] == "aquifer/map/field"]
    assert images["week"] == [0, 1, 2, 3]  # every snapshot, one column


def _snapshot(views: v.GridViews) -> dict:
    views._emit_ghg(before=None)
    cols = {p: (c.weeks, c.walls, c.values, c.rounds) for p, c in views._columns.items()}
    rows = {p: (r.weeks, r.walls, r.lengths, r.fields) for p, r in views._rows.items()}
    return {"columns": cols, "rows": rows, "buildings": views.buildings}


def test_batched_mapping_equals_one_message_at_a_time():
    """Plans, Applied and AquiferState are mapped in batches; draining after every message gives the same."""
    items = [msg for _, msg in synthetic_run(buildings=3, periods=4, max_rounds=2, seed=5)]
    one_by_one = v.GridViews(v.new_recording(), send_blueprint=False)
    for msg in items:
        one_by_one.log(msg)
        one_by_one._drain()
    batched = v.GridViews(v.new_recording(), send_blueprint=False)
    batched.log_many(items)
    assert _snapshot(batched) == _snapshot(one_by_one)
    assert batched.counts == one_by_one.counts and batched.counts["Applied"] == 12


def test_fast_columns_equal_rerun_archetype_columns():
    """flush() builds scalar and time columns as Arrow arrays itself; they equal what the archetype API builds."""
    import pyarrow as pa
    import rerun as rr

    values = [0.5, -1.0, 2.25]
    weeks, walls = [3, 4, 5], [1_797_174_002_971_451_602, 1_797_174_002_971_451_700, 1_797_174_002_971_452_000]
    ours = rr.ComponentColumn(rr.Scalars.descriptor_scalars(), v._ArrowBatch(pa.array(np.array(values))))
    (theirs,) = list(rr.Scalars.columns(scalars=np.array(values)))
    assert ours.component_descriptor() == theirs.component_descriptor()
    assert ours.as_arrow_array().equals(theirs.as_arrow_array())
    week, wall = v._time_columns(weeks, walls)
    ref_week = rr.TimeColumn(v.TIMELINE_WEEK, sequence=weeks)
    ref_wall = rr.TimeColumn(v.TIMELINE_WALL, timestamp=np.array(walls, dtype="datetime64[ns]"))
    assert (week.timeline_name(), wall.timeline_name()) == (ref_week.timeline_name(), ref_wall.timeline_name())
    assert week.as_arrow_array().equals(ref_week.as_arrow_array())
    assert wall.as_arrow_array().equals(ref_wall.as_arrow_array())


def test_packed_rows_keep_values_and_colour_bytes():
    xy = v._packed("positions", [(1.0, 2.0), (3.5, -4.0)])
    assert xy.dtype == np.float32 and xy.tolist() == [[1.0, 2.0], [3.5, -4.0]]
    rgba = v._packed("colors", [v.WARM_RGBA, v.COLD_RGBA])
    assert rgba.dtype == np.uint8 and rgba.tolist() == [list(v.WARM_RGBA), list(v.COLD_RGBA)]
    assert v._packed("labels", ["a", "b"]) == ["a", "b"]
    assert v._packed("colors", [(1, 2, 3), (1, 2, 3, 4)]) == [(1, 2, 3), (1, 2, 3, 4)]
