"""All buildings and the coupling constraints in one problem, in the coordinator.

How the coordinator gets the buildings' problems without importing the
agents (README, Layout): each agent ships its period MIQP as data, a
:class:`grid.protocol.local_problem.LocalProblem` — the conic standard form cvxpy
builds for the agent's own DPP problem at this period's parameters (linear
rows, one second-order cone for the squared terms, bounds, binary columns)
with the columns of its pump flows. The coordinator stacks these blocks
(block-diagonal, each agent's own variables), writes each agent's energy
vector ``e_a = B x_a[flow_cols]`` and adds the coupling rows of
:class:`coordinator.constraints.CouplingSet` on them. Nothing of the ATES
model is written here; a change of the agents' formulation travels with
the data.

:func:`solve_joint` solves

* the joint MIQP with SCIP (centralized mode, ``fix_binaries=False``), or
* the convex remainder with every agent's binaries fixed at its shipped
  ``bool_values`` with Clarabel (the ADMM finish, ``fix_binaries=True``).

When the coupling makes the problem infeasible, it returns the
least-violating plans instead: first the smallest normalized violation
(sum of violations over their limits) over the agents' own feasible sets,
then the cheapest plans with that violation; the answer says so.

:class:`CentralizedCoordination` is the ``centralized`` algorithm of
``grid run SCENARIO --centralized``: the agents solve their own MIQP at the
clock and ship it; the coordinator solves the joint problem and decides.
"""

from __future__ import annotations

import logging
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np

from coordinator.algorithm import DecisionDraft, PeriodContext, RoundInput, RoundRequest
from coordinator.constraints import CouplingSet
from coordinator.direct_finish import solve_direct
from coordinator.period_coupling import (
    FEAS_TOL_GJ,
    FEAS_TOL_K,
    CouplingCache,
    JointSolution,
    applied_history,
    draft_from_joint,
    energies,
    plan_loss_a,
    plan_problem,
    safe_fallback,
)
from coordinator.projection import ACTIVE_SET_MIN_WELLS, ActiveSetProjection, rows_near_limit, solve_clarabel
from grid.errors import CallOrderError, ConfigError, GridError, SolverError
from grid.protocol.local_problem import LocalProblem, ProblemArrays
from grid.scip import ScipAdapter

log = logging.getLogger(__name__)

#: Coupling limits are tightened by this fraction in the joint solves, so
#: that the solver's feasibility tolerance stays inside the true limits.
MARGIN_REL = 1e-7


class _Block:
    """One agent's standard form as cvxpy objects (binaries fixed at ``binaries`` when given)."""

    def __init__(self, agent: str, pa: ProblemArrays, binaries: np.ndarray | cp.Parameter | None) -> None:
        self.agent = agent
        self.pa = pa
        n = pa.n_cols
        self.integer = binaries is None and pa.bool_cols.size > 0
        self.x = cp.Variable(
            n, boolean=[tuple(int(j) for j in pa.bool_cols)] if self.integer else False, name=f"x_{agent}"
        )
        a, b, x = pa.a, pa.b, self.x
        ne, nl = pa.n_eq, pa.n_leq
        cons = []
        if ne:
            cons.append(a[:ne] @ x == b[:ne])
        if nl:
            cons.append(a[ne : ne + nl] @ x <= b[ne : ne + nl])
        r = ne + nl
        for m in pa.soc_dims:
            cons.append(cp.SOC(b[r] - a[r] @ x, b[r + 1 : r + m] - a[r + 1 : r + m] @ x))
            r += m
        lo = np.flatnonzero(np.isfinite(pa.lb))
        hi = np.flatnonzero(np.isfinite(pa.ub))
        if lo.size:
            cons.append(x[lo] >= pa.lb[lo])
        if hi.size:
            cons.append(x[hi] <= pa.ub[hi])
        if binaries is not None and pa.bool_cols.size:
            if binaries.size != pa.bool_cols.size:
                raise ConfigError(
                    f"problem[{agent}].bool_values", binaries.size, f"{pa.bool_cols.size} values to fix the binaries"
                )
            cons.append(x[pa.bool_cols] == binaries)
        self.constraints = cons
        self.energy = pa.energy_per_flow_gj * x[pa.flow_cols]
        self.objective = pa.c @ x + pa.offset

    def binaries(self) -> np.ndarray:
        """The binary columns' values (rounded)."""
        on: np.ndarray = np.asarray(self.x.value, dtype=float)[self.pa.bool_cols] >= 0.5
        return on.astype(float)

    @property
    def solved(self) -> bool:
        return self.x.value is not None

    def values(self) -> tuple[np.ndarray, np.ndarray, float]:
        return _values(self.pa, np.asarray(self.x.value, dtype=float))


