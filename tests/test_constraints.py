"""Coupling constraints, their exact evaluation and the ADMM projection on hand-checkable cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator.constraints import (
    CouplingSet,
    CouplingSettings,
    WellSet,
    balance_windows,
    held_energy_gj,
    max_balance_rows,
)
from coordinator.projection import Projection
from grid.errors import ConfigError, SolverError


def exchange(tol: float, agents=("a", "b"), horizon: int = 1, window: int = 1, scope: str = "area"):
    s = CouplingSettings(
        balance_window_periods=window, balance_tolerance_gj=tol, interaction=False, balance_scope=scope
    )
    cs = CouplingSet(list(agents), None, horizon, s)
    cs.set_period(0, {a: 0.9 for a in agents}, {})
    return cs


def pair(g: float = 0.01, horizon: int = 1, limit: float = 0.5, extra: dict | None = None) -> WellSet:
    """Buildings A, B; A's warm well sits next to B's cold well (|G| = g both ways)."""
    ids = ["A-warm", "A-cold", "B-warm", "B-cold"]
    G = np.zeros((4, 4))
    np.fill_diagonal(G, [2e-3, -2e-3, 2e-3, -2e-3])  # own wells: never counted
    G[3, 0], G[0, 3] = g, -g
    for (j, i), v in (extra or {}).items():
        G[ids.index(j), ids.index(i)] = v
    return WellSet.from_interaction(ids, ["A", "A", "B", "B"], ["warm", "cold", "warm", "cold"], G, ["A", "B"])


def interaction_set(ws: WellSet, horizon: int = 1, limit: float = 0.5, loss: float = 0.5, history=None):
    s = CouplingSettings(interaction_limit_k=limit, balance=False)
    cs = CouplingSet(["A", "B"], ws, horizon, s)
    cs.set_period(len((history or {}).get("A", [])), {"A": loss, "B": loss}, history or {})
    return cs


# --------------------------------------------------------------------------- pure functions


def test_held_energy_recursion_by_hand():
    # A = 0.5, half of B*u held warm / cold: warm fills on charging, empties on discharging, never < 0
    w, c = held_energy_gj([10.0, 10.0, -30.0, 5.0], 0.5, 0.5, 0.5)
    assert w.tolist() == [0.0, 5.0, 7.5, 0.0, 2.5]
    assert c.tolist() == [0.0, 0.0, 0.0, 15.0, 5.0]


def test_held_energy_rejects_nan():
    with pytest.raises(ConfigError, match=r"energy_in_gj\[1\]"):
        held_energy_gj([1.0, math.nan], 0.9, 0.5, 0.5)


def test_balance_windows_inside_the_horizon():
    assert balance_windows(50, 10, 52) == [(0, 0, 1)]  # window 0 ends at period 51 = step 1
    assert balance_windows(3, 10, 52) == []  # its end is beyond the horizon
    assert balance_windows(3, 10, 4) == [(0, 0, 0), (1, 1, 4), (2, 5, 8)]
    assert max_balance_rows(10, 4) == 3 and max_balance_rows(45, 52) == 1


def test_settings_from_temperatures_and_bad_values():
    s = CouplingSettings.from_temperatures(16.0, 8.0, 12.0)
    assert (s.warm_share, s.cold_share) == (0.5, 0.5)
    s = CouplingSettings.from_temperatures(18.0, 8.0, 10.0)
    assert s.warm_share == pytest.approx(0.8) and s.cold_share == pytest.approx(0.2)
    with pytest.raises(ConfigError, match="interaction_limit_k"):
        CouplingSettings(interaction_limit_k=0.0)
    with pytest.raises(ConfigError, match="balance_scope"):
        CouplingSettings(balance_scope="city")
    with pytest.raises(ConfigError, match="balance_window_periods"):
        CouplingSettings(balance_window_periods=0)


# --------------------------------------------------------------------------- well set and evaluation


def test_well_set_keeps_only_other_buildings_opposite_wells():
    ws = pair(extra={("B-warm", "A-warm"): 5e-3, ("A-cold", "B-cold"): -5e-3})  # same kind: not coupled
    g = ws.g_opposite_k_per_gj
    assert g[3, 0] == 0.01 and g[0, 3] == 0.01
    assert np.count_nonzero(g) == 2  # own wells and same-kind pairs dropped
    lost = WellSet.from_interaction(
        ["A-warm", "A-cold", "B-warm", "B-cold"],
        ["A", "A", "B", "B"],
        ["warm", "cold", "warm", "cold"],
        np.eye(4),
        ["B"],
    )
    assert lost.well_ids == ("B-warm", "B-cold")  # a lost agent's wells leave the set


def test_well_set_rejects_nan_coefficients():
    g = np.zeros((4, 4))
    g[1, 2] = np.nan
    with pytest.raises(ConfigError, match="g_k_per_gj"):
        WellSet.from_interaction(
            ["A-warm", "A-cold", "B-warm", "B-cold"],
            ["A", "A", "B", "B"],
            ["warm", "cold", "warm", "cold"],
            g,
            ["A", "B"],
        )


def test_evaluate_interaction_by_hand():
    cs = interaction_set(pair(), horizon=3, loss=0.5)
    # A charges 120 GJ then 40 then gives back 200: warm held 60, 50, 0 -> 0.6, 0.5, 0 K at B-cold
    rep = cs.evaluate({"A": [120.0, 40.0, -200.0], "B": [0.0, 0.0, 0.0]})
    assert rep.max_disturbance_k == pytest.approx(0.6)
    assert rep.max_disturbance_well == "B-cold" and rep.max_disturbance_step == 1
    assert rep.interaction_violation_k == pytest.approx(0.1)
    assert rep.disturbance_k[3].tolist() == pytest.approx([0.6, 0.5, 0.0])
    # A's cold well holds 100 GJ after step 3; B's warm well has no opposite neighbour of A's cold: 0 K
    assert rep.disturbance_k[2].tolist() == [0.0, 0.0, 0.0]
    assert [b.name for b in rep.binding] == ["interaction at B-cold"]
    assert not rep.feasible()


def test_evaluate_balance_by_hand_with_history():
    s = CouplingSettings(balance_window_periods=4, balance_tolerance_gj=10.0, interaction=False)
    cs = CouplingSet(["a", "b"], None, 3, s)
    cs.set_period(2, {"a": 0.9, "b": 0.9}, {"a": [5.0, 5.0], "b": [10.0, 0.0]})
    # window 0 = periods 0-3: history 20 GJ, planned steps 0-1 inside it
    rep = cs.evaluate({"a": [1.0, 2.0, 100.0], "b": [-3.0, -40.0, 100.0]})
    ((label, value),) = rep.balance_values_gj
    assert "window 0" in label and value == pytest.approx(20.0 + 1 + 2 - 3 - 40)
    assert rep.balance_violation_gj == pytest.approx(10.0)


def test_per_building_balance_rows():
    cs = exchange(0.0, scope="building")
    rep = cs.evaluate({"a": [3.0], "b": [-3.0]})
    assert [v for _, v in rep.balance_values_gj] == [3.0, -3.0]  # area-wide it would be 0
    assert rep.balance_violation_gj == 3.0


def test_set_period_rejects_bad_values():
    cs = exchange(0.0)
    with pytest.raises(ConfigError, match="loss_a"):
        cs.set_period(0, {"a": 1.0, "b": 0.9}, {})
    with pytest.raises(ConfigError, match=r"applied_gj\[a\]"):
        cs.set_period(1, {"a": 0.9, "b": 0.9}, {"a": [math.inf]})
    with pytest.raises(ConfigError, match="len"):
        cs.set_period(1, {"a": 0.9, "b": 0.9}, {"a": [1.0, 2.0]})


# --------------------------------------------------------------------------- projection


def test_projection_exchange_constraint_by_hand():
    # sum must be 0: subtract the mean excess from each agent
    z = Projection(exchange(0.0)).project({"a": [3.0], "b": [1.0]})
    assert z["a"] == pytest.approx([1.0], abs=1e-6) and z["b"] == pytest.approx([-1.0], abs=1e-6)
    # |sum| <= 1: remove the excess 3 in equal parts
    z = Projection(exchange(1.0)).project({"a": [3.0], "b": [1.0]})
    assert z["a"] == pytest.approx([1.5], abs=1e-6) and z["b"] == pytest.approx([-0.5], abs=1e-6)
    # inside the set: unchanged
    z = Projection(exchange(1.0)).project({"a": [0.3], "b": [0.2]})
    assert z["a"] == pytest.approx([0.3], abs=1e-6) and z["b"] == pytest.approx([0.2], abs=1e-6)


def test_projection_balance_with_history_and_per_building():
    s = CouplingSettings(balance_window_periods=2, balance_tolerance_gj=0.0, interaction=False)
    cs = CouplingSet(["a", "b"], None, 1, s)
    cs.set_period(1, {"a": 0.9, "b": 0.9}, {"a": [2.0], "b": [0.0]})  # the window ends now; 2 GJ applied
    z = Projection(cs).project({"a": [0.0], "b": [0.0]})
    assert z["a"] == pytest.approx([-1.0], abs=1e-6) and z["b"] == pytest.approx([-1.0], abs=1e-6)
    z = Projection(exchange(0.0, scope="building")).project({"a": [3.0], "b": [-1.0]})
    assert z["a"] == pytest.approx([0.0], abs=1e-6) and z["b"] == pytest.approx([0.0], abs=1e-6)


def test_projection_interaction_by_hand():
    # held warm of A at step 1 = 0.5 e <= 0.5 K / 0.01 K/GJ = 50 GJ  ->  e <= 100
    proj = Projection(interaction_set(pair(), loss=0.5))
    z = proj.project({"A": [300.0], "B": [0.0]})
    assert z["A"] == pytest.approx([100.0], abs=1e-5) and proj.last_feasible
    # with history: 60 GJ applied last period -> held 30, decays to 15; 15 + 0.5 e <= 50 -> e <= 70
    proj = Projection(interaction_set(pair(), loss=0.5, history={"A": [60.0], "B": [0.0]}))
    z = proj.project({"A": [300.0], "B": [5.0]})
    assert z["A"] == pytest.approx([70.0], abs=1e-5)
    assert z["B"] == pytest.approx([5.0], abs=1e-5)  # B's cold well never touches A's warm well's row


def test_projection_of_an_empty_set_is_least_violating():
    # A's warm AND cold wells each sit next to an opposite well of B (|G| = 0.02: at most 25 GJ held).
    # History: charge 200 GJ, give back 100 -> warm holds 49, cold 50 (A = 0.99, half shares),
    # decayed to 48.51 and 49.5: 48.51 + 0.5 e <= 25 and 49.5 - 0.5 e <= 25 cannot both hold.
    ws = pair(g=0.02, extra={("B-warm", "A-cold"): -0.02, ("A-cold", "B-warm"): 0.02})
    cs = interaction_set(ws, loss=0.99, history={"A": [200.0, -100.0], "B": [0.0, 0.0]})
    assert cs.held0_gj[:2] == pytest.approx([49.0, 50.0])
    proj = Projection(cs)
    z = proj.project({"A": [10.0], "B": [0.0]})
    assert not proj.last_feasible
    # every e in [-47.02, 49] violates by the same 0.96 K in total: the closest such point
    assert z["A"] == pytest.approx([10.0], abs=1e-3)
    z = proj.project({"A": [150.0], "B": [0.0]})
    assert z["A"] == pytest.approx([49.0], abs=1e-3)
    z = proj.project({"A": [-100.0], "B": [0.0]})
    assert z["A"] == pytest.approx([-47.02], abs=1e-3)


def test_a_stopped_solver_is_answered_in_slack_form(monkeypatch):
    """Clarabel's 'solver_error' on the hard projection (seen at d = 2.25) is not a failure of the
    period: the slack form answers, feasible where the least violation is zero."""
    import coordinator.projection as cons

    real = cons._solve

    def first_stops(problem, solver, once=False):
        return "solver_error" if problem is proj._hard else real(problem, solver, once)

    proj = Projection(interaction_set(pair(), loss=0.5))
    monkeypatch.setattr(cons, "_solve", first_stops)
    z = proj.project({"A": [300.0], "B": [0.0]})
    assert z["A"] == pytest.approx([100.0], abs=1e-4) and proj.last_feasible  # as the hard form's answer
    # the empty set of the test above: least-violating, and said so
    ws = pair(g=0.02, extra={("B-warm", "A-cold"): -0.02, ("A-cold", "B-warm"): 0.02})
    proj = Projection(interaction_set(ws, loss=0.99, history={"A": [200.0, -100.0], "B": [0.0, 0.0]}))
    z = proj.project({"A": [150.0], "B": [0.0]})
    assert z["A"] == pytest.approx([49.0], abs=1e-3) and not proj.last_feasible
    # both forms stopped: an error naming the projection
    monkeypatch.setattr(cons, "_solve", lambda problem, solver, once=False: "solver_error")
    with pytest.raises(SolverError, match="projection onto the coupling set failed"):
        proj.project({"A": [150.0], "B": [0.0]})


def test_projection_rejects_nan_before_the_solver():
    proj = Projection(exchange(0.0))
    with pytest.raises(ConfigError, match=r"v\[b\]\[0\]"):
        proj.project({"a": [1.0], "b": [math.nan]})
