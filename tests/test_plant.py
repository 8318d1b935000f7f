"""The two-way coupled plant step: what a flow delivers at the temperatures the wells draw."""

from __future__ import annotations

import pytest

from agents.ates_model import PHYSICAL
from agents.plant import Doublet, measured_delta_t_k, plant_step
from grid import physics

D1 = Doublet("b-warm", "b-cold")
KW = dict(warm_inj_c=16.0, cold_inj_c=8.0, ambient_c=12.0)
C_W_GJ = physics.WATER_HEAT_CAPACITY_J_PER_M3_K / 1e9  # GJ per m3 K


def recomputed_ground_gj(out, period_h: float = 168.0) -> float:
    """rho_w c_w period_h |sum_ex |Q| T_ex - sum_in Q T_in| from the well flows alone (the Applied formula)."""
    ex = sum(abs(w.flow_m3_per_h) * w.extract_temp_c for w in out.wells if w.flow_m3_per_h < 0)
    inj = sum(w.flow_m3_per_h * w.inj_temp_c for w in out.wells if w.flow_m3_per_h > 0)
    return C_W_GJ * period_h * abs(ex - inj)


def test_heating_from_a_warm_well_at_15_c_by_hand():
    """50 m3/h for 168 h from 15 C down to 8 C: 4.18e6 * 50 * 168 * 7 J = 245.78 GJ from the ground,
    alpha = 4/3 of it as heat, a third of the ground heat as heat-pump electricity."""
    out = plant_step(PHYSICAL, [D1], 0.0, -50.0, 1000.0, {"b-warm": 15.0, "b-cold": 9.0}, **KW)
    ground = 4.18e6 * 50 * 168 * 7 / 1e9
    assert out.ground_energy_gj == pytest.approx(ground, rel=1e-9)
    assert out.delivered_heat_gj == pytest.approx(4 / 3 * ground)
    assert out.backup_gj == pytest.approx(1000.0 - 4 / 3 * ground)
    pump = PHYSICAL.pump_gj_per_m3_per_h * 50
    assert out.electricity_gj == pytest.approx(ground / 3 + pump)
    assert out.energy_in_gj == pytest.approx(-ground) and out.q_next_gj == pytest.approx(-ground)
    assert recomputed_ground_gj(out) == pytest.approx(out.ground_energy_gj)
    warm = next(w for w in out.wells if w.kind == "warm")
    assert warm.flow_m3_per_h == -50.0 and warm.extract_temp_c == 15.0


def test_a_neighbours_cold_plume_at_the_warm_well_costs_heat_and_raises_backup():
    kw = dict(**KW, backup_capacity_gj=1e6)
    clean = plant_step(PHYSICAL, [D1], 0.0, -80.0, 900.0, {"b-warm": 16.0}, **kw)
    plume = plant_step(PHYSICAL, [D1], 0.0, -80.0, 900.0, {"b-warm": 13.0}, **kw)
    assert plume.ground_energy_gj == pytest.approx(clean.ground_energy_gj * 5 / 8)
    assert plume.backup_gj > clean.backup_gj and plume.delivered_heat_gj < clean.delivered_heat_gj


def test_cooling_and_two_doublets_recompute_from_the_wells():
    d2 = Doublet("b-2-warm", "b-2-cold")
    temps = {"b-cold": 9.0, "b-2-cold": 10.0}
    out = plant_step(
        PHYSICAL.replace(u_max_m3_per_h=200.0, u_min_m3_per_h=-200.0), [D1, d2], 0.0, 120.0, -2000.0, temps, **KW
    )
    # 60 m3/h through each: (16 - 9) and (16 - 10) K
    assert out.ground_energy_gj == pytest.approx(C_W_GJ * 60 * 168 * (7 + 6))
    assert out.delivered_cold_gj == pytest.approx(out.ground_energy_gj)
    assert recomputed_ground_gj(out) == pytest.approx(out.ground_energy_gj)
    assert out.s_n == 1 and out.energy_in_gj > 0


def test_a_move_the_building_cannot_use_is_clamped_and_counted():
    # charging (storing surplus heat) in a week with heat demand: nothing to store
    out = plant_step(PHYSICAL, [D1], 0.0, 60.0, 300.0, {"b-cold": 10.0}, **KW)
    assert out.u_m3_per_h == 0.0 and out.ground_energy_gj == 0.0
    assert out.clamped_gj == pytest.approx(C_W_GJ * 60 * 168 * 6)
    assert out.backup_gj == pytest.approx(300.0)
    # heating beyond the demand: clamped to the demand, the rest counted
    out = plant_step(PHYSICAL, [D1], 0.0, -100.0, 200.0, {"b-warm": 16.0}, **KW)
    assert out.delivered_heat_gj == pytest.approx(200.0) and out.backup_gj == pytest.approx(0.0)
    full = C_W_GJ * 100 * 168 * 8
    assert out.clamped_gj == pytest.approx(full - 200.0 * 3 / 4)


def test_below_the_pumps_minimum_the_doublet_is_off():
    out = plant_step(PHYSICAL, [D1], 0.0, -50.0, 20.0, {"b-warm": 16.0}, **KW)
    # 20 GJ of heat needs 15 GJ of ground heat: about 2.7 m3/h, under the 10 m3/h minimum
    assert out.u_m3_per_h == 0.0 and out.backup_gj == pytest.approx(20.0) and out.clamped_gj > 0


def test_backup_capacity_leaves_demand_unmet_and_conventional_buildings():
    out = plant_step(PHYSICAL, [], 0.0, -50.0, 500.0, {}, **KW, backup_capacity_gj=300.0)
    assert (out.backup_gj, out.unmet_gj, out.ground_energy_gj) == (300.0, 200.0, 0.0)
    assert out.wells == ()


def test_measured_delta_t_defaults_to_ambient_for_unreported_wells():
    assert measured_delta_t_k([D1], {}, True, 16.0, 8.0, 12.0) == pytest.approx(4.0)
    assert measured_delta_t_k([D1], {"b-warm": 15.0}, True, 16.0, 8.0, 12.0) == pytest.approx(7.0)
    assert measured_delta_t_k([D1], {"b-cold": 9.5}, False, 16.0, 8.0, 12.0) == pytest.approx(6.5)
