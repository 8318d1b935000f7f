"""Median wall time per weekly period of the embedded aquifer backend.

Ten doublets (20 wells) of different buildings on the paper's 1000 m x 1000 m
x 20 m aquifer, seasonal flows that change every week (sine over the year,
peak 80 m³/h per doublet), on 100 x 100 cells (10 m) and 200 x 200 cells
(5 m). The first periods are warm-up and not counted.

    python benchmarks/aquifer_step.py [--weeks N] [--substeps S] [--solver direct|krylov]

It also times the interaction matrix of the 20 wells (stderr) and, when
MODFLOW 6 is installed (:mod:`grid.runtime.mf6_locate`), the live MODFLOW 6 backend
(:class:`aquifer.mf6_live.Mf6Aquifer`) on the 100 x 100 model in the same
run (``--mf6-weeks`` timed periods; skipped with a message otherwise). The
last line printed is one JSON object:
{"ms_per_period_100": ..., "ms_per_period_200": ..., "mf6_ms_per_period_100": ..., "mf6_over_embedded_100": ...}
Targets (issue #3, 2-core machine): <= 50 ms and <= 300 ms (embedded).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time

from aquifer.embedded import DEFAULT_SUBSTEPS, EmbeddedAquifer
from aquifer.interaction import interaction_matrix
from aquifer.model import Well, paper_aquifer
from grid.runtime.mf6_locate import INSTALL_HINT, locate_mf6


def doublets(n: int = 10, spacing_m: float = 150.0) -> list[Well]:
    """n doublets in two rows, warm and cold wells `spacing_m` apart."""
    wells = []
    for b in range(n):
        row, col = divmod(b, 5)
        x = 130.0 + col * 185.0
        y = 250.0 + row * 450.0
        bid = f"b{b + 1:02d}"
        wells.append(Well(f"{bid}_w", bid, x, y, kind="warm"))
        wells.append(Well(f"{bid}_c", bid, x, y + spacing_m, kind="cold"))
    return wells


def seasonal_flows(wells: list[Well], week: int, peak_m3_per_h: float = 80.0) -> tuple[dict, dict]:
    s = math.sin(2.0 * math.pi * (week + 0.5) / 52.0)
    flows, temps = {}, {}
    for k, w in enumerate(wells):
        # each doublet a little different so that no two weeks share a flow field
        q = peak_m3_per_h * s * (1.0 + 0.05 * (k // 2)) * w.sign
        flows[w.well_id] = q
        temps[w.well_id] = 16.0 if w.kind == "warm" else 8.0
    return flows, temps


def ms_per_period(
    cell_size_m: float, weeks: int, warmup: int, substeps: int, solver: str, backend: str = "embedded"
) -> tuple[float, float]:
    wells = doublets()
    spec = paper_aquifer(cell_size_m, wells=tuple(wells))
    if backend == "mf6":
        from aquifer.mf6_live import Mf6Aquifer

        aq = Mf6Aquifer(spec, warmup + weeks, substeps=substeps)
    else:
        aq = EmbeddedAquifer(spec, substeps=substeps, solver=solver)
    times = []
    worst = 0.0
    for week in range(warmup + weeks):
        flows, temps = seasonal_flows(wells, week)
        t0 = time.perf_counter()
        res = aq.step(flows, temps, period_h=168.0)
        dt = time.perf_counter() - t0
        worst = max(worst, res.energy_balance_error)
        if week >= warmup:
            times.append(dt)
    if hasattr(aq, "close"):
        aq.close()
    return 1e3 * statistics.median(times), worst


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weeks", type=int, default=26, help="timed periods per grid (default 26)")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--substeps", type=int, default=DEFAULT_SUBSTEPS)
    ap.add_argument("--solver", default="krylov", choices=("krylov", "direct"))
    ap.add_argument("--mf6-weeks", type=int, default=10, help="timed periods of the MODFLOW 6 backend (0: skip it)")
    args = ap.parse_args(argv)
    out = {}
    for n, cell in ((100, 10.0), (200, 5.0)):
        ms, err = ms_per_period(cell, args.weeks, args.warmup, args.substeps, args.solver)
        print(
            f"{n} x {n} cells ({cell:g} m), 20 wells, {args.substeps} substeps, solver {args.solver}: "
            f"median {ms:.1f} ms per weekly period, largest balance error {err:.1e}",
            file=sys.stderr,
        )
        out[f"ms_per_period_{n}"] = round(ms, 1)
        t0 = time.perf_counter()
        interaction_matrix(paper_aquifer(cell, wells=tuple(doublets())))
        print(f"{n} x {n} cells: interaction matrix of 20 wells in {time.perf_counter() - t0:.2f} s", file=sys.stderr)
    paths = locate_mf6()
    if args.mf6_weeks <= 0:
        print("MODFLOW 6 backend: skipped (--mf6-weeks 0)", file=sys.stderr)
    elif paths.exe_problem or paths.lib_problem:
        print(f"MODFLOW 6 backend: skipped ({paths.lib_problem or paths.exe_problem}; {INSTALL_HINT})", file=sys.stderr)
    else:
        ms, err = ms_per_period(10.0, args.mf6_weeks, 1, args.substeps, args.solver, backend="mf6")
        print(
            f"100 x 100 cells (10 m), 20 wells, {args.substeps} time steps, MODFLOW 6 live (libmf6): "
            f"median {ms:.1f} ms per weekly period, largest balance error {err:.1e}",
            file=sys.stderr,
        )
        out["mf6_ms_per_period_100"] = round(ms, 1)
        out["mf6_over_embedded_100"] = round(ms / out["ms_per_period_100"], 1)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