def _values(pa: ProblemArrays, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """An agent's flows [m3/h], energies [GJ] and local cost at its columns ``x``."""
    u = x[pa.flow_cols].copy()
    u[np.abs(u) < 1e-7] = 0.0
    cost = pa.objective_scale * (float(pa.c @ x) + pa.offset)
    return u, pa.energy_per_flow_gj * u, cost


class _Point:
    """An agent's answer as numbers (the direct finish, :mod:`coordinator.direct_finish`)."""

    solved = True

    def __init__(self, pa: ProblemArrays, x: np.ndarray) -> None:
        self.pa, self.x = pa, x

    def values(self) -> tuple[np.ndarray, np.ndarray, float]:
        return _values(self.pa, self.x)


#: The stacked objective is written in units of this many cost units. Left in
#: the agents' solver scaling (~1e-2 for the physical preset) Clarabel stops
#: early on the stacked problem: measured 2 % above SCIP's optimum with the
#: same binaries; in kilo-cost-units both agree to 1e-8 (docs/coordination.md).
OBJECTIVE_UNIT = 1e3


@dataclass
class _Attempt:
    blocks: Mapping[str, _Block | _Point]
    status: str
    solver_status: str
    least_violating: bool
    note: str


def _attempt(
    arrays: Mapping[str, ProblemArrays],
    coupling: CouplingSet,
    energy_fixed: Mapping[str, np.ndarray],
    binaries: Mapping[str, np.ndarray] | None,
    mip_gap: float,
    time_limit_s: float,
    margin_rel: float,
    interaction_rows: np.ndarray | None = None,
) -> _Attempt:
    """Stack, solve; when the coupling makes it infeasible, the least-violating answer.

    ``interaction_rows`` keeps only those interaction rows (:func:`_attempt_generated`)."""
    blocks = {a: _Block(a, pa, None if binaries is None else binaries[a]) for a, pa in arrays.items()}
    energy: dict[str, cp.Expression] = {a: b.energy for a, b in blocks.items()}
    energy.update({a: cp.Constant(np.asarray(e, dtype=float)) for a, e in energy_fixed.items()})
    objective = sum((b.pa.objective_scale / OBJECTIVE_UNIT) * b.objective for b in blocks.values())
    local_cons = [c for b in blocks.values() for c in b.constraints]
    integer = any(b.integer for b in blocks.values())
    coup, _ = coupling.constraints(energy, margin_rel=margin_rel, interaction_rows=interaction_rows)
    problem = cp.Problem(cp.Minimize(objective), local_cons + coup)
    status, solver_status = _run(problem, integer, mip_gap, time_limit_s, once=True)
    if status not in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        return _Attempt(blocks, status, solver_status, False, "")
    coup_s, viol = coupling.constraints(energy, slack=True, margin_rel=margin_rel, interaction_rows=interaction_rows)
    p1 = cp.Problem(cp.Minimize(viol), local_cons + coup_s)
    st1, ss1 = _run(p1, integer, mip_gap, time_limit_s, once=True)
    if st1 not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        return _Attempt(blocks, st1, f"least-violation stage: {ss1}", True, "")
    best = max(0.0, float(p1.value))
    p2 = cp.Problem(cp.Minimize(objective), local_cons + coup_s + [viol <= best * (1 + 1e-6) + 1e-9])
    status, solver_status = _run(p2, integer, mip_gap, time_limit_s, once=True)
    what = "binaries" if binaries is not None else "local problems"
    return _Attempt(
        blocks,
        status,
        solver_status,
        True,
        f"coupling infeasible with these {what}: least-violating plans (normalized violation {best:.4g})",
    )


#: passes of the finish's constraint generation before the whole problem is solved
FINISH_MAX_PASSES = 6


def _attempt_generated(
    arrays: Mapping[str, ProblemArrays],
    coupling: CouplingSet,
    energy_fixed: Mapping[str, np.ndarray],
    binaries: Mapping[str, np.ndarray],
    time_limit_s: float,
    margin_rel: float,
    start_energy_gj: Mapping[str, np.ndarray] | None,
) -> _Attempt:
    """:func:`_attempt` with binaries fixed, by constraint generation on the interaction rows.

    The way :class:`coordinator.projection.ActiveSetProjection` projects: solve with
    the interaction rows within ``ACTIVE_NEAR_REL`` of the limit at ``start_energy_gj``
    (the round's plans) only, check every row of the answer exactly, add the violated
    ones and solve again. A relaxation's answer that meets every row left out is the
    whole problem's answer: the cheapest plans when the rows can hold; when they cannot,
    the kept rows' least violation is the whole problem's (every left-out row has none
    at that point) and the cheapest plans with it are the whole problem's too. After
    ``FINISH_MAX_PASSES`` passes, or when a pass fails, the whole problem is solved.
    """
    limit = coupling.settings.interaction_limit_k
    tight = limit * (1.0 - margin_rel)
    n_rows = coupling.n_wells * coupling.N
    rows = np.zeros(0, dtype=int)
    if start_energy_gj is not None and all(a in start_energy_gj for a in coupling.agents):
        dist0 = coupling.evaluate(start_energy_gj).disturbance_k.ravel()
        rows = rows_near_limit(dist0, limit)
    for k in range(1, FINISH_MAX_PASSES + 1):
        if rows.size > ActiveSetProjection.RELAXED_MAX_ROW_SHARE * n_rows:
            break
        att = _attempt(arrays, coupling, energy_fixed, binaries, 0.0, time_limit_s, margin_rel, interaction_rows=rows)
        if not _ok(att):
            log.info("finish by constraint generation: pass %d (%d rows) %s", k, rows.size, att.status)
            break
        energies = {a: b.values()[1] for a, b in att.blocks.items()}
        energies.update({a: np.asarray(e, dtype=float) for a, e in energy_fixed.items()})
        dist = coupling.evaluate(energies).disturbance_k.ravel()
        violated = np.setdiff1d(np.flatnonzero(dist > tight + ActiveSetProjection.FEAS_TOL_K), rows)
        if violated.size == 0:
            log.info("finish by constraint generation: %d passes, %d of %d interaction rows", k, rows.size, n_rows)
            return att
        rows = np.union1d(np.union1d(rows, violated), rows_near_limit(dist, limit))
    log.info("finish by constraint generation: the whole problem instead (%d of %d rows)", rows.size, n_rows)
    return _attempt(arrays, coupling, energy_fixed, binaries, 0.0, time_limit_s, margin_rel)


class BinaryScreen:
    """The stacked fixed-binary problem with the binaries as Parameters: compiled once,
    re-solved per candidate set of binaries (the ADMM finish compares several)."""

    def __init__(
        self,
        problems: Mapping[str, LocalProblem],
        coupling: CouplingSet,
        fixed_energy_gj: Mapping[str, np.ndarray] | None = None,
        margin_rel: float = MARGIN_REL,
    ) -> None:
        arrays = {a: problems[a].arrays() for a in coupling.agents if a in problems}
        self.params = {a: cp.Parameter(pa.bool_cols.size, nonneg=True, name=f"bin_{a}") for a, pa in arrays.items()}
        blocks = {a: _Block(a, pa, self.params[a]) for a, pa in arrays.items()}
        energy: dict[str, cp.Expression] = {a: b.energy for a, b in blocks.items()}
        energy.update({a: cp.Constant(np.asarray(e, dtype=float)) for a, e in (fixed_energy_gj or {}).items()})
        objective = sum((b.pa.objective_scale / OBJECTIVE_UNIT) * b.objective for b in blocks.values())
        coup, _ = coupling.constraints(energy, margin_rel=margin_rel)
        self.problem = cp.Problem(cp.Minimize(objective), [c for b in blocks.values() for c in b.constraints] + coup)
        self.solves = 0

    def cost(self, binaries: Mapping[str, np.ndarray]) -> float | None:
        """The joint cost with these binaries (cost units), or None when infeasible / failed."""
        for a, p in self.params.items():
            p.value = np.asarray(binaries[a], dtype=float)
        self.solves += 1
        status, _ = _run(self.problem, False, 0.0, 0.0)
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or self.problem.value is None:
            return None
        return float(self.problem.value) * OBJECTIVE_UNIT


def _ok(att: _Attempt) -> bool:
    return att.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and all(b.solved for b in att.blocks.values())


def _attempt_direct(
    arrays: Mapping[str, ProblemArrays],
    coupling: CouplingSet,
    energy_fixed: Mapping[str, np.ndarray],
    binaries: Mapping[str, np.ndarray],
    margin_rel: float,
) -> _Attempt | None:
    """The fixed-binary problem on the whole coupling set as stacked conic data
    (:func:`coordinator.direct_finish.solve_direct`: the coupling rows compiled once per set);
    None when that gives no optimum (then :func:`_attempt`, with its least-violating stages)."""
    ans = solve_direct(arrays, coupling, energy_fixed, binaries, margin_rel, OBJECTIVE_UNIT)
    if ans is None:
        return None
    points = {a: _Point(arrays[a], ans.x[a]) for a in arrays}
    return _Attempt(points, ans.status, ans.status, False, "")


def solve_joint(
    problems: Mapping[str, LocalProblem],
    coupling: CouplingSet,
    *,
    fixed_energy_gj: Mapping[str, np.ndarray] | None = None,
    fixed_u_m3_per_h: Mapping[str, np.ndarray] | None = None,
    fix_binaries: bool,
    binaries: Mapping[str, np.ndarray] | None = None,
    mip_gap: float = 1e-4,
    time_limit_s: float = 60.0,
    margin_rel: float = MARGIN_REL,
    start_energy_gj: Mapping[str, np.ndarray] | None = None,
    constraint_generation: bool | None = None,
    direct_finish: bool = True,
) -> JointSolution:
    """Solve the stacked problem (see module doc).

    With ``fix_binaries`` the binaries are each problem's ``bool_values``, or
    ``binaries[agent]`` where given.

    Every agent of ``coupling.agents`` needs either a problem or a fixed
    energy vector (an agent that missed the round: its last plan is kept as
    it is). The MIQP answer (SCIP) is polished: its binaries are fixed and
    the convex remainder solved again with Clarabel, whose answer meets the
    coupling rows to ~1e-9 where SCIP's tolerances allow ~1e-4 GJ. From
    ``ACTIVE_SET_MIN_WELLS`` wells on, the fixed-binary problem is solved by
    constraint generation (:func:`_attempt_generated`), starting from the rows near
    their limit at ``start_energy_gj`` (every agent's energy, e.g. the round's plans);
    ``constraint_generation`` True / False takes that path / the whole problem at any
    size. The whole fixed-binary problem goes to Clarabel as stacked conic data, its coupling
    rows compiled once per coupling set (:mod:`coordinator.direct_finish`); when that gives
    no optimum, or with ``direct_finish=False``, it is built and solved through cvxpy. Raises
    :class:`SolverError` when no answer comes back at all.
    """
    fixed_energy_gj = dict(fixed_energy_gj or {})
    fixed_u = dict(fixed_u_m3_per_h or {})
    t0 = time.perf_counter()
    arrays = _problem_arrays(problems, coupling, fixed_energy_gj)
    held = {a: fixed_energy_gj[a] for a in coupling.agents if a not in arrays}
    if fix_binaries:
        fixed = {a: np.asarray((binaries or {}).get(a, pa.bool_values), dtype=float) for a, pa in arrays.items()}
        generate = coupling.n_wells >= ACTIVE_SET_MIN_WELLS if constraint_generation is None else constraint_generation
        if generate and coupling.n_wells:
            att = _attempt_generated(arrays, coupling, held, fixed, time_limit_s, margin_rel, start_energy_gj)
        else:
            direct = _attempt_direct(arrays, coupling, held, fixed, margin_rel) if direct_finish else None
            att = direct or _attempt(arrays, coupling, held, fixed, mip_gap, time_limit_s, margin_rel)
    else:
        mip = _attempt(arrays, coupling, held, None, mip_gap, time_limit_s, margin_rel)
        if not _ok(mip):
            raise SolverError(str(mip.status), f"joint MIQP: {mip.solver_status}")
        mip_binaries = {a: b.binaries() for a, b in mip.blocks.items() if isinstance(b, _Block)}
        att = _attempt(arrays, coupling, held, mip_binaries, mip_gap, time_limit_s, margin_rel)
        if not _ok(att):
            log.warning("polishing the joint MIQP answer failed (%s); SCIP's answer is used", att.status)
            att = mip
        att.solver_status = f"{mip.solver_status}; polished: {att.solver_status}"
        att.least_violating = att.least_violating or mip.least_violating
        att.note = mip.note or att.note
    if not _ok(att):
        raise SolverError(str(att.status), f"joint problem: {att.solver_status}")
    return _joint_solution(att, coupling, fixed_energy_gj, fixed_u, sorted(held), t0)


def _problem_arrays(
    problems: Mapping[str, LocalProblem], coupling: CouplingSet, fixed_energy_gj: Mapping[str, np.ndarray]
) -> dict[str, ProblemArrays]:
    """The conic arrays of every coupled agent's problem; each coupled agent needs a problem or
    a fixed energy vector, and at least one a problem (:class:`ConfigError` otherwise)."""
    arrays: dict[str, ProblemArrays] = {}
    for a in coupling.agents:
        if a in problems:
            pa = problems[a].arrays()
            if pa.flow_cols.size != coupling.N:
                raise ConfigError(f"problem[{a}].flow_cols", pa.flow_cols.size, f"the horizon N = {coupling.N}")
            arrays[a] = pa
        elif a not in fixed_energy_gj:
            raise ConfigError("problems", a, "a local problem or a fixed energy vector for every coupled agent")
    if not arrays:
        raise ConfigError("problems", "none", "at least one agent's local problem")
    return arrays


def _joint_solution(
    att: _Attempt,
    coupling: CouplingSet,
    fixed_energy_gj: Mapping[str, np.ndarray],
    fixed_u: Mapping[str, np.ndarray],
    held: list[str],
    t0: float,
) -> JointSolution:
    """The answer of a successful attempt, measured against the coupling set (``held``: the
    agents kept at their fixed energies; ``t0``: when the solve began, perf_counter)."""
    u_out: dict[str, np.ndarray] = {}
    e_out: dict[str, np.ndarray] = {}
    costs: dict[str, float] = {}
    for a in coupling.agents:
        if a in att.blocks:
            u_out[a], e_out[a], costs[a] = att.blocks[a].values()
        else:
            e_out[a] = np.asarray(fixed_energy_gj[a], dtype=float)
            u_out[a] = np.asarray(fixed_u.get(a, np.zeros(coupling.N)), dtype=float)
    report = coupling.evaluate(e_out)
    if not att.least_violating and report.interaction_violation_k > 1e-6:
        # rows that no plan can move (heat already in the ground) are not in the program
        # (coordinator.coupling_rows.step_rows): the plans chosen around them are the least violating ones
        att.least_violating = True
        att.note = (
            f"no plans keep {report.max_disturbance_well} within the limit (heat already in the ground, "
            f"{report.max_disturbance_k:.4g} K whatever is planned): least-violating plans"
        )
    solve_ms = (time.perf_counter() - t0) * 1e3
    return JointSolution(
        status="least_violating" if att.least_violating else "optimal",
        coupling_feasible=report.feasible(1e-6, 1e-6),
        least_violating=att.least_violating,
        u_m3_per_h=u_out,
        energy_gj=e_out,
        local_cost=costs,
        report=report,
        solve_ms=solve_ms,
        solver_status=att.solver_status,
        note=att.note,
        fixed_agents=held,
    )


def _run(
    problem: cp.Problem, integer: bool, mip_gap: float, time_limit_s: float, *, once: bool = False
) -> tuple[str, str]:
    """Solve; ``once`` for a problem solved a single time: its Parameters (the coupling set's
    per-period values) are taken as constants (``ignore_dpp``). Compiling the parametrised
    form is only worth it for a re-solve, and for the joint problem of a city it is what
    costs memory: at 30 buildings the fixed-binary finish peaked at 686 MB compiled with its
    Parameters against 248 MB as constants; at 100 buildings the coordinator reached 12 GB."""
    if not integer:  # Clarabel, once more with more regularisation when it stalls
        status = solve_clarabel(problem, once)
        return status, ("Clarabel failed twice" if status == "solver_error" else status)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(
                solver=ScipAdapter(disaggregate_cones=True),
                ignore_dpp=once,
                scip_params={"limits/gap": mip_gap, "limits/time": time_limit_s},
            )
    except cp.error.SolverError as exc:
        log.warning("joint problem: solver failed: %s", exc)
        return "solver_error", str(exc)[:200]
    stats = problem.solver_stats
    extra = (stats.extra_stats or {}) if stats is not None else {}
    solver_status = str(extra.get("scip_status", problem.status)) if isinstance(extra, dict) else problem.status
    return problem.status, solver_status


class CentralizedCoordination:
    """The ``centralized`` algorithm: one joint MIQP per period in the coordinator.

    The agents ship their own MIQP with the round-0 plans
    (``wants_problems_at_clock``); the coordinator solves all of them with
    the coupling rows (SCIP) and decides without further rounds. An agent
    without a problem (deadline missed) is held at its plan. When the joint
    problem cannot be solved, the safe fallback of
    :func:`coordinator.period_coupling.safe_fallback` applies, and says so.
    """

    name = "centralized"
    wants_problems_at_clock = True

    def __init__(self, mip_gap: float = 1e-4, time_limit_s: float = 120.0, loss_a: float | None = None) -> None:
        self.mip_gap = mip_gap
        self.time_limit_s = time_limit_s
        self.loss_a = loss_a
        self.cache = CouplingCache()
        self.ctx: PeriodContext | None = None
        self.coupling: CouplingSet | None = None
        self.last: JointSolution | None = None
        self.outcomes: list[dict[str, Any]] = []

    def start_period(self, ctx: PeriodContext) -> None:
        self.ctx = ctx
        self.coupling = self.cache.for_period(ctx)
        self.last = None

    def on_plans(self, rnd: RoundInput) -> RoundRequest | DecisionDraft:
        if self.ctx is None or self.coupling is None:
            raise CallOrderError("on_plans() before start_period()")
        ctx, agents, coupling = self.ctx, self.ctx.agents, self.coupling
        t0 = time.perf_counter()
        try:
            loss = {a: plan_loss_a(rnd.plans[a], self.loss_a) for a in agents}
            coupling.set_period(ctx.period, loss, applied_history(ctx), ctx.held)
            local = coupling.evaluate(energies(rnd.plans, agents))
            shipped = {a: plan_problem(rnd.plans[a]) for a in agents if a not in rnd.missing}
            problems = {a: p for a, p in shipped.items() if p is not None}
            held = [a for a in agents if a not in problems]
            sol = solve_joint(
                problems,
                coupling,
                fixed_energy_gj={a: np.asarray(rnd.plans[a].energy_in_gj, dtype=float) for a in held},
                fixed_u_m3_per_h={a: np.asarray(rnd.plans[a].u_m3_per_h, dtype=float) for a in held},
                fix_binaries=False,
                mip_gap=self.mip_gap,
                time_limit_s=self.time_limit_s,
            )
        except GridError as exc:
            log.warning("period %d: centralized solve failed: %s", ctx.period, exc)
            draft, _ = safe_fallback(coupling, ctx.horizon, rnd.plans, agents, f"centralized solve failed ({exc})")
            self.outcomes.append(dict(period=ctx.period, fallback=True, note=draft.note))
            return draft
        self.last = sol
        parts = [f"joint MIQP of {len(problems)} agents solved in {sol.solve_ms:.0f} ms ({sol.solver_status})"]
        if local.feasible(FEAS_TOL_K, FEAS_TOL_GJ):
            parts.append("the agents' own plans already satisfied the coupling")
        if sol.fixed_agents:
            parts.append("held at their plans: " + ", ".join(sol.fixed_agents))
        if sol.least_violating:
            parts.append(sol.note)
        self.outcomes.append(
            dict(
                period=ctx.period,
                fallback=False,
                cost=sol.total_cost,
                wall_ms=(time.perf_counter() - t0) * 1e3,
                least_violating=sol.least_violating,
            )
        )
        return draft_from_joint(
            sol,
            coupling_feasible=sol.coupling_feasible,
            least_violating=sol.least_violating,
            planned_cost=sol.total_cost,
            max_planned_disturbance_k=sol.report.max_disturbance_k,
            note="; ".join(parts),
        )


__all__ = ["JointSolution", "solve_joint", "BinaryScreen", "MARGIN_REL", "CentralizedCoordination"]
