"""ADMM coordination of the buildings' MIQPs with an exact convex finish.

The coupled problem of a period is::

    minimize  sum_a f_a(e_a)    subject to  (e_1, ..., e_n) in C

with ``f_a`` agent a's MIQP (its local cost, minimised over its own
flows and modes, as a function of its energy vector ``e_a = B u_a`` over
the horizon) and C the coupling set of :mod:`coordinator.constraints`
(interaction limits and the net-zero balance, both rows over all agents:
the balance row is the exchange/sharing constraint ``sum_a e_a``).
Scaled ADMM on the split ``e_a = z_a``::

    e_a^{k+1} = argmin f_a(e) + rho/2 ||e - z_a^k + w_a^k||^2      (agents: Round target z, dual w)
    z^{k+1}   = Proj_C(e^{k+1} + w^k)                               (coordinator, Clarabel QP)
    w^{k+1}   = w^k + e^{k+1} - z^{k+1}                             (scaled duals = prices / rho)

residuals r = ||e - z|| (primal) and s = rho ||z - z_prev|| (dual), both in
GJ; rho adapts by residual balancing (Boyd et al. 2011, §3.4.1) and the
scaled duals are rescaled with it.

With ``neighbourhood_buildings`` > 0 (a city larger than that) the z-step is
split: C is the intersection of one set per neighbourhood and one for the
balance, each with its own copies z^m and duals w^m of the agents it reads,
and the agents are sent the weighted consensus of those
(:mod:`coordinator.neighbourhoods`; the residuals are the weighted sums over
the copies). A round then costs linear in the buildings, but the consensus
needs more rounds than one projection to agree (docs/scaling.md).

Schedule of a period:

* round 0: the agents' own plans. If they satisfy every coupling
  constraint, they are accepted at once (no further rounds).
* ADMM rounds 1..K (K = ``fix_round``, at most the scenario's round limit
  minus one): the agents re-solve their MIQP with the augmented term, until
  the primal residual falls below its tolerance (the agents agree with the
  coupling set; the exact finish takes care of the rest). Every round asks
  for the agents' problems (``want_problem``): each plan carries the MIQP it
  was solved from in standard form, its binaries those of the answer.
* then the finish, on the plans of the round that ended ADMM (no round of
  its own: a finish round would only have the agents fix their binaries at
  that same answer and ship the same problem; with round limit 1, K = 0, the
  round-0 plans carry no problem and a finish round ``fix_binaries`` +
  ``want_problem`` is still sent). The coordinator solves the remaining
  convex problem of all agents with
  the coupling rows exactly (:func:`coordinator.centralized.solve_joint`
  with the binaries fixed). Each agent's binaries are those of its last
  ADMM answer or of its own first plan (read off the round-0 plan through
  the problem's ``bool_labels``): both whole sets are tried, then from the
  cheaper feasible one each agent in turn switches to its other set when
  that lowers the joint cost (one greedy pass on one compiled problem). If that problem is feasible the accepted plans
  satisfy the coupling constraints (to the solver's tolerance, kept inside
  the limits by a 1e-7 margin); if it is not, the least-violating plans are
  applied and the decision says so (``coupling_feasible = false``).
* if ADMM has not converged by round K, the finish still runs on the last
  binaries; that is the safe fallback of a non-converged ADMM, and the
  decision says so (``fallback``, note). If no finish is
  possible (no round left, no problem shipped, solver failure), the safe
  fallback is applied and said: every agent's own last plan when those
  satisfy the coupling, else zero flow for every agent this period
  (storing mode, backup covers the demand: held energies only decay and
  the balance stays where it is).

An agent that missed a round's deadline keeps its last plan (the cycle
substitutes it); in the finish it is held fixed at that plan. A lost agent
is not in the period's agent set: its wells leave the coupling set.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from coordinator.algorithm import DecisionDraft, PeriodContext, RoundInput, RoundRequest
from coordinator.centralized import BinaryScreen, solve_joint
from coordinator.constraints import CouplingReport, CouplingSet
from coordinator.neighbourhoods import Block
from coordinator.period_coupling import (
    FEAS_TOL_GJ,
    FEAS_TOL_K,
    CouplingCache,
    JointSolution,
    applied_history,
    draft_from_joint,
    draft_from_plans,
    energies,
    plan_loss_a,
    plan_problem,
    safe_fallback,
)
from grid.errors import CallOrderError, ConfigError, GridError, require_range
from grid.protocol.local_problem import LocalProblem
from grid.protocol.messages import Plan

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AdmmSettings:
    """ADMM parameters (units in the names; rho in cost units per GJ^2)."""

    rho: float = 0.02
    #: ADMM rounds with MIQP local steps before the binaries are fixed
    fix_round: int = 8
    #: residual tolerances: eps = sqrt(n N) * eps_abs_gj + eps_rel * scale
    eps_abs_gj: float = 0.5
    eps_rel: float = 1e-3
    adaptive_rho: bool = True
    rho_mu: float = 10.0
    rho_tau: float = 2.0
    #: start each period from the previous period's scaled duals (shifted one step)
    warm_start: bool = True
    #: fallback loss factor A when a plan does not carry its own
    loss_a: float | None = None
    mip_gap: float = 1e-4
    time_limit_s: float = 60.0
    #: also solve each finished period's centralized MIQP from the same state
    #: (the optimality gap of the distributed answer, measured)
    reference: bool = False
    #: the finish's choice of binaries (the two whole sets, then each agent's other set tried
    #: alone, one convex joint solve each) runs only when at most this many agents have two
    #: candidate sets; beyond it the last ADMM answers go to the finish as they are. Each
    #: solve of a 10-building city costs 0.1-0.3 s plus compiling the screen, so the choice
    #: was most of a coordinated period's time.
    greedy_max_agents: int = 12
    #: > 0: the projection is split into neighbourhoods of at most this many buildings (a
    #: consensus over the neighbourhoods and the balance, coordinator.neighbourhoods) when a
    #: period has more agents than that; 0: one projection of the whole coupling set
    neighbourhood_buildings: int = 0

    def __post_init__(self) -> None:
        require_range("rho", self.rho, 0.0, None, low_open=True)
        if isinstance(self.fix_round, bool) or not isinstance(self.fix_round, int) or self.fix_round < 1:
            raise ConfigError("fix_round", self.fix_round, "an integer >= 1")
        k = self.neighbourhood_buildings
        if isinstance(k, bool) or not isinstance(k, int) or k < 0:
            raise ConfigError("neighbourhood_buildings", k, "an integer >= 0 (0: no split)")
        require_range("eps_abs_gj", self.eps_abs_gj, 0.0, None, low_open=True)
        require_range("eps_rel", self.eps_rel, 0.0, 1.0)
        require_range("rho_mu", self.rho_mu, 1.0, None, low_open=True)
        require_range("rho_tau", self.rho_tau, 1.0, None, low_open=True)
        if self.loss_a is not None:
            require_range("loss_a", self.loss_a, 0.0, 1.0, high_open=True)


@dataclass
class PeriodOutcome:
    """What the algorithm did in one period (for summaries and tests)."""

    period: int
    rounds: int = 0
    phase: str = "local"
    converged: bool = False
    finished: bool = False
    fallback: bool = False
    coupling_feasible: bool = True
    least_violating: bool = False
    primal_residual_gj: float = 0.0
    dual_residual_gj: float = 0.0
    rho: float = 0.0
    history: list[dict[str, float]] = field(default_factory=list)
    report: CouplingReport | None = None
    planned_cost: float = math.nan
    #: the centralized optimum of the same period (``reference``), when computed
    reference_cost: float | None = None
    reference_ms: float = 0.0
    note: str = ""


# --------------------------------------------------------------------------- the algorithm


def _local_cost(plan: Plan) -> float:
    return float(plan.local_cost if plan.local_cost is not None else plan.cost)


class AdmmCoordination:
    """The ``admm`` coordination algorithm (see module doc)."""

    name = "admm"
    #: the agents need not ship their problems with the round-0 plans
    wants_problems_at_clock = False

    def __init__(self, settings: AdmmSettings | None = None) -> None:
        self.settings = settings or AdmmSettings()
        self.cache = CouplingCache(self.settings.neighbourhood_buildings)
        self.ctx: PeriodContext | None = None
        self.coupling: CouplingSet | None = None
        self.outcome: PeriodOutcome | None = None
        self.outcomes: list[PeriodOutcome] = []
        self.rho = self.settings.rho
        #: per set of the consensus (CouplingCache.blocks; one when not split), its copies and
        #: duals; an agent is sent their consensus over the sets (_request)
        self.zb: list[dict[str, np.ndarray]] = []
        self.wb: list[dict[str, np.ndarray]] = []
        self._prev_w: list[dict[str, np.ndarray]] = []
        self._prev_agents: tuple[str, ...] = ()
        self._prev_sets: tuple[frozenset[str], ...] = ()
        self.phase = "local"
        self.fix_at = 1
        #: the agents' own plans of the period (round 0)
        self._own: dict[str, Plan] = {}

    # -- protocol ----------------------------------------------------------------
    def start_period(self, ctx: PeriodContext) -> None:
        self.ctx = ctx
        self.coupling = self.cache.for_period(ctx)
        self.outcome = PeriodOutcome(period=ctx.period)
        self.outcomes.append(self.outcome)
        self.phase = "local"
        self.zb, self.wb = [], []
        self._own = {}
        # ADMM rounds 1..fix_at, the finish on the last one's plans (a finish round only when fix_at = 0)
        self.fix_at = max(0, min(self.settings.fix_round, ctx.max_rounds - 1))

    def _period(self) -> tuple[PeriodContext, CouplingSet, PeriodOutcome]:
        """The period's context, coupling set and outcome (set by :meth:`start_period`)."""
        if self.ctx is None or self.coupling is None or self.outcome is None:
            raise CallOrderError("on_plans() before start_period()")
        return self.ctx, self.coupling, self.outcome

    def on_plans(self, rnd: RoundInput) -> RoundRequest | DecisionDraft:
        ctx, _, _ = self._period()
        try:
            out = self._on_plans(rnd)
        except GridError as exc:
            log.warning("period %d round %d: %s", ctx.period, rnd.round, exc)
            out = self._safe_fallback(rnd, f"coordination failed ({exc})")
        if isinstance(out, DecisionDraft):
            self._end_period(out)
        return out

    # -- steps ----------------------------------------------------------------------
    def _on_plans(self, rnd: RoundInput) -> RoundRequest | DecisionDraft:
        ctx, coupling, oc = self._period()
        agents = ctx.agents
        oc.rounds = rnd.round
        if rnd.round == 0:
            self._own = dict(rnd.plans)
            loss = {a: plan_loss_a(rnd.plans[a], self.settings.loss_a) for a in agents}
            self.cache.set_period(ctx.period, loss, applied_history(ctx), ctx.held)
            x = energies(rnd.plans, agents)
            rep = coupling.evaluate(x)
            oc.report = rep
            if rep.feasible(FEAS_TOL_K, FEAS_TOL_GJ):
                oc.planned_cost = sum(_local_cost(rnd.plans[a]) for a in agents)
                # the agents' own optima are jointly feasible: together they are the joint optimum
                oc.reference_cost = oc.planned_cost if self.settings.reference else None
                return draft_from_plans(
                    rnd.plans,
                    agents,
                    coupling_feasible=True,
                    planned_cost=oc.planned_cost,
                    reference_cost=oc.reference_cost,
                    note="first plans satisfy every coupling constraint",
                    max_planned_disturbance_k=rep.max_disturbance_k,
                )
            if ctx.max_rounds < 1 or rnd.final:
                return self._safe_fallback(rnd, "no coordination round allowed (round limit 0)")
            self._init_duals(agents)
            return self._admm_step(rnd, x, first=True)
        if self.phase == "admm":
            x = energies(rnd.plans, agents)
            return self._admm_step(rnd, x, first=False)
        if self.phase == "finish":
            return self._finish(rnd, admm_rounds=rnd.round - 1)
        return self._safe_fallback(rnd, f"unexpected round {rnd.round} in phase {self.phase}")

    def _init_duals(self, agents: Sequence[str]) -> None:
        N = self._period()[0].horizon
        blocks = self.cache.blocks
        sets = tuple(frozenset(b.agents) for b in blocks)
        warm = self.settings.warm_start and set(agents) == set(self._prev_agents) and sets == self._prev_sets
        self.wb = []
        for m, b in enumerate(blocks):
            wm: dict[str, np.ndarray] = {}
            for a in b.agents:
                prev = self._prev_w[m].get(a) if warm else None
                wm[a] = np.concatenate([prev[1:], prev[-1:]]) if prev is not None and prev.size == N else np.zeros(N)
            self.wb.append(wm)

    def _admm_step(self, rnd: RoundInput, x: dict[str, np.ndarray], first: bool) -> RoundRequest | DecisionDraft:
        ctx, _, oc = self._period()
        s, agents = self.settings, ctx.agents
        blocks = self.cache.blocks
        zb: list[dict[str, np.ndarray]] = []
        projection_ms, nonempty = 0.0, True
        for b, wm in zip(blocks, self.wb):
            zm = b.projection.project({a: x[a] + wm[a] for a in b.agents})
            for a in b.agents:
                wm[a] = wm[a] + x[a] - zm[a]
            zb.append(zm)
            projection_ms += b.projection.last_ms
            nonempty = nonempty and b.projection.last_feasible
        r = math.sqrt(_weighted_sum(blocks, lambda m, a: float(np.sum((x[a] - zb[m][a]) ** 2))))
        sd = (
            math.inf
            if first
            else self.rho
            * math.sqrt(_weighted_sum(blocks, lambda m, a: float(np.sum((zb[m][a] - self.zb[m][a]) ** 2))))
        )
        self.zb = zb
        z = _consensus(blocks, zb, ctx.horizon)
        n = len(agents) * ctx.horizon
        xn = math.sqrt(sum(float(np.sum(x[a] ** 2)) for a in agents))
        zn = math.sqrt(sum(float(np.sum(z[a] ** 2)) for a in agents))
        wn = self.rho * math.sqrt(_weighted_sum(blocks, lambda m, a: float(np.sum(self.wb[m][a] ** 2))))
        eps_pri = math.sqrt(n) * s.eps_abs_gj + s.eps_rel * max(xn, zn)
        eps_dual = math.sqrt(n) * s.eps_abs_gj + s.eps_rel * wn
        # The finish solves the convex remainder exactly, so ADMM only has to
        # settle the binaries: agreement (primal residual) is what ends it.
        converged = (not first) and r <= eps_pri
        oc.primal_residual_gj, oc.dual_residual_gj = r, (0.0 if math.isinf(sd) else sd)
        oc.history.append(
            dict(
                round=rnd.round,
                primal_gj=r,
                dual_gj=oc.dual_residual_gj,
                rho=self.rho,
                eps_pri=eps_pri,
                eps_dual=eps_dual,
                projection_ms=projection_ms,
                set_nonempty=float(nonempty),
            )
        )
        oc.converged = converged
        if converged or rnd.round >= self.fix_at:
            self.phase = "finish"
            if not first:
                # this round's plans carry the agents' problems (every ADMM round asks for them):
                # the finish needs no round of its own
                return self._finish(rnd, admm_rounds=rnd.round)
            return self._request(fix=True, r=r, sd=oc.dual_residual_gj)
        self.phase = "admm"
        if s.adaptive_rho and not first:
            self._adapt_rho(r, sd)
        return self._request(fix=False, r=r, sd=oc.dual_residual_gj)

    def _adapt_rho(self, r: float, sd: float) -> None:
        s = self.settings
        old = self.rho
        if r > s.rho_mu * sd:
            self.rho = old * s.rho_tau
        elif sd > s.rho_mu * r:
            self.rho = old / s.rho_tau
        if self.rho != old:
            for wm in self.wb:
                for a in wm:
                    wm[a] = wm[a] * (old / self.rho)

    def _request(self, fix: bool, r: float, sd: float) -> RoundRequest:
        ctx = self._period()[0]
        blocks = self.cache.blocks
        z, w = _consensus(blocks, self.zb, ctx.horizon), _consensus(blocks, self.wb, ctx.horizon)
        return RoundRequest(
            rho=self.rho,
            targets_gj={a: [float(v) for v in z[a]] for a in ctx.agents},
            duals_gj={a: [float(v) for v in w[a]] for a in ctx.agents},
            fix_binaries=fix,
            primal_residual=r,
            dual_residual=sd,
            # every ADMM round ships the problems, so that the round that converges (or the
            # last one) goes straight to the finish (the shipped MIQP is the same one a finish
            # round would ship: the agent's last MIQP, its binaries those of that answer)
            want_problem=True,
        )

    def _finish(self, rnd: RoundInput, admm_rounds: int) -> DecisionDraft:
        """The exact convex finish on the problems the plans of ``rnd`` carry (``admm_rounds``:
        the ADMM rounds before it, for the note)."""
        ctx, coupling, oc = self._period()
        agents = ctx.agents
        oc.phase = "finish"
        shipped = {a: plan_problem(rnd.plans[a]) for a in agents if a not in rnd.missing}
        problems = {a: p for a, p in shipped.items() if p is not None}
        if not problems:
            return self._safe_fallback(rnd, "no agent shipped its problem for the finish")
        fixed = {a: np.asarray(rnd.plans[a].energy_in_gj, dtype=float) for a in agents if a not in problems}
        fixed_u = {a: np.asarray(rnd.plans[a].u_m3_per_h, dtype=float) for a in agents if a not in problems}
        binaries, which = self._choose_binaries(problems, fixed)
        start = {a: np.asarray(p.energy_in_gj, dtype=float) for a, p in rnd.plans.items()}
        try:
            sol = self._joint_finish(problems, fixed, fixed_u, binaries, start)
        except GridError as exc:
            return self._safe_fallback(rnd, f"the finish found no answer ({exc})")
        if sol.least_violating and sol.report.interaction_violation_k > 0:
            stored = self._storing_finish(problems, fixed, fixed_u, binaries, sol, start)
            if stored is not None:
                sol, which = stored
        if self.settings.reference:
            self._reference(problems, fixed, fixed_u)
        oc.finished = True
        oc.report = sol.report
        oc.least_violating = sol.least_violating
        oc.planned_cost = sol.total_cost
        if oc.converged:
            parts = [
                f"ADMM converged in {admm_rounds} rounds (primal {oc.primal_residual_gj:.3g} GJ); "
                f"binaries of {which} fixed, convex remainder finished"
            ]
        else:
            oc.fallback = True
            parts = [
                f"ADMM did not converge in {admm_rounds} rounds (primal {oc.primal_residual_gj:.3g} GJ): "
                f"safe fallback = binaries of {which} fixed, convex remainder finished"
            ]
        if sol.fixed_agents:
            parts.append("held at their last plans: " + ", ".join(sol.fixed_agents))
        if sol.least_violating:
            parts.append(sol.note)
        return draft_from_joint(
            sol,
            coupling_feasible=sol.coupling_feasible,
            primal_residual=oc.primal_residual_gj,
            dual_residual=oc.dual_residual_gj,
            max_planned_disturbance_k=sol.report.max_disturbance_k,
            fallback=oc.fallback,
            least_violating=sol.least_violating,
            planned_cost=sol.total_cost,
            reference_cost=oc.reference_cost,
            reference_ms=oc.reference_ms,
            note="; ".join(parts),
        )

    def _joint_finish(
        self,
        problems: Mapping[str, LocalProblem],
        fixed: Mapping[str, np.ndarray],
        fixed_u: Mapping[str, np.ndarray],
        binaries: Mapping[str, np.ndarray],
        start: Mapping[str, np.ndarray],
    ) -> JointSolution:
        """The fixed-binary joint problem of the period's coupling set (raises GridError)."""
        return solve_joint(
            problems,
            self._period()[1],
            fixed_energy_gj=fixed,
            fixed_u_m3_per_h=fixed_u,
            fix_binaries=True,
            binaries=binaries,
            mip_gap=self.settings.mip_gap,
            time_limit_s=self.settings.time_limit_s,
            start_energy_gj=start,
        )

    def _storing_finish(
        self,
        problems: Mapping[str, LocalProblem],
        fixed: Mapping[str, np.ndarray],
        fixed_u: Mapping[str, np.ndarray],
        binaries: Mapping[str, np.ndarray],
        sol: JointSolution,
        start: Mapping[str, np.ndarray] | None = None,
    ) -> tuple[JointSolution, str] | None:
        """When the chosen binaries leave an interaction row violated: the finish again with
        the pumps of the agents that move those rows in storing mode (binaries 0: no flow, the
        backup serves the building), then, one agent at a time up to ``greedy_max_agents``,
        each switched back to its chosen binaries where the coupling still holds and that is
        cheaper. A mode's binary forces at least the minimum flow (the MPC's (4e)), so fixed
        binaries can leave no feasible point although switching pumps off would have one. When
        storing mode cannot keep the limit either (heat already in the ground), its
        least-violating answer is taken where it violates less; else None (the given
        least-violating answer stands)."""
        _, coupling, oc = self._period()
        culprits = _agents_moving_violated_rows(coupling, sol) & set(problems)
        if not culprits:
            log.info("finish: no agent moves the violated interaction rows (heat already in the ground)")
            return None
        combo = {a: (np.zeros_like(b) if a in culprits else b) for a, b in binaries.items()}

        def finish(bins: Mapping[str, np.ndarray]) -> JointSolution | None:
            try:
                return self._joint_finish(problems, fixed, fixed_u, bins, start or {})
            except GridError:
                return None

        def holds(out: JointSolution | None) -> bool:
            return out is not None and out.coupling_feasible and not out.least_violating

        best = finish(combo)
        off = set(culprits)
        names = ", ".join(sorted(off))
        log.info(
            "finish: storing mode for %s: normalized violation %.4g with their pumps on, %s in storing mode",
            names,
            sol.report.normalized_violation,
            "no answer" if best is None else f"{best.report.normalized_violation:.4g}",
        )
        if best is None:
            return None
        if not holds(best):
            # heat already in the ground: storing mode is the less harmful answer when it violates less
            if best.report.normalized_violation >= sol.report.normalized_violation * (1.0 - 1e-6):
                return None
            oc.history.append(dict(storing_mode_agents=float(len(off))))
            return best, f"the chosen ones with {names} in storing mode (less violation than with them pumping)"
        for a in sorted(culprits)[: self.settings.greedy_max_agents]:
            trial = {**combo, a: binaries[a]}
            cand = finish(trial)
            if cand is not None and holds(cand) and cand.total_cost < best.total_cost:
                best, combo = cand, trial
                off.discard(a)
        oc.history.append(dict(storing_mode_agents=float(len(off))))
        return best, f"the chosen ones with {len(off)} of {len(problems)} agents' pumps in storing mode (" + (
            ", ".join(sorted(off)) + "): with them on no plan kept the interaction limit"
        )

    def _choose_binaries(
        self, problems: Mapping[str, LocalProblem], fixed: Mapping[str, np.ndarray]
    ) -> tuple[dict[str, np.ndarray], str]:
        """Each agent's binaries for the finish: its last ADMM answer or its own first plan.

        Both whole sets are tried on the fixed-binary joint problem; from the
        cheaper feasible one, each agent in turn switches to its other set when
        that lowers the joint cost (one greedy pass, re-solves of one compiled
        problem). Without any feasible set the last answers go to the finish,
        which then returns the least-violating plans.
        """
        _, coupling, oc = self._period()
        last = {a: np.asarray(p.bool_values, dtype=float) for a, p in problems.items()}
        own: dict[str, np.ndarray] = {}
        for a, p in problems.items():
            if a in self._own:
                b = p.binaries_of({"s_h": self._own[a].s_h, "s_n": self._own[a].s_n})
                if b is not None and not np.array_equal(b, last[a]):
                    own[a] = b
        if not own:
            return last, "the last ADMM answers"
        if len(own) > self.settings.greedy_max_agents:
            # no screen at all: compiling and solving it costs more than the finish itself
            return last, f"the last ADMM answers (no per-agent choice for {len(own)} agents)"
        return _screened_binaries(problems, coupling, fixed, last, own, oc)

    def _reference(
        self, problems: Mapping[str, LocalProblem], fixed: Mapping[str, np.ndarray], fixed_u: Mapping[str, np.ndarray]
    ) -> None:
        """The centralized MIQP of the same period (same problems, same coupling set)."""
        ctx, coupling, oc = self._period()
        t0 = time.perf_counter()
        try:
            ref = solve_joint(
                problems,
                coupling,
                fixed_energy_gj=fixed,
                fixed_u_m3_per_h=fixed_u,
                fix_binaries=False,
                mip_gap=self.settings.mip_gap,
                time_limit_s=self.settings.time_limit_s,
            )
            oc.reference_cost = ref.total_cost if not ref.least_violating else None
        except GridError as exc:
            log.warning("period %d: reference solve failed: %s", ctx.period, exc)
        oc.reference_ms = (time.perf_counter() - t0) * 1e3

    def _safe_fallback(self, rnd: RoundInput, reason: str) -> DecisionDraft:
        ctx, coupling, oc = self._period()
        oc.fallback = True
        draft, rep = safe_fallback(coupling, ctx.horizon, rnd.plans, ctx.agents, reason)
        if rep is not None:
            oc.report = rep
        return draft

    def _end_period(self, out: DecisionDraft) -> None:
        ctx, _, oc = self._period()
        oc.coupling_feasible = out.coupling_feasible
        oc.note = out.note
        oc.rho = self.rho
        if self.wb:
            self._prev_w = [{a: v.copy() for a, v in wm.items()} for wm in self.wb]
            self._prev_agents = tuple(ctx.agents)
            self._prev_sets = tuple(frozenset(b.agents) for b in self.cache.blocks)
        log.info("period %d: %s", ctx.period, out.note)


