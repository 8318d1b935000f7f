"""The aquifer model description: presets, derived values, and bad input (issue #3 item 8).

Every bad input is one :class:`ConfigError` naming the field, the value and
the allowed range. Grids here are tiny (30 m cells, 300 m box): nothing is
solved except in the NaN-flow cases.
"""

from __future__ import annotations

import math

import pytest

from aquifer.embedded import EmbeddedAquifer
from aquifer.model import (
    AquiferProperties,
    AquiferSpec,
    GridSpec,
    Schedule,
    Well,
    box_aquifer,
    paper_aquifer,
    seasonal_schedule,
)
from grid.errors import ConfigError


def test_paper_preset_is_the_papers_confined_aquifer():
    spec = paper_aquifer()
    g = spec.grid
    assert g.extent_m == (0.0, 1000.0, 0.0, 1000.0)
    assert g.thickness_m == 20.0 and g.nlay == 1
    assert (g.nx, g.ny, g.cell_size_m) == (100, 100, 10.0)
    assert paper_aquifer(5.0).grid.nx == 200


def test_derived_heat_capacity_and_retardation():
    p = AquiferProperties()
    # c_aq = n c_w + (1 - n) rho_s c_s = 0.3 * 4.18e6 + 0.7 * 2640 * 710
    assert p.aquifer_heat_capacity_j_per_m3_k == pytest.approx(0.3 * 4.18e6 + 0.7 * 2640 * 710)
    assert p.retardation == pytest.approx(p.aquifer_heat_capacity_j_per_m3_k / (0.3 * 4.18e6))
    assert 1.5 < p.retardation < 2.5


def test_overrides_reach_grid_and_properties():
    spec = paper_aquifer(20.0, porosity=0.25, layer_thickness_m=(10.0, 10.0))
    assert spec.properties.porosity == 0.25
    assert spec.grid.nlay == 2 and spec.grid.thickness_m == 20.0


def test_seasonal_schedule_signs_and_volumes():
    wells = (Well("w", "b", 150, 150, kind="warm"), Well("c", "b", 150, 210, kind="cold"))
    s = seasonal_schedule(wells, n_periods=52, flow_m3_per_h=10.0, shape="sine")
    summer_w = [q for q in s.flows_m3_per_h["w"][:26]]
    assert all(q > 0 for q in summer_w) and all(q < 0 for q in s.flows_m3_per_h["w"][26:])
    assert all(a == -b for a, b in zip(s.flows_m3_per_h["w"], s.flows_m3_per_h["c"]))
    # the sine shape keeps the seasonal volume of the block shape (10 m³/h x 26 weeks)
    assert sum(summer_w) * 168.0 == pytest.approx(10.0 * 26 * 168.0, rel=0.01)


# ---- bad input: one typed error naming field, value and allowed range ----


def _small(**kw) -> AquiferSpec:
    return box_aquifer(300.0, 30.0, **kw)


