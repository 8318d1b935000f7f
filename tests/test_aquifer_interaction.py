"""Interaction coefficients G[j, i] from unit-response runs (issue #3 (e))."""

from __future__ import annotations

import numpy as np
import pytest

from aquifer.embedded import EmbeddedAquifer
from aquifer.interaction import DEFAULT_VOLUME_M3, interaction_matrix
from aquifer.model import Well, box_aquifer
from grid import physics
from grid.errors import ConfigError

SPEC = box_aquifer(700.0, 10.0)  # 700 m box, 10 m cells
R_TH = physics.thermal_radius_m(
    DEFAULT_VOLUME_M3,
    SPEC.grid.thickness_m,
    SPEC.properties.aquifer_heat_capacity_j_per_m3_k,
    SPEC.properties.water_heat_capacity_j_per_m3_k,
)  # 50.9 m for 100 000 m³
E_4K_GJ = SPEC.properties.water_heat_capacity_j_per_m3_k * DEFAULT_VOLUME_M3 * 4.0 / 1e9


def _g_at(distance_m: float) -> tuple[float, float]:
    """(G[j, i], G[i, j]) for warm i and cold j of different buildings."""
    wells = [Well("i", "b1", 200.0, 350.0, kind="warm"), Well("j", "b2", 200.0 + distance_m, 350.0, kind="cold")]
    ids, g = interaction_matrix(SPEC, wells)
    assert ids == ["i", "j"]
    return g[1, 0], g[0, 1]


@pytest.fixture(scope="module")
def by_distance() -> dict[float, tuple[float, float]]:
    return {f: _g_at(f * R_TH) for f in (0.5, 1.0, 1.5, 2.0, 3.0, 4.0)}


def test_e_interaction_falls_with_distance_and_vanishes_beyond_3_rth(by_distance):
    """(e) Warm well i stores 100 000 m³ over 26 weeks while cold well j of another
    building pumps the same volume, 700 m box, 10 m cells. G[j, i] (warm
    effect on j, > 0) falls with distance; from 3 R_th on, a full season at
    ΔT = 4 K (1672 GJ) disturbs j by less than 0.01 K, under 1 % of the
    disturbance at 1 R_th."""
    factors = sorted(by_distance)
    g_warm = [by_distance[f][0] for f in factors]
    assert all(a > b for a, b in zip(g_warm[:4], g_warm[1:5]))  # strictly falling up to 3 R_th
    # beyond, non-increasing down to round-off of the TVD correction (1e-8 K/GJ = 2e-5 K a season)
    assert all(a >= b - 1e-8 for a, b in zip(g_warm, g_warm[1:]))
    assert g_warm[0] > 0
    for f in (3.0, 4.0):
        g = by_distance[f][0]
        assert abs(g) * E_4K_GJ < 0.01
        assert abs(g) < 0.01 * by_distance[1.0][0]


def test_e_cold_wells_cool_and_the_pair_is_symmetric(by_distance):
    """A cold well's coefficient on a warm neighbour is negative; with the same
    volumes the pair is symmetric in magnitude (relative 1 %)."""
    for f in (0.5, 1.0, 1.5):
        g_ji, g_ij = by_distance[f]
        assert g_ij < 0 < g_ji
        assert abs(g_ij) == pytest.approx(g_ji, rel=0.01)


def test_self_coefficient_is_the_unit_temperature_and_units():
    """G[i, i] = 1 K per energy E = c_w V x 1 K (418 GJ), in K per GJ."""
    ids, g = interaction_matrix(SPEC, [Well("i", "b1", 350.0, 350.0)])
    e_unit = SPEC.properties.water_heat_capacity_j_per_m3_k * DEFAULT_VOLUME_M3 / 1e9
    assert g.shape == (1, 1)
    assert g[0, 0] == pytest.approx(1.0 / e_unit, rel=1e-3)


def test_recomputed_for_a_new_well_set_from_the_stepping_model():
    """Adding a well gives a bigger matrix in the well order of the model."""
    aq = EmbeddedAquifer(SPEC.with_wells([Well("a_w", "a", 300.0, 300.0), Well("a_c", "a", 450.0, 300.0, kind="cold")]))
    ids, g = interaction_matrix(aq.spec)
    aq.add_well(Well("b_w", "b", 300.0, 360.0))
    ids2, g2 = interaction_matrix(aq.spec)
    assert ids == ["a_w", "a_c"] and ids2 == ["a_w", "a_c", "b_w"]
    assert g2.shape == (3, 3)
    assert g2[2, 0] > 0 and g2[0, 2] > 0  # 60 m apart, same kind: they heat each other
    assert np.all(np.isfinite(g2))


def test_bad_arguments():
    with pytest.raises(ConfigError) as info:
        interaction_matrix(SPEC, [])
    assert info.value.field == "wells"
    with pytest.raises(ConfigError) as info:
        interaction_matrix(SPEC, [Well("i", "b", 350.0, 350.0)], volume_m3=-1.0)
    assert str(info.value) == "volume_m3 = -1.0: allowed range (0, inf)"
    with pytest.raises(ConfigError) as info:
        interaction_matrix(SPEC, [Well("i", "b", 5000.0, 350.0)])
    assert info.value.field == "wells[i].x_m"