def _screened_binaries(
    problems: Mapping[str, LocalProblem],
    coupling: CouplingSet,
    fixed: Mapping[str, np.ndarray],
    last: dict[str, np.ndarray],
    own: dict[str, np.ndarray],
    oc: PeriodOutcome,
) -> tuple[dict[str, np.ndarray], str]:
    """The greedy pass of :meth:`AdmmCoordination._choose_binaries`: the cheaper feasible whole
    set (``last`` or ``own`` where an agent has one), then each agent switched when that lowers
    the joint cost; the choice and what it is."""
    screen = BinaryScreen(problems, coupling, fixed)
    starts = [(last, "last"), ({**last, **own}, "own")]
    costs = [(screen.cost(c), c, name) for c, name in starts]
    feasible = [(c, b, name) for c, b, name in costs if c is not None]
    if not feasible:
        return last, "the last ADMM answers (no set feasible)"
    best_cost, combo, _ = min(feasible, key=lambda t: t[0])
    combo = dict(combo)
    for a in own:
        trial = dict(combo)
        trial[a] = own[a] if np.array_equal(combo[a], last[a]) else last[a]
        c = screen.cost(trial)
        if c is not None and c < best_cost - 1e-9 * max(1.0, abs(best_cost)):
            best_cost, combo = c, trial
    n_own = sum(1 for a in own if np.array_equal(combo[a], own[a]))
    oc.history.append(dict(finish_solves=screen.solves, finish_own=n_own))
    if n_own == 0:
        return combo, "the last ADMM answers"
    if n_own == len(problems):
        return combo, "the agents' own first plans"
    return combo, f"the last ADMM answers ({n_own} of {len(problems)} agents: their own first plans)"


