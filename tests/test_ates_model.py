"""The ATES control model (paper eq. 1-3): parameters, presets, pure functions."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents import ates_model as am
from agents.ates_model import PRESETS, AtesParams, get_preset
from grid.errors import ConfigError, require_finite_array

PAPER = get_preset("paper2016")
PHYS = get_preset("physical")


def test_paper_preset_matches_table2_in_gj():
    # B = rho_w c_w dT tau = 1000 * 4200 * 10 * 168 J*h/m3 = 7056 MJ*h/m3 (Table 2)
    assert PAPER.b_gj_h_per_m3 == pytest.approx(1000 * 4200 * 10 * 168 / 1e9)
    assert PAPER.b_gj_h_per_m3 * 1e3 == pytest.approx(7056.0)
    assert PAPER.loss_a == 0.65
    assert PAPER.alpha == pytest.approx(4 / 3)
    assert (PAPER.u_min_m3_per_h, PAPER.u_max_m3_per_h) == (-5.0, 5.0)
    assert PAPER.horizon == 45 and PAPER.tau_h == 168
    assert PAPER.q_min_gj == -PAPER.q_max_gj


def test_physical_preset_is_physically_consistent():
    p = PHYS
    assert 0.97 <= p.loss_a <= 0.99
    assert 50 <= p.u_max_m3_per_h <= 150
    assert 0 < p.u_run_min_m3_per_h < p.u_max_m3_per_h
    assert p.delta_t_aq_k == pytest.approx(8.0)
    # the energy bound is one well's balanced volume times the energy per m3
    assert p.q_max_gj == pytest.approx(p.well_volume_m3 * p.energy_per_m3_gj)
    warm, cold = am.well_volumes_m3(p.q_max_gj, p)
    assert cold == pytest.approx(0.0, abs=1e-6)
    assert warm == pytest.approx(2 * p.well_volume_m3)
    assert p.output_model == "flow" and p.mode_rule == "optional"


def test_presets_registry_and_unknown_name():
    assert set(PRESETS) >= {"paper2016", "physical"}
    with pytest.raises(ConfigError) as info:
        get_preset("paper2017")
    text = str(info.value)
    assert "preset" in text and "paper2017" in text and "paper2016" in text and "physical" in text


@pytest.mark.parametrize("a", [1.0, 1.5, -0.1, float("nan"), float("inf")])
def test_loss_coefficient_outside_unit_interval_is_rejected(a):
    with pytest.raises(ConfigError) as info:
        PAPER.replace(loss_a=a)
    assert info.value.field == "loss_a"
    assert "[0, 1)" in str(info.value) or "finite" in str(info.value)


def test_minimum_flow_above_maximum_is_rejected():
    with pytest.raises(ConfigError) as info:
        PHYS.replace(u_run_min_m3_per_h=120.0)
    err = info.value
    assert err.field == "u_run_min_m3_per_h" and err.value == 120.0
    assert "[0, 100]" in str(err)


@pytest.mark.parametrize(
    "change, field",
    [
        ({"horizon": 0}, "horizon"),
        ({"cop": 1.0}, "cop"),
        ({"q_min_gj": 5.0, "q_max_gj": 5.0}, "q_min_gj"),
        ({"u_min_m3_per_h": 1.0}, "u_min_m3_per_h"),
        ({"tau_h": float("nan")}, "tau_h"),
        ({"output_model": "battery"}, "output_model"),
        ({"binary_steps": 0}, "binary_steps"),
    ],
)
def test_other_invalid_parameters_name_their_field(change, field):
    with pytest.raises(ConfigError) as info:
        PAPER.replace(**change)
    assert info.value.field == field


def test_dynamics_closed_form_for_constant_flow():
    u, q0, k = 3.0, 12.0, 30
    q = am.simulate(q0, np.full(k, u), PAPER)
    a, b = PAPER.loss_a, PAPER.b_gj_h_per_m3
    n = np.arange(k + 1)
    expected = a**n * q0 + b * u * (1 - a**n) / (1 - a)
    np.testing.assert_allclose(q, expected, rtol=1e-12)
    assert q[-1] == pytest.approx(am.steady_state_gj(u, PAPER), rel=1e-5)


@settings(max_examples=40, deadline=None)
@given(
    q0=st.floats(-100, 100),
    u1=st.lists(st.floats(-5, 5), min_size=1, max_size=20),
    scale=st.floats(-3, 3),
)
def test_dynamics_are_linear(q0, u1, scale):
    u1 = np.array(u1)
    u2 = np.linspace(-1, 1, u1.size)
    lhs = am.simulate(scale * q0, scale * u1 + u2, PAPER)
    rhs = scale * am.simulate(q0, u1, PAPER) + am.simulate(0.0, u2, PAPER)
    np.testing.assert_allclose(lhs, rhs, atol=1e-9)


def test_thermal_output_per_mode_stored_model():
    q = 30.0
    assert am.thermal_output(q, 0.0, 1, 0, PAPER) == pytest.approx(PAPER.alpha * q)
    assert am.thermal_output(q, 0.0, 0, 1, PAPER) == pytest.approx(q)
    assert am.thermal_output(q, 0.0, 0, 0, PAPER) == 0.0
    # heat pump electricity: the difference between delivered and drawn heat
    assert am.heat_pump_electricity_gj(-q, 0.0, 1, PAPER) == pytest.approx(PAPER.alpha * q - q)


def test_thermal_output_flow_model_uses_the_period_flow():
    u = -40.0  # discharging while heating
    q_th = am.thermal_output(1000.0, u, 1, 0, PHYS)
    assert q_th == pytest.approx(PHYS.alpha * PHYS.b_gj_h_per_m3 * u)
    assert q_th < 0  # opposite sign to the heat demand it serves
    assert am.pump_electricity_gj(u, PHYS) == pytest.approx(0.15 * 168 * 40 * 3.6e-3)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=1, max_size=50))
def test_modes_from_demand_follow_table1(demand):
    d = np.array(demand)
    s_h, s_n = am.modes_from_demand(d, PAPER)
    assert not np.any((s_h > 0) & (s_n > 0))
    band = PAPER.demand_deadband_gj
    np.testing.assert_array_equal(s_h > 0, d >= band)
    np.testing.assert_array_equal(s_n > 0, d <= -band)
    storing = (s_h == 0) & (s_n == 0)
    np.testing.assert_array_equal(storing, np.abs(d) < band)


def test_near_zero_demand_is_storing():
    d = np.array([0.0, 1e-7, -1e-7, 1e-6, -5e-4, 2e-3, -2e-3])
    s_h, s_n = am.modes_from_demand(d, PAPER)
    np.testing.assert_array_equal(s_h, [0, 0, 0, 0, 0, 1, 0])
    np.testing.assert_array_equal(s_n, [0, 0, 0, 0, 0, 0, 1])


def test_well_volumes_conserve_water():
    q = np.linspace(PHYS.q_min_gj, PHYS.q_max_gj, 11)
    warm, cold = am.well_volumes_m3(q, PHYS)
    np.testing.assert_allclose(warm + cold, 2 * PHYS.well_volume_m3)
    assert np.all(warm >= -1e-6) and np.all(cold >= -1e-6)
    with pytest.raises(ConfigError):
        am.well_volumes_m3(0.0, PAPER)  # the paper preset has no volumes


def test_validate_series_names_the_bad_index():
    with pytest.raises(ConfigError) as info:
        require_finite_array("demand", [1.0, 2.0, math.nan])
    assert info.value.field == "demand[2]"
    with pytest.raises(ConfigError):
        require_finite_array("demand", [1.0, math.inf])
    with pytest.raises(ConfigError) as info:
        require_finite_array("demand", [1.0], length=3)
    assert info.value.field == "len(demand)"


def test_params_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        PAPER.loss_a = 0.5  # type: ignore[misc]
    assert isinstance(PAPER, AtesParams)
