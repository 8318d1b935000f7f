"""One ADMM coordination period of three buildings, in one process (no Zenoh).

Three buildings store summer heat (``physical`` preset). A's warm well sits
next to B's cold well, B's warm well next to C's cold well (G given by hand,
K per GJ stored). The buildings' own MPC plans break the 0.5 K interaction
limit and the net-zero balance. :class:`coordinator.AdmmCoordination` asks
for rounds; each building re-solves its MPC with the round's targets and
scaled prices (``respond`` below; the agent process does it over Zenoh in a
real run), then a finish round fixes the binaries and solves the rest exactly.

Prints the primal / dual residual [GJ] and rho of each ADMM round, the
coupling figures of the own and the accepted plans, and the accepted first
flows [m3/h]. Runs in a few seconds.
"""

import numpy as np

from agents import PHYSICAL, CouplingTerms, MpcController
from coordinator import (
    AdmmCoordination,
    AdmmSettings,
    CouplingLimits,
    interaction_from_pairs,
    period_context,
    plan_from_solution,
    run_period,
)

HORIZON = 12  # weeks
BUILDINGS = ("A", "B", "C")
# surplus heat to store [GJ per week], one building larger than the next
DEMAND_GJ = {b: -np.linspace(500.0, 200.0, HORIZON) * (1 + 0.2 * i) for i, b in enumerate(BUILDINGS)}
G_K_PER_GJ = {
    ("B-cold", "A-warm"): 1e-3,
    ("A-warm", "B-cold"): 1e-3,
    ("C-cold", "B-warm"): 8e-4,
    ("B-warm", "C-cold"): 8e-4,
}
LIMITS = CouplingLimits(interaction_limit_k=0.5, balance_window_periods=10, balance_tolerance_gj=500.0)

controllers = {b: MpcController(PHYSICAL, horizon=HORIZON) for b in BUILDINGS}
last_plans = {}


def respond(request, round_no):
    """Every building's answer to one round: its MPC re-solved with the round's terms."""
    for b, mpc in controllers.items():
        coupling = None
        if b in request.targets_gj:
            coupling = CouplingTerms(np.array(request.targets_gj[b]), np.array(request.duals_gj[b]), request.rho)
        fixed = (last_plans[b].s_h, last_plans[b].s_n) if request.fix_binaries else None
        solution = mpc.solve(0.0, DEMAND_GJ[b], coupling=coupling, fixed_modes=fixed)
        problem = mpc.local_problem() if request.want_problem else None
        last_plans[b] = plan_from_solution(b, solution, loss_a=PHYSICAL.loss_a, problem=problem, round_no=round_no)
    return dict(last_plans)


admm = AdmmCoordination(AdmmSettings(rho=0.005, fix_round=12))
ctx = period_context(
    BUILDINGS, HORIZON, LIMITS, interaction=interaction_from_pairs(BUILDINGS, G_K_PER_GJ), max_rounds=14
)
run = run_period(admm, ctx, respond)

for h in admm.outcomes[-1].history:
    if "primal_gj" in h:
        print(
            f"round {h['round']}: primal_residual_gj={h['primal_gj']:.4g} dual_residual_gj={h['dual_gj']:.4g} "
            f"rho={h['rho']:.4g}"
        )
for label, plans in (
    ("own plans", {b: p.energy_in_gj for b, p in run.first_plans.items()}),
    ("accepted", run.decision.accepted_energy_gj),
):
    rep = admm.coupling.evaluate(plans)
    print(
        f"{label}: max_disturbance_k={rep.max_disturbance_k:.4g} interaction_violation_k="
        f"{rep.interaction_violation_k:.4g} balance_violation_gj={rep.balance_violation_gj:.4g}"
    )
print(
    f"rounds={run.rounds} coupling_feasible={run.decision.coupling_feasible} "
    + " ".join(f"u_{b}_m3_per_h={u:.4g}" for b, u in run.decision.accepted_u_m3_per_h.items())
)
print("note:", run.decision.note)
