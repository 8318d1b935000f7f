"""``grid run``: every process of a run as its own OS process on loopback.

Order of start:

1. the scenario is loaded and validated — an invalid file stops here, before
   any process exists;
2. the router (``python -m grid.runtime.router``) on a free loopback port, ready
   when it reported the port it bound;
3. at once, without waiting for each other: the recorder
   (``python -m grid.record.recorder``), the live Rerun view
   (``python -m grid.viewer.live_view``, when that module exists), the aquifer,
   the coordinator and one ``python -m agents`` per building (or per agent host).
   The observers import while the others do; each declares its liveliness token
   once its subscriber is in place, and the coordinator is started with
   ``--wait-for`` the aquifer, the recorder and the live view, so its first clock
   (and so every message of the run) comes after both observers subscribed;
4. the launcher waits for the recorder's token (not seen within 30 s: the run
   stops) and the live view's (not seen: a warning), then lowers their priority
   (:data:`Launcher.NICE`).

``DIR/processes.json`` lists the pids as soon as all are started. Progress
is shown per period (from the coordinator's ``Decision`` messages, seen over
the launcher's own Zenoh session). The run ends when the coordinator has
published ``RunEnd`` and every process has exited; without a coordinator
the agents finish their periods locally. SIGINT / SIGTERM to the launcher end
every process in order (agents, coordinator, aquifer, then the recorder,
which finalizes ``traffic.mcap``, then the router); stragglers are killed.
SIGHUP (the terminal closed) is handled the same way, and a closed standard
output (``grid run | head``) does not stop the run: progress always goes to
``DIR/run.log`` and to stdout only while stdout is open.

``DIR`` is refused when it already holds a run (``summary.json``,
``processes.json`` or a ``traffic*.mcap``) or is locked by a live run
(``DIR/run.lock``: an exclusive ``flock`` held for the run's life, with the
launcher's pid in it). A ``--port`` that is taken is refused before any
process starts; without ``--port`` the router binds port 0 and reports the
port the operating system gave it (no race between choosing and binding).

Afterwards the launcher writes ``summary.json``, ``kpis.csv`` and the KPI
plot from the processes' statistics files (``DIR/proc/*.json``) and the MCAP
file read back. The summary's ``losses`` and ``exit_status`` say what the run
lost (see :data:`EXIT_STATUS`).
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import logging
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, ClassVar, TextIO

from grid.errors import ConfigError, GridError
from grid.launch import processes, supervision
from grid.launch.commands import ChildArgs, scenario_arg
from grid.launch.log_scan import scan_log
from grid.launch.losses import EXIT_STATUS
from grid.launch.ports import check_port
from grid.launch.processes import Child
from grid.launch.progress import ProgressLog, event_line, safe_print
from grid.launch.run_folder import claim_run_folder, new_run_id, release_run_folder
from grid.launch.summary import ProcessFacts, RunFacts, add_kpis, build_summary, security_section
from grid.launch.zenoh_setup import write_run_configs
from grid.protocol import messages as m
from grid.protocol.algorithms import ALGORITHM_NAMES
from grid.protocol.checks import MessageChecks
from grid.protocol.scenario import Scenario, load_scenario
from grid.record.mcap_reader import segment_path
from grid.runtime import security
from grid.runtime.bus import ZenohBus, open_bus
from grid.runtime.hosts import host_groups
from grid.runtime.mf6_locate import require_mf6
from grid.runtime.proc import read_stats
from grid.runtime.router import EXIT_PORT_TAKEN

# EXIT_STATUS and safe_print are used from here by grid.study and grid.cli
__all__ = ["EXIT_STATUS", "STOP_SIGNALS", "Launcher", "RunOptions", "run", "safe_print"]

log = logging.getLogger("grid.launch.launcher")

#: the signals that end a run cleanly (summary written)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@dataclass
class RunOptions:
    scenario: str = "default"
    out: Path | None = None
    viewer: bool = False
    run_id: str | None = None
    port: int | None = None
    log_level: str = "INFO"
    #: progress lines go here (None: silent)
    progress: TextIO | None = sys.stdout
    #: the live Rerun view: None = when grid.viewer.live_view exists, False = never
    live_view: bool | None = None
    #: coordination algorithm instead of the scenario's (e.g. "centralized", "accept")
    algorithm: str | None = None
    #: buildings per agent host instead of the scenario's ``buildings.per_host`` (1 = one process each)
    buildings_per_host: int | None = None


@dataclass
class Launcher:
    """The driver of one ``grid run``: starts the processes, moves what it observes into the pure
    decisions of :mod:`grid.launch.supervision`, and reads the run back (:mod:`grid.launch.summary`)."""

    opts: RunOptions
    scenario: Scenario = field(init=False)
    children: dict[str, Child] = field(default_factory=dict)

    #: the observers' priority once they are subscribed (:data:`grid.launch.processes.NICE`)
    NICE: ClassVar[dict[str, int]] = processes.NICE
    #: how long the launcher waits for an observer's token (the recorder's, the live view's) [s]
    OBSERVER_READY_S: ClassVar[float] = 30.0

    def __post_init__(self) -> None:
        # 1. validate before anything starts
        self.scenario = load_scenario(self.opts.scenario)
        if self.opts.algorithm is not None and self.opts.algorithm not in ALGORITHM_NAMES:
            raise ConfigError("algorithm", self.opts.algorithm, "one of " + ", ".join(ALGORITHM_NAMES))
        self.algorithm = self.opts.algorithm or self.scenario.coordination.algorithm
        if self.scenario.aquifer.backend == "mf6":
            require_mf6()  # ConfigError naming what is missing, before any process starts
        self.run_id = self.opts.run_id or new_run_id(self.scenario.name)
        self.out = Path(self.opts.out) if self.opts.out else Path("logs") / self.run_id
        #: 0 until the router reported the port it bound
        self.port = check_port(self.opts.port)
        self.security = self.scenario.security
        self.secure = bool(self.security.enabled)
        self.scheme = "tls" if self.secure and self.security.tls else "tcp"
        self.endpoint = f"{self.scheme}/127.0.0.1:{self.port}"
        #: role -> its Zenoh configuration file (security on)
        self.zenoh_configs: dict[str, Path] = {}
        if self.secure and self.security.certs_dir:  # checked before any process starts
            security.check_cert_folder(self.security.certs_dir, security.scenario_roles(self.scenario.building_ids))
        self.keys = m.Keys(self.run_id)
        self.checks = MessageChecks(self.scenario, self.run_id)
        self.stop_requested: int | None = None
        self.stop_wall_ns: int | None = None
        self._lock_fd: int | None = claim_run_folder(self.out)
        self.progress = ProgressLog(self.out / "run.log", self.opts.progress)
        self.rss = processes.RssSampler(lambda: [c.pid for c in self.children.values() if c.alive()])
        self.events: queue.Queue[tuple[str, bytes]] = queue.Queue()
        self.bus: ZenohBus | None = None
        #: liveliness tokens of the services (ates/<run>/<service>/alive) seen alive now
        self.live: set[str] = set()
        #: every restart of a service: which, why, when, how long until it was back
        self.restarts: list[dict[str, Any]] = []
        self._pending: dict[str, dict[str, Any]] = {}
        #: why the launcher ended the run itself (a service that cannot be kept running)
        self.fatal: str | None = None
        self.scen_arg = scenario_arg(self.opts.scenario)
        self.t0 = time.monotonic()

    # ------------------------------------------------------------------ the output folder
    def release_out(self) -> None:
        """Remove and unlock ``DIR/run.lock`` (the folder now holds a finished run)."""
        if self._lock_fd is None:
            return
        release_run_folder(self.out, self._lock_fd)
        self._lock_fd = None
        self.progress.close()

    def _progress(self, text: str) -> None:
        """One progress line: into ``DIR/run.log`` always, onto stdout while it is open."""
        self.progress.write(text)

    # ------------------------------------------------------------------ processes
    def _args(self) -> ChildArgs:
        """The command-line builder with the run's settings as they are now (the endpoint once the router bound)."""
        return ChildArgs(
            self.endpoint, self.run_id, self.out / "proc", os.getpid(), self.opts.log_level, self.zenoh_configs
        )

    def _spawn(self, name: str, module: str, args: list[str], kind: str) -> Child:
        ch = processes.spawn_child(name, module, args, kind, self.out / "proc")
        self.children[name] = ch
        return ch

    def _start_router(self, name: str = "router") -> Child:
        """The router on ``self.port`` (0: a port the OS picks), ready when it reported what it bound."""
        ready = self.out / "proc" / f"{name}.ready"
        with contextlib.suppress(OSError):
            ready.unlink()
        listen = f"{self.scheme}/127.0.0.1:{self.port}"
        ch = self._spawn(name, "grid.runtime.router", self._args().router(name, listen, ready), "router")
        deadline = time.monotonic() + 20.0
        while not ready.exists():
            rc = ch.returncode
            if rc is not None:
                if rc == EXIT_PORT_TAKEN:
                    raise ConfigError("--port", self.port, "a free port on 127.0.0.1 (it was taken meanwhile)")
                raise GridError(f"router ended with status {rc} (see {self.out / 'proc/router.log'})")
            if time.monotonic() > deadline:
                raise GridError(f"router not ready within 20 s (see {self.out / 'proc/router.log'})")
            time.sleep(0.05)
        info = json.loads(ready.read_text())
        self.endpoint = info["endpoints"][0]
        self.port = int(self.endpoint.rsplit(":", 1)[1])
        return ch

    def _open_bus(self) -> None:
        """The launcher's own session: decisions, notices and the run's end (progress), the services' tokens."""
        cfg = self.zenoh_configs.get("launcher")
        self.bus = open_bus([self.endpoint], "launcher", str(cfg) if cfg else None)
        self.bus.subscribe(self.keys.decision, lambda k, p: self.events.put(("decision", p)))
        self.bus.subscribe(self.keys.run_end, lambda k, p: self.events.put(("end", p)))
        self.bus.subscribe(self.keys.notice_all, lambda k, p: self.events.put(("notice", p)))
        live = self.live
        live_lock = threading.Lock()

        def on_live(key: str, alive: bool) -> None:
            with live_lock:
                (live.add if alive else live.discard)(key)

        self.bus.subscribe_liveliness(self.keys.services_alive, on_live)

    def _spawn_observers(self) -> bool:
        """The recorder and (when installed and wanted) the live view; True when the live view was started."""
        self._spawn(
            "recorder", "grid.record.recorder", self._args().recorder("recorder", self.out / "traffic.mcap"), "recorder"
        )
        want_view = self.opts.live_view if self.opts.live_view is not None else True
        view = want_view and importlib.util.find_spec("grid.viewer.live_view") is not None
        if view:
            args = [*self._args().common("live_view"), "--rrd", str(self.out / "recording.rrd")]
            if self.opts.viewer:
                args.append("--spawn")
            self._spawn("live_view", "grid.viewer.live_view", args, "view")
        elif self.opts.viewer:
            self._progress("note: grid.viewer.live_view is not installed; no live viewer")
        return view

    def _spawn_agents(self) -> list[tuple[Child, list[str]]]:
        """One agent process per building, or agent hosts of ``buildings_per_host`` (returned with their buildings)."""
        sc = self.scenario
        per_host = self.opts.buildings_per_host or sc.buildings.per_host
        hosts: list[tuple[Child, list[str]]] = []
        if per_host <= 1:
            for bid in sc.building_ids:
                self._spawn(f"agent-{bid}", "agents", self._args().agent(bid, self.scen_arg), "agent")
        else:  # agent hosts: one import, one forked process per building (agents/host.py)
            for h, group in enumerate(host_groups(sc.building_ids, per_host)):
                name = f"agent-host-{h:02d}"
                hosts.append(
                    (self._spawn(name, "agents", self._args().agent_host(name, group, self.scen_arg), "agent"), group)
                )
        return hosts

    def start(self) -> None:
        """Every process of the run, in the order of the module doc; returns once the observers are subscribed."""
        sc = self.scenario
        (self.out / "proc").mkdir(parents=True, exist_ok=True)
        (self.out / "scenario.json").write_text(json.dumps(sc.to_dict(), indent=1))
        self.zenoh_configs = write_run_configs(self.scenario, self.run_id, self.out)
        # 2. router
        self._start_router()
        self._open_bus()
        # 3. every other process at once: the observers (recorder, live view) import while the
        # aquifer, the coordinator and the agents do. The coordinator waits for the observers'
        # tokens (each declared once its subscriber is in place) before its first clock, so
        # nothing published is missed (published = recorded); the launcher waits for them below.
        view = self._spawn_observers()
        # 4. aquifer, coordinator, agents
        self._spawn_aquifer("aquifer")
        waits = ["aquifer", "recorder", *(["live_view"] if view else [])]
        self._spawn(
            "coordinator", "coordinator", self._args().coordinator(self.scen_arg, waits, self.algorithm), "coordinator"
        )
        hosts = self._spawn_agents()
        # 5. the observers ready (their tokens), then their lower priority
        self._wait_observer("recorder", required=True)
        if view:
            self._wait_observer("live_view", required=False)
        for ch in processes.adopt_hosted(hosts, self.out / "proc"):
            self.children[ch.name] = ch
        self._write_processes()
        self.rss.start()
        self._progress(
            f"run {self.run_id}: scenario {sc.name}, {len(sc.sites)} buildings, {sc.periods} periods -> {self.out}"
        )

    def _wait_observer(self, name: str, required: bool) -> None:
        """Until ``name``'s liveliness token is seen (its subscriber is in place), then lower its priority.

        The observers start at the normal priority: the coordinator's first clock waits
        for their tokens, so on a small machine busy with the agents' imports a niced
        observer would delay the run's start. Once subscribed they only follow the run
        and get :data:`NICE` (they must not delay the agents' solves inside a round).
        """
        ch = self.children[name]
        deadline = time.monotonic() + self.OBSERVER_READY_S
        while self.keys.service_alive(name) not in self.live:
            if time.monotonic() > deadline or not ch.alive():
                if required:
                    raise GridError(f"{name} not ready (see {self.out / 'proc' / (name + '.log')})")
                self._progress(
                    f"warning: the {name.replace('_', ' ')} is not ready; the coordinator waits for it up to "
                    f"coordination.startup_timeout_s = {self.scenario.coordination.startup_timeout_s:g} s"
                )
                return
            time.sleep(0.02)
        processes.renice(ch)

    def _write_processes(self) -> None:
        """``DIR/processes.json``: every process started so far (restarted services included)."""
        processes.write_processes_file(self.out, self.run_id, self.endpoint, self.children.values())

    # ------------------------------------------------------------------ monitoring
    def _on_signal(self, signum: int, frame: FrameType | None) -> None:  # noqa: ARG002
        if self.stop_requested is None:
            self.stop_requested = signum
            self.stop_wall_ns = time.time_ns()

    def _handle_events(self) -> None:
        """The progress lines of the messages the launcher's session received since the last call."""
        while True:
            try:
                kind, payload = self.events.get_nowait()
            except queue.Empty:
                return
            try:
                msg = m.decode(payload)
            except GridError:
                continue
            key = {"decision": self.keys.decision, "end": self.keys.run_end}.get(kind, self.keys.notice(msg.sender))
            if self.checks.reason(key, msg):  # a forged message is not progress
                continue
            line = event_line(kind, msg, self.scenario.periods, time.monotonic() - self.t0)
            if line is not None:
                self._progress(line)

    # ------------------------------------------------------------------ supervision
    def current(self, kind: str) -> Child | None:
        """The newest child of a kind (a restarted service replaces the one before)."""
        return processes.newest(self.children.values(), kind)

    def _note_restart(self, kind: str, dead: Child, new: Child, t_detected: float) -> dict[str, Any]:
        entry = supervision.restart_entry(
            kind,
            dead.name,
            new.name,
            dead.returncode,
            processes.periods_completed(self.children.values()),
            time.time_ns(),
            t_detected,
            time.monotonic(),
        )
        self.restarts.append(entry)
        self._pending[kind] = entry
        self._write_processes()
        self._progress(supervision.restart_line(entry))
        return entry

    def _restart_recorder(self, dead: Child, t_detected: float) -> None:
        n = len(processes.of_kind(self.children.values(), "recorder"))
        name = f"recorder.{n}"
        new = self._spawn(
            name, "grid.record.recorder", self._args().recorder(name, segment_path(self.out, n)), "recorder"
        )
        self._note_restart("recorder", dead, new, t_detected)["segment"] = segment_path(self.out, n).name

    def _spawn_aquifer(self, name: str) -> Child:
        """The aquifer, checkpointing into ``DIR/aquifer.ckpt`` (a restarted one resumes from it)."""
        return self._spawn(
            name, "aquifer", self._args().aquifer(name, self.scen_arg, self.out / "aquifer.ckpt"), "aquifer"
        )

    def _restart_aquifer(self, dead: Child, t_detected: float) -> None:
        again_s = supervision.aquifer_failed_again_after_s(self.restarts, t_detected)
        if again_s is not None:
            self.fatal = (
                f"aquifer failed again {again_s:.0f} s after its restart "
                f"(status {dead.returncode}, after period {processes.periods_completed(self.children.values())}); the run ends without physics"
            )
            self._progress(f"  launcher: {self.fatal}")
            return
        n = len(processes.of_kind(self.children.values(), "aquifer"))
        new = self._spawn_aquifer(f"aquifer.{n}")
        self._note_restart("aquifer", dead, new, t_detected)

    def _restart_router(self, dead: Child, t_detected: float) -> None:
        """The router again on the same endpoint; every client session reconnects to it by itself."""
        n = len(processes.of_kind(self.children.values(), "router"))
        try:
            new = self._start_router(f"router.{n}")
        except GridError as exc:
            self.fatal = f"router failed (status {dead.returncode}) and could not be restarted: {exc}"
            self._progress(f"  launcher: {self.fatal}")
            return
        entry = self._note_restart("router", dead, new, t_detected)
        entry["recovery_s"] = round(time.monotonic() - t_detected, 3)  # listening again
        self._pending.pop("router", None)

    def _supervise(self) -> None:
        """Restart a failed router, recorder or aquifer; note when a restarted service is back (its token)."""
        tokens = {kind: self.keys.service_alive(kind) for kind in self._pending}
        for kind in supervision.recovered(self._pending, self.live, tokens):
            entry = self._pending.pop(kind)
            entry["recovery_s"] = round(time.monotonic() - entry["t_monotonic"], 3)
            back = self.current(kind)
            if back is not None:
                processes.renice(back)  # a restarted recorder: the observers' priority once it is back
        if self.stop_requested is not None or not processes.run_going(self.children.values()):
            return
        restart = {"router": self._restart_router, "recorder": self._restart_recorder, "aquifer": self._restart_aquifer}
        for kind in supervision.SUPERVISED:
            ch = self.current(kind)
            now = time.monotonic()
            if ch is not None and supervision.restart_due(
                kind, ch.alive(), ch.returncode, self.restarts, now, self.fatal
            ):
                restart[kind](ch, now)

    def wait(self) -> None:
        """Until every process (but the router) has ended, or a stop signal came."""
        agents = [c for c in self.children.values() if c.kind == "agent"]
        coord = self.children["coordinator"]
        grace_s = self.scenario.coordination.applied_deadline_ms / 1000 + 10.0
        state = supervision.WatchState()
        while self.stop_requested is None and self.fatal is None:
            self._handle_events()
            self._supervise()
            aquifer = self.current("aquifer") or coord
            workers = [*agents, coord, aquifer]
            step = supervision.watch_step(
                state,
                time.monotonic(),
                workers_alive=any(c.alive() for c in workers),
                coord_alive=coord.alive(),
                coord_returncode=coord.returncode,
                agents_alive=any(a.alive() for a in agents),
                grace_s=grace_s,
            )
            state = step.state
            if step.end_hung:
                hung = [c for c in workers if c.alive()]
                log.warning("ending processes that did not stop after the run: %s", [c.name for c in hung])
                processes.terminate(hung)
            if step.done:
                break
            if step.end_aquifer:
                processes.terminate([aquifer])
            time.sleep(0.1)
        self._handle_events()

    def shutdown(self) -> None:
        """End every process in order (coordinator, agents, aquifer; the recorder last but one, the router last)."""
        # the coordinator first: it publishes RunEnd and leaves, so the agents ended after it
        # are not counted as lost
        for kind in ("coordinator", "agent", "aquifer"):
            processes.terminate(processes.of_kind(self.children.values(), kind))
        rec = self.current("recorder")
        if rec is not None and rec.alive():
            # the recorder ends by itself after RunEnd; give it its linger time, then ask
            processes.wait_or_terminate(rec, wait_s=3.0, timeout_s=15.0)
        view = processes.of_kind(self.children.values(), "view")
        if view:
            processes.wait_or_terminate(view[0], wait_s=5.0, timeout_s=10.0)
        if self.bus is not None:
            self.bus.close()
            self.bus = None
        processes.terminate(processes.of_kind(self.children.values(), "router"), timeout_s=5.0)
        self.rss.stop.set()

    # ------------------------------------------------------------------ results
    def facts(self) -> RunFacts:
        """What the launcher knows of the run by itself, for :func:`grid.launch.summary.build_summary`."""
        sec = self.security
        return RunFacts(
            run_id=self.run_id,
            scenario=self.scenario,
            algorithm=self.algorithm,
            endpoint=self.endpoint,
            security=security_section(
                self.secure, sec.tls, sec.auth, sec.access_control, self.out / "security" / "zenoh"
            ),
            processes=[ProcessFacts(c.name, c.kind, c.pid, c.returncode) for c in self.children.values()],
            chains=[[c.name for c in chain] for chain in processes.service_chains(self.children.values())],
            stop_signal=self.stop_requested,
            stop_wall_ns=self.stop_wall_ns,
            fatal=self.fatal,
            restarts=self.restarts,
            wall_s=time.monotonic() - self.t0,
            peak_rss_mb=self.rss.peak_mb,
        )

    def summary(self) -> dict[str, Any]:
        """The run's summary from the processes' statistics files and the recorded log."""
        stats = {n: read_stats(c.stats_path) or {} for n, c in self.children.items() if c.stats_path}
        return build_summary(self.facts(), stats, scan_log(self.out, self.keys.aquifer_state))

    def finish(self) -> dict[str, Any]:
        """``summary.json`` (with the KPIs, and ``kpis.csv`` and the plot beside it); returns the summary."""
        summ = self.summary()
        add_kpis(summ, self.out, self.scenario, self.run_id)
        (self.out / "summary.json").write_text(json.dumps(summ, indent=1, default=str))
        return summ


def run(opts: RunOptions, on_started: Callable[[Launcher], None] | None = None) -> dict[str, Any]:
    """Launch, wait, shut down, summarize. Raises ConfigError before any process starts."""
    la = Launcher(opts)
    old = {s: signal.signal(s, la._on_signal) for s in STOP_SIGNALS}
    try:
        try:
            la.start()
            if on_started:
                on_started(la)
            la.wait()
        finally:
            la.shutdown()
        if la.stop_requested is not None:
            la._progress(f"interrupted (signal {la.stop_requested}); every process ended")
        summ = la.finish()
    finally:
        la.release_out()
        for s, h in old.items():
            signal.signal(s, h)
    return summ
