"""The ADMM finish by constraint generation (coordinator.centralized._attempt_generated)
against the whole fixed-binary problem, on the three real MPC buildings of test_admm.

From ``ACTIVE_SET_MIN_WELLS`` wells on the finish keeps only the interaction rows
near their limit, checks every row and adds the violated ones. Here the threshold
is overridden (``constraint_generation=True``) so that the three-building case takes that path; its answer must
be the whole problem's: the same cost, the same plans, the same feasibility, and,
when the binaries make the coupling infeasible, the same least violation.
"""

from __future__ import annotations

import numpy as np
import pytest

from coordinator.admm import AdmmCoordination, AdmmSettings
from coordinator.algorithm import CouplingLimits
from coordinator.arrays import interaction_from_pairs, period_context
from coordinator.centralized import JointSolution, solve_joint
from coordinator.constraints import CouplingSet
from coordinator.projection import ACTIVE_SET_MIN_WELLS
from grid.launch.inprocess import coordinated_period
from grid.protocol.local_problem import LocalProblem
from tests.test_admm import BINDING, G_PAIRS, IDS, N, summer_agents

#: the interaction limit binds (the balance is loose): the generation needs a second pass
TIGHT = CouplingLimits(interaction_limit_k=0.3, balance_window_periods=10, balance_tolerance_gj=1e5)
#: the two answers' plans agree to this [GJ] (an interior-point answer of a strongly
#: convex problem at a relative gap of 1e-9, see test_projection_active)
TOL_GJ = 0.05


def _both(
    problems: dict[str, LocalProblem],
    coupling: CouplingSet,
    start: dict[str, np.ndarray] | None,
) -> tuple[JointSolution, JointSolution]:
    whole = solve_joint(problems, coupling, fix_binaries=True)
    assert coupling.n_wells < ACTIVE_SET_MIN_WELLS  # the whole problem, by size
    generated = solve_joint(
        problems,
        coupling,
        fix_binaries=True,
        start_energy_gj=start,
        constraint_generation=True,
    )
    return whole, generated


def _max_diff_gj(a: JointSolution, b: JointSolution) -> float:
    return max(float(np.max(np.abs(a.energy_gj[k] - b.energy_gj[k]))) for k in a.energy_gj)


@pytest.mark.parametrize("limits", [BINDING, TIGHT], ids=["balance binds", "interaction binds"])
def test_generated_finish_is_the_whole_finish_when_the_coupling_binds(
    limits: CouplingLimits,
) -> None:
    inter = interaction_from_pairs(IDS, G_PAIRS)
    alg = AdmmCoordination(AdmmSettings(rho=0.005))
    run = coordinated_period(alg, 0, summer_agents(), limits, inter, apply=False)
    plans = run.last_plans
    problems = {a: p.problem for a, p in plans.items() if p.problem is not None}
    assert set(problems) == set(IDS)
    coupling = alg.coupling
    assert coupling is not None
    for start in ({a: np.asarray(p.energy_in_gj) for a, p in plans.items()}, None):
        whole, generated = _both(problems, coupling, start)
        assert whole.coupling_feasible and generated.coupling_feasible
        assert not generated.least_violating
        assert whole.report.binding  # the coupling binds at the answer
        if limits is TIGHT:
            assert whole.report.max_disturbance_k == pytest.approx(0.3, abs=1e-6)
        assert generated.report.max_disturbance_k == pytest.approx(whole.report.max_disturbance_k, abs=1e-6)
        assert generated.total_cost == pytest.approx(whole.total_cost, rel=1e-6)
        assert _max_diff_gj(whole, generated) <= TOL_GJ


def test_generated_finish_finds_the_same_least_violation() -> None:
    """The agents' own binaries cannot meet the tight balance (test_admm): both finishes
    return least-violating plans with the same violation and cost."""
    inter = interaction_from_pairs(IDS, G_PAIRS)
    agents = summer_agents()
    alg = AdmmCoordination()
    alg.start_period(period_context(IDS, N, BINDING, interaction=inter))
    plans = {a.agent_id: a.solve(0, 0, want_problem=True) for a in agents}
    coupling = alg.coupling
    assert coupling is not None
    coupling.set_period(0, {a: 0.99 for a in IDS}, {})
    problems = {a: p.problem for a, p in plans.items() if p.problem is not None}
    start = {a: np.asarray(p.energy_in_gj) for a, p in plans.items()}
    whole, generated = _both(problems, coupling, start)
    assert whole.least_violating and generated.least_violating
    assert "least-violating" in generated.note
    v_whole, v_gen = whole.report.normalized_violation, generated.report.normalized_violation
    assert v_whole > 0
    assert v_gen == pytest.approx(v_whole, rel=1e-5, abs=1e-7)
    assert generated.total_cost == pytest.approx(whole.total_cost, rel=1e-5)
