"""Pure thermal metrics: R_th, field radius, recovery efficiency, subsurface use."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aquifer import metrics as m
from grid import physics

C_AQ = physics.SAND_AQUIFER_HEAT_CAPACITY_J_PER_M3_K


def test_thermal_radius_matches_the_worked_values():
    # worked values (Bloemendal et al.): c_w 4.2, c_aq 2.8 MJ/(m³ K), L = 20 m -> 48.9 m and 77.3 m
    r1 = physics.thermal_radius_m(100_000.0, 20.0, 2.8e6, 4.2e6)
    r2 = physics.thermal_radius_m(250_000.0, 20.0, 2.8e6, 4.2e6)
    assert r1 == pytest.approx(48.9, abs=0.05)
    assert r2 == pytest.approx(77.3, abs=0.05)
    assert physics.thermal_radius_m(-5.0, 20.0, C_AQ) == 0.0
    np.testing.assert_allclose(
        physics.thermal_radius_m(np.array([0.0, 4.0e5]), 20.0, C_AQ),
        [0.0, 2 * physics.thermal_radius_m(1.0e5, 20.0, C_AQ)],
    )


@given(v=st.floats(1.0, 1e7), k=st.floats(1.01, 100.0))
@settings(max_examples=30, deadline=None)
def test_thermal_radius_scales_with_square_root_of_volume(v, k):
    assert physics.thermal_radius_m(k * v, 20.0, C_AQ) == pytest.approx(
        math.sqrt(k) * physics.thermal_radius_m(v, 20.0, C_AQ)
    )


def test_field_radius_of_a_synthetic_disc():
    """A disc of radius 60 m at 3 K on 2 m cells is measured within one cell."""
    x = np.arange(1.0, 400.0, 2.0)
    y = np.arange(1.0, 400.0, 2.0)
    xx, yy = np.meshgrid(x, y)
    field = np.where((xx - 200) ** 2 + (yy - 200) ** 2 <= 60.0**2, 3.0, 0.0)
    r = m.thermal_radius_from_field(field, x, y, (200.0, 200.0), sign=1, threshold_k=1.5)
    assert abs(r - 60.0) < 2.0
    # wrong sign sees nothing, a same-kind neighbour takes the cells closer to it
    assert m.thermal_radius_from_field(field, x, y, (200.0, 200.0), sign=-1, threshold_k=1.5) == 0.0
    half = m.thermal_radius_from_field(field, x, y, (200.0, 200.0), sign=1, threshold_k=1.5, others_xy=[(260.0, 200.0)])
    # the bisector x = 230 m cuts a circular segment off the 60 m disc
    segment = 60.0**2 * math.acos(30.0 / 60.0) - 30.0 * math.sqrt(60.0**2 - 30.0**2)
    assert half == pytest.approx(math.sqrt((math.pi * 60.0**2 - segment) / math.pi), abs=2.0)


def test_recovery_efficiency_definition():
    # inject 100 m³ at +4 K, get back 100 m³ at +3 K and 50 m³ at +1 K
    eta = m.recovery_efficiency([15.0, 13.0], [100.0, 50.0], [16.0], [100.0], 12.0)
    assert eta == pytest.approx((3 * 100 + 1 * 50) / (4 * 100))
    # cold well: |T - T_amb| on both sides
    assert m.recovery_efficiency([10.0], [100.0], [8.0], [100.0], 12.0) == pytest.approx(0.5)
    assert math.isnan(m.recovery_efficiency([13.0], [10.0], [], [], 12.0))


def _cold_well_two_years():
    """A cold well: extracts ambient water in summer, stores cold in winter."""
    per_year = 4
    v_in, v_out, t_in, t_out = [], [], [], []
    for year in range(2):
        for k in range(per_year):
            summer = k < per_year // 2
            v_in.append(0.0 if summer else 10.0)
            v_out.append(10.0 if summer else 0.0)
            t_in.append(12.0 if summer else 8.0)
            t_out.append((12.0 if year == 0 else 9.0) if summer else 8.5)
    return t_out, v_out, t_in, v_in


def test_storage_cycles_and_years_start_at_first_injection():
    t_out, v_out, t_in, v_in = _cold_well_two_years()
    assert m.storage_cycles(v_out, v_in) == [(2, 6)]
    seasons = m.efficiency_by_season(t_out, v_out, t_in, v_in, 12.0)
    assert seasons == (pytest.approx(3.0 * 20 / (4.0 * 20)),)
    # one complete year from the first injection (periods 2-5), not calendar years
    assert m.efficiency_by_year(t_out, v_out, t_in, v_in, 12.0, periods_per_year=4) == seasons
    # the last injection season (periods 6-7) is not recovered yet and is left out
    assert m.efficiency_so_far(t_out, v_out, t_in, v_in, 12.0) == pytest.approx(seasons[0])


def test_stored_volume_never_negative():
    assert m.stored_volume_m3([-100.0, 50.0, 30.0, -20.0]) == pytest.approx(60.0)
    assert m.stored_volume_m3([10.0, -50.0]) == 0.0


def test_subsurface_use_fraction_threshold():
    field = np.array([[0.0, 0.49, -0.51], [0.6, -3.0, 0.5]])
    assert m.subsurface_use_fraction(field) == pytest.approx(3 / 6)


def test_disturbed_volume_counts_the_cells_beyond_half_a_kelvin_by_their_volume():
    field = np.array([[0.0, 0.49, -0.51], [0.6, -3.0, 0.5]])  # three cells beyond 0.5 K, 0.5 itself is not
    assert m.disturbed_volume_m3(field, 2000.0) == pytest.approx(3 * 2000.0)
    volumes = np.array([[1.0, 2.0, 4.0], [8.0, 16.0, 32.0]])  # each cell its own volume
    assert m.disturbed_volume_m3(field, volumes) == pytest.approx(4.0 + 8.0 + 16.0)
    assert m.disturbed_volume_m3(field, volumes, threshold_k=0.0) == pytest.approx(2.0 + 4.0 + 8.0 + 16.0 + 32.0)
    assert m.disturbed_volume_m3(np.zeros((2, 2)), 1.0) == 0.0


def test_a_models_disturbed_volume_is_its_cells_beyond_half_a_kelvin_in_every_layer():
    """Two aquifer layers of 5 m and 15 m on 20 m cells: a hand-set field, cells counted by their own volume."""
    from aquifer.embedded import EmbeddedAquifer
    from aquifer.model import box_aquifer

    aq = EmbeddedAquifer(box_aquifer(100.0, 20.0, layer_thickness_m=(5.0, 15.0)))
    theta = np.zeros((2, 5, 5))
    theta[0, 2, 2] = 0.8  # top layer: 400 m² x 5 m
    theta[1, 2, 2] = -1.5  # bottom layer: 400 m² x 15 m
    theta[1, 1, 3] = 0.51
    theta[1, 0, 0] = 0.5  # not beyond
    theta[0, 4, 4] = -0.3
    aq.theta = theta.ravel().copy()
    met = aq.metrics()
    assert met.disturbed_volume_m3 == pytest.approx(400.0 * 5.0 + 2 * 400.0 * 15.0)
    assert met.subsurface_use_fraction == pytest.approx(3 / 50)


def test_recovery_efficiency_is_signed_relative_to_ambient():
    """A warm well that gives back water colder than ambient (a neighbour's cold plume) has
    recovered negative heat; a cold well that works has a positive efficiency too."""
    amb = 12.0
    # warm well: 1000 m3 in at 16 C, 1000 m3 out at 10 C
    assert m.recovery_efficiency([10.0], [1000.0], [16.0], [1000.0], amb) == pytest.approx(-0.5)
    assert m.recovery_efficiency([14.0], [1000.0], [16.0], [1000.0], amb) == pytest.approx(0.5)
    # cold well: in at 8 C, out at 10 C
    assert m.recovery_efficiency([10.0], [1000.0], [8.0], [1000.0], amb) == pytest.approx(0.5)


def test_system_efficiency_counts_warm_and_cold_wells_with_their_signs():
    amb = 12.0
    n = 104
    summer = np.where(np.arange(n) % 52 < 26, 1000.0, 0.0)  # m3 per period
    winter = 1000.0 - summer
    # (sign, T_out, V_out, T_in, V_in): the warm well stores in summer, the cold well in winter
    warm = (1, np.full(n, 15.0), winter, np.full(n, 16.0), summer)
    cold = (-1, np.full(n, 9.0), summer, np.full(n, 8.0), winter)
    # warm gives back 3 K of 4 K, cold 3 K of 4 K: 0.75 so far and over the last full year
    assert m.system_efficiency([warm, cold], amb, "so_far") == pytest.approx(0.75)
    assert m.system_efficiency([warm, cold], amb, "year") == pytest.approx(0.75)
    # the cold plume of a neighbour at the warm well: it gives back 11 C water
    plumed = (1, np.full(n, 11.0), warm[2], warm[3], warm[4])
    assert m.system_efficiency([plumed, cold], amb, "so_far") < 0.5
    assert math.isnan(m.system_efficiency([], amb))


def test_thermal_radii_from_field_equal_the_single_well_form():
    """The all-wells form gives each well exactly the single-well radius against the
    other wells of its sign, ties (two wells on one spot), zero and NaN thresholds included."""
    from aquifer.metrics import thermal_radii_from_field, thermal_radius_from_field

    rng = np.random.default_rng(7)
    xs, ys = np.arange(50) * 10.0 + 5.0, np.arange(40) * 10.0 + 5.0
    for _ in range(20):
        field = rng.normal(0.0, 2.0, (40, 50))
        m = int(rng.integers(1, 8))
        xy = [(float(rng.choice(xs)), float(rng.choice(ys))) for _ in range(m)]
        if m > 2:
            xy[1] = xy[0]
        signs = [int(s) for s in rng.choice([-1, 1], m)]
        thr = [float(t) for t in rng.choice([0.0, 0.5, 1.0, float("nan")], m)]
        radii = thermal_radii_from_field(field, xs, ys, xy, signs=signs, thresholds_k=thr)
        for k in range(m):
            others = [xy[o] for o in range(m) if o != k and signs[o] == signs[k]]
            one = thermal_radius_from_field(field, xs, ys, xy[k], sign=signs[k], threshold_k=thr[k], others_xy=others)
            assert radii[k] == one
