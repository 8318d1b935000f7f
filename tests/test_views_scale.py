"""The Rerun blueprint of a city of 100 buildings: per-building views show a named selection."""

from __future__ import annotations

from grid.viewer import blueprint


def _views_of(container):
    for part in container.contents:
        if hasattr(part, "contents") and not hasattr(part, "origin"):
            yield from _views_of(part)
        else:
            yield part


def test_per_building_views_show_an_evenly_spaced_selection_of_a_large_city():
    bids = [f"b{i:03d}" for i in range(1, 101)]
    shown = blueprint.shown_buildings(bids)
    assert len(shown) == blueprint.MAX_BUILDINGS_SHOWN
    assert shown[0] == "b001" and shown[-1] > "b090" and len(set(shown)) == len(shown)
    bp = blueprint.default_blueprint(bids)
    views = {str(v.name): v for v in _views_of(bp.root_container) if hasattr(v, "contents")}
    demand = next(v for n, v in views.items() if n.startswith("Demand"))
    assert f"({len(shown)} of 100)" in str(demand.name)
    assert list(demand.contents) == ["+ /buildings/demand_gj"]
    # one entity holds every building; the view shows the selected buildings' lines only
    assert _visible_series(demand, "/buildings/demand_gj") == [b in shown for b in bids]
    mode = next(v for n, v in views.items() if n.startswith("Mode"))
    assert list(mode.contents) == [f"+ /buildings/{b}/mode" for b in shown]  # state lanes: one entity per building
    # the city's aggregates are in views of their own
    assert any("/kpi/active_wells" in str(c) for v in views.values() for c in v.contents)


def test_per_well_views_of_a_large_city_show_the_wells_of_the_selected_buildings():
    bids = [f"b{i:03d}" for i in range(1, 101)]
    well_buildings = [b for b in bids for _ in range(2)] + ["b001"]  # a doublet each, a second warm well in b001
    shown = set(blueprint.shown_buildings(bids))
    bp = blueprint.default_blueprint(bids, well_buildings)
    views = {str(v.name): v for v in _views_of(bp.root_container) if hasattr(v, "contents")}
    temps = next(v for n, v in views.items() if n.startswith(blueprint.WELL_TEMP_VIEW))
    visible = _visible_series(temps, "/wells/well_temp_c")
    assert visible == [b in shown for b in well_buildings]
    assert sum(visible) == 2 * len(shown) + 1


def _visible_series(view, path: str) -> list[bool]:
    (batch,) = [
        b for b in view.visualizer_overrides[path].overrides if "visible_series" in str(b.component_descriptor())
    ]
    return batch.as_arrow_array().to_pylist()


def test_a_small_city_shows_every_building():
    bids = [f"b{i:02d}" for i in range(1, 11)]
    assert blueprint.shown_buildings(bids) == bids
    names = [str(v.name) for v in _views_of(blueprint.default_blueprint(bids).root_container)]
    assert not any(" of 10)" in n for n in names)
