"""The coordinator's algorithm alone at city size: ADMM on synthetic plans for 100, 300 and 1 000 buildings.

One process, no Zenoh, no agents: the cost of a coordination round as the
number of buildings grows, measured rather than guessed. The plans are
synthetic but shaped like the city's:

* each building owns one doublet on a square lattice of plots (the Section 3
  city's spacing); G couples each well to the opposite wells of its lattice
  neighbours within 2 plots (a fixed neighbourhood, as the sparse
  interaction coefficients give it), |G| = 4e-5 K/GJ at one plot and
  1e-5 K/GJ at two, so the 0.5 K limit binds on a store of about 10^4 GJ;
* four template buildings (degree-day demand of early summer, scales 0.7 to
  1.3) are solved once with the real MPC (``agents.MpcController``,
  ``physical`` preset, horizon 45), and building i carries template i mod 4's
  plan and local problem (the finish solves the joint problem of all
  buildings with their binaries fixed);
* the area's yearly balance tolerance is 2 % of the plans' net energy, so
  the balance binds too; ADMM settings as the city scenarios (4 rounds, the
  binaries fixed after round 3);
* a round's "agent answer" moves each plan half-way to its ADMM target
  (x = (x_own + z - w) / 2), which is what an agent's re-solve does for a
  convex local cost; the time of the agents' re-solves is not counted.

Printed per size (each size in its own process, bounded by ``--timeout-s``;
a size not done in time is reported as such, with the bound): the coupling
set's build, the evaluation of a set of plans, the projection's build, its
first solve (which compiles the problem) and its solve in a second round,
the dual and residual updates, and the coordinator's CPU per round
(projection + evaluation + updates). The projection is the one the
coordinator uses at that size (from ``ACTIVE_SET_MIN_WELLS`` wells on
:class:`coordinator.projection.ActiveSetProjection`, with its passes and
rows); up to ``--old-max-buildings`` also the whole QP of before (first and
second solve, the second split into the solver's own time and the rest:
cvxpy re-using the compiled DPP problem, unpacking) and the largest
difference between the two answers. With ``--finish`` also a whole period
(ADMM rounds, then the finish's joint convex solve), and the finish alone on
the last round's plans by constraint generation and (up to
``--old-max-buildings``) as the whole problem, CPU, cost and whether the plans
are least-violating. Then the growth
exponent of the CPU per round against buildings.

    python benchmarks/coordinator_scale.py [--sizes 100,300,1000] [--timeout-s 900] [--finish]

The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from typing import Any

from grid.threads import one_blas_thread  # imports nothing of numpy

one_blas_thread()

import numpy as np  # noqa: E402

from agents import PHYSICAL, MpcController  # noqa: E402
from coordinator import AdmmCoordination, AdmmSettings, CouplingLimits, period_context, run_period  # noqa: E402
from coordinator.algorithm import Interaction  # noqa: E402
from coordinator.arrays import plan_from_arrays, plan_from_solution  # noqa: E402

HORIZON = 45
TEMPLATES = 4
G_NEAR_K_PER_GJ = 4e-5
G_FAR_K_PER_GJ = 1e-5


def templates() -> list[tuple[object, object]]:
    """(MPC answer, local problem) of the template buildings (summer: heat to store)."""
    from agents.demand import degree_day_demand, synthetic_outdoor_temperature_c

    temp = synthetic_outdoor_temperature_c(HORIZON + 20, seed=2016)[8 : 8 + HORIZON]
    out = []
    for k in range(TEMPLATES):
        scale = 0.7 + 0.6 * k / max(TEMPLATES - 1, 1)
        d = degree_day_demand(temp, heat_gj_per_kd=8.0 * scale, cool_gj_per_kd=110.0 * scale, seed=k)
        params = PHYSICAL.replace(
            u_min_m3_per_h=PHYSICAL.u_min_m3_per_h * 3, u_max_m3_per_h=PHYSICAL.u_max_m3_per_h * 3
        )
        ctrl = MpcController(params, horizon=HORIZON)
        sol = ctrl.solve(0.0, d)
        out.append((sol, ctrl.local_problem()))
    return out


def lattice_interaction(n: int) -> Interaction:
    side = math.ceil(math.sqrt(n))
    ids, owners, kinds = [], [], []
    for i in range(n):
        b = f"b{i + 1:04d}"
        ids += [f"{b}-warm", f"{b}-cold"]
        owners += [b, b]
        kinds += ["warm", "cold"]
    g = np.zeros((2 * n, 2 * n))
    pos = [(i % side, i // side) for i in range(n)]
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            d = max(abs(pos[i][0] - pos[j][0]), abs(pos[i][1] - pos[j][1]))
            if d > 2:
                continue
            v = G_NEAR_K_PER_GJ if d == 1 else G_FAR_K_PER_GJ
            # building j's cold well cools i's warm well and j's warm well heats i's cold well
            g[2 * i, 2 * j + 1] = -v
            g[2 * i + 1, 2 * j] = v
    return Interaction(tuple(ids), tuple(owners), tuple(kinds), g)


def split_rounds(
    n: int,
    own: dict[str, Any],
    it: Interaction,
    limits: Any,
    size: int,
    rounds: int,
    optimum: dict[str, np.ndarray] | None,
) -> dict[str, Any]:
    """ADMM rounds with the projection split into neighbourhoods of ``size`` buildings
    (``size`` 0: one projection), the agents emulated by a convex local cost, until the
    ADMM converges or ``rounds`` rounds are played.

    Agent a's cost is ``rho0/2 ||e - x_own||^2`` (rho0 the initial rho), so its answer to a
    target z and dual w is ``(rho0 x_own + rho (z - w)) / (rho0 + rho)`` and the period's
    optimum is the projection of the own plans onto the coupling set (``optimum``, when
    given). Per round: the coordinator's CPU, the primal residual, the largest disturbance
    and balance violation of the agents' answers, and their largest distance to the optimum.
    """
    from coordinator.algorithm import RoundInput, RoundRequest

    agents = list(own)
    rho0 = 0.02
    ctx = period_context(agents, HORIZON, limits, interaction=it, max_rounds=rounds + 2)
    admm = AdmmCoordination(
        AdmmSettings(rho=rho0, fix_round=rounds + 1, loss_a=PHYSICAL.loss_a, neighbourhood_buildings=size)
    )
    admm.start_period(ctx)
    plans = dict(own)
    c0 = time.process_time()
    req = admm.on_plans(RoundInput(round=0, plans=plans, missing=frozenset(), final=False))
    out: dict[str, Any] = dict(neighbourhood_buildings=size, round_cpu_s=[round(time.process_time() - c0, 3)])
    out["sets"] = len(admm.cache.blocks)
    x_own = {a: np.asarray(own[a].energy_in_gj) for a in agents}
    for key in ("primal_gj", "max_disturbance_k", "balance_violation_gj", "from_optimum_gj"):
        out[key] = []
    for r in range(1, rounds + 1):
        if not isinstance(req, RoundRequest):
            break
        if admm.phase != "admm":  # converged: the next round is the finish (nothing shipped here)
            out["converged_round"] = r - 1
            break
        for a in agents:
            target = np.asarray(req.targets_gj[a]) - np.asarray(req.duals_gj[a])
            xa = (rho0 * x_own[a] + req.rho * target) / (rho0 + req.rho)
            p = own[a]
            plans[a] = plan_from_arrays(
                a, p.u_m3_per_h, xa.tolist(), s_h=p.s_h, s_n=p.s_n, cost=p.cost, loss_a=PHYSICAL.loss_a, round_no=r
            )
        x = {a: np.asarray(plans[a].energy_in_gj) for a in agents}
        assert admm.coupling is not None
        rep = admm.coupling.evaluate(x)
        out["max_disturbance_k"].append(round(rep.max_disturbance_k, 4))
        out["balance_violation_gj"].append(round(rep.balance_violation_gj, 2))
        if optimum is not None:
            out["from_optimum_gj"].append(round(max(float(np.max(np.abs(x[a] - optimum[a]))) for a in agents), 2))
        c0 = time.process_time()
        req = admm.on_plans(RoundInput(round=r, plans=plans, missing=frozenset(), final=r == rounds))
        out["round_cpu_s"].append(round(time.process_time() - c0, 3))
        assert admm.outcome is not None
        out["primal_gj"].append(round(admm.outcome.history[-1]["primal_gj"], 2))
    # the last round's projections, per set: the neighbourhoods' (median, largest) and the balance's
    blocks = admm.cache.blocks
    hood_ms = [b.projection.last_ms for b in blocks if b.well_index is not None]
    if hood_ms and len(blocks) > 1:
        out["neighbourhood_projection_ms"] = dict(median=round(float(np.median(hood_ms))), max=round(max(hood_ms)))
        out["neighbourhood_agents"] = dict(
            median=float(np.median([len(b.agents) for b in blocks if b.well_index is not None])),
            max=max(len(b.agents) for b in blocks if b.well_index is not None),
        )
        out["balance_projection_ms"] = [round(b.projection.last_ms) for b in blocks if b.well_index is None]
    return out


def one_size(
    n: int,
    tmpl: list[tuple[object, object]],
    finish: bool,
    old_max: int,
    limit_k: float = 0.5,
    split: int = 0,
    rounds: int = 0,
) -> dict[str, Any]:
    """The parts of one ADMM round at n buildings (and, with ``finish``, a whole period;
    with ``split``, the rounds of :func:`split_rounds`)."""
    from coordinator.centralized import solve_joint
    from coordinator.constraints import CouplingSet, CouplingSettings, WellSet
    from coordinator.projection import ActiveSetProjection, Projection

    agents = [f"b{i + 1:04d}" for i in range(n)]
    own = {a: plan_from_solution(a, tmpl[i % TEMPLATES][0], loss_a=PHYSICAL.loss_a) for i, a in enumerate(agents)}
    problems = {a: tmpl[i % TEMPLATES][1] for i, a in enumerate(agents)}
    net = abs(sum(sum(p.energy_in_gj) for p in own.values()))
    limits = CouplingLimits(interaction_limit_k=limit_k, balance_window_periods=52, balance_tolerance_gj=0.02 * net)
    out: dict[str, Any] = dict(buildings=n, wells=2 * n, interaction_limit_k=limit_k)
    t = time.perf_counter()
    it = lattice_interaction(n)
    ws = WellSet.from_interaction(it.well_ids, it.building_ids, it.kinds, it.g_k_per_gj, agents)
    settings = CouplingSettings(
        interaction_limit_k=limit_k, balance_window_periods=52, balance_tolerance_gj=limits.balance_tolerance_gj
    )
    cs = CouplingSet(agents, ws, HORIZON, settings)
    cs.set_period(0, {a: PHYSICAL.loss_a for a in agents}, {})
    out["coupling_set_s"] = round(time.perf_counter() - t, 3)
    x = {a: np.asarray(own[a].energy_in_gj) for a in agents}
    t = time.perf_counter()
    cs.evaluate(x)
    out["evaluate_ms"] = round((time.perf_counter() - t) * 1e3, 2)
    w = {a: np.zeros(HORIZON) for a in agents}
    if split:
        # the split and, up to --old-max-buildings, one projection, both played for --rounds
        # rounds; the optimum of the emulated period is the projection of the own plans
        optimum = ActiveSetProjection(cs).project(x) if n <= old_max else None
        whole = split_rounds(n, own, it, limits, 0, rounds, optimum) if optimum is not None else None
        out["split"] = split_rounds(n, own, it, limits, split, rounds, optimum)
        out["one_projection"] = whole
        # CPU per round: the median of the rounds after round 0 (which builds the sets and compiles)
        out["cpu_per_round_s"] = float(np.median(out["split"]["round_cpu_s"][1:]))
        if whole is not None:
            out["one_projection_cpu_per_round_s"] = float(np.median(whole["round_cpu_s"][1:]))
        return out
    # the path the coordinator takes from ACTIVE_SET_MIN_WELLS wells on: constraint generation
    active = ActiveSetProjection(cs)
    c0 = time.process_time()
    z = active.project({a: x[a] + w[a] for a in agents})
    out["active_first_s"] = round(time.process_time() - c0, 3)
    out["active_first_passes"], out["active_first_rows"] = active.last_passes, active.last_rows
    # a second round: the agents moved half-way to their targets
    x2 = {a: 0.5 * (x[a] + z[a] - w[a]) for a in agents}
    c0 = time.process_time()
    z2 = active.project({a: x2[a] + w[a] for a in agents})
    out["active_round_s"] = round(time.process_time() - c0, 3)
    out["active_round_passes"], out["active_round_rows"] = active.last_passes, active.last_rows
    out["interaction_rows"] = cs.n_wells * HORIZON
    out["active_fallbacks"] = active.fallbacks
    out["projection_round_s"] = out["active_round_s"]
    # the whole QP (the path of before, and of small cities), up to --old-max-buildings
    if n <= old_max:
        t = time.perf_counter()
        proj = Projection(cs)
        out["projection_build_s"] = round(time.perf_counter() - t, 3)
        c0 = time.process_time()
        z_old = proj.project({a: x[a] + w[a] for a in agents})
        out["old_first_s"] = round(time.process_time() - c0, 3)  # compiles the problem once
        c0 = time.process_time()
        w0 = time.perf_counter()
        z2_old = proj.project({a: x2[a] + w[a] for a in agents})
        out["old_round_s"] = round(time.process_time() - c0, 3)
        # where a round's projection goes: the solver itself (Clarabel's own clock, wall) against
        # cvxpy's re-use of the compiled problem and the unpacking (the rest of the round's wall time)
        stats = proj._hard.solver_stats
        wall = time.perf_counter() - w0
        solver_s = float(stats.solve_time) if stats is not None and stats.solve_time is not None else None
        out["old_round_wall_s"] = round(wall, 3)
        out["old_solver_wall_s"] = round(solver_s, 3) if solver_s is not None else None
        out["old_cvxpy_wall_s"] = round(wall - solver_s, 3) if solver_s is not None else None
        out["old_solver_iterations"] = stats.num_iters if stats is not None else None
        diff = max(float(np.max(np.abs(z_old[a] - z[a]))) for a in agents)
        diff2 = max(float(np.max(np.abs(z2_old[a] - z2[a]))) for a in agents)
        out["active_vs_old_max_abs_gj"] = float(f"{max(diff, diff2):.3g}")
    else:
        out["old_round_s"] = None
    c0 = time.process_time()
    for a in agents:  # the dual and residual updates of one round (coordinator/admm.py)
        w[a] = w[a] + x2[a] - z2[a]
    r = math.sqrt(sum(float(np.sum((x2[a] - z2[a]) ** 2)) for a in agents))
    sd = math.sqrt(sum(float(np.sum((z2[a] - z[a]) ** 2)) for a in agents))
    out["dual_update_ms"] = round((time.process_time() - c0) * 1e3, 3)
    out["primal_residual_gj"] = round(r, 3)
    out["dual_residual_gj"] = round(sd, 3)
    out["cpu_per_round_s"] = round(out["projection_round_s"] + (out["evaluate_ms"] + out["dual_update_ms"]) / 1e3, 3)
    if finish:
        ctx = period_context(agents, HORIZON, limits, interaction=it, max_rounds=4)
        admm = AdmmCoordination(AdmmSettings(rho=0.02, fix_round=3, greedy_max_agents=3, loss_a=PHYSICAL.loss_a))
        last = dict(own)

        def respond(request: Any, round_no: int) -> dict[str, Any]:
            for a in agents:
                x0 = np.asarray(own[a].energy_in_gj)
                if a in request.targets_gj:
                    xa = 0.5 * (x0 + np.asarray(request.targets_gj[a]) - np.asarray(request.duals_gj[a]))
                else:
                    xa = x0
                p = own[a]
                last[a] = plan_from_arrays(
                    a,
                    p.u_m3_per_h,
                    xa.tolist(),
                    s_h=p.s_h,
                    s_n=p.s_n,
                    cost=p.cost,
                    loss_a=PHYSICAL.loss_a,
                    problem=problems[a] if request.want_problem else None,
                    round_no=round_no,
                )
            return dict(last)

        c0 = time.process_time()
        run = run_period(admm, ctx, respond)
        out["period_with_finish_cpu_s"] = round(time.process_time() - c0, 2)
        out["period_rounds"] = run.rounds
        out["period_note"] = run.decision.note[:90]
        # the finish alone on the last round's plans: by constraint generation (the path from
        # ACTIVE_SET_MIN_WELLS wells on) and, up to --old-max-buildings, the whole problem
        coupling = admm.coupling
        assert coupling is not None
        start = {a: np.asarray(last[a].energy_in_gj) for a in agents}
        for name, generate in (("finish_generated", True), ("finish_whole", False)):
            if not generate and n > old_max:
                out[f"{name}_s"] = None
                continue
            c0 = time.process_time()
            sol = solve_joint(
                problems, coupling, fix_binaries=True, start_energy_gj=start, constraint_generation=generate
            )
            out[f"{name}_s"] = round(time.process_time() - c0, 2)
            out[f"{name}_cost"] = round(sol.total_cost, 4)
            out[f"{name}_least_violating"] = sol.least_violating
    return out


def growth_exponent(rows: list[dict[str, Any]], key: str) -> float | None:
    """Slope of log(rows[key]) against log(buildings) over the sizes that have it (None below two)."""
    ok = [r for r in rows if r.get(key)]
    if len(ok) < 2:
        return None
    xs = np.log([r["buildings"] for r in ok])
    ys = np.log([r[key] for r in ok])
    return round(float(np.polyfit(xs, ys, 1)[0]), 3)


def child(n: int, finish: bool, old_max: int, limit_k: float, split: int, rounds: int) -> None:
    """One size in this process; prints its figures as JSON."""
    print(json.dumps(one_size(n, templates(), finish, old_max, limit_k, split, rounds)), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="100,300,1000")
    ap.add_argument("--timeout-s", type=float, default=900.0, help="per size; a size not done in time is reported so")
    ap.add_argument("--finish", action="store_true", help="also play a whole period (rounds and the finish)")
    ap.add_argument(
        "--old-max-buildings", type=int, default=300, help="also time the whole QP (the old path) up to this size"
    )
    ap.add_argument(
        "--limit-k",
        type=float,
        default=0.5,
        help="interaction limit [K]: 0.5 binds widely (a quarter of the rows near it); "
        "a higher one leaves few rows near it, as in the city runs",
    )
    ap.add_argument(
        "--split",
        type=int,
        default=0,
        help="play --rounds ADMM rounds with the projection split into neighbourhoods of this many "
        "buildings (and, up to --old-max-buildings, with one projection), agents emulated by a convex cost",
    )
    ap.add_argument("--rounds", type=int, default=6, help="ADMM rounds with --split")
    ap.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one is not None:
        child(args.one, args.finish, args.old_max_buildings, args.limit_k, args.split, args.rounds)
        return
    sizes = [int(x) for x in args.sizes.split(",")]
    print(f"machine: {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}", flush=True)
    rows: list[dict[str, Any]] = []
    for n in sizes:
        cmd = [sys.executable, __file__, "--one", str(n), "--old-max-buildings", str(args.old_max_buildings)]
        cmd += ["--limit-k", str(args.limit_k), "--split", str(args.split), "--rounds", str(args.rounds)]
        cmd += ["--finish"] if args.finish else []
        t0 = time.perf_counter()
        try:
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout_s)
            r = json.loads(res.stdout.strip().splitlines()[-1])
        except subprocess.TimeoutExpired:
            r = dict(buildings=n, wells=2 * n, timeout_s=args.timeout_s, cpu_per_round_s=None)
        except (ValueError, IndexError):
            r = dict(buildings=n, wells=2 * n, error=res.stderr[-300:], cpu_per_round_s=None)
        r["wall_s"] = round(time.perf_counter() - t0, 1)
        r["load_1min"] = round(os.getloadavg()[0], 1)
        rows.append(r)
        print(json.dumps(r), flush=True)
    exponent = growth_exponent(rows, "cpu_per_round_s")
    exponent_old = growth_exponent(rows, "old_round_s")
    by = {r["buildings"]: r for r in rows}
    print(
        json.dumps(
            {
                "cpu_per_round_s": {str(n): by[n].get("cpu_per_round_s") for n in by},
                "projection_round_s": {str(n): by[n].get("projection_round_s") for n in by},
                "old_projection_round_s": {str(n): by[n].get("old_round_s") for n in by},
                "cpu_per_round_s_1000": by.get(1000, {}).get("cpu_per_round_s"),
                "timed_out": [n for n in by if "timeout_s" in by[n]],
                "growth_exponent_cpu_per_round": exponent,
                "growth_exponent_old_projection": exponent_old,
                "neighbourhood_buildings": args.split,
            }
        )
    )


if __name__ == "__main__":
    main()
