"""An agent host: one process that imports the agent's heavy modules once and forks one
process per building.

``python -m agents --ids b001-b050 --scenario city-100 --connect tcp/HOST:7447 --run-id RUN``

Each building stays its own OS process with its own Zenoh session (the design):
the host only saves the import (numpy, cvxpy, SCIP, zenoh, pydantic: about 1 s of CPU
and 120 MB per process) and the first solve's lazy set-up, which the forked children
share copy-on-write. The order matters:

1. the host loads the scenario, imports the agent modules and solves one MPC once
   (the warm-up), all before any Zenoh session exists: a Zenoh session (its runtime
   threads and sockets) does not survive ``fork``. The host checks it runs a single
   thread before it forks (one BLAS / OpenMP thread, as the launcher sets);
2. it forks one child per building. A child asks the kernel for SIGTERM when the host
   dies (``PR_SET_PDEATHSIG``; it also watches its parent's pid), sends its output to
   its own log file, opens its own Zenoh session and runs
   :class:`agents.process.BuildingAgent` exactly as ``python -m agents --id`` does,
   with its own statistics file; it leaves with ``os._exit`` (never through the
   host's ``finally`` blocks);
3. the host never opens a session. It reaps its children as they end: one building
   killed does not disturb the others (its liveliness token disappears and the
   coordinator reports it lost). SIGTERM / SIGINT to the host is passed on to every
   child (each closes its session), and those that do not end within
   :data:`TERM_GRACE_S` are killed. A host killed with SIGKILL takes its buildings
   down through the death signal: each ends cleanly, its token disappears, and the
   coordinator names each of them lost.

The host's statistics file (``--stats-file``) lists every building's pid, exit status
and memory (RSS and PSS, the proportional set size that divides shared pages among the
processes sharing them) and is rewritten whenever a child ends.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import logging
import os
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from grid.errors import ConfigError, GridError
from grid.runtime.bus import open_bus
from grid.runtime.logsetup import configure_logging
from grid.runtime.proc import StopFlag, connect_endpoints, watch_parent, write_stats
from grid.threads import one_blas_thread

log = logging.getLogger("agents.host")

#: After SIGTERM, children that have not ended after this long are killed [s].
TERM_GRACE_S = 10.0
#: The host's reaping loop polls this often [s].
POLL_S = 0.05
#: Linux prctl option: the signal a child gets when its parent dies.
_PR_SET_PDEATHSIG = 1

_RANGE = re.compile(r"^([A-Za-z_]*)(\d+)-([A-Za-z_]*)(\d+)$")


def parse_ids(spec: str, known: list[str] | None = None) -> list[str]:
    """Building ids from ``b001-b050``, ``b01,b02,b07`` or a mix (``b001-b010,b020``).

    A range keeps the digits' width of its first end. With ``known`` every id
    must be one of them (:class:`grid.errors.ConfigError` naming the first that is not).
    """
    out: list[str] = []
    for part in (p.strip() for p in spec.split(",")):
        if not part:
            continue
        mt = _RANGE.match(part)
        if mt:
            pre, a, pre2, b = mt.groups()
            if pre2 not in ("", pre) or int(b) < int(a):
                raise ConfigError("--ids", part, "a range like b001-b050 (same prefix, first <= last)")
            width = len(a)
            out.extend(f"{pre}{i:0{width}d}" for i in range(int(a), int(b) + 1))
        else:
            out.append(part)
    if not out:
        raise ConfigError("--ids", spec, "at least one building id (b001-b050 or b01,b02)")
    if len(set(out)) != len(out):
        raise ConfigError("--ids", spec, "distinct building ids")
    if known is not None:
        for bid in out:
            if bid not in known:
                raise ConfigError("--ids", bid, f"one of the scenario's {len(known)} buildings ({known[0]} ...)")
    return out


def memory_mb(pid: int) -> tuple[float, float] | None:
    """(RSS, PSS) of a process [MB] from ``/proc/<pid>/smaps_rollup``; None when unreadable."""
    try:
        text = Path(f"/proc/{pid}/smaps_rollup").read_text()
    except OSError:
        return None
    vals: dict[str, float] = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0] in ("Rss:", "Pss:"):
            vals[parts[0][:-1]] = float(parts[1]) / 1024.0
    if "Rss" not in vals or "Pss" not in vals:
        return None
    return vals["Rss"], vals["Pss"]


def _death_signal(sig: int) -> None:
    """Ask the kernel to send ``sig`` to this process when its parent ends (Linux only)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the parent watch thread still ends the child
        pass


