"""grid view RUN_DIR --web: the run's recording served to a browser on loopback only (unless --bind)."""

from __future__ import annotations

import os
import selectors
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import psutil
import pytest

from grid.cli.main import main
from grid.cli.view import web_url
from tests.mcap_fixtures import synthetic_run, write_mcap

ROOT = Path(__file__).resolve().parents[1]
#: bounded waits [s]
START_S = 90.0
STOP_S = 15.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _other_addresses() -> list[str]:
    """This machine's IPv4 addresses other than loopback (where the server must not answer)."""
    return [
        a.address
        for addrs in psutil.net_if_addrs().values()
        for a in addrs
        if a.family == socket.AF_INET and not a.address.startswith("127.")
    ]


def _answers(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=1.0):
            return True
    except OSError:
        return False


def test_the_url_names_the_web_and_grpc_ports():
    url = web_url("127.0.0.1", 9090, 9876)
    assert url == "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy"
    assert web_url("0.0.0.0", 1, 2).startswith("http://127.0.0.1:1/")


def test_a_bad_bind_or_folder_is_a_clear_error(tmp_path, capsys):
    assert main(["view", str(tmp_path), "--web", "--bind", "localhost:80"]) == 2
    assert "--bind = 'localhost:80': an IP address" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "none"), "--web"]) == 2


@pytest.mark.processes
def test_the_web_viewer_answers_on_loopback_and_not_on_other_addresses(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    write_mcap(run / "traffic.mcap", synthetic_run("view-test", periods=2))
    port, grpc_port = _free_port(), _free_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "grid", "view", str(run), "--web", "--port", str(port), "--grpc-port", str(grpc_port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        cwd=tmp_path,
    )
    children: list[psutil.Process] = []
    try:
        sel = selectors.DefaultSelector()
        assert proc.stdout is not None
        sel.register(proc.stdout, selectors.EVENT_READ)
        out = b""
        deadline = time.monotonic() + START_S
        while b"\nhttp://" not in out or not out.endswith(b"\n"):
            assert proc.poll() is None, f"grid view ended: {proc.stderr.read() if proc.stderr else ''}"
            assert time.monotonic() < deadline, f"no URL within {START_S:.0f} s: {out!r}"
            if sel.select(timeout=1.0):
                out += os.read(proc.stdout.fileno(), 4096)
        lines = out.decode().splitlines()
        url = next(line for line in lines if line.startswith("http://"))
        assert url == web_url("127.0.0.1", port, grpc_port)
        assert (run / "replay.rrd").is_file()
        children = psutil.Process(proc.pid).children(recursive=True)
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
            assert r.status == 200 and b"<html" in r.read(4096).lower()
        assert _answers("127.0.0.1", grpc_port)
        listening = {
            (c.laddr.ip, c.laddr.port)
            for ch in children
            for c in ch.net_connections(kind="tcp")
            if c.status == psutil.CONN_LISTEN
        }
        assert listening >= {("127.0.0.1", port), ("127.0.0.1", grpc_port)}
        assert all(ip == "127.0.0.1" for ip, _ in listening), listening
        for addr in _other_addresses():
            assert not _answers(addr, port) and not _answers(addr, grpc_port), addr
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=STOP_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=STOP_S)
        for ch in children:  # the rerun server goes with grid view
            try:
                ch.wait(timeout=STOP_S)
            except psutil.NoSuchProcess:
                pass
            except psutil.TimeoutExpired:
                ch.kill()
                pytest.fail(f"the web viewer (pid {ch.pid}) outlived grid view")
    assert not _answers("127.0.0.1", port)
