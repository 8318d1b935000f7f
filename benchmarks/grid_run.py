"""Wall time, peak memory and round overhead of `grid run` on the default scenario.

    python benchmarks/grid_run.py [--scenario default] [--out DIR] [--no-live-view] [--suite] [--inprocess]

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
* ``coordinated_period_ms_median``: median wall time of the periods that
  needed coordination rounds (``rounds`` > 0; the coordinator's per-period
  ``wall_ms`` in ``summary.json``, clock to the aquifer's state); None when
  no period needed rounds; ``coordinated_periods`` counts them;
* ``startup_s``: from the start of ``grid run`` to the first period's
  ``Decision`` (its ``wall_time_ns`` in ``traffic.mcap``: start-up of every
  process, the permits, the interaction query and the first period's rounds);
* ``cpu_s_total``: the CPU time (user + system) of every process of the run, from the
  operating system's account of the benchmark's waited-for descendants; ``cpu_over_wall``
  that over ``default_wall_s`` (the cores busy on average: on 2 cores, near 2 means the run
  is bound by CPU, and only less CPU makes it faster); ``cpu_s_by_role``: the CPU seconds
  per role (router, recorder, live_view, aquifer, coordinator, agents with their host,
  launcher), sampled every 0.25 s (each process's last 0.25 s is not seen);
* ``suite_s`` (only with ``--suite``, else None): wall time of the whole test
  suite, ``python -m pytest -q -n 2 --dist loadfile`` as the README runs it, after the grid run;
  ``suite_exit`` its exit status;
* ``inprocess_wall_s`` (only with ``--inprocess``, else None): the same
  scenario played in this process by :class:`grid.launch.inprocess.InProcessGrid`
  (the same transitions, no Zenoh, one core), after the grid run;
  ``inprocess_period_ms_median`` and ``inprocess_coordinated_period_ms_median``
  its periods' wall times; ``inprocess_kpis_equal``: whether its KPI totals
  equal the grid run's to 1e-9 relative (a process run in which nothing was
  late); ``process_over_inprocess`` the ratio of the two wall times, measured
  in one run of this script.

The last line printed is one JSON object. Targets (2 cores): default_wall_s
<= 180 (goal 60), default_peak_rss_mb <= 4000, published = recorded.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil

REPO = Path(__file__).resolve().parent.parent


#: a process's role in ``cpu_s_by_role``, from the first of these found in its command line
ROLES = (
    ("-m grid.runtime.router", "router"),
    ("-m grid.record.recorder", "recorder"),
    ("-m grid.viewer", "live_view"),
    ("-m aquifer", "aquifer"),
    ("-m coordinator", "coordinator"),
    ("-m agents", "agents"),
    ("-m grid run", "launcher"),
)


def role_of(cmdline: list[str]) -> str:
    line = " ".join(cmdline)
    return next((role for needle, role in ROLES if needle in line), "other")


def sample_tree(pid: int, stop: threading.Event, peak: list[float], cpu: dict[int, tuple[str, float]]) -> None:
    """Every 0.25 s: the summed RSS of ``pid`` and its descendants (``peak[0]``, the largest
    [MiB]) and each process's CPU time so far (``cpu[pid]`` = (role, user + system [s]);
    a process's last 0.25 s before it exits is not seen)."""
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
                times = p.cpu_times()
                role = cpu[p.pid][0] if p.pid in cpu else role_of(p.cmdline())
                cpu[p.pid] = (role, times.user + times.system)
            except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
                pass
        peak[0] = max(peak[0], total / 2**20)


def cpu_by_role(cpu: dict[int, tuple[str, float]]) -> dict[str, float]:
    """The sampled CPU seconds summed per role, largest first."""
    out: dict[str, float] = {}
    for role, seconds in cpu.values():
        out[role] = out.get(role, 0.0) + seconds
    return {k: round(v, 1) for k, v in sorted(out.items(), key=lambda kv: -kv[1])}


def first_decision_ns(out: Path) -> int | None:
    """``wall_time_ns`` of the run's first ``Decision`` in the recording (None without one)."""
    from grid.protocol import messages as m
    from grid.record.mcap_reader import iter_messages

    for _topic, schema, _log, _pub, data in iter_messages(out):
        if schema == "Decision":
            msg = m.decode(data)
            if isinstance(msg, m.Decision):
                return msg.wall_time_ns
    return None


def suite_wall_s() -> tuple[float, int]:
    """The whole test suite (the README's command) once: wall time [s] and pytest's exit status."""
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-n", "2", "--dist", "loadfile", "-p", "no:cacheprovider"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    tail = proc.stdout.strip().splitlines()[-1:] or ["(no output)"]
    print(f"test suite: exit {proc.returncode}, {wall:.0f} s: {tail[0]}")
    return wall, proc.returncode


