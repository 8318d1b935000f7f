"""The ADMM finish's storing-mode answer (coordinator.admm, ``_storing_finish``).

A mode's binary forces at least the pump's minimum flow (the MPC's (4e)), so a finish with
the binaries fixed can leave the interaction limit broken although switching pumps off
would keep it. Then the agents that move the violated rows are put in storing mode (no
flow, the backup serves them) and switched back one at a time where the limit still holds.
"""

from __future__ import annotations

import numpy as np
import pytest

from coordinator.algorithm import CouplingLimits
from coordinator.centralized import solve_joint
from tests.test_admm import summer_first_round


def _first_plans(limit_k: float):
    """The three summer buildings' round-0 problems and their own binaries, and the finish
    with those binaries fixed."""
    limits = CouplingLimits(interaction_limit_k=limit_k, balance_window_periods=10, balance_tolerance_gj=1e6)
    alg, _plans, problems = summer_first_round(limits)
    assert alg.coupling is not None
    own = {a: np.asarray(p.bool_values, dtype=float) for a, p in problems.items()}
    return alg, problems, own, solve_joint(problems, alg.coupling, fix_binaries=True, binaries=own)


@pytest.mark.parametrize("limit_k", [0.05, 0.01])
def test_storing_mode_keeps_the_limit_the_chosen_binaries_break(limit_k: float) -> None:
    alg, problems, own, sol = _first_plans(limit_k)
    # every agent pumps at least its minimum flow: A's warm well and B's cold well break the limit
    assert sol.least_violating and sol.report.interaction_violation_k > 0.05
    stored = alg._storing_finish(problems, {}, {}, own, sol)
    assert stored is not None
    better, which = stored
    assert better.coupling_feasible and not better.least_violating
    assert better.report.max_disturbance_k <= limit_k + 1e-6
    # C moves no violated row: it keeps its pump; A and B store (the backup serves them) on the
    # steps the MPC has binaries for, the applied first step among them
    assert "storing mode (A, B)" in which
    assert abs(better.u_m3_per_h["C"][0]) > 0
    assert better.u_m3_per_h["A"][0] == 0.0 and better.u_m3_per_h["B"][0] == 0.0
    assert better.total_cost > sol.total_cost  # the limit costs something


def test_storing_mode_is_not_tried_when_nothing_is_violated() -> None:
    alg, problems, own, sol = _first_plans(50.0)
    assert sol.coupling_feasible
    assert alg._storing_finish(problems, {}, {}, own, sol) is None
