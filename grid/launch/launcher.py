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
import fcntl
import importlib.util
import json
import logging
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import psutil

from grid.errors import ConfigError, GridError
from grid.protocol import messages as m
from grid.protocol.algorithms import ALGORITHM_NAMES
from grid.protocol.checks import MessageChecks
from grid.protocol.scenario import Scenario, load_scenario
from grid.record.kpis import city_figures, forecast_figures, read_trace, rules_figures, well_volume_figures, write_kpis
from grid.record.mcap_reader import read_run, segment_path
from grid.runtime import security
from grid.runtime.bus import ZenohBus, open_bus
from grid.runtime.hosts import HostedProcess, host_groups, wait_host_pids
from grid.runtime.mf6_locate import require_mf6
from grid.runtime.proc import read_stats
from grid.runtime.router import EXIT_PORT_TAKEN

log = logging.getLogger("grid.launch.launcher")
#: how long the launcher waits for a process it killed (SIGKILL) before it goes on [s]
KILL_WAIT_S = 60.0


#: exit status of ``grid run`` per kind of loss (docs/runtime.md); after a signal N it is 128 + N.
#: When several kinds happened, the first in this order wins (all are listed in ``losses``).
EXIT_STATUS = {
    "complete": 0,
    "ended_early": 1,
    "invalid_input": 2,
    "periods_without_physics": 3,
    "messages_lost": 4,
    "periods_uncoordinated": 5,
    "messages_unaccounted": 6,
}
LOSS_ORDER = (
    "ended_early",
    "periods_without_physics",
    "messages_lost",
    "messages_unaccounted",
    "periods_uncoordinated",
)

#: the signals that end a run cleanly (summary written)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

#: files that mean "this folder already holds a run"
RUN_MARKERS = ("summary.json", "processes.json", "traffic.mcap")


def port_taken(port: int, host: str = "127.0.0.1") -> bool:
    """Is ``host:port`` already bound by someone (a listener or any other socket)?"""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return True
    return False


