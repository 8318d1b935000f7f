"""Interaction rows that no plan can move (coordinator/forecast.py, coordinator/constraints.py).

A forecast's part below ``MIN_SENSITIVITY_K_PER_GJ`` per held GJ is kept in the offset, and
a row left without a coefficient is its offset whatever is planned: it is not written into
the solver's problem (as an empty row it stalled Clarabel on the dense city's finish), but
the report still scores it, so heat already in the ground above the limit shows as a
violation of the plans chosen around it.
"""

from __future__ import annotations

import numpy as np
import pytest

from coordinator.algorithm import Interaction
from coordinator.constraints import CouplingSet, CouplingSettings, WellSet
from coordinator.forecast import MIN_SENSITIVITY_K_PER_GJ, baseline_energy, coupling_from_forecast
from coordinator.projection import Projection
from grid.protocol import messages as m

IDS = ("a-warm", "a-cold", "b-warm", "b-cold")
LOSS = {"a": 0.99, "b": 0.99}
APPLIED = {"a": [40.0] * 5, "b": [-40.0] * 5}  # b has been discharging: its cold well holds energy


def _coupling(free_k: float, part_k: float, steps: int = 4) -> CouplingSet:
    """The coupling set from a forecast at a's warm well: free response ``free_k`` and b's
    cold group's part ``part_k`` on every step."""
    fc = m.Forecast(
        sender="aquifer",
        run_id="r",
        period=5,
        sim_time_h=840.0,
        steps=steps,
        baseline_period=4,
        well_ids=["a-warm"],
        disturbance_k=[[free_k] * steps],
        sources=[m.ForecastSource(well=0, building_id="b", kind="cold", part_k=[-part_k] * steps)],
    )
    base = Interaction(IDS, ("a", "a", "b", "b"), ("warm", "cold", "warm", "cold"), np.zeros((4, 4)))
    baseline = baseline_energy({"a": [10.0] * 8, "b": [-20.0] * 8}, ["a", "b"], 8)
    it = coupling_from_forecast(base, fc, APPLIED, baseline, LOSS, 0.5, 0.5, horizon=8).interaction
    ws = WellSet.from_interaction(
        it.well_ids, it.building_ids, it.kinds, it.g_k_per_gj, ["a", "b"], it.offset_k, it.g_steps_k_per_gj
    )
    cs = CouplingSet(["a", "b"], ws, 8, CouplingSettings(interaction_limit_k=0.5, balance=False))
    cs.set_period(5, LOSS, APPLIED)
    return cs


def test_a_part_below_the_floor_is_kept_in_the_offset() -> None:
    cs = _coupling(0.3, 1e-30)
    assert cs.wells is not None and cs.wells.g_steps_k_per_gj is not None
    assert not np.any((cs.wells.g_steps_k_per_gj > 0) & (cs.wells.g_steps_k_per_gj < MIN_SENSITIVITY_K_PER_GJ))
    assert np.all(cs.wells.g_steps_k_per_gj[:, 0, :] == 0.0)  # a's warm well: nothing left to move it
    baseline = baseline_energy({"a": [10.0] * 8, "b": [-20.0] * 8}, ["a", "b"], 8)
    # at the baseline and at any other plan the row is the forecast
    assert cs.evaluate(baseline).disturbance_k[0, :4] == pytest.approx([0.3] * 4, abs=1e-12)
    other = {"a": np.zeros(8), "b": -5.0 * baseline["b"]}
    assert cs.evaluate(other).disturbance_k[0, :4] == pytest.approx([0.3] * 4, abs=1e-12)


def test_a_part_above_the_floor_still_moves_the_row() -> None:
    cs = _coupling(0.3, 0.3)
    assert cs.wells is not None and cs.wells.g_steps_k_per_gj is not None
    assert np.all(cs.wells.g_steps_k_per_gj[:, 0, 3] > MIN_SENSITIVITY_K_PER_GJ)
    # b discharging hard enough to push a's warm well over the limit is projected back onto it
    v = {"a": np.full(8, 10.0), "b": np.full(8, -400.0)}
    assert cs.evaluate(v).disturbance_k[0, :4].max() > 0.5
    proj = Projection(cs)
    z = proj.project(v)
    assert proj.last_feasible
    assert cs.evaluate(z).disturbance_k[0, :4].max() == pytest.approx(0.5, abs=1e-6)


def test_a_plume_no_plan_can_move_is_left_to_the_report() -> None:
    """0.6 K from the ground at a's warm well, against 0.5 K, with b's part below the floor:
    the projection has nothing to do there (every plan is as good) and leaves the plans as
    they are, and the report scores the row at 0.6 K."""
    cs = _coupling(0.6, 1e-30)
    v = {"a": np.full(8, 10.0), "b": np.full(8, -20.0)}
    proj = Projection(cs)
    z = proj.project(v)
    assert proj.last_feasible
    for a in v:
        assert z[a] == pytest.approx(v[a], abs=1e-4)
    report = cs.evaluate(z)
    assert report.max_disturbance_well == "a-warm"
    assert report.interaction_violation_k == pytest.approx(0.1, abs=1e-9)
    assert not report.feasible(1e-6, 1e-6)