def in_process_figures(scenario: str, process_totals: dict[str, float]) -> dict[str, object]:
    """``scenario`` played by the in-process driver: its wall time, period times and KPI totals."""
    from grid.launch.inprocess import InProcessGrid
    from grid.protocol import messages as m
    from grid.protocol.scenario import load_scenario
    from grid.record.kpis import kpi_rows, totals

    sc = load_scenario(scenario)
    t0 = time.perf_counter()
    grid = InProcessGrid(sc).run()
    wall = time.perf_counter() - t0
    got = totals(kpi_rows(grid.trace(), sc))
    equal = got.keys() == process_totals.keys() and all(
        math.isclose(got[k], process_totals[k], rel_tol=1e-9, abs_tol=1e-12) for k in got
    )
    coordinated = {o.message.period for o in grid.sent if isinstance(o.message, m.Round)}
    coordinated_ms = [ms for k, ms in enumerate(grid.period_ms) if k in coordinated]
    print(
        f"in process: {wall:.1f} s, {len(grid.period_ms)} periods, median {statistics.median(grid.period_ms):.0f} ms, "
        f"{len(coordinated_ms)} with rounds; KPI totals equal to the grid run's: {equal}"
    )
    return {
        "wall_s": round(wall, 1),
        "period_ms_median": round(statistics.median(grid.period_ms), 1),
        "coordinated_period_ms_median": round(statistics.median(coordinated_ms), 1) if coordinated_ms else None,
        "kpis_equal": equal,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--no-live-view", action="store_true")
    ap.add_argument("--suite", action="store_true", help="also time the whole test suite (suite_s)")
    ap.add_argument("--inprocess", action="store_true", help="also play the scenario in process (inprocess_wall_s)")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="grid-bench-")) / "run"
    cmd = [sys.executable, "-m", "grid", "run", args.scenario, "--out", str(out)]
    if args.no_live_view:
        cmd.append("--no-live-view")
    peak = [0.0]
    cpu: dict[int, tuple[str, float]] = {}
    stop = threading.Event()
    t0 = time.perf_counter()
    t0_ns = time.time_ns()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    sampler = threading.Thread(target=sample_tree, args=(proc.pid, stop, peak, cpu), daemon=True)
    sampler.start()
    tail = []
    for line in proc.stdout:
        tail = (tail + [line.rstrip()])[-3:]
    rc = proc.wait()
    wall = time.perf_counter() - t0
    # every process of the run is a waited-for descendant (the launcher reaps its processes, an
    # agent host its buildings), so the children's rusage is the run's whole CPU time
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_total_s = usage.ru_utime + usage.ru_stime
    stop.set()
    sampler.join(2)
    summ = json.loads((out / "summary.json").read_text())
    rounds = [r for p in summ["coordination"] for r in p["round_figures"]]
    overhead = [r["overhead_ms"] for r in rounds if r["overhead_ms"] is not None]
    solve = [r["max_solve_ms"] for r in rounds]
    period_ms = [p["wall_ms"] for p in summ["coordination"]]
    coordinated_ms = [p["wall_ms"] for p in summ["coordination"] if p["rounds"] > 0]
    first_ns = first_decision_ns(out)
    startup_s = (first_ns - t0_ns) / 1e9 if first_ns is not None else None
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
    print(
        f"periods with rounds: {len(coordinated_ms)}, median "
        + (f"{statistics.median(coordinated_ms):.0f} ms" if coordinated_ms else "-")
        + "; start-up to the first decision: "
        + (f"{startup_s:.1f} s" if startup_s is not None else "- (no decision recorded)")
    )
    roles = cpu_by_role(cpu)
    print(
        f"CPU: {cpu_total_s:.0f} s over {wall:.0f} s of wall ({cpu_total_s / wall:.2f} cores busy on average); "
        "sampled per role: " + ", ".join(f"{k} {v:.0f} s" for k, v in roles.items())
    )
    print(f"launcher's own peak RSS figure: {summ['peak_rss_mb']:.0f} MB; outputs in {out}")
    suite_s, suite_rc = suite_wall_s() if args.suite else (None, None)
    inproc = in_process_figures(args.scenario, summ.get("kpi_totals") or {}) if args.inprocess else {}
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
        "coordinated_period_ms_median": round(statistics.median(coordinated_ms), 1) if coordinated_ms else None,
        "coordinated_periods": len(coordinated_ms),
        "startup_s": round(startup_s, 2) if startup_s is not None else None,
        "cpu_s_total": round(cpu_total_s, 1),
        "cpu_over_wall": round(cpu_total_s / wall, 2),
        "cpu_s_by_role": roles,
        "suite_s": round(suite_s, 1) if suite_s is not None else None,
        "suite_exit": suite_rc,
        "inprocess_wall_s": inproc.get("wall_s"),
        "inprocess_period_ms_median": inproc.get("period_ms_median"),
        "inprocess_coordinated_period_ms_median": inproc.get("coordinated_period_ms_median"),
        "inprocess_kpis_equal": inproc.get("kpis_equal"),
        "process_over_inprocess": round(wall / inproc["wall_s"], 3) if inproc else None,
    }
    print(json.dumps(result))
    return 0 if rc == 0 and suite_rc in (None, 0) else 1


if __name__ == "__main__":
    sys.exit(main())
