"""Embedded backend: validation tests (a)-(d) of issue #3 and the stepping API.

Tolerances and cell sizes are stated per test; boxes smaller than the
paper's 1000 m keep the tests fast (the constant-head edge stays more than
3 R_th away from every well, which the efficiency does not notice: 0.839 on
the 600 m box and on the 1000 m paper grid at 10 m cells).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aquifer.embedded import EmbeddedAquifer
from aquifer.model import BoundarySpec, Well, box_aquifer, seasonal_schedule
from grid import physics

SEASON_H = 26 * 168.0


# ---- (a) thermal radius: field vs formula --------------------------------


@pytest.mark.parametrize("cell_size_m", [5.0, 10.0])
def test_a_field_thermal_radius_within_10_percent_of_formula(cell_size_m):
    """(a) One well injects 50 000 m³ at 16 °C (ambient 12 °C) over 13 weeks into a
    uniform 300 m x 300 m x 20 m aquifer, cells of 5 m and 10 m. The radius of
    the zone with ΔT >= 2 K (half the injection ΔT) is within 10 % of
    R_th = sqrt(c_w V / (c_aq pi L)) = 36.0 m. (Measured: 0.98 and 0.95 of R_th.)"""
    volume = 50_000.0
    spec = box_aquifer(300.0, cell_size_m, wells=(Well("w", "b", 150.0, 150.0),))
    aq = EmbeddedAquifer(spec)
    for _ in range(13):
        aq.step({"w": volume / (13 * 168.0)}, {"w": 16.0})
    wm = aq.metrics().wells["w"]
    p = spec.properties
    r_formula = physics.thermal_radius_m(
        volume, 20.0, p.aquifer_heat_capacity_j_per_m3_k, p.water_heat_capacity_j_per_m3_k
    )
    assert wm.stored_volume_m3 == pytest.approx(volume)
    assert wm.thermal_radius_volume_m == pytest.approx(r_formula)
    assert abs(wm.thermal_radius_field_m / r_formula - 1.0) < 0.10
    # the injection well's cell is at the injection temperature
    assert wm.temp_c == pytest.approx(16.0, abs=0.05)


# ---- (b) energy conservation ----------------------------------------------


def _energy_j(aq: EmbeddedAquifer) -> float:
    return float(np.sum(aq.geom.storage * aq.theta))


@pytest.mark.parametrize(
    "solver, overrides",
    [
        ("krylov", {}),
        ("direct", {}),
        ("krylov", {"layer_thickness_m": (10.0, 10.0), "confining_above_m": (2.0, 4.0), "confining_below_m": (3.0,)}),
    ],
)
def test_b_energy_is_conserved_every_period(solver, overrides):
    """(b) A doublet in a regional flow (gradient 1e-3), a third well added after
    3 periods, changing flows: every period's relative balance error < 1e-8,
    and the heat content of the field equals the sum of the reported well and
    boundary energies (relative 1e-8). 300 m box, 20 m cells; the last case
    has two aquifer layers and confining beds (3-D, 6 layers)."""
    wells = (Well("w", "b1", 110.0, 150.0, kind="warm"), Well("c", "b1", 190.0, 150.0, kind="cold"))
    spec = box_aquifer(
        300.0, 20.0, wells=wells, boundary=BoundarySpec(regional_gradient=1e-3, flow_direction_deg=30.0), **overrides
    )
    aq = EmbeddedAquifer(spec, solver=solver)
    added = Well("x", "b2", 150.0, 230.0, kind="warm", screen_top_m=-5.0, screen_bottom_m=-20.0)
    total = 0.0
    for k in range(8):
        if k == 3:
            aq.add_well(added)
        q = 30.0 * (1 + 0.3 * k) * (1 if k < 5 else -1)
        flows, temps = {"w": q, "c": -q}, {"w": 16.0, "c": 8.0}
        if k >= 3:
            flows["x"], temps["x"] = 12.0, 18.0
        res = aq.step(flows, temps, period_h=168.0)
        assert res.energy_balance_error < 1e-8
        total += res.well_energy_in_j - res.boundary_energy_out_j
        assert res.storage_change_j == pytest.approx(
            res.well_energy_in_j - res.boundary_energy_out_j, rel=1e-8, abs=1.0
        )
    assert _energy_j(aq) == pytest.approx(total, rel=1e-8)
    assert aq.max_energy_balance_error < 1e-8
    assert _energy_j(aq) != 0.0  # something happened


@given(
    flows=st.lists(st.floats(-60.0, 60.0), min_size=2, max_size=2),
    temps=st.lists(st.floats(5.0, 20.0), min_size=2, max_size=2),
)
@settings(max_examples=15, deadline=None)
def test_b_balance_and_bounds_for_random_operation(flows, temps):
    """(b) Random flows and temperatures on a 300 m box of 30 m cells, upstream
    advection: balance error < 1e-8 and no temperature outside the range of
    ambient and injection temperatures (maximum principle, 1e-9 K)."""
    wells = (Well("a", "b1", 120.0, 150.0), Well("b", "b2", 180.0, 150.0, kind="cold"))
    aq = EmbeddedAquifer(box_aquifer(300.0, 30.0, wells=wells), advection="upstream")
    inj = {"a": temps[0], "b": temps[1]}
    for _ in range(2):
        res = aq.step({"a": flows[0], "b": flows[1]}, inj)
        assert res.energy_balance_error < 1e-8
    t = aq.temperature_c()
    lo = min([12.0] + [inj[w] for w, q in zip("ab", flows) if q > 0])
    hi = max([12.0] + [inj[w] for w, q in zip("ab", flows) if q > 0])
    assert t.min() >= lo - 1e-9 and t.max() <= hi + 1e-9


# ---- (c), (d) recovery efficiency of a seasonal doublet -----------------


def _doublet_efficiency(cell_size_m: float, volume_m3: float) -> float:
    wells = (Well("w", "b", 200.0, 300.0, kind="warm"), Well("c", "b", 400.0, 300.0, kind="cold"))
    aq = EmbeddedAquifer(box_aquifer(600.0, cell_size_m, wells=wells))
    aq.run(seasonal_schedule(wells, n_periods=52, flow_m3_per_h=volume_m3 / SEASON_H))
    (eta,) = aq.metrics().wells["w"].recovery_efficiency_by_season
    return eta


@pytest.fixture(scope="module")
def efficiencies() -> dict[tuple[float, float], float]:
    return {
        (c, v): _doublet_efficiency(c, v)
        for c, v in ((10.0, 50_000.0), (10.0, 150_000.0), (10.0, 100_000.0), (5.0, 100_000.0))
    }


def test_c_seasonal_doublet_efficiency_in_range_and_grows_with_volume(efficiencies):
    """(c) Warm well of a doublet (200 m spacing), 26 weeks storing at 16 °C then
    26 weeks recovering, 600 m box, 10 m cells: 0.5 < eta < 0.95 for 50 000
    and 150 000 m³ a season, and eta(150 000) > eta(50 000).
    (Measured: 0.797 and 0.858.)"""
    small, large = efficiencies[(10.0, 50_000.0)], efficiencies[(10.0, 150_000.0)]
    for eta in (small, large):
        assert 0.5 < eta < 0.95
    assert large > small


def test_d_halving_the_cell_size_moves_efficiency_less_than_5_points(efficiencies):
    """(d) The same cycle with 100 000 m³ on 10 m and on 5 m cells: the
    efficiencies differ by less than 0.05. (Measured: 0.839 and 0.870.)"""
    coarse, fine = efficiencies[(10.0, 100_000.0)], efficiencies[(5.0, 100_000.0)]
    assert 0.5 < coarse < 0.95 and 0.5 < fine < 0.95
    assert abs(coarse - fine) < 0.05


# ---- stepping API -------------------------------------------------------------


def test_stepping_api_and_add_well_without_rebuild():
    """300 m box, 10 m cells: flow sign, extraction temperature = cell
    temperature, field shape, add_well keeps the factorised flow matrix."""
    spec = box_aquifer(
        300.0,
        10.0,
        wells=(Well("b01_w", "b01", 100.0, 150.0, kind="warm"), Well("b01_c", "b01", 200.0, 150.0, kind="cold")),
    )
    aq = EmbeddedAquifer(spec)
    assert aq.extent_m == (0.0, 300.0, 0.0, 300.0)
    assert aq.well_temperatures_c() == {"b01_w": 12.0, "b01_c": 12.0}
    res = aq.step({"b01_w": 40.0, "b01_c": -40.0}, {"b01_w": 16.0, "b01_c": 8.0}, period_h=168.0)
    assert res.period == 0 and aq.period == 1 and res.time_h == 168.0
    assert 12.0 < res.well_temp_c["b01_w"] <= 16.0
    # the extracting well gets the temperature of its cell, not its (unused) injection temperature
    assert res.well_temp_c["b01_c"] == pytest.approx(12.0, abs=0.01)
    i, j = spec.grid.column_of(100.0, 150.0)
    assert res.well_temp_c["b01_w"] == pytest.approx(aq.temperature_c()[0, i, j])
    assert aq.heads_m()[0, i, j] > aq.heads_m()[0, *spec.grid.column_of(200.0, 150.0)]
    field = aq.delta_t_field_k()
    assert field.shape == (30, 30) and field.max() > 1.0

    flow_solver, geom = aq._flow, aq.geom
    aq.add_well(Well("b02_w", "b02", 150.0, 250.0, kind="warm"))
    assert aq._flow is flow_solver and aq.geom is geom  # no rebuild: wells are right-hand-side terms
    assert [w.well_id for w in aq.spec.wells] == ["b01_w", "b01_c", "b02_w"]
    res = aq.step({"b01_w": 40.0, "b01_c": -40.0, "b02_w": 20.0}, {"b01_w": 16.0, "b02_w": 18.0})
    assert res.period == 1 and set(res.well_temp_c) == {"b01_w", "b01_c", "b02_w"}
    assert res.well_temp_c["b02_w"] > 12.5
    m = aq.metrics()
    assert set(m.wells) == {"b01_w", "b01_c", "b02_w"}
    assert m.wells["b02_w"].stored_volume_m3 == pytest.approx(20.0 * 168.0)
    assert m.wells["b01_c"].stored_volume_m3 == 0.0  # only extracted so far
    assert 0.0 < m.subsurface_use_fraction < 0.2


def test_direct_and_krylov_solvers_agree():
    """300 m box, 20 m cells, 3 periods: the two linear solvers agree to 1e-6 K."""
    wells = (Well("w", "b", 110.0, 150.0), Well("c", "b", 190.0, 150.0, kind="cold"))
    runs = []
    for solver in ("direct", "krylov"):
        aq = EmbeddedAquifer(box_aquifer(300.0, 20.0, wells=wells), solver=solver)
        for _ in range(3):
            aq.step({"w": 50.0, "c": -50.0}, {"w": 16.0})
        runs.append(aq.temperature_c())
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-6)


def test_idle_aquifer_stays_at_ambient():
    aq = EmbeddedAquifer(box_aquifer(300.0, 30.0, boundary=BoundarySpec(regional_gradient=0.002)))
    res = aq.step({})
    assert res.energy_balance_error == 0.0
    assert np.all(aq.temperature_c() == 12.0)
    assert math.isclose(aq.metrics().subsurface_use_fraction, 0.0)
