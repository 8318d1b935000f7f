"""The finish's fixed-binary problem as stacked conic data (coordinator.direct_finish) against
the same problem built and solved through cvxpy: the same optimum to the solver's tolerance,
the coupling rows compiled once per coupling set and following the period's values."""

from __future__ import annotations

import numpy as np
import pytest

from coordinator.algorithm import CouplingLimits
from coordinator.centralized import JointSolution, solve_joint
from coordinator.direct_finish import coupling_form, solve_direct
from tests.test_admm import IDS, summer_first_round


def _setup(limits: CouplingLimits):
    alg, plans, problems = summer_first_round(limits)
    assert set(problems) == set(IDS) and alg.coupling is not None
    return alg.coupling, problems, plans


def _agree(direct: JointSolution, slow: JointSolution) -> None:
    assert direct.coupling_feasible == slow.coupling_feasible
    assert direct.least_violating == slow.least_violating
    assert direct.total_cost == pytest.approx(slow.total_cost, rel=1e-6, abs=1e-6)
    # the cost is flat near the optimum: two interior points stop a few MJ apart on plans of
    # hundreds of GJ (measured 2.4e-3 GJ on 507 GJ)
    for a in slow.energy_gj:
        assert np.max(np.abs(direct.energy_gj[a] - slow.energy_gj[a])) <= 1e-2
    assert direct.report.max_disturbance_k == pytest.approx(slow.report.max_disturbance_k, abs=1e-6)


@pytest.mark.parametrize("limit_k, tol_gj", [(50.0, 1e6), (0.5, 500.0), (0.3, 200.0)])
def test_direct_finish_is_the_cvxpy_finish(limit_k: float, tol_gj: float) -> None:
    limits = CouplingLimits(interaction_limit_k=limit_k, balance_window_periods=10, balance_tolerance_gj=tol_gj)
    coupling, problems, _ = _setup(limits)
    # the binaries at which the cvxpy finish is feasible: all pumps off on the binary steps
    # where the agents' own binaries would break a tight limit
    bins = {a: np.zeros_like(np.asarray(p.bool_values, dtype=float)) for a, p in problems.items()}
    slow = solve_joint(problems, coupling, fix_binaries=True, binaries=bins, direct_finish=False)
    assert not slow.least_violating
    arrays = {a: p.arrays() for a, p in problems.items()}
    assert solve_direct(arrays, coupling, {}, bins, 1e-7, 1e3) is not None  # the direct path answered
    fast = solve_joint(problems, coupling, fix_binaries=True, binaries=bins)
    _agree(fast, slow)
    assert fast.report.max_disturbance_k <= limit_k + 1e-6


def test_held_agent_enters_with_its_energies() -> None:
    limits = CouplingLimits(interaction_limit_k=0.5, balance_window_periods=10, balance_tolerance_gj=500.0)
    coupling, problems, plans = _setup(limits)
    held = {"C": np.asarray(plans["C"].energy_in_gj, dtype=float)}
    rest = {a: p for a, p in problems.items() if a != "C"}
    bins = {a: np.zeros_like(np.asarray(p.bool_values, dtype=float)) for a, p in rest.items()}
    kw = dict(fixed_energy_gj=held, fixed_u_m3_per_h={"C": np.asarray(plans["C"].u_m3_per_h)}, binaries=bins)
    slow = solve_joint(rest, coupling, fix_binaries=True, direct_finish=False, **kw)
    fast = solve_joint(rest, coupling, fix_binaries=True, **kw)
    _agree(fast, slow)
    assert fast.fixed_agents == ["C"]
    assert np.array_equal(fast.energy_gj["C"], held["C"])


def test_infeasible_binaries_go_to_the_cvxpy_path() -> None:
    """The agents' own binaries force every pump's minimum flow: with a tight limit no point
    exists; the direct solve gives no answer and the finish's least-violating stages answer."""
    limits = CouplingLimits(interaction_limit_k=0.01, balance_window_periods=10, balance_tolerance_gj=1e6)
    coupling, problems, _ = _setup(limits)
    own = {a: np.asarray(p.bool_values, dtype=float) for a, p in problems.items()}
    arrays = {a: p.arrays() for a, p in problems.items()}
    assert solve_direct(arrays, coupling, {}, own, 1e-7, 1e3) is None
    sol = solve_joint(problems, coupling, fix_binaries=True, binaries=own)
    assert sol.least_violating and not sol.coupling_feasible


def test_coupling_rows_compiled_once_follow_the_period_values() -> None:
    limits = CouplingLimits(interaction_limit_k=0.5, balance_window_periods=10, balance_tolerance_gj=500.0)
    coupling, problems, _ = _setup(limits)
    bins = {a: np.zeros_like(np.asarray(p.bool_values, dtype=float)) for a, p in problems.items()}
    form = coupling_form(coupling, 1e-7)
    first = solve_joint(problems, coupling, fix_binaries=True, binaries=bins)
    # a later period of the same set: a history that leaves little of the balance's tolerance,
    # and other loss factors (new Parameter values, the same compiled rows)
    coupling.set_period(3, {"A": 0.95, "B": 0.97, "C": 0.99}, {a: [-150.0, -150.0, -100.0] for a in IDS})
    assert coupling_form(coupling, 1e-7) is form
    slow = solve_joint(problems, coupling, fix_binaries=True, binaries=bins, direct_finish=False)
    fast = solve_joint(problems, coupling, fix_binaries=True, binaries=bins)
    _agree(fast, slow)
    assert abs(fast.total_cost - first.total_cost) > 1e-3  # the new values changed the answer
