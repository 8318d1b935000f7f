"""Wall time, peak memory and round overhead of `grid run` on the default scenario.

    python benchmarks/grid_run.py [--scenario default] [--out DIR] [--no-live-view]

Runs ``grid run SCENARIO`` as a child process and samples, every 0.25 s, the
resident memory summed over that process and all its descendants (router,
recorder, live view, aquifer, coordinator, agents) with psutil.

* ``default_wall_s``: wall time of the whole ``grid run`` (start-up included);
* ``default_peak_rss_mb``: peak of the summed resident memory [MiB];
* ``round_overhead_ms_median``: median over all complete coordination rounds
  of (round wall time - the slowest agent's solve time in that round), from
  the coordinator's figures in ``summary.json``.

* ``default_rounds_median``: median coordination rounds per period;
* ``default_active_wells_final``: wells built and pumping-ready at the last
  period (the Section 3 city's adoption under its spacing policy).

The last line printed is one JSON object. Targets (2 cores): default_wall_s
<= 180 (goal 60), default_peak_rss_mb <= 4000, published = recorded.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil


def sample_tree(pid: int, stop: threading.Event, peak: list[float]) -> None:
    root = psutil.Process(pid)
    while not stop.wait(0.25):
        total = 0
        try:
            procs = [root] + root.children(recursive=True)
        except psutil.NoSuchProcess:
            return
        for p in procs:
            try:
                total += p.memory_info().rss
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                pass
        peak[0] = max(peak[0], total / 2**20)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--no-live-view", action="store_true")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="grid-bench-")) / "run"
    cmd = [sys.executable, "-m", "grid", "run", args.scenario, "--out", str(out)]
    if args.no_live_view:
        cmd.append("--no-live-view")
    peak = [0.0]
    stop = threading.Event()
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    sampler = threading.Thread(target=sample_tree, args=(proc.pid, stop, peak), daemon=True)
    sampler.start()
    tail = []
    for line in proc.stdout:
        tail = (tail + [line.rstrip()])[-3:]
    rc = proc.wait()
    wall = time.perf_counter() - t0
    stop.set()
    sampler.join(2)
    summ = json.loads((out / "summary.json").read_text())
    rounds = [r for p in summ["coordination"] for r in p["round_figures"]]
    overhead = [r["overhead_ms"] for r in rounds if r["overhead_ms"] is not None]
    solve = [r["max_solve_ms"] for r in rounds]
    period_ms = [p["wall_ms"] for p in summ["coordination"]]
    for line in tail:
        print(line)
    print(
        f"scenario {args.scenario}: exit {rc}, {summ['periods_completed']} periods, "
        f"{len(summ['processes'])} processes, published == recorded: {summ['published_equals_recorded']}"
    )
    print(
        f"per period: median {statistics.median(period_ms):.0f} ms; slowest agent solve per round: "
        f"median {statistics.median(solve):.0f} ms; rounds measured: {len(overhead)}"
    )
    print(f"launcher's own peak RSS figure: {summ['peak_rss_mb']:.0f} MB; outputs in {out}")
    result = {
        "default_wall_s": round(wall, 1),
        "default_peak_rss_mb": round(peak[0], 1),
        "round_overhead_ms_median": round(statistics.median(overhead), 2) if overhead else None,
        "periods_completed": summ["periods_completed"],
        "published_equals_recorded": summ["published_equals_recorded"],
        "default_rounds_median": statistics.median([p["rounds"] for p in summ["coordination"]])
        if summ["coordination"]
        else None,
        "default_active_wells_final": (summ.get("city") or {}).get("active_wells"),
    }
    print(json.dumps(result))
    return 0 if rc == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
