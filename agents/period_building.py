"""A building reduced to its MPC and its store, for coordination in one process.

:class:`PeriodBuilding` is what a coordination study or test needs of a
building: the round-0 plan on a given demand series, the re-solve a round
asks for (targets, duals and rho, or fixed modes) and the applied first move.
It has no wells, adoption, permits or weather: the demand is handed in as an
array, the plant is :func:`agents.plant.apply_flow` on the store alone. The
solve and the plan message are the building process's own
(:func:`agents.step.solve_plan`, :func:`agents.step.plan_message`), so a
study over these buildings coordinates the same MPC the processes run.

:func:`grid.launch.inprocess.coordinated_period` plays one period of a
coordination algorithm over a list of them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from agents import ates_model as am
from agents.mpc import CouplingTerms, MpcController, stage_cost
from agents.plant import apply_flow
from agents.step import plan_message, solve_plan
from grid.physics import PERIOD_H
from grid.protocol import messages as m

__all__ = ["RoundAsk", "PeriodBuilding"]


class RoundAsk(Protocol):
    """What a building reads of a coordinator's round request (``coordinator.algorithm.RoundRequest``)."""

    @property
    def rho(self) -> float: ...
    @property
    def targets_gj(self) -> Mapping[str, Sequence[float]]: ...
    @property
    def duals_gj(self) -> Mapping[str, Sequence[float]]: ...
    @property
    def fix_binaries(self) -> bool: ...
    @property
    def want_problem(self) -> bool: ...


@dataclass
class PeriodBuilding:
    """One building's MPC over ``demand_gj`` (per period, GJ; negative stores heat) and its store.

    ``plan`` is its latest plan, ``applied`` the energy it put into the store
    in each applied period [GJ], ``stage_costs`` the objective's terms of each
    applied period.
    """

    agent_id: str
    demand_gj: NDArray[np.float64]
    params: am.AtesParams = am.PHYSICAL
    horizon: int = 12
    q_s_gj: float = 0.0
    ctrl: Any = None
    plan: m.Plan | None = None
    applied: list[float] = field(default_factory=list)
    stage_costs: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.ctrl is None:
            self.ctrl = MpcController(self.params, horizon=self.horizon)

    def forecast(self, k: int) -> NDArray[np.float64]:
        """The demand of periods k .. k + horizon - 1 (perfect foresight over the given series)."""
        return np.asarray(self.demand_gj[k : k + self.horizon], dtype=float)

    def solve(
        self,
        k: int,
        round_no: int,
        coupling: CouplingTerms | None = None,
        fixed: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
        want_problem: bool = False,
    ) -> m.Plan:
        """Period k's plan of round ``round_no``, with the round's coupling terms or fixed modes."""
        d = self.forecast(k)
        res = solve_plan(self.ctrl, self.q_s_gj, d, coupling=coupling, fixed_modes=fixed, label=self.agent_id)
        problem = self.ctrl.local_problem() if want_problem else None
        env = dict(sender=self.agent_id, run_id="inprocess", period=k, sim_time_h=k * PERIOD_H)
        self.plan = plan_message(res, env, self.agent_id, round_no, d, self.params.loss_a, problem=problem)
        return self.plan

    def answer(self, k: int, request: RoundAsk, round_no: int) -> m.Plan:
        """The re-solve a round asks for: its targets, duals and rho, or the last plan's modes fixed."""
        coupling = None
        if self.agent_id in request.targets_gj:
            coupling = CouplingTerms(
                np.asarray(request.targets_gj[self.agent_id]),
                np.asarray(request.duals_gj.get(self.agent_id, [0.0] * self.horizon)),
                request.rho,
            )
        fixed = None
        if request.fix_binaries and self.plan is not None:
            fixed = (np.asarray(self.plan.s_h, dtype=float), np.asarray(self.plan.s_n, dtype=float))
        return self.solve(k, round_no, coupling=coupling, fixed=fixed, want_problem=request.want_problem)

    def apply(self, k: int, u_m3_per_h: float) -> float:
        """Apply period k's accepted flow to the store; the energy that went in [GJ]."""
        out = apply_flow(self.params, self.q_s_gj, u_m3_per_h, float(self.demand_gj[k]))
        self.stage_costs.append(
            stage_cost(self.ctrl.weights, self.params, out.backup_gj, self.q_s_gj, u_m3_per_h, out.s_h)
        )
        self.q_s_gj = out.q_next_gj
        self.applied.append(out.energy_in_gj)
        return float(out.energy_in_gj)
