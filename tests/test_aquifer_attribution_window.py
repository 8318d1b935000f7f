"""Source attribution on windows within the thermal reach (aquifer.attribution) against the full attribution.

The layout: six buildings, one doublet each (warm and cold well 60 m apart),
on a 3 x 2 lattice 150 m apart in a 600 m x 600 m aquifer of 15 m cells,
pumping a seasonal sine (peak 20-30 m³/h per doublet, each building a
little different) for 30 weekly periods, so both kinds have injected and
extracted. A season stores about 44 000 m³ per well (R_th about 32 m); the
reach of the windows is 6 R_th = 190 m, as ``city-100``'s
``interaction_reach_factor`` = 6: the nearest neighbours are inside it, the
farthest buildings (300 m and more) are not.
"""

from __future__ import annotations

import io
import math
import pickle

import numpy as np
import pytest

from aquifer.checkpoint import ModelPickler
from aquifer.embedded import EmbeddedAquifer
from aquifer.model import Well, box_aquifer
from grid import physics

PERIODS = 30
CELL_M = 15.0
#: |windowed - full| at any well for any source group [K]. 1e-4 K is 1/5000 of the 0.5 K
#: interaction limit, the threshold the sparse interaction coefficients are held to
#: (docs/scaling.md). Measured on this layout (30 periods, parts of up to 4 K): 4e-9 K at
#: a reach of 6 R_th (the Krylov solves' tolerance: the full attribution's own gap to the
#: field is 5e-9 K; the full parts beyond the windows are below 1e-19 K), 9e-8 K at 3 R_th,
#: 1.1e-3 K at 2 R_th and 0.89 K at 1 R_th.
WINDOW_TOLERANCE_K = 1e-4


