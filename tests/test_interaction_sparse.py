"""Sparse, incremental interaction coefficients (aquifer.interaction.SparseInteraction)."""

from __future__ import annotations

import numpy as np
import pytest

from aquifer.interaction import SparseInteraction, interaction_matrix
from aquifer.model import Well, box_aquifer
from grid import physics

#: No coefficient of the dense matrix above this may change by more than REL_TOL, and
#: none below it by more than this [K/GJ]. The largest coefficient (a well on itself)
#: is about 2.4e-3 K/GJ; a neighbour's well 3 R_th away about 1e-10 K/GJ; 1e-8 K/GJ
#: times a store's 1e4 GJ is 1e-4 K, 1/5000 of the 0.5 K interaction limit. Below it
#: the windowed flow field (only wells within the reach pump, the window's edges hold
#: the head) changes the far tail of a plume (measured: up to 2x on 1e-10 K/GJ).
THRESHOLD_K_PER_GJ = 1e-8
#: Relative change allowed to a coefficient above the threshold (measured 1.6e-5).
REL_TOL = 1e-4
#: The reach the test states, in design thermal radii (city-100 uses the same).
REACH_FACTOR = 6.0


def _city(n_doublets: int, seed: int = 3) -> tuple[list[Well], object]:
    """Doublets placed at random under the paper's policy (opposite kinds >= 3 R_th, same kind >= 1 R_th)."""
    spec = box_aquifer(1400.0, 20.0)
    r = physics.thermal_radius_m(
        100_000.0,
        spec.grid.thickness_m,
        spec.properties.aquifer_heat_capacity_j_per_m3_k,
        spec.properties.water_heat_capacity_j_per_m3_k,
    )
    rng = np.random.default_rng(seed)
    wells: list[Well] = []
    tries = 0
    while len(wells) < 2 * n_doublets:
        tries += 1
        assert tries < 100_000
        x, y = rng.uniform(80, 1320, 2)
        a = rng.uniform(0, 2 * np.pi)
        d = rng.uniform(3 * r, 4.5 * r)
        cx, cy = x + d * np.cos(a), y + d * np.sin(a)
        if not (80 < cx < 1320 and 80 < cy < 1320):
            continue
        ok = True
        for w in wells:
            for px, py, kind in ((x, y, "warm"), (cx, cy, "cold")):
                dist = np.hypot(w.x_m - px, w.y_m - py)
                if dist < (r if w.kind == kind else 3 * r):
                    ok = False
        if ok:
            k = len(wells) // 2
            wells += [Well(f"w{k}", f"b{k}", x, y, kind="warm"), Well(f"c{k}", f"b{k}", cx, cy, kind="cold")]
    return wells, spec


@pytest.fixture(scope="module")
def city():
    return _city(8)


def test_sparsity_changes_no_coefficient_above_the_threshold(city) -> None:
    wells, spec = city
    reach = REACH_FACTOR * physics.thermal_radius_m(
        100_000.0,
        spec.grid.thickness_m,
        spec.properties.aquifer_heat_capacity_j_per_m3_k,
        spec.properties.water_heat_capacity_j_per_m3_k,
    )
    _, dense = interaction_matrix(spec, wells)
    _, sparse = interaction_matrix(spec, wells, reach_m=reach)
    dropped = (sparse == 0.0) & (dense != 0.0)
    assert np.all(np.abs(dense[dropped]) < THRESHOLD_K_PER_GJ)
    big = np.abs(dense) >= THRESHOLD_K_PER_GJ
    assert big.sum() >= len(wells)  # every diagonal at least
    assert np.all(sparse[big] != 0.0)
    rel = np.abs(sparse[big] - dense[big]) / np.abs(dense[big])
    assert rel.max() < REL_TOL
    assert np.abs(sparse[~big] - dense[~big]).max() < THRESHOLD_K_PER_GJ
    # exactly zero beyond the reach
    xy = np.array([[w.x_m, w.y_m] for w in wells])
    far = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1)) > reach
    assert far.any() and np.all(sparse[far] == 0.0)


def test_incremental_equals_full_recomputation(city) -> None:
    wells, spec = city
    reach = REACH_FACTOR * physics.thermal_radius_m(
        100_000.0,
        spec.grid.thickness_m,
        spec.properties.aquifer_heat_capacity_j_per_m3_k,
        spec.properties.water_heat_capacity_j_per_m3_k,
    )
    inc = SparseInteraction(spec, reach)
    inc.update(wells[:10])
    assert len(inc.last_computed) == 10
    g_inc = inc.update(wells)
    new = {w.well_id for w in wells[10:]}
    # only the new wells' columns and those of wells with a new well within reach
    xy = {w.well_id: (w.x_m, w.y_m) for w in wells}
    near_new = {
        w.well_id
        for w in wells[:10]
        if any(np.hypot(xy[w.well_id][0] - xy[n][0], xy[w.well_id][1] - xy[n][1]) <= reach for n in new)
    }
    assert set(inc.last_computed) == new | near_new
    assert len(inc.last_computed) < len(wells)
    g_full = SparseInteraction(spec, reach).update(wells)
    np.testing.assert_array_equal(g_inc, g_full)


def test_a_window_covering_the_aquifer_is_the_dense_computation() -> None:
    wells, spec = _city(2, seed=5)
    _, dense = interaction_matrix(spec, wells)
    _, whole = interaction_matrix(spec, wells, reach_m=3000.0)
    np.testing.assert_allclose(whole, dense, rtol=1e-12, atol=0.0)  # one right-hand side vs a batch: rounding


def test_city_100_aquifer_is_sized_to_the_city_and_sparse() -> None:
    from aquifer.scenario_model import scenario_spec
    from grid.protocol.scenario import load_scenario

    sc = load_scenario("city-100")
    spec = scenario_spec(sc)
    assert spec.grid.extent_m == (0.0, 3000.0, 0.0, 3000.0)
    assert (spec.grid.nx, spec.grid.ny) == (150, 150)
    assert sc.aquifer.interaction_reach_factor * sc.design_radius_m > 250.0
    plots = [s.plot_m for s in sc.sites]
    assert len(sc.sites) == 100 and all(p is not None and p[1] <= 3000.0 - 60.0 for p in plots)