def _warm_up(scenario: Any, ids: list[str] | None = None) -> None:
    """Import the agent's modules and solve one MPC once, before any fork.

    With ``demand.model = "standard_profiles"`` it also computes the demand and
    the climatology of one building of each type among ``ids``: demandlib's BDEW
    profile of a type and weather year (about 0.07 s each, 10-15 per building)
    is the same for every building of that type, and the forked children find
    it in the inherited cache instead of computing it again each. The profiles
    are also kept on disk between runs (:mod:`agents.profile_cache`).
    """
    import numpy as np

    import agents.adoption
    import agents.building_demand
    import agents.demand
    import agents.plant
    import agents.process
    import agents.step  # noqa: F401
    from agents import profile_cache
    from agents.ates_model import get_preset
    from agents.mpc import MpcController

    ctrl = MpcController(get_preset(scenario.mpc.preset), horizon=scenario.horizon, mip_gap=scenario.mpc.mip_gap)
    try:
        ctrl.solve(0.0, np.zeros(scenario.horizon))
    except Exception as exc:  # a warm-up only: the child solves (and reports) for real
        log.debug("warm-up solve failed: %s", exc)
    if scenario.demand.model == "standard_profiles":
        first_of_type: dict[str, Any] = {}
        for bid in ids or []:
            site = scenario.site(bid)
            first_of_type.setdefault(scenario.building_type(site), site)
        for site in first_of_type.values():
            agents.building_demand.building_demand_detail(scenario, site)
            agents.building_demand.building_climatology(scenario, site)
        profile_cache.trim()  # the profiles on disk for the next run, the oldest dropped


def _child(bid: str, args: argparse.Namespace, scenario: Any, host_pid: int) -> int:
    """The body of one forked building process (returns its exit status)."""
    _death_signal(signal.SIGTERM)
    if os.getppid() != host_pid:  # the host died between fork and prctl
        return 1
    if args.agent_log_dir:
        path = Path(args.agent_log_dir) / f"agent-{bid}.log"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)

    name = f"agent-{bid}"
    configure_logging(args.log_level, process_name=name)
    stop = StopFlag().install()
    watch_parent(stop, host_pid)
    stats_file = args.agent_stats_file.replace("{id}", bid) if args.agent_stats_file else None
    try:
        cfg = args.zenoh_config.replace("{id}", bid) if args.zenoh_config else None  # security: own role's file
        bus = open_bus(connect_endpoints(args), name, cfg)
    except GridError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    try:
        from agents.process import BuildingAgent

        agent = BuildingAgent(bus, scenario, bid, args.run_id, stats_file=stats_file)
        agent.attach()
        log.info("agent %s ready (scenario %s, run %s, host %d)", bid, scenario.name, args.run_id, host_pid)
        agent.run(stop)
        return 0
    except GridError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    finally:
        bus.close()