def _wells() -> list[Well]:
    wells = []
    for b in range(6):
        x, y = 150.0 + 150.0 * (b % 3), 220.0 + 150.0 * (b // 3)
        wells.append(Well(f"b{b}-warm", f"b{b}", x, y, kind="warm"))
        wells.append(Well(f"b{b}-cold", f"b{b}", x + 60.0, y + 15.0, kind="cold"))
    return wells


def _flows(wells: list[Well], week: int) -> tuple[dict[str, float], dict[str, float]]:
    s = math.sin(2.0 * math.pi * (week + 0.5) / 52.0)
    flows = {w.well_id: 20.0 * s * w.sign * (1.0 + 0.1 * (k // 2)) for k, w in enumerate(wells)}
    temps = {w.well_id: 16.0 if w.kind == "warm" else 8.0 for w in wells}
    return flows, temps


def _groups(wells: list[Well]) -> dict[str, str]:
    return {w.well_id: f"{w.building_id}:{w.kind}" for w in wells}


def _reach_m(spec) -> float:
    p = spec.properties
    volume = 20.0 * 168.0 * 13.0  # about a season's volume at the sine's mean
    r_th = physics.thermal_radius_m(volume, 20.0, p.aquifer_heat_capacity_j_per_m3_k, p.water_heat_capacity_j_per_m3_k)
    return 6.0 * float(r_th)


def _run(reach_m: float | None, periods: int = PERIODS, cell_size_m: float = CELL_M, solver: str = "krylov", **spec_kw):
    wells = _wells()
    spec = box_aquifer(600.0, cell_size_m, wells=tuple(wells), **spec_kw)
    aq = EmbeddedAquifer(spec, attribution=_groups(wells), attribution_reach_m=reach_m, solver=solver)
    results = [aq.step(*_flows(wells, k)) for k in range(periods)]
    return aq, results


def _parts(aq: EmbeddedAquifer) -> dict[tuple[str, str], float]:
    out = {}
    for w in aq.wells:
        for g, v in aq.attributed_delta_t_k(w.well_id).items():
            out[(w.well_id, g)] = v
    return out


def _largest_gap(a: dict, b: dict) -> float:
    return max(abs(a.get(k, 0.0) - b.get(k, 0.0)) for k in set(a) | set(b))


@pytest.fixture(scope="module")
def full():
    return _run(None)


@pytest.fixture(scope="module")
def windowed():
    spec = box_aquifer(600.0, CELL_M, wells=tuple(_wells()))
    return _run(_reach_m(spec))


def test_windowed_attribution_equals_full_within_tolerance(full, windowed):
    """At every well, every group's part on its window is within WINDOW_TOLERANCE_K of the
    full-grid part; the parts are not trivially small (the comparison means something)."""
    aq_full, _ = full
    aq_win, _ = windowed
    p_full, p_win = _parts(aq_full), _parts(aq_win)
    assert max(abs(v) for v in p_full.values()) > 1.0
    assert _largest_gap(p_full, p_win) < WINDOW_TOLERANCE_K
    # the windows are smaller than the grid, and beyond the reach a part is exactly zero
    assert aq_win._win is not None and aq_win._win.cells < len(aq_win._attr_groups) * aq_win.geom.n
    far = aq_win.attributed_delta_t_k("b2-cold")
    assert "b3:warm" not in far  # 320 m apart: outside b3:warm's window
    assert abs(p_full[("b2-cold", "b3:warm")]) < WINDOW_TOLERANCE_K


def test_windowed_attribution_leaves_field_and_balance_unchanged(full, windowed):
    """The field, the well temperatures and the energy balance do not depend on how the
    attribution is carried (bit for bit: the field's solve is the same); the parts add up
    to the field at the wells within the tolerance."""
    (aq_full, res_full), (aq_win, res_win) = full, windowed
    assert np.array_equal(aq_full.theta, aq_win.theta)
    for a, b in zip(res_full, res_win):
        assert a.energy_balance_error == b.energy_balance_error
        assert a.well_temp_c == b.well_temp_c
    assert aq_win.max_energy_balance_error < 1e-6  # the Krylov solves' tolerance
    assert aq_full.max_attribution_error_k < 1e-6
    assert aq_win.max_attribution_error_k < WINDOW_TOLERANCE_K


def test_a_too_small_window_is_caught():
    """A reach of 1 R_th cuts the parts at their plumes' edge: the comparison above fails
    (measured: 0.89 K apart, the parts short of the field by as much)."""
    spec = box_aquifer(600.0, CELL_M, wells=tuple(_wells()))
    aq_full, _ = _run(None, periods=20)
    aq_small, _ = _run(_reach_m(spec) / 6.0, periods=20)
    assert _largest_gap(_parts(aq_full), _parts(aq_small)) > 10 * WINDOW_TOLERANCE_K
    assert aq_small.max_attribution_error_k > 10 * WINDOW_TOLERANCE_K


@pytest.mark.parametrize("solver, tolerance_k", [("krylov", 1e-8), ("direct", 1e-10)])
def test_windows_covering_the_grid_equal_the_full_attribution_two_layers(solver, tolerance_k):
    """A reach beyond the aquifer: every window is the whole grid (both layers, 20 m cells),
    and the parts equal the full attribution to the solver's tolerance (Krylov: the full
    attribution's own gap to the field is of the same order, 5e-9 K; direct: to rounding)."""
    kw = dict(layer_thickness_m=(10.0, 10.0), cell_size_m=20.0, solver=solver)
    aq_full, _ = _run(None, periods=8, **kw)
    aq_win, _ = _run(5000.0, periods=8, **kw)
    assert aq_win._win is not None and aq_win._win.cells == len(aq_win._attr_groups[1:]) * aq_win.geom.n
    assert _largest_gap(_parts(aq_full), _parts(aq_win)) < tolerance_k


def test_windowed_attribution_with_wells_added_and_a_checkpoint():
    """Wells added between periods (a new group and a new well of an existing group) grow the
    windows, keeping each part's values; a pickled model steps on exactly as the original."""
    wells = _wells()
    spec = box_aquifer(600.0, CELL_M, wells=tuple(wells[:8]))
    reach = _reach_m(spec)
    models = [EmbeddedAquifer(spec, attribution=_groups(wells[:8]), attribution_reach_m=r) for r in (None, reach)]
    extra = [*wells[8:], Well("b0-warm2", "b0", 150.0, 160.0, kind="warm")]
    for k in range(20):
        if k == 8:
            for aq in models:
                for w in extra:
                    aq.add_well(w, group=f"{w.building_id}:{w.kind}")
        present = [w for w in wells + extra if w.well_id in {x.well_id for x in models[0].wells}]
        for aq in models:
            aq.step(*_flows(present, k))
    full, win = models
    assert _largest_gap(_parts(full), _parts(win)) < WINDOW_TOLERANCE_K
    assert "b0:warm" in win.attributed_delta_t_k("b0-warm2")
    buf = io.BytesIO()
    ModelPickler(buf).dump(win)  # the service's checkpoint pickler
    copy = pickle.loads(buf.getvalue())
    for aq in (win, copy):
        aq.step(*_flows(present, 20))
    assert _parts(copy) == _parts(win)


def test_service_model_uses_windows_only_with_a_reach():
    """The service's model carries windows when aquifer.interaction_reach_factor > 0
    (city-100) and the full attribution otherwise (smoke, whose figures are the baseline)."""
    from aquifer.scenario_model import make_model
    from grid.protocol.scenario import load_scenario

    smoke = make_model(load_scenario("smoke"))
    assert smoke._win is None and smoke._attr is not None
    city = load_scenario("city-100")
    model = make_model(city)
    assert model._win is not None
    assert model.attribution_reach_m == pytest.approx(city.aquifer.interaction_reach_factor * city.design_radius_m)


def test_service_disturbance_from_windows_equals_the_full_one(full, windowed):
    """What the service publishes from the parts (each well's disturbance from other
    buildings' opposite wells) is the same on windows, within the tolerance."""
    from aquifer.scenario_model import field_disturbance_k

    d_full, d_win = field_disturbance_k(full[0]), field_disturbance_k(windowed[0])
    assert d_full is not None and d_win is not None and d_full.keys() == d_win.keys()
    assert max(d_full.values()) > 1e-3  # the neighbours do disturb each other
    assert max(abs(d_full[w] - d_win[w]) for w in d_full) < WINDOW_TOLERANCE_K