@pytest.mark.parametrize(
    "make, field, value, allowed",
    [
        (lambda: _small(wells=(Well("w1", "b", 1500.0, 150.0),)), "wells[w1].x_m", "1500.0", "allowed range [30, 270]"),
        (lambda: _small(wells=(Well("w1", "b", 150.0, -5.0),)), "wells[w1].y_m", "-5.0", "allowed range [30, 270]"),
        (lambda: _small(porosity=0.0), "properties.porosity", "0.0", "allowed range (0, 1)"),
        (lambda: _small(porosity=1.0), "properties.porosity", "1.0", "allowed range (0, 1)"),
        (lambda: _small(porosity=1.3), "properties.porosity", "1.3", "allowed range (0, 1)"),
        (lambda: _small(layer_thickness_m=(0.0,)), "grid.layer_thickness_m[0]", "0.0", "allowed range (0, inf)"),
        (
            lambda: _small(hydraulic_conductivity_m_per_d=-1.0),
            "properties.hydraulic_conductivity_m_per_d",
            "-1.0",
            "allowed range [0, inf)",
        ),
        (
            lambda: _small(thermal_conductivity_solid_w_per_m_k=-2.0),
            "properties.thermal_conductivity_solid_w_per_m_k",
            "-2.0",
            "allowed range [0, inf)",
        ),
        (lambda: _small(porosity=math.nan), "properties.porosity", "nan", "a finite number"),
        (lambda: GridSpec(cell_size_m=0.0), "grid.cell_size_m", "0.0", "allowed range (0, inf)"),
        (lambda: Well("w1", "b", 1.0, 1.0, kind="hot"), "wells[w1].kind", "'hot'", "one of warm, cold"),
        (
            lambda: Well("w1", "b", 1.0, 1.0, screen_top_m=-10.0, screen_bottom_m=-5.0),
            "wells[w1].screen_bottom_m",
            "-5.0",
            "allowed range (-inf, -10)",
        ),
        (lambda: paper_aquifer(7.0), "cell_size_m", "7.0", "a divisor of 1000 m"),
        (lambda: paper_aquifer(porosty=0.3), "porosty", "0.3", "a field of AquiferSpec"),
    ],
)
def test_bad_model_input_names_field_value_and_range(make, field, value, allowed):
    with pytest.raises(ConfigError) as info:
        make()
    err = info.value
    assert err.field == field
    text = str(err)
    assert text.startswith(f"{field} = {value}: ")
    assert allowed in text


def test_duplicate_well_ids_and_schedule_for_unknown_well_are_rejected():
    w = Well("w1", "b", 150.0, 150.0)
    with pytest.raises(ConfigError, match="unique well ids"):
        _small(wells=(w, w))
    with pytest.raises(ConfigError) as info:
        _small(wells=(w,), schedule=Schedule(flows_m3_per_h={"nope": (1.0,)}))
    assert info.value.value == "nope"


def test_screen_outside_the_aquifer_is_rejected():
    with pytest.raises(ConfigError) as info:
        _small(wells=(Well("w1", "b", 150.0, 150.0, screen_top_m=-30.0, screen_bottom_m=-40.0),))
    assert info.value.field == "wells[w1].screen_top_m"
    assert "overlapping the aquifer" in str(info.value)


@pytest.fixture()
def small_model() -> EmbeddedAquifer:
    return EmbeddedAquifer(_small(wells=(Well("w1", "b", 150.0, 150.0),)))


@pytest.mark.parametrize("bad", [math.nan, math.inf, "fast"])
def test_nan_flow_is_rejected_before_anything_changes(small_model, bad):
    with pytest.raises(ConfigError) as info:
        small_model.step({"w1": bad}, {"w1": 16.0})
    assert info.value.field == "flows_m3_per_h[w1]"
    assert "a finite number" in str(info.value)
    assert small_model.period == 0  # state untouched


def test_other_bad_step_inputs(small_model):
    with pytest.raises(ConfigError) as info:
        small_model.step({"w9": 1.0})
    assert info.value.field == "flows_m3_per_h" and "w1" in str(info.value)
    with pytest.raises(ConfigError) as info:
        small_model.step({"w1": 5.0})  # injecting without a temperature
    assert info.value.field == "inj_temp_c[w1]"
    with pytest.raises(ConfigError) as info:
        small_model.step({"w1": 5.0}, {"w1": 150.0})
    assert str(info.value) == "inj_temp_c[w1] = 150.0: allowed range [0, 100]"
    with pytest.raises(ConfigError) as info:
        small_model.step({"w1": 5.0}, {"w1": 16.0}, period_h=0.0)
    assert info.value.field == "period_h"
    with pytest.raises(ConfigError) as info:
        small_model.add_well(Well("w2", "b", 299.0, 150.0))
    assert str(info.value) == "wells[w2].x_m = 299.0: allowed range [30, 270]"
    assert small_model.period == 0 and len(small_model.wells) == 1


def test_bad_solver_settings():
    spec = _small()
    for kw, field in (
        ({"substeps": 0}, "substeps"),
        ({"solver": "magic"}, "solver"),
        ({"advection": "fancy"}, "advection"),
    ):
        with pytest.raises(ConfigError) as info:
            EmbeddedAquifer(spec, **kw)
        assert info.value.field == field
