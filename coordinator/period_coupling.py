"""What the coordination algorithms share: the period's coupling set, reading
plans, and the decisions they can fall back to.

* :class:`CouplingCache` builds the :class:`~coordinator.constraints.CouplingSet`
  of a period from its :class:`~coordinator.algorithm.PeriodContext` and
  keeps it (and its projection) while the structure stays the same — agent
  set, wells, horizon, settings. A lost agent is not in the context's agent
  set, so its wells leave the coupling set from the next period on.
* :func:`safe_fallback`: the agents' own last plans when they satisfy the
  coupling, else zero flow for every agent this period (storing mode; the
  backup covers the demand; held energies only decay and the balance stays
  where it is).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coordinator.algorithm import DecisionDraft, PeriodContext
from coordinator.constraints import CouplingReport, CouplingSet, CouplingSettings, HeldState, WellSet
from coordinator.neighbourhoods import Block, NeighbourhoodSplit, projection_for
from coordinator.projection import ActiveSetProjection, Projection
from grid.errors import ConfigError, GridError, require_finite_array
from grid.protocol.local_problem import LocalProblem
from grid.protocol.messages import Plan

log = logging.getLogger(__name__)

#: Coupling values within these of their limits count as satisfied when
#: plans are checked as they come (agents' own plans, no margin).
FEAS_TOL_K = 1e-9
FEAS_TOL_GJ = 1e-7


@dataclass
class JointSolution:
    """Answer of :func:`coordinator.centralized.solve_joint` (energies GJ, flows m3/h, costs in the agents' cost units)."""

    status: str
    #: True when the coupling constraints hold (within the solver's margin)
    coupling_feasible: bool
    least_violating: bool
    u_m3_per_h: dict[str, np.ndarray]
    energy_gj: dict[str, np.ndarray]
    local_cost: dict[str, float]
    report: CouplingReport
    solve_ms: float = 0.0
    solver_status: str = ""
    note: str = ""
    fixed_agents: list[str] = field(default_factory=list)

    @property
    def total_cost(self) -> float:
        return float(sum(self.local_cost.values()))


def coupling_settings(ctx: PeriodContext) -> CouplingSettings:
    """The coupling settings of the period (limits from the scenario via the context)."""
    return ctx.limits


class CouplingCache:
    """The period's :class:`CouplingSet` (and its projection), rebuilt only when
    the structure changes (agent set, wells, horizon, settings).

    ``neighbourhood_buildings`` > 0 splits the ADMM projection into neighbourhoods of at
    most that many buildings (:mod:`coordinator.neighbourhoods`) when the set has more
    agents than that; 0 keeps one projection.
    """

    def __init__(self, neighbourhood_buildings: int = 0) -> None:
        self.coupling: CouplingSet | None = None
        self._projection: Projection | ActiveSetProjection | None = None
        self._split: NeighbourhoodSplit | None = None
        self.neighbourhood_buildings = int(neighbourhood_buildings)
        self.rebuilds = 0

    def for_period(self, ctx: PeriodContext) -> CouplingSet:
        settings = coupling_settings(ctx)
        wells = None
        if ctx.interaction is not None and settings.interaction:
            it = ctx.interaction
            wells = WellSet.from_interaction(
                it.well_ids,
                it.building_ids,
                it.kinds,
                it.g_k_per_gj,
                ctx.agents,
                offset_k=it.offset_k,
                g_steps_k_per_gj=it.g_steps_k_per_gj,
            )
        cand = (tuple(ctx.agents), wells.key if wells is not None else None, ctx.horizon, settings)
        if self.coupling is None or self.coupling.key != cand:
            self.coupling = CouplingSet(ctx.agents, wells, ctx.horizon, settings)
            self._projection = None
            self._split = None
            self.rebuilds += 1
            log.info(
                "coupling set: %d agents, %d wells, N = %d, %d balance rows",
                len(ctx.agents),
                self.coupling.n_wells,
                ctx.horizon,
                self.coupling.n_balance_rows,
            )
        if wells is not None and self.coupling.wells is not None:
            self.coupling.set_offset(wells.offset_k)  # values, not structure: no rebuild
        return self.coupling

    @property
    def projection(self) -> Projection | ActiveSetProjection:
        """The ADMM projection: the whole QP below ``ACTIVE_SET_MIN_WELLS`` wells, by
        constraint generation from there on (the same point, fewer rows per solve)."""
        if self._projection is None:
            if self.coupling is None:
                raise ConfigError("coupling set", None, "for_period() before the projection")
            self._projection = projection_for(self.coupling)
        return self._projection

    @property
    def split(self) -> bool:
        """Whether the ADMM projection is split by neighbourhood this period."""
        c = self.coupling
        k = self.neighbourhood_buildings
        return c is not None and c.wells is not None and k > 0 and len(c.agents) > k

    @property
    def blocks(self) -> list[Block]:
        """The sets of the ADMM consensus: the neighbourhoods and the balance when
        :attr:`split`, else the whole set with :attr:`projection` (weights 1)."""
        if self.coupling is None:
            raise ConfigError("coupling set", None, "for_period() before the projection")
        if not self.split:
            return [Block(self.coupling.agents, self.coupling, self.projection)]
        return self._neighbourhoods(self.coupling).blocks

    def _neighbourhoods(self, coupling: CouplingSet) -> NeighbourhoodSplit:
        if self._split is None:
            self._split = NeighbourhoodSplit(coupling, self.neighbourhood_buildings)
        return self._split

    def set_period(
        self,
        period: int,
        loss_a: Mapping[str, float],
        applied_gj: Mapping[str, Sequence[float]],
        held: HeldState | None = None,
    ) -> None:
        """The period's values (:meth:`CouplingSet.set_period`) in the whole set and, when
        split, in every neighbourhood."""
        if self.coupling is None:
            raise ConfigError("coupling set", None, "for_period() before set_period()")
        self.coupling.set_period(period, loss_a, applied_gj, held)
        if self.split:
            self._neighbourhoods(self.coupling).set_period(period, loss_a, applied_gj, held)


def applied_history(ctx: PeriodContext) -> dict[str, list[float]]:
    """Applied energy per agent, one entry per past period (see PeriodContext)."""
    return {a: list(v)[-ctx.period :] if ctx.period else [] for a, v in ctx.applied_energy_gj.items()}


def plan_loss_a(plan: Plan, default: float | None) -> float:
    a = plan.loss_a if plan.loss_a is not None else default
    if a is None:
        raise ConfigError(f"plan[{plan.agent_id}].loss_a", None, "the agent's storage loss factor A in [0, 1)")
    return float(a)


def plan_problem(plan: Plan) -> LocalProblem | None:
    return plan.problem


def energies(plans: Mapping[str, Plan], agents: Sequence[str]) -> dict[str, np.ndarray]:
    return {a: require_finite_array(f"plan[{a}].energy_in_gj", plans[a].energy_in_gj) for a in agents}


def draft_from_plans(plans: Mapping[str, Plan], agents: Sequence[str], **kw: Any) -> DecisionDraft:
    return DecisionDraft(
        accepted_u_m3_per_h={a: float(plans[a].u_m3_per_h[0]) for a in agents},
        accepted_energy_gj={a: [float(x) for x in plans[a].energy_in_gj] for a in agents},
        **kw,
    )


def draft_from_joint(sol: JointSolution, **kw: Any) -> DecisionDraft:
    """From a :class:`JointSolution`."""
    return DecisionDraft(
        accepted_u_m3_per_h={a: float(u[0]) for a, u in sol.u_m3_per_h.items()},
        accepted_energy_gj={a: [float(x) for x in e] for a, e in sol.energy_gj.items()},
        **kw,
    )


def safe_fallback(
    coupling: CouplingSet, horizon: int, plans: Mapping[str, Plan], agents: Sequence[str], reason: str
) -> tuple[DecisionDraft, CouplingReport | None]:
    """The safe decision when no coordinated one can be made (see module doc)."""
    try:
        rep = coupling.evaluate(energies(plans, agents))
    except GridError:
        rep = None
    if rep is not None and rep.feasible(FEAS_TOL_K, FEAS_TOL_GJ):
        return draft_from_plans(
            plans,
            agents,
            coupling_feasible=True,
            fallback=True,
            max_planned_disturbance_k=rep.max_disturbance_k,
            note=f"safe fallback ({reason}): the agents' last plans satisfy the coupling",
        ), rep
    note = f"safe fallback ({reason}): zero flow for every agent this period (storing mode, backup covers the demand)"
    try:
        rep0 = coupling.evaluate({a: np.zeros(horizon) for a in agents})
    except GridError:
        rep0 = None
    return DecisionDraft(
        accepted_u_m3_per_h={a: 0.0 for a in agents},
        accepted_energy_gj={a: [0.0] * horizon for a in agents},
        fallback=True,
        coupling_feasible=rep0 is not None and rep0.feasible(FEAS_TOL_K, FEAS_TOL_GJ),
        max_planned_disturbance_k=rep0.max_disturbance_k if rep0 is not None else 0.0,
        note=note,
    ), rep0


__all__ = [
    "JointSolution",
    "CouplingCache",
    "coupling_settings",
    "applied_history",
    "plan_loss_a",
    "plan_problem",
    "energies",
    "draft_from_plans",
    "draft_from_joint",
    "safe_fallback",
    "FEAS_TOL_K",
    "FEAS_TOL_GJ",
]
