"""Cost curves of the city at 10, 30 and 100 buildings (52 weeks, ADMM on), one ``grid run`` each.

The cities are ``city-100`` (grid/protocol/scenarios/city-100.toml) at the
given number of buildings, on an aquifer whose side grows with the square
root of the buildings (3000 m at 100, so the density, the plots' size and
every rule stay the same), with the agents in hosts of ``--per-host``
buildings (default 50: one host up to 50 buildings).

Per size it prints the wall time, seconds per period (after the first
period), the median of coordination rounds, the start-up time (from starting
``grid run`` to its first period line), the peak of the total PSS and RSS of
the run's process tree (PSS, the proportional set size, divides each shared
page among the processes that map it: the copy-on-write pages of the agent
hosts' forks count once; RSS counts them in every process), the
coordinator's CPU per round (its CPU time over every round of the run,
round 0 included), the aquifer's median step [ms], the messages recorded per
period and the MCAP file's size. Then the growth exponent of seconds per
period against buildings (least squares in log-log) and ``scale.png``.

    python benchmarks/scale.py [--sizes 10,30,100] [--periods 52] [--per-host 50] [--out DIR] [--no-live-view]
                               [--max-wall-s 7200] [--stop-after-periods N] [--scenario NAME] [--repeat K]

A run that reaches ``--max-wall-s`` is ended with SIGINT (every process ends in
order, the launcher still writes its summary); its row then says
``cut_short`` and its figures cover the periods it completed.
``--stop-after-periods 1`` ends each run the same way after its first period
line (the start-up only); ``--scenario default`` runs a scenario as it is
instead of city-100 at ``--sizes``; ``--repeat K`` runs each size K times and
reports the median start-up.

Memory is also sampled per process from ``/proc/<pid>/smaps_rollup`` and
summed per role: launcher, router, recorder, live view (with any Rerun
process it starts), aquifer, coordinator, agent hosts and buildings (a forked
building by its parent, a ``python -m agents --id`` by its command line). Per
role it prints the processes, the peak of the role's summed PSS and RSS and
its largest and median process PSS, and, per run, the CPU time each role
spent until the first period.

The machine's load average is printed with the figures. The last line
printed is one JSON object: ``wall_s_100``, ``pss_mb_100``, ``startup_s_10``,
``startup_s_100``, ``growth_exponent``, ``pss_mb_by_role_100`` and
``rss_mb_by_role_100`` (figures of sizes not run are null).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import psutil

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from grid.protocol.scenario import load_scenario, scenario_path  # noqa: E402

PERIOD_LINE = re.compile(r"^period\s+(\d+)/")


def city_toml(n: int, periods: int, per_host: int, out: Path) -> Path:
    """city-100 with n buildings on an aquifer of side ~ 3000 m * sqrt(n / 100) (20 m cells)."""
    text = scenario_path("city-100").read_text()
    cols = max(1, round(math.sqrt(n)))
    size = max(1000.0, round(3000.0 * math.sqrt(n / 100.0) / (20.0 * cols)) * 20.0 * cols)
    repl = {
        r"^name = .*$": f'name = "city-{n}"',
        r"^periods = .*$": f"periods = {periods}",
        r"^count = .*$": f"count = {n}",
        r"^plot_columns = .*$": f"plot_columns = {cols}",
        r"^per_host = .*$": f"per_host = {per_host}",
        r"^size_m = .*$": f"size_m = {size:.1f}",
        r"^balance_tolerance_gj = .*$": f"balance_tolerance_gj = {2000.0 * n:.1f}",
    }
    for pat, new in repl.items():
        text = re.sub(pat, new, text, count=1, flags=re.M)
    path = out / f"city-{n}.toml"
    path.write_text(text)
    return path


ROLES = ("launcher", "router", "recorder", "live_view", "aquifer", "coordinator", "hosts", "buildings", "other")


#: the role of a service started as ``python -m <module>``
ROLE_OF_MODULE = {
    "grid.runtime.router": "router",
    "grid.record.recorder": "recorder",
    "grid.viewer.live_view": "live_view",
    "aquifer": "aquifer",
    "coordinator": "coordinator",
}


def smaps_mb(pid: int) -> tuple[float, float] | None:
    """(PSS, RSS) of a process [MB] from ``/proc/<pid>/smaps_rollup``; None when unreadable."""
    from agents.host import memory_mb  # the agent host's own reading (RSS, PSS)

    mem = memory_mb(pid)
    return None if mem is None else (mem[1], mem[0])


def role_of(cmd: list[str], parent_role: str | None) -> str:
    """The run role of a process from its command line (a forked building has its host's)."""
    if parent_role == "hosts":  # a building forked by an agent host (same command line)
        return "buildings"
    if parent_role in ("live_view", "recorder", "aquifer", "coordinator", "router"):
        return parent_role  # e.g. the Rerun viewer or `rerun rrd optimize` the live view starts
    mod = cmd[cmd.index("-m") + 1] if "-m" in cmd[:-1] else ""
    if mod == "grid" and "run" in cmd:
        return "launcher"
    if mod == "agents":
        return "hosts" if "--ids" in cmd else "buildings"
    return ROLE_OF_MODULE.get(mod, "other")


class TreeSampler:
    """Peak PSS and RSS of a process tree, in total and per role, and the coordinator's CPU.

    Memory comes from ``/proc/<pid>/smaps_rollup`` (cheap: one summary per process).
    A role's figure is the peak over the samples of the sum over its processes;
    ``total`` is the peak of the sum over the whole tree (not the sum of the roles' peaks).
    """

    def __init__(self, pid: int, every_s: float = 2.0) -> None:
        self.root = psutil.Process(pid)
        self.every_s = every_s
        self.peak_pss_mb = 0.0
        self.peak_rss_mb = 0.0
        self.coord_cpu_s = 0.0
        self.samples = 0
        #: role -> peak of the role's summed PSS / RSS [MB], most processes seen at once
        self.role_pss_mb: dict[str, float] = {}
        self.role_rss_mb: dict[str, float] = {}
        self.role_procs: dict[str, int] = {}
        #: pid -> (role, peak PSS [MB], peak RSS [MB])
        self.per_pid: dict[int, tuple[str, float, float]] = {}
        self._roles: dict[int, str] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sampler", daemon=True)

    def start(self) -> TreeSampler:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=30)

    def _role(self, p: psutil.Process, tree: dict[int, psutil.Process]) -> str:
        role = self._roles.get(p.pid)
        if role is None:
            parent = tree.get(p.ppid())
            parent_role = None if parent is None else self._role(parent, tree)
            role = role_of(p.cmdline(), parent_role)
            self._roles[p.pid] = role
        return role

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            try:
                procs = [self.root, *self.root.children(recursive=True)]
            except psutil.NoSuchProcess:
                return
            tree = {p.pid: p for p in procs}
            pss = rss = 0.0
            by_pss: dict[str, float] = {}
            by_rss: dict[str, float] = {}
            count: dict[str, int] = {}
            for p in procs:
                try:
                    role = self._role(p, tree)
                    mem = smaps_mb(p.pid)
                    if mem is None:
                        continue
                    if role == "coordinator" and self._roles.get(p.ppid()) != "coordinator":  # not a child of it
                        t = p.cpu_times()
                        self.coord_cpu_s = max(self.coord_cpu_s, t.user + t.system)
                except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
                    continue
                pss += mem[0]
                rss += mem[1]
                by_pss[role] = by_pss.get(role, 0.0) + mem[0]
                by_rss[role] = by_rss.get(role, 0.0) + mem[1]
                count[role] = count.get(role, 0) + 1
                old = self.per_pid.get(p.pid, (role, 0.0, 0.0))
                self.per_pid[p.pid] = (role, max(old[1], mem[0]), max(old[2], mem[1]))
            self.samples += 1
            self.peak_pss_mb = max(self.peak_pss_mb, pss)
            self.peak_rss_mb = max(self.peak_rss_mb, rss)
            for role in by_pss:
                self.role_pss_mb[role] = max(self.role_pss_mb.get(role, 0.0), by_pss[role])
                self.role_rss_mb[role] = max(self.role_rss_mb.get(role, 0.0), by_rss[role])
                self.role_procs[role] = max(self.role_procs.get(role, 0), count[role])

    def cpu_by_role(self) -> dict[str, float]:
        """CPU time [s] (user + system) spent so far by each role's live processes (e.g. at the first period)."""
        out: dict[str, float] = {}
        try:
            procs = [self.root, *self.root.children(recursive=True)]
        except psutil.NoSuchProcess:
            return out
        tree = {p.pid: p for p in procs}
        for p in procs:
            try:
                role = self._role(p, tree)
                t = p.cpu_times()
            except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
                continue
            out[role] = round(out.get(role, 0.0) + t.user + t.system, 2)
        return out

    def by_role(self) -> dict[str, dict[str, Any]]:
        """Per role: processes, peak summed PSS and RSS [MB], the largest and the median process PSS [MB]."""
        out: dict[str, dict[str, Any]] = {}
        for role in ROLES:
            if role not in self.role_pss_mb:
                continue
            each = sorted(v[1] for v in self.per_pid.values() if v[0] == role)
            out[role] = dict(
                processes=self.role_procs[role],
                pss_mb=round(self.role_pss_mb[role], 1),
                rss_mb=round(self.role_rss_mb[role], 1),
                max_process_pss_mb=round(each[-1], 1) if each else None,
                median_process_pss_mb=round(each[len(each) // 2], 1) if each else None,
            )
        return out


def print_roles(n: int, roles: dict[str, dict[str, Any]]) -> None:
    print(f"{n:>4} buildings, memory by role (peaks over the run; a role's processes summed):")
    print(f"  {'role':<12} {'procs':>5} {'PSS MB':>9} {'RSS MB':>9} {'largest PSS':>11} {'median PSS':>10}")
    for role, r in roles.items():
        print(
            f"  {role:<12} {r['processes']:>5} {r['pss_mb']:>9.0f} {r['rss_mb']:>9.0f} "
            f"{r['max_process_pss_mb'] or 0:>11.0f} {r['median_process_pss_mb'] or 0:>10.0f}",
            flush=True,
        )


def one_run(n: int, args: argparse.Namespace, root: Path, repeat: int = 0) -> dict[str, Any]:
    toml = args.scenario or city_toml(n, args.periods, args.per_host, root)
    out = root / (f"run-{n}" if repeat == 0 else f"run-{n}.{repeat}")
    cmd = [sys.executable, "-m", "grid", "run", str(toml), "--out", str(out)]
    if args.no_live_view:
        cmd.append("--no-live-view")
    load0 = os.getloadavg()[0]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
    sampler = TreeSampler(proc.pid).start()
    # a bound on the run: SIGINT ends every process in order and the launcher still writes
    # summary.json, so a run cut short gives its figures over the periods it completed
    timer = threading.Timer(args.max_wall_s, lambda: proc.poll() is None and proc.send_signal(signal.SIGINT))
    timer.daemon = True
    timer.start()
    first_period_s = None
    startup_cpu: dict[str, float] = {}
    period_lines = 0
    lines: list[str] = []
    assert proc.stdout is not None
    for line in proc.stdout:
        lines.append(line)
        if PERIOD_LINE.match(line.strip()):
            period_lines += 1
            if first_period_s is None:
                first_period_s = time.monotonic() - t0
                startup_cpu = sampler.cpu_by_role()
            if args.stop_after_periods and period_lines == args.stop_after_periods and proc.poll() is None:
                proc.send_signal(signal.SIGINT)  # the same clean end as --max-wall-s
    rc = proc.wait()
    timer.cancel()
    wall = time.monotonic() - t0
    sampler.stop()
    try:
        summ = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        print("".join(lines[-30:]))
        raise
    roles = sampler.by_role()
    periods = summ["coordination"]
    done = int(summ["periods_completed"])
    rounds = [int(p.get("rounds", 0)) for p in periods]
    all_rounds = sum(r + 1 for r in rounds)
    mcap = out / "traffic.mcap"
    recorded = sum(summ.get("recorded", {}).values())
    aquifer = summ.get("aquifer", {})
    s_per_period = (wall - (first_period_s or 0.0)) / max(done - 1, 1)
    rounds_sorted = sorted(rounds)
    return dict(
        buildings=n,
        exit_code=rc,
        periods_completed=done,
        wall_s=round(wall, 1),
        cut_short=done < summ["scenario"]["periods"],
        s_per_period=round(s_per_period, 3),
        rounds_median=rounds_sorted[len(rounds_sorted) // 2] if rounds_sorted else None,
        startup_s=None if first_period_s is None else round(first_period_s, 2),
        startup_cpu_s_by_role=startup_cpu,
        startup_cpu_s=round(sum(startup_cpu.values()), 2),
        pss_mb=round(sampler.peak_pss_mb, 0),
        rss_mb=round(sampler.peak_rss_mb, 0),
        memory_by_role=roles,
        coordinator_cpu_per_round_s=round(sampler.coord_cpu_s / max(all_rounds, 1), 3),
        aquifer_step_ms_median=aquifer.get("step_ms_median"),
        interaction_s=aquifer.get("interaction_s"),
        messages_per_period=round(recorded / max(done, 1), 1),
        mcap_mb=round(mcap.stat().st_size / 2**20, 1) if mcap.exists() else None,
        published_equals_recorded=summ.get("published_equals_recorded"),
        wells_final=(summ.get("city") or {}).get("active_wells"),
        lost_agents=len(summ.get("lost_agents", [])),
        load_before=round(load0, 1),
        load_after=round(os.getloadavg()[0], 1),
        out=str(out),
    )


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["buildings"] for r in rows]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    ax[0].loglog(n, [r["s_per_period"] for r in rows], "o-")
    ax[0].set(xlabel="buildings", ylabel="s per period", title="period time")
    ax[1].plot(n, [r["pss_mb"] for r in rows], "o-", label="PSS")
    ax[1].plot(n, [r["rss_mb"] for r in rows], "s--", label="RSS")
    ax[1].set(xlabel="buildings", ylabel="MB (peak, whole run)", title="memory")
    ax[1].legend()
    ax[2].plot(n, [r["startup_s"] or 0 for r in rows], "o-")
    ax[2].set(xlabel="buildings", ylabel="s", title="start-up (to the first period)")
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="10,30,100")
    ap.add_argument("--periods", type=int, default=52)
    ap.add_argument("--per-host", type=int, default=50)
    ap.add_argument("--out", type=Path, default=REPO / "logs" / f"scale-{time.strftime('%Y%m%d-%H%M%S')}")
    ap.add_argument("--no-live-view", action="store_true")
    ap.add_argument(
        "--max-wall-s",
        type=float,
        default=7200.0,
        help="end a run after this long (SIGINT; its figures then cover the periods it completed)",
    )
    ap.add_argument(
        "--stop-after-periods",
        type=int,
        default=0,
        help="end each run with SIGINT after this many periods (1: the start-up only; 0: never)",
    )
    ap.add_argument(
        "--scenario",
        default=None,
        help="run this scenario (a shipped name or a TOML file) as it is instead of city-100 at --sizes",
    )
    ap.add_argument("--repeat", type=int, default=1, help="runs per size (the figures are then medians)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"machine: {os.cpu_count()} cores, load {os.getloadavg()}", flush=True)
    if args.scenario is not None:
        sizes = [len(load_scenario(args.scenario).sites)]
    else:
        sizes = [int(x) for x in args.sizes.split(",")]
    all_rows: list[dict[str, Any]] = []
    rows = []
    for n in sizes:
        runs = []
        for i in range(max(1, args.repeat)):
            r = one_run(n, args, args.out, i)
            runs.append(r)
            all_rows.append(r)
            print(
                f"{n:>4} buildings: wall {r['wall_s']} s, {r['s_per_period']} s/period, rounds median "
                f"{r['rounds_median']}, start-up {r['startup_s']} s, PSS {r['pss_mb']:.0f} MB, RSS "
                f"{r['rss_mb']:.0f} MB, coordinator CPU/round {r['coordinator_cpu_per_round_s']} s, aquifer step "
                f"{r['aquifer_step_ms_median']} ms, {r['messages_per_period']} messages/period, MCAP {r['mcap_mb']} MB,"
                f" periods {r['periods_completed']}, exit {r['exit_code']}{' (cut short)' if r['cut_short'] else ''}, "
                f"load {r['load_before']} -> {r['load_after']}",
                flush=True,
            )
            print(
                f"{n:>4} buildings: CPU until the first period [s] {r['startup_cpu_s']}: {r['startup_cpu_s_by_role']}"
            )
            print_roles(n, r["memory_by_role"])
            (args.out / "scale.json").write_text(json.dumps(all_rows, indent=1))
        starts = [r["startup_s"] for r in runs if r["startup_s"] is not None]
        # the run of median start-up carries the other figures
        row = dict(sorted(runs, key=lambda r: r["startup_s"] or math.inf)[len(runs) // 2])
        row["startup_s"] = statistics.median(starts) if starts else None
        row["startup_s_runs"] = [r["startup_s"] for r in runs]
        if len(runs) > 1:
            print(f"{n:>4} buildings: start-up median {row['startup_s']} s over {row['startup_s_runs']}", flush=True)
        rows.append(row)
    exponent = None
    ok = [r for r in rows if r["s_per_period"] > 0 and r["periods_completed"] > 1]
    if len(ok) >= 2:
        xs = [math.log(r["buildings"]) for r in ok]
        ys = [math.log(r["s_per_period"]) for r in ok]
        mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
        exponent = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sum((x - mx) ** 2 for x in xs)
    plot(rows, args.out / "scale.png")
    print(f"growth exponent of s/period vs buildings: {exponent if exponent is None else round(exponent, 3)}")
    print(f"figures: {args.out / 'scale.json'}, plot: {args.out / 'scale.png'}")
    by = {r["buildings"]: r for r in rows}
    print(
        json.dumps(
            {
                "wall_s_100": by.get(100, {}).get("wall_s"),
                "pss_mb_100": by.get(100, {}).get("pss_mb"),
                "startup_s_10": by.get(10, {}).get("startup_s"),
                "startup_s_100": by.get(100, {}).get("startup_s"),
                "growth_exponent": None if exponent is None else round(exponent, 3),
                "pss_mb_by_role_100": {k: v["pss_mb"] for k, v in by.get(100, {}).get("memory_by_role", {}).items()}
                or None,
                "rss_mb_by_role_100": {k: v["rss_mb"] for k, v in by.get(100, {}).get("memory_by_role", {}).items()}
                or None,
            }
        )
    )


if __name__ == "__main__":
    main()
