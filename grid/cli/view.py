"""``grid view RUN_DIR [--web] [--port P] [--bind ADDR]``: a run's recording in the Rerun viewer.

Without ``--web`` the recording goes to a native viewer, as ``grid replay
--spawn`` does. With ``--web`` the run's ``replay.rrd`` (built from its MCAP
log when missing or older than the log) is served to a browser by the
``rerun`` executable of rerun-sdk (``--serve-web``): an HTTP server of the
web viewer on ``--port`` and a gRPC server of the recording on
``--grpc-port``, both bound to 127.0.0.1 unless ``--bind`` says otherwise.
The command prints the URL to open and serves until it is interrupted.
"""

from __future__ import annotations

import argparse
import importlib.util
import ipaddress
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
from pathlib import Path
from typing import Any

from grid.errors import ConfigError, GridError

log = logging.getLogger(__name__)

#: how long the web viewer may take to answer after its start [s]
START_TIMEOUT_S = 30.0


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "view",
        help="open a run's recording in the Rerun viewer (native, or --web in a browser)",
        description=__doc__.split("\n\n", 1)[1].replace("``", ""),
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a grid run output folder")
    p.add_argument("--web", action="store_true", help="serve the recording to a browser instead of a native viewer")
    p.add_argument("--port", type=int, default=0, help="with --web: the web viewer's HTTP port (default: a free one)")
    p.add_argument(
        "--grpc-port", type=int, default=0, help="with --web: the recording's gRPC port (default: a free one)"
    )
    p.add_argument(
        "--bind",
        default="127.0.0.1",
        metavar="ADDR",
        help="with --web: the address to listen on (default 127.0.0.1, this machine only; 0.0.0.0 = every interface)",
    )
    p.set_defaults(func=_view)


def _replay() -> Any:
    """The replay module (MCAP log into Rerun), imported when a command runs: rerun is heavy."""
    from grid.viewer import replay

    return replay


def _free_port(host: str) -> int:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _answers(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.3):
            return True
    except OSError:
        return False


def recording_of(run_dir: Path) -> Path:
    """The run's ``replay.rrd``, built from its MCAP log when missing or older than the log."""
    from grid.record import mcap_reader

    replay = _replay()
    rrd = run_dir / "replay.rrd"
    segs = []
    try:
        segs = mcap_reader.run_segments(run_dir)
    except GridError:
        if not rrd.is_file():
            raise
    if segs and (not rrd.is_file() or rrd.stat().st_mtime < max(p.stat().st_mtime for p in segs)):
        played = replay.replay_to_rerun(run_dir, rrd)
        print(f"recording: {rrd} ({played.messages} messages)")
    return rrd


def web_url(bind: str, port: int, grpc_port: int) -> str:
    host = "127.0.0.1" if bind in ("0.0.0.0", "::", "") else bind
    shown = f"[{host}]" if ":" in host else host
    proxy = urllib.parse.quote(f"rerun+http://{shown}:{grpc_port}/proxy", safe="")
    return f"http://{shown}:{port}/?url={proxy}"


def _view(args: argparse.Namespace) -> int:
    run_dir: Path = args.run_dir
    if not run_dir.is_dir():
        raise ConfigError("RUN_DIR", str(run_dir), "a grid run output folder")
    if not args.web:
        played = _replay().replay_to_rerun(run_dir, None, spawn=True)
        print(f"sent {played.messages} messages of run {played.run_id or '?'} to the Rerun viewer")
        return 0
    try:
        ipaddress.ip_address(args.bind)
    except ValueError:
        raise ConfigError("--bind", args.bind, "an IP address, e.g. 127.0.0.1 (default) or 0.0.0.0") from None
    for name in ("port", "grpc_port"):
        value = getattr(args, name)
        if not 0 <= value <= 65535:
            raise ConfigError(f"--{name.replace('_', '-')}", value, "a port in [0, 65535] (0 = a free one)")
    exe = server_executable()
    if exe is None:
        raise GridError("cannot serve the web viewer: no `rerun` executable found (rerun-sdk)")
    rrd = recording_of(run_dir)
    port = args.port or _free_port(args.bind)
    grpc_port = args.grpc_port or _free_port(args.bind)
    cmd = [exe, "--serve-web", str(rrd), "--bind", args.bind, "--web-viewer-port", str(port), "--port", str(grpc_port)]
    # the server's log goes to a file, not a pipe: a pipe nobody reads would fill and stall it
    errors = tempfile.TemporaryFile()
    # its own session: Ctrl-C reaches grid view, which ends the server
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=errors, stderr=errors, start_new_session=True)
    probe = "127.0.0.1" if args.bind in ("0.0.0.0", "::") else args.bind
    deadline = time.monotonic() + START_TIMEOUT_S
    while not _answers(probe, port):
        if proc.poll() is not None or time.monotonic() > deadline:
            _stop(proc)
            errors.seek(0)
            err = errors.read().decode(errors="replace").strip().splitlines()
            raise GridError(f"the web viewer did not start on {args.bind}:{port}: " + (err[-1] if err else "no output"))
        time.sleep(0.2)
    print(f"serving {rrd.name} of {run_dir} on {args.bind} (ports {port}, {grpc_port}); open:", flush=True)
    print(web_url(args.bind, port, grpc_port), flush=True)
    if args.bind not in ("127.0.0.1", "::1"):
        print(f"warning: listening on {args.bind}: other machines can reach the viewer", file=sys.stderr, flush=True)

    def stop(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    try:
        proc.wait()
    except KeyboardInterrupt:
        pass
    finally:
        _stop(proc)
        errors.close()
    return 0


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """End the server: SIGTERM, then SIGKILL after 10 s."""
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)


def server_executable() -> str | None:
    """The viewer binary of rerun-sdk (``rerun_cli/rerun``), not its Python launcher, else ``rerun`` on PATH.

    The launcher (``bin/rerun``) starts the binary as its child and does not pass SIGTERM on: ending the
    launcher would leave the server running.
    """
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        binary = Path(spec.origin).parent / "rerun"
        if binary.is_file() and os.access(binary, os.X_OK):
            return str(binary)
    found: str | None = _replay().rerun_executable()
    return found