class AgentHost:
    """Forks and reaps the building processes of one host."""

    def __init__(self, args: argparse.Namespace, scenario: Any, ids: list[str]) -> None:
        self.args = args
        self.sc = scenario
        self.ids = ids
        self.pids: dict[str, int] = {}
        self.exit_codes: dict[str, int | None] = {}
        self.memory: dict[str, dict[str, float]] = {}
        self.t_forked_s: float | None = None
        self.t0 = time.monotonic()

    def fork_all(self) -> None:
        threads = threading.active_count()
        if threads != 1:  # a thread would not exist in the children: never fork with one running
            raise ConfigError("agent host threads", threads, "1 (no thread may run before the fork)")
        host_pid = os.getpid()
        # the collector writes into every tracked object's header: without this a child's
        # first collection copies most of the host's shared pages (copy-on-write)
        gc.collect()
        gc.freeze()
        for bid in self.ids:
            sys.stdout.flush()
            sys.stderr.flush()
            pid = os.fork()
            if pid == 0:  # the child: never returns into the host's code
                code = 1
                try:
                    code = _child(bid, self.args, self.sc, host_pid)
                except BaseException as exc:  # noqa: BLE001 - the child's last word, then out
                    print(f"agent-{bid}: error: {exc!r}", file=sys.stderr)
                finally:
                    sys.stdout.flush()
                    sys.stderr.flush()
                    os._exit(code)
            self.pids[bid] = pid
            self.exit_codes[bid] = None
        self.t_forked_s = time.monotonic() - self.t0
        log.info("forked %d building processes in %.2f s after start", len(self.pids), self.t_forked_s)
        self.write_stats()

    def alive(self) -> list[str]:
        return [b for b, c in self.exit_codes.items() if c is None]

    def reap(self) -> bool:
        """Collect ended children; True when one ended."""
        changed = False
        while True:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                return changed
            if pid == 0:
                return changed
            bid = next((b for b, p in self.pids.items() if p == pid), None)
            if bid is None:
                continue
            code = os.waitstatus_to_exitcode(status)
            self.exit_codes[bid] = code
            changed = True
            (log.info if code == 0 else log.warning)("building %s (pid %d) ended with status %d", bid, pid, code)

    def sample_memory(self) -> None:
        for bid in self.alive():
            mem = memory_mb(self.pids[bid])
            if mem is not None:
                old = self.memory.get(bid, {"rss_mb": 0.0, "pss_mb": 0.0})
                self.memory[bid] = {"rss_mb": max(old["rss_mb"], mem[0]), "pss_mb": max(old["pss_mb"], mem[1])}

    def terminate(self, grace_s: float = TERM_GRACE_S) -> None:
        for bid in self.alive():
            try:
                os.kill(self.pids[bid], signal.SIGCONT)
                os.kill(self.pids[bid], signal.SIGTERM)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace_s
        while self.alive() and time.monotonic() < deadline:
            self.reap()
            time.sleep(POLL_S)
        for bid in self.alive():
            log.warning("building %s (pid %d) did not end; killing it", bid, self.pids[bid])
            try:
                os.kill(self.pids[bid], signal.SIGKILL)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + 5.0
        while self.alive() and time.monotonic() < deadline:
            self.reap()
            time.sleep(POLL_S)

    def stats(self) -> dict[str, Any]:
        own = memory_mb(os.getpid())
        return dict(
            process="agent-host",
            pid=os.getpid(),
            run_id=self.args.run_id,
            buildings={
                b: dict(pid=self.pids[b], exit_code=self.exit_codes[b], **self.memory.get(b, {})) for b in self.pids
            },
            forked_after_s=None if self.t_forked_s is None else round(self.t_forked_s, 3),
            host_rss_mb=None if own is None else round(own[0], 1),
            host_pss_mb=None if own is None else round(own[1], 1),
        )

    def write_stats(self) -> None:
        write_stats(self.args.stats_file, self.stats())

    def run(self, stop: StopFlag) -> int:
        last_mem = 0.0
        while self.alive():
            if stop.is_set():
                log.info("stop requested: ending %d building processes", len(self.alive()))
                self.terminate()
                break
            if self.reap():
                self.write_stats()
            now = time.monotonic()
            if now - last_mem > 5.0:
                self.sample_memory()
                last_mem = now
            time.sleep(POLL_S)
        self.reap()
        self.write_stats()
        codes = [c for c in self.exit_codes.values()]
        return 0 if all(c == 0 for c in codes) else 1


def run_host(args: argparse.Namespace) -> int:
    """``python -m agents --ids ...``: validate, warm up, fork, reap."""
    one_blas_thread()  # before numpy is imported: no BLAS thread pool to fork
    from grid.protocol.scenario import load_scenario  # here, after the variables: it imports numpy

    name = args.name or f"agent-host-{os.getpid()}"
    configure_logging(args.log_level, process_name=name)
    try:
        scenario = load_scenario(args.scenario)
        ids = parse_ids(args.ids, scenario.building_ids)
    except GridError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    if args.agent_stats_file is None and args.stats_file:
        args.agent_stats_file = str(Path(args.stats_file).with_name("agent-{id}.json"))
    if args.agent_log_dir:
        Path(args.agent_log_dir).mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    _warm_up(scenario, ids)
    log.info("modules imported, one MPC solved and the demand profiles cached in %.2f s", time.monotonic() - t0)
    host = AgentHost(args, scenario, ids)
    try:
        host.fork_all()
    except GridError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    # only now: the host's own signal handling and parent watch (threads after the fork)
    stop = StopFlag().install()
    if args.parent_pid:
        watch_parent(stop, args.parent_pid)
    return host.run(stop)
