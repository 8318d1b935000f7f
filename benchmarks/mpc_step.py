"""Per-step wall time of the building MPC over a closed-loop run.

Over a closed-loop run of the paper2016 preset (paper demand profile, N = 45)
it measures, per weekly step and on the same state and forecast:

(a)  the DPP-built MIQP re-solved with SCIP (the controller as used);
(a') SCIP's own share of (a) (cvxpy ``solver_stats.solve_time``);
(b)  the same MIQP rebuilt from scratch (new cvxpy problem, new SCIP model);
(c)  the fixed-mode QP (modes from the demand's sign, Clarabel);
(d)  the MIQP of the physical preset over its own closed loop (binaries are
     real decisions there: the pump may stay off and leave the demand to
     the backup; binary on the first ``binary_steps`` steps, relaxed after).

For reference it also times (a) through cvxpy's stock SCIP interface, which
rebuilds the SCIP model inside every solve.

    python benchmarks/mpc_step.py [--weeks 52] [--rebuild-every 1]

The last line printed is one JSON object with ``miqp_ms_median``,
``miqp_solver_ms_median``, ``rebuild_ms_median``, ``qp_ms_median``,
``physical_miqp_ms_median`` and ``dpp_speedup`` (= b / a), plus a few
reference figures. Targets (issue #2, 2-core machine): miqp <= 100 ms,
miqp - solver <= 15 ms, qp <= 10 ms, physical <= 300 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np

from agents.ates_model import get_preset, modes_from_demand
from agents.demand import paper_profile
from agents.mpc import MpcController


def median(xs) -> float:
    return float(statistics.median(xs)) if xs else float("nan")


def paper_run(weeks: int, rebuild_every: int) -> dict:
    p = get_preset("paper2016")
    ctrl = MpcController(p)
    stock = MpcController(p, scip_interface="stock")
    N = ctrl.horizon
    d = paper_profile(weeks + N)
    q = 0.0
    a, a_solver, b, c, stock_ms, stock_solver = [], [], [], [], [], []
    max_rel_diff = 0.0
    for t in range(weeks):
        f = d[t : t + N]
        plan = ctrl.solve(q, f)
        a.append(plan.solve_ms)
        a_solver.append(plan.solver_ms)
        if t % rebuild_every == 0:
            t0 = time.perf_counter()
            fresh = MpcController(p)
            fresh.solve(q, f)
            b.append((time.perf_counter() - t0) * 1e3)
        s_h, s_n = modes_from_demand(f, p)
        qp = ctrl.solve(q, f, fixed_modes=(s_h, s_n))
        c.append(qp.solve_ms)
        max_rel_diff = max(max_rel_diff, abs(qp.cost - plan.cost) / max(abs(qp.cost), 1e-12))
        st = stock.solve(q, f)
        stock_ms.append(st.solve_ms)
        stock_solver.append(st.solver_ms)
        q = float(plan.q_s_gj[1])
    return {
        "a": a,
        "a_solver": a_solver,
        "b": b,
        "c": c,
        "stock": stock_ms,
        "stock_solver": stock_solver,
        "max_rel_diff_qp_vs_miqp": max_rel_diff,
    }


def physical_run(weeks: int) -> dict:
    p = get_preset("physical")
    ctrl = MpcController(p)
    N = ctrl.horizon
    d = paper_profile(weeks + N, heat_peak_gj=480.0, surplus_peak_gj=360.0)
    q = 0.0
    ms, solver_ms, backup_weeks = [], [], 0
    for t in range(weeks):
        plan = ctrl.solve(q, d[t : t + N])
        ms.append(plan.solve_ms)
        solver_ms.append(plan.solver_ms)
        backup_weeks += int(abs(plan.backup_gj[0]) > 1e-6)
        q = float(plan.q_s_gj[1])
    return {"ms": ms, "solver_ms": solver_ms, "binary_steps": ctrl.binary_steps, "backup_weeks": backup_weeks}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weeks", type=int, default=52, help="closed-loop weeks per run (default 52)")
    ap.add_argument("--rebuild-every", type=int, default=1, help="time (b) every k-th step (default 1)")
    args = ap.parse_args()

    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    pr = paper_run(args.weeks, max(1, args.rebuild_every))
    ph = physical_run(args.weeks)
    res = {
        "miqp_ms_median": median(pr["a"]),
        "miqp_solver_ms_median": median(pr["a_solver"]),
        "rebuild_ms_median": median(pr["b"]),
        "qp_ms_median": median(pr["c"]),
        "physical_miqp_ms_median": median(ph["ms"]),
    }
    res["dpp_speedup"] = res["rebuild_ms_median"] / res["miqp_ms_median"]
    res["miqp_overhead_ms_median"] = median([x - y for x, y in zip(pr["a"], pr["a_solver"])])
    res["miqp_stock_interface_ms_median"] = median(pr["stock"])
    res["miqp_stock_interface_solver_ms_median"] = median(pr["stock_solver"])
    res["physical_miqp_solver_ms_median"] = median(ph["solver_ms"])
    res["weeks"] = args.weeks

    print(f"paper2016, {args.weeks} closed-loop weeks, N = 45")
    print(
        f"  (a)  MIQP, DPP + persistent SCIP model : median {res['miqp_ms_median']:.1f} ms, p90 {np.percentile(pr['a'], 90):.1f} ms"
    )
    print(f"  (a') of which inside SCIP              : median {res['miqp_solver_ms_median']:.1f} ms")
    print(f"       modelling overhead (a - a')       : median {res['miqp_overhead_ms_median']:.1f} ms")
    print(f"  (b)  MIQP rebuilt every step           : median {res['rebuild_ms_median']:.1f} ms")
    print(f"  (c)  fixed-mode QP (Clarabel)          : median {res['qp_ms_median']:.1f} ms")
    print(f"       MIQP vs QP optimum, max rel diff  : {pr['max_rel_diff_qp_vs_miqp']:.2e}")
    print(
        f"  ref  MIQP via cvxpy's stock SCIP path  : median {res['miqp_stock_interface_ms_median']:.1f} ms "
        f"(SCIP {res['miqp_stock_interface_solver_ms_median']:.1f} ms)"
    )
    print(f"physical, {args.weeks} weeks, binaries on the first {ph['binary_steps']} steps")
    print(
        f"  (d)  MIQP                              : median {res['physical_miqp_ms_median']:.1f} ms "
        f"(SCIP {res['physical_miqp_solver_ms_median']:.1f} ms), weeks with backup {ph['backup_weeks']}"
    )
    targets = {
        "miqp_ms_median<=100": res["miqp_ms_median"] <= 100,
        "overhead<=15": res["miqp_overhead_ms_median"] <= 15,
        "qp_ms_median<=10": res["qp_ms_median"] <= 10,
        "physical_miqp_ms_median<=300": res["physical_miqp_ms_median"] <= 300,
    }
    print("targets: " + ", ".join(f"{k} {'met' if v else 'MISSED'}" for k, v in targets.items()))
    print(
        f"total benchmark time {time.perf_counter() - t0:.1f} s; "
        f"1-min load average {load_before:.2f} before, {os.getloadavg()[0]:.2f} after ({os.cpu_count()} cores)"
    )
    print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in res.items()}))


if __name__ == "__main__":
    main()