def safe_print(text: str, stream: TextIO | None = None) -> bool:
    """Print one line; on a closed pipe, point the stream's descriptor at /dev/null and return False.

    A reader that went away (``grid run | head -3``) must not end the run, nor
    make the interpreter's final flush fail.
    """
    stream = sys.stdout if stream is None else stream
    try:
        print(text, file=stream, flush=True)
        return True
    except (BrokenPipeError, ValueError, OSError):
        with contextlib.suppress(OSError, ValueError, AttributeError):
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, stream.fileno())
            os.close(null)
        return False


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def wait_port(host: str, port: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


def new_run_id(scenario_name: str) -> str:
    safe = "".join(c if c.isalnum() or c in "_.-" else "_" for c in scenario_name)[:24] or "run"
    return f"{safe}-{time.strftime('%Y%m%d-%H%M%S')}-{os.urandom(2).hex()}"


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
class Child:
    name: str
    argv: list[str]
    popen: subprocess.Popen | None = None
    log_path: Path | None = None
    stats_path: Path | None = None
    kind: str = ""

    @property
    def pid(self) -> int:
        return self.popen.pid if self.popen else -1

    def alive(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    @property
    def returncode(self) -> int | None:
        return None if self.popen is None else self.popen.poll()


@dataclass
class Launcher:
    opts: RunOptions
    scenario: Scenario = field(init=False)
    children: dict[str, Child] = field(default_factory=dict)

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
        if self.opts.port is not None:
            if not 0 < int(self.opts.port) < 65536:
                raise ConfigError("--port", self.opts.port, "a TCP port in [1, 65535]")
            if port_taken(int(self.opts.port)):
                raise ConfigError("--port", self.opts.port, "a free port on 127.0.0.1 (this one is taken)")
        #: 0 until the router reported the port it bound
        self.port = int(self.opts.port or 0)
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
        self._lock_fd: int | None = None
        self._claim_out()
        self._run_log: TextIO | None = None
        self.peak_rss_mb = 0.0
        self._rss_stop = threading.Event()
        self.events: queue.Queue = queue.Queue()
        self.bus: ZenohBus | None = None
        #: liveliness tokens of the services (ates/<run>/<service>/alive) seen alive now
        self.live: set[str] = set()
        #: every restart of a service: which, why, when, how long until it was back
        self.restarts: list[dict[str, Any]] = []
        self._pending: dict[str, dict[str, Any]] = {}
        #: why the launcher ended the run itself (a service that cannot be kept running)
        self.fatal: str | None = None
        self.t0 = time.monotonic()

    # ------------------------------------------------------------------ the output folder
    def _claim_out(self) -> None:
        """Lock ``DIR/run.lock`` (flock, pid inside); refuse a folder in use or holding a run."""
        out = self.out
        if out.exists() and not out.is_dir():
            raise ConfigError("--out", str(out), "a folder (this is a file)")
        out.mkdir(parents=True, exist_ok=True)
        lock = out / "run.lock"
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise ConfigError(
                "--out", str(out), f"a folder no live run uses (run.lock is held by the run of pid {holder})"
            ) from None
        held = [n for n in RUN_MARKERS if (out / n).exists()] + sorted(p.name for p in out.glob("traffic.*.mcap"))
        if held:
            os.close(fd)
            raise ConfigError("--out", str(out), f"a new or empty folder (it holds a run: {', '.join(held)})")
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._lock_fd = fd

    def release_out(self) -> None:
        """Remove and unlock ``DIR/run.lock`` (the folder now holds a finished run)."""
        if self._lock_fd is None:
            return
        with contextlib.suppress(OSError):
            (self.out / "run.lock").unlink()
        os.close(self._lock_fd)
        self._lock_fd = None
        if self._run_log is not None:
            self._run_log.close()
            self._run_log = None

    # ------------------------------------------------------------------ processes
    def _progress(self, text: str) -> None:
        """One progress line: into ``DIR/run.log`` always, onto stdout while it is open."""
        if self._run_log is None:
            with contextlib.suppress(OSError):
                self._run_log = open(self.out / "run.log", "a", encoding="utf-8")
        if self._run_log is not None:
            with contextlib.suppress(OSError):
                self._run_log.write(text + "\n")
                self._run_log.flush()
        if self.opts.progress is not None and not safe_print(text, self.opts.progress):
            log.info("standard output closed; progress goes on in %s", self.out / "run.log")
            self.opts.progress = None

    def _common(self, name: str) -> list[str]:
        stats = self.out / "proc" / f"{name}.json"
        return [
            "--connect",
            self.endpoint,
            "--run-id",
            self.run_id,
            "--stats-file",
            str(stats),
            "--parent-pid",
            str(os.getpid()),
            "--log-level",
            self.opts.log_level,
            *self._zenoh_arg(name),
        ]

    def _zenoh_arg(self, name: str) -> list[str]:
        """``--zenoh-config FILE`` of the process's role (an agent's role is its building id; a
        restarted service, ``recorder.1`` or ``aquifer.2``, keeps its service's role)."""
        role = name.removeprefix("agent-").split(".", 1)[0]
        return ["--zenoh-config", str(self.zenoh_configs[role])] if role in self.zenoh_configs else []

    def _setup_security(self) -> None:
        """Certificates (fresh in ``DIR/security`` unless ``security.certs_dir``) and the Zenoh configurations."""
        if not self.secure:
            return
        sec = self.security
        roles = security.scenario_roles(self.scenario.building_ids)
        folder = self.out / "security"
        if sec.certs_dir:
            certs = security.check_cert_folder(sec.certs_dir, roles)
        else:  # a throw-away CA for this run: its private key is never written
            certs = security.make_certs(folder, roles, keep_ca_key=False)
        self.zenoh_configs = security.write_configs(
            certs,
            self.run_id,
            folder / "zenoh",
            tls=sec.tls,
            auth=sec.auth,
            access_control=sec.access_control,
            per_building_keys=sec.per_building_keys,
        )

    #: processes that only observe the run get a lower CPU priority once they are
    #: subscribed (their token seen), so that on a small machine they do not delay the
    #: agents' solves inside a round
    NICE = {"recorder": 10, "view": 10}

    def _spawn(self, name: str, module: str, args: list[str], kind: str) -> Child:
        log_path = self.out / "proc" / f"{name}.log"
        argv = [sys.executable, "-m", module, *args]
        ch = Child(name, argv, log_path=log_path, stats_path=self.out / "proc" / f"{name}.json", kind=kind)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        # one BLAS / OpenMP thread per process: the run's parallelism is its processes,
        # and a thread pool in each of a dozen processes only oversubscribes the cores
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env.setdefault(var, "1")
        fh = open(log_path, "ab")
        try:
            ch.popen = subprocess.Popen(
                argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env, start_new_session=True
            )
        finally:
            fh.close()
        self.children[name] = ch
        log.debug("started %s (pid %d): %s", name, ch.pid, " ".join(argv))
        return ch

    def _start_router(self, name: str = "router") -> Child:
        """The router on ``self.port`` (0: a port the OS picks), ready when it reported what it bound."""
        ready = self.out / "proc" / f"{name}.ready"
        with contextlib.suppress(OSError):
            ready.unlink()
        ch = self._spawn(
            name,
            "grid.runtime.router",
            [
                "--listen",
                f"{self.scheme}/127.0.0.1:{self.port}",
                "--ready-file",
                str(ready),
                "--parent-pid",
                str(os.getpid()),
                "--log-level",
                self.opts.log_level,
                *self._zenoh_arg("router"),
            ],
            "router",
        )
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

    def start(self) -> None:
        sc = self.scenario
        (self.out / "proc").mkdir(parents=True, exist_ok=True)
        scen_arg = self.opts.scenario
        if scen_arg.endswith(".toml") or "/" in scen_arg:
            scen_arg = str(Path(scen_arg).resolve())
        (self.out / "scenario.json").write_text(json.dumps(sc.to_dict(), indent=1))
        self._setup_security()
        # 2. router
        self._start_router()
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
        # 3. every other process at once: the observers (recorder, live view) import while the
        # aquifer, the coordinator and the agents do. The coordinator waits for the observers'
        # tokens (each declared once its subscriber is in place) before its first clock, so
        # nothing published is missed (published = recorded); the launcher waits for them below.
        self._spawn(
            "recorder",
            "grid.record.recorder",
            [*self._common("recorder"), "--out", str(self.out / "traffic.mcap")],
            "recorder",
        )
        want_view = self.opts.live_view if self.opts.live_view is not None else True
        view = want_view and importlib.util.find_spec("grid.viewer.live_view") is not None
        if view:
            args = [*self._common("live_view"), "--rrd", str(self.out / "recording.rrd")]
            if self.opts.viewer:
                args.append("--spawn")
            self._spawn("live_view", "grid.viewer.live_view", args, "view")
        elif self.opts.viewer:
            self._progress("note: grid.viewer.live_view is not installed; no live viewer")
        # 4. aquifer, coordinator, agents
        self.scen_arg = scen_arg
        self._spawn_aquifer("aquifer")
        waits = ["aquifer", "recorder", *(["live_view"] if view else [])]
        self._spawn(
            "coordinator",
            "coordinator",
            [
                *self._common("coordinator"),
                "--scenario",
                scen_arg,
                *[a for w in waits for a in ("--wait-for", w)],
                "--algorithm",
                self.algorithm,
            ],
            "coordinator",
        )
        per_host = self.opts.buildings_per_host or sc.buildings.per_host
        hosts: list[tuple[Child, list[str]]] = []
        if per_host <= 1:
            for bid in sc.building_ids:
                self._spawn(
                    f"agent-{bid}",
                    "agents",
                    [*self._common(f"agent-{bid}"), "--id", bid, "--scenario", scen_arg],
                    "agent",
                )
        else:  # agent hosts: one import, one forked process per building (agents/host.py)
            proc_dir = self.out / "proc"
            for h, group in enumerate(host_groups(sc.building_ids, per_host)):
                name = f"agent-host-{h:02d}"
                args = [*self._common(name), "--ids", ",".join(group), "--name", name, "--scenario", scen_arg]
                args += ["--agent-stats-file", str(proc_dir / "agent-{id}.json"), "--agent-log-dir", str(proc_dir)]
                if group[0] in self.zenoh_configs:  # security: each building its own role's configuration
                    args += ["--zenoh-config", str(self.zenoh_configs[group[0]].parent / "{id}.json5")]
                hosts.append((self._spawn(name, "agents", args, "agent"), group))
        # 5. the observers ready (their tokens), then their lower priority
        self._wait_observer("recorder", required=True)
        if view:
            self._wait_observer("live_view", required=False)
        if hosts:
            self._adopt_hosted(hosts)
        self._write_processes()
        threading.Thread(target=self._sample_rss, name="rss", daemon=True).start()
        self._progress(
            f"run {self.run_id}: scenario {sc.name}, {len(sc.sites)} buildings, {sc.periods} periods -> {self.out}"
        )

    #: how long the launcher waits for an observer's token (the recorder's, the live view's) [s]
    OBSERVER_READY_S = 30.0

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
        self._renice(ch)

    def _renice(self, ch: Child) -> None:
        if ch.kind in self.NICE:
            try:
                os.setpriority(os.PRIO_PROCESS, ch.pid, self.NICE[ch.kind])
            except OSError:
                pass

    def _adopt_hosted(self, hosts: list[tuple[Child, list[str]]]) -> None:
        """Each building of each host as a child of its own (pid from the host's statistics)."""
        proc_dir = self.out / "proc"
        for host, group in hosts:
            assert host.popen is not None and host.stats_path is not None
            pids = wait_host_pids(host.stats_path, group, host.popen, timeout_s=120.0)
            if pids is None:
                raise GridError(f"{host.name} did not start its buildings (see {host.log_path})")
            for bid, pid in pids.items():
                self.children[f"agent-{bid}"] = Child(
                    f"agent-{bid}",
                    host.argv,
                    popen=HostedProcess(pid, bid, host.popen, host.stats_path),  # type: ignore[arg-type]
                    log_path=proc_dir / f"agent-{bid}.log",
                    stats_path=proc_dir / f"agent-{bid}.json",
                    kind="hosted",
                )

    def _write_processes(self) -> None:
        """``DIR/processes.json``: every process started so far (restarted services included)."""
        info = {
            "run_id": self.run_id,
            "endpoint": self.endpoint,
            "launcher": os.getpid(),
            "processes": {n: c.pid for n, c in self.children.items()},
        }
        tmp = self.out / "processes.json.tmp"
        tmp.write_text(json.dumps(info, indent=1))
        os.replace(tmp, self.out / "processes.json")

    def _sample_rss(self) -> None:
        procs: dict[int, Any] = {}
        while not self._rss_stop.wait(0.25):
            total = 0
            pids = [os.getpid()] + [c.pid for c in self.children.values() if c.alive()]
            for pid in pids:
                try:
                    p = procs.get(pid) or procs.setdefault(pid, psutil.Process(pid))
                    total += p.memory_info().rss
                except (psutil.NoSuchProcess, psutil.AccessDenied):
                    procs.pop(pid, None)
            self.peak_rss_mb = max(self.peak_rss_mb, total / 2**20)

    # ------------------------------------------------------------------ monitoring
    def _on_signal(self, signum, frame) -> None:  # noqa: ARG002
        if self.stop_requested is None:
            self.stop_requested = signum
            self.stop_wall_ns = time.time_ns()

    def _handle_events(self) -> None:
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
            if kind == "decision" and isinstance(msg, m.Decision):
                extra = ""
                if msg.missing_agents:
                    extra += f"  missing {','.join(msg.missing_agents)}"
                self._progress(
                    f"period {msg.period + 1:>4}/{self.scenario.periods}  agents {len(msg.accepted_u_m3_per_h):>3}"
                    f"  rounds {msg.rounds_used}  t {time.monotonic() - self.t0:7.1f} s{extra}"
                )
            elif kind == "notice" and isinstance(msg, m.Notice) and msg.level in ("warning", "error"):
                self._progress(f"  {msg.sender}: {msg.text}")
            elif kind == "end" and isinstance(msg, m.RunEnd):
                self._progress(f"run end: {msg.periods_completed} periods ({msg.reason})")

    # ------------------------------------------------------------------ supervision
    #: a service that fails this many times within RESTART_WINDOW_S is not restarted again
    MAX_RESTARTS = 5
    RESTART_WINDOW_S = 30.0

    def _chains(self) -> list[list[Child]]:
        """The run's services, each as its incarnations in start order: a restarted service's
        (router, recorder, aquifer) are one chain; every other process is one of its own."""
        chains: dict[str, list[Child]] = {}
        for c in self.children.values():
            chains.setdefault(c.kind if c.kind in ("router", "recorder", "aquifer") else c.name, []).append(c)
        return list(chains.values())

    def current(self, kind: str) -> Child | None:
        """The newest child of a kind (a restarted service replaces the one before)."""
        found = [c for c in self.children.values() if c.kind == kind]
        return found[-1] if found else None

    def _run_going(self) -> bool:
        coord = self.current("coordinator")
        return (coord is not None and coord.alive()) or any(
            c.alive() for c in self.children.values() if c.kind == "agent"
        )

    def _coord_period(self) -> int:
        coord = self.current("coordinator")
        st = read_stats(coord.stats_path) if coord is not None and coord.stats_path else None
        return int((st or {}).get("periods_completed", 0))

    def _may_restart(self, kind: str) -> bool:
        now = time.monotonic()
        recent = [r for r in self.restarts if r["service"] == kind and now - r["t_monotonic"] < self.RESTART_WINDOW_S]
        return len(recent) < self.MAX_RESTARTS

    def _note_restart(self, kind: str, dead: Child, new: Child, t_detected: float) -> dict[str, Any]:
        entry = {
            "service": kind,
            "process": new.name,
            "replaces": dead.name,
            "exit_status": dead.returncode,
            "after_period": self._coord_period(),
            "wall_time_ns": time.time_ns(),
            "t_monotonic": t_detected,
            "spawned_after_s": round(time.monotonic() - t_detected, 3),
            "recovery_s": None,
        }
        self.restarts.append(entry)
        self._pending[kind] = entry
        self._write_processes()
        self._progress(
            f"  launcher: {kind} {dead.name} ended (status {dead.returncode}) after period {entry['after_period']}; "
            f"restarted as {new.name}"
        )
        return entry

    def _restart_recorder(self, dead: Child, t_detected: float) -> None:
        n = sum(1 for c in self.children.values() if c.kind == "recorder")
        name = f"recorder.{n}"
        new = self._spawn(
            name, "grid.record.recorder", [*self._common(name), "--out", str(segment_path(self.out, n))], "recorder"
        )
        self._note_restart("recorder", dead, new, t_detected)["segment"] = segment_path(self.out, n).name

    #: a second aquifer failure within this time ends the run [s]
    AQUIFER_FAIL_WINDOW_S = 60.0

    def _spawn_aquifer(self, name: str) -> Child:
        """The aquifer, checkpointing into ``DIR/aquifer.ckpt`` (a restarted one resumes from it)."""
        args = [*self._common(name), "--scenario", self.scen_arg, "--checkpoint", str(self.out / "aquifer.ckpt")]
        return self._spawn(name, "aquifer", args, "aquifer")

    def _restart_aquifer(self, dead: Child, t_detected: float) -> None:
        earlier = [r for r in self.restarts if r["service"] == "aquifer"]
        if earlier and t_detected - earlier[-1]["t_monotonic"] < self.AQUIFER_FAIL_WINDOW_S:
            self.fatal = (
                f"aquifer failed again {t_detected - earlier[-1]['t_monotonic']:.0f} s after its restart "
                f"(status {dead.returncode}, after period {self._coord_period()}); the run ends without physics"
            )
            self._progress(f"  launcher: {self.fatal}")
            return
        n = sum(1 for c in self.children.values() if c.kind == "aquifer")
        new = self._spawn_aquifer(f"aquifer.{n}")
        self._note_restart("aquifer", dead, new, t_detected)

    def _restart_router(self, dead: Child, t_detected: float) -> None:
        """The router again on the same endpoint; every client session reconnects to it by itself."""
        n = sum(1 for c in self.children.values() if c.kind == "router")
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
        for kind, entry in list(self._pending.items()):
            if self.keys.service_alive(kind) in self.live:
                entry["recovery_s"] = round(time.monotonic() - entry["t_monotonic"], 3)
                del self._pending[kind]
                back = self.current(kind)
                if back is not None:
                    self._renice(back)  # a restarted recorder: the observers' priority once it is back
        if self.stop_requested is not None or not self._run_going():
            return
        router = self.current("router")
        if router is not None and not router.alive() and self._may_restart("router"):
            self._restart_router(router, time.monotonic())
        rec = self.current("recorder")
        if rec is not None and not rec.alive() and rec.returncode != 0 and self._may_restart("recorder"):
            self._restart_recorder(rec, time.monotonic())
        aq = self.current("aquifer")
        if aq is not None and not aq.alive() and aq.returncode != 0 and self.fatal is None:
            self._restart_aquifer(aq, time.monotonic())

    def wait(self) -> None:
        """Until every process (but the router) has ended, or a stop signal came."""
        agents = [c for c in self.children.values() if c.kind == "agent"]
        coord = self.children["coordinator"]
        t_agents_done = None
        t_coord_done = None
        grace_s = self.scenario.coordination.applied_deadline_ms / 1000 + 10.0
        while self.stop_requested is None and self.fatal is None:
            self._handle_events()
            self._supervise()
            aquifer = self.current("aquifer") or coord
            workers = [*agents, coord, aquifer]
            if not any(c.alive() for c in workers):
                break
            if not coord.alive() and coord.returncode == 0:
                # the run is over: agents and aquifer end by themselves at RunEnd; a hung
                # (e.g. stopped) process is ended after a grace period
                t_coord_done = t_coord_done or time.monotonic()
                if time.monotonic() - t_coord_done > grace_s:
                    hung = [c for c in workers if c.alive()]
                    log.warning("ending processes that did not stop after the run: %s", [c.name for c in hung])
                    self._terminate(hung)
                    break
            if not any(a.alive() for a in agents) and not coord.alive():
                # everything that drives the aquifer is gone: give it a moment to finish its last step
                t_agents_done = t_agents_done or time.monotonic()
                if time.monotonic() - t_agents_done > self.scenario.coordination.applied_deadline_ms / 1000 + 10:
                    self._terminate([aquifer])
            time.sleep(0.1)
        self._handle_events()

    def _terminate(self, children: list[Child], timeout_s: float = 10.0) -> None:
        for c in children:
            if c.popen is not None and c.alive():
                try:
                    os.kill(c.pid, signal.SIGCONT)  # a stopped process cannot handle SIGTERM
                    c.popen.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout_s
        for c in children:
            if c.popen is None:
                continue
            try:
                c.popen.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s (pid %d) did not end; killing it", c.name, c.pid)
                c.popen.kill()
                try:
                    # a killed process with a large address space can take its time to go on a
                    # loaded machine (seen: an agent host of 50 buildings at load 180)
                    c.popen.wait(timeout=KILL_WAIT_S)
                except subprocess.TimeoutExpired:
                    log.error("%s (pid %d) still there %.0f s after SIGKILL; going on", c.name, c.pid, KILL_WAIT_S)

    def shutdown(self) -> None:
        """End every process in order (coordinator, agents, aquifer; the recorder last but one, the router last)."""
        # the coordinator first: it publishes RunEnd and leaves, so the agents ended after it
        # are not counted as lost
        order = ["coordinator", "agent", "aquifer"]
        for kind in order:
            self._terminate([c for c in self.children.values() if c.kind == kind])
        rec = self.current("recorder")
        if rec is not None and rec.popen is not None and rec.alive():
            # the recorder ends by itself after RunEnd; give it its linger time, then ask
            try:
                rec.popen.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                self._terminate([rec], timeout_s=15.0)
        view = [c for c in self.children.values() if c.kind == "view"]
        if view and view[0].popen is not None:
            try:
                view[0].popen.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._terminate(view, timeout_s=10.0)
        if self.bus is not None:
            self.bus.close()
            self.bus = None
        self._terminate([c for c in self.children.values() if c.kind == "router"], timeout_s=5.0)
        self._rss_stop.set()

    # ------------------------------------------------------------------ results
    def _scan_log(self) -> dict[str, Any]:
        """One pass over every segment: messages per key, the periods the aquifer stepped, the
        periods each agent applied (and which of them locally)."""
        recorded: dict[str, int] = {}
        stepped: set[int] = set()
        applied: dict[str, dict[int, bool]] = {}
        state_key, applied_suffix = self.keys.aquifer_state, "/applied"
        try:
            for raw in read_run(self.out):
                recorded[raw.topic] = recorded.get(raw.topic, 0) + 1
                if raw.topic == state_key or raw.topic.endswith(applied_suffix):
                    try:
                        d = json.loads(raw.data)
                        if raw.topic == state_key:
                            stepped.add(int(d["period"]))
                        else:
                            applied.setdefault(str(d["agent_id"]), {})[int(d["period"])] = bool(d.get("local_only"))
                    except (ValueError, KeyError, TypeError):
                        continue
        except GridError as exc:
            log.error("cannot read the run's log in %s: %s", self.out, exc)
        return dict(recorded=recorded, stepped=stepped, applied=applied)

    def losses(
        self,
        coord: dict[str, Any],
        scan: dict[str, Any],
        published: dict[str, int],
        lost: list[dict[str, Any]],
    ) -> dict[str, Any]:
        """What the run lost, by kind (the keys of :data:`EXIT_STATUS`), each with where and when."""
        total = self.scenario.periods
        done = int(coord.get("periods_completed", 0))
        recorded = scan["recorded"]
        out: dict[str, Any] = {}
        if done < total:
            out["ended_early"] = {"periods_completed": done, "periods": total}
        # physics: every period that was run (coordinated, or applied by an agent) must have an aquifer state
        applied_periods = {k for per in scan["applied"].values() for k in per}
        ran = max(done, max(applied_periods, default=-1) + 1)
        aq_ok = {int(r["period"]) for r in coord.get("periods", []) if r.get("aquifer_state")}
        no_physics = sorted(k for k in range(ran) if k not in scan["stepped"] and k not in aq_ok)
        if no_physics:
            out["periods_without_physics"] = {"count": len(no_physics), "periods": no_physics}
        lost_keys = {k: published[k] - recorded.get(k, 0) for k in published if published[k] > recorded.get(k, 0)}
        if lost_keys:
            out["messages_lost"] = {
                "count": sum(lost_keys.values()),
                "by_key": lost_keys,
                "published_recorded": {k: [published[k], recorded.get(k, 0)] for k in lost_keys},
            }
        # more recorded than published: a message nobody of the run says it sent (a forgery that got
        # through, or a restarted service whose counts did not carry on)
        extra = {k: n - published.get(k, 0) for k, n in recorded.items() if n > published.get(k, 0)}
        if extra:
            out["messages_unaccounted"] = {
                "count": sum(extra.values()),
                "by_key": extra,
                "published_recorded": {k: [published.get(k, 0), recorded[k]] for k in extra},
            }
        # coordination: an agent of the scenario that was missing (substituted), lost, or applied locally
        unco: dict[str, set[int]] = {}
        for r in coord.get("periods", []):
            if int(r["period"]) >= done:  # a period cut short by the end: counted in ended_early
                continue
            for a in set(r.get("missing", [])) | set(r.get("lost", [])):
                unco.setdefault(a, set()).add(int(r["period"]))
        for x in lost:
            unco.setdefault(str(x["agent"]), set()).add(int(x["period"]))
        for a, per in scan["applied"].items():
            for k, local in per.items():
                if local:
                    unco.setdefault(a, set()).add(k)
        if unco:
            out["periods_uncoordinated"] = {
                "count": sum(len(v) for v in unco.values()),
                "by_agent": {a: sorted(v) for a, v in sorted(unco.items())},
            }
        return out

    def exit_status(self, losses: dict[str, Any]) -> int:
        """128 + N after signal N; else the status of the first kind of loss in :data:`LOSS_ORDER`; else 0."""
        if self.stop_requested is not None:
            return 128 + int(self.stop_requested)
        for kind in LOSS_ORDER:
            if kind in losses:
                return EXIT_STATUS[kind]
        return 0

    def summary(self) -> dict[str, Any]:
        stats = {n: read_stats(c.stats_path) or {} for n, c in self.children.items() if c.stats_path}
        published = published_counts([[stats.get(c.name, {}) for c in chain] for chain in self._chains()])
        scan = self._scan_log()
        recorded = scan["recorded"]
        coord = stats.get("coordinator", {})
        rec = _merge_counts([stats.get(n, {}) for n, c in self.children.items() if c.kind == "recorder"])
        dropped_by_process = {n: sum((st.get("dropped_invalid") or {}).values()) for n, st in stats.items()}
        lost = list(coord.get("lost_agents", []))
        if self.stop_wall_ns is not None:  # agents ended by the stop are not lost
            lost = [x for x in lost if int(x.get("wall_time_ns", 0)) < self.stop_wall_ns]
        local = {n: st.get("local_reason", "") for n, st in stats.items() if st.get("local_mode")}
        coord_rc = self.children["coordinator"].returncode
        all_keys = sorted(set(published) | set(recorded))
        mismatch = {
            k: [published.get(k, 0), recorded.get(k, 0)] for k in all_keys if published.get(k, 0) != recorded.get(k, 0)
        }
        losses = self.losses(coord, scan, published, lost)
        aq = self.current("aquifer")
        aq_name = aq.name if aq is not None else "aquifer"
        end_reason = coord.get("end_reason") or ""
        if self.fatal is not None:
            end_reason = self.fatal
        elif self.stop_requested is not None and end_reason in ("", "stopped"):
            end_reason = f"interrupted by {signal.Signals(self.stop_requested).name}"
        elif not end_reason:
            end_reason = (
                f"coordinator lost (exit status {coord_rc}) after period {int(coord.get('periods_completed', 0))}"
                if coord_rc not in (0, None)
                else "coordinator ended without a reason"
            )
        periods = coord.get("periods", [])
        overhead = [
            r["overhead_ms"] for p in periods for r in p.get("round_figures", []) if r.get("overhead_ms") is not None
        ]
        return {
            "run_id": self.run_id,
            "scenario": {
                "name": self.scenario.name,
                "source": self.scenario.source,
                "sha256": self.scenario.sha256,
                "buildings": len(self.scenario.sites),
                "periods": self.scenario.periods,
            },
            "algorithm": self.algorithm,
            "periods_completed": int(coord.get("periods_completed", 0)),
            "end_reason": end_reason,
            "interrupted": self.stop_requested is not None,
            "signal": signal.Signals(self.stop_requested).name if self.stop_requested is not None else None,
            "exit_status": self.exit_status(losses),
            "losses": losses,
            "endpoint": self.endpoint,
            "security": (
                {
                    "enabled": True,
                    "tls": self.security.tls,
                    "auth": self.security.auth,
                    "access_control": self.security.access_control,
                    "configs": str(self.out / "security" / "zenoh"),
                }
                if self.secure
                else {"enabled": False}
            ),
            "processes": {n: c.pid for n, c in self.children.items()},
            "exit_codes": {n: c.returncode for n, c in self.children.items()},
            "published": published,
            "recorded": recorded,
            "published_equals_recorded": not mismatch,
            "count_mismatch": mismatch,
            "dropped_invalid": int(sum((rec.get("dropped_invalid") or {}).values())),
            "dropped_invalid_by_key": rec.get("dropped_invalid", {}),
            "dropped_invalid_by_process": dropped_by_process,
            "dropped_oversize": rec.get("dropped_oversize", {}),
            "dropped_by_reason": {n: st["dropped_by_reason"] for n, st in stats.items() if st.get("dropped_by_reason")},
            "lost_agents": lost,
            "restarts": [{k: v for k, v in r.items() if k != "t_monotonic"} for r in self.restarts],
            "segments": [c.name for c in self.children.values() if c.kind == "recorder"],
            "local_control": local,
            "coordinator_lost": coord_rc not in (0, None) or not coord,
            "wall_s": round(time.monotonic() - self.t0, 3),
            "peak_rss_mb": round(self.peak_rss_mb, 1),
            "round_overhead_ms_median": _median(overhead),
            "coordination": periods,
            "outcome": coord.get("outcome", {}),
            "permits": coord.get("permits", {}),
            "wells": coord.get("wells", []),
            "model_correction": coord.get("model_correction", {}),
            # the newest aquifer's figures (a restarted one resumed the state of the one before)
            "aquifer": {k: v for k, v in stats.get(aq_name, {}).items() if k not in ("published",)},
        }

    def finish(self) -> dict[str, Any]:
        summ = self.summary()
        mcap = self.out / "traffic.mcap"
        if mcap.exists():
            try:
                trace = read_trace(self.out)
                summ["kpi_totals"], rows = write_kpis(
                    trace,
                    self.scenario,
                    self.out,
                    summ["coordination"],
                    title=f"{self.scenario.name} — {self.run_id}",
                )
                summ["city"] = city_figures(rows, self.scenario, summ.get("wells", []), summ["outcome"])
                volumes = well_volume_figures(trace, self.scenario, summ.get("wells", []))
                summ["city"].update(volumes["city"])
                summ["well_volumes"] = volumes["wells"]
                summ["forecast"] = forecast_figures(trace, self.scenario)
                summ["rules"] = rules_figures(trace, self.scenario, int(volumes["city"]["well_years_over_volume"]))
            except GridError as exc:
                log.error("KPIs failed: %s", exc)
        (self.out / "summary.json").write_text(json.dumps(summ, indent=1, default=str))
        return summ


def published_counts(chains: list[list[dict[str, Any]]]) -> dict[str, int]:
    """Messages published per key by every process of the run: ``chains`` holds, per service, the
    statistics of its incarnations in start order (one for a process that was never restarted).

    Each incarnation's ``published`` counts everything since the service's start; a restarted one
    that resumed a checkpoint took over the counts saved with it (``published_inherited``). Up to
    that checkpoint those are the dead incarnation's exact counts, and its own statistics (written
    every second) may be older, so each incarnation contributes the larger of its statistics and
    what its successor took over, less what it took over itself.
    """
    out: dict[str, int] = {}
    for chain in chains:
        for i, st in enumerate(chain):
            own = st.get("published") or {}
            took = st.get("published_inherited") or {}
            nxt = (chain[i + 1].get("published_inherited") or {}) if i + 1 < len(chain) else {}
            for key in set(own) | set(nxt):
                n = max(int(own.get(key, 0)), int(nxt.get(key, 0))) - int(took.get(key, 0))
                if n:
                    out[key] = out.get(key, 0) + n
    return out


def _merge_counts(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """The recorders' counters of every segment, summed per key."""
    out: dict[str, Any] = {"dropped_invalid": {}, "dropped_oversize": {}, "duplicates_skipped": 0}
    for st in parts:
        for name in ("dropped_invalid", "dropped_oversize"):
            for k, v in (st.get(name) or {}).items():
                out[name][k] = out[name].get(k, 0) + int(v)
        out["duplicates_skipped"] += int(st.get("duplicates_skipped", 0))
    return out


def _median(xs: list[float]) -> float | None:
    if not xs:
        return None
    s = sorted(xs)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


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