def _weighted_sum(blocks: Sequence[Block], term: Callable[[int, str], float]) -> float:
    """sum over the sets m and their agents a of omega_{m,a} * term(m, a) (omega 1 unsplit)."""
    return sum(
        (1.0 if b.weights is None else float(b.weights[i])) * term(m, a)
        for m, b in enumerate(blocks)
        for i, a in enumerate(b.agents)
    )


def _consensus(
    blocks: Sequence[Block], per_set: Sequence[Mapping[str, np.ndarray]], horizon: int
) -> dict[str, np.ndarray]:
    """Per agent, sum_m omega_{m,a} v^m_a: what the agent is sent (the one set's own vectors
    when the projection is not split)."""
    if len(blocks) == 1 and blocks[0].weights is None:
        return dict(per_set[0])
    out: dict[str, np.ndarray] = {}
    for b, vm in zip(blocks, per_set):
        assert b.weights is not None
        for a, om in zip(b.agents, b.weights):
            out[a] = out.get(a, np.zeros(horizon)) + om * vm[a]
    return out


def _agents_moving_violated_rows(coupling: CouplingSet, sol: JointSolution) -> set[str]:
    """The agents whose wells have a coefficient in an interaction row that ``sol`` violates."""
    wells = coupling.wells
    if wells is None:
        return set()
    limit = coupling.settings.interaction_limit_k
    j_r, t_r = np.nonzero(sol.report.disturbance_k > limit + 1e-6)
    if wells.g_steps_k_per_gj is not None:
        keep = t_r < wells.g_steps_k_per_gj.shape[0]
        j_r, t_r = j_r[keep], t_r[keep]
    if j_r.size == 0:
        return set()
    cols = np.unique(wells.row_coefficients(j_r, t_r).col)
    return {wells.building_ids[i] for i in cols}


__all__ = ["AdmmCoordination", "AdmmSettings", "PeriodOutcome"]
