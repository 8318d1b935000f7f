"""One ADMM coordination period of three buildings, in one process (no Zenoh).

Three buildings store summer heat (``physical`` preset). A's warm well sits
next to B's cold well, B's warm well next to C's cold well (G given by hand,
K per GJ stored). The buildings' own MPC plans break the 0.5 K interaction
limit and the net-zero balance. :class:`coordinator.AdmmCoordination` asks
for rounds; each building re-solves its MPC with the round's targets and
scaled prices (:class:`agents.period_building.PeriodBuilding`, played by
:func:`grid.launch.inprocess.coordinated_period`; the agent process does it
over Zenoh in a real run), then a finish round fixes the binaries and solves the rest exactly.

Prints the primal / dual residual [GJ] and rho of each ADMM round, the
coupling figures of the own and the accepted plans, and the accepted first
flows [m3/h]. Runs in a few seconds.
"""

import numpy as np

from agents.period_building import PeriodBuilding
from coordinator import AdmmCoordination, AdmmSettings, CouplingLimits, interaction_from_pairs
from grid.launch.inprocess import coordinated_period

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

# each building answers a round with its own MPC, as its process does over Zenoh
buildings = [PeriodBuilding(b, DEMAND_GJ[b], horizon=HORIZON) for b in BUILDINGS]
admm = AdmmCoordination(AdmmSettings(rho=0.005, fix_round=12))
run = coordinated_period(
    admm, 0, buildings, LIMITS, interaction_from_pairs(BUILDINGS, G_K_PER_GJ), max_rounds=14, apply=False
)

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
