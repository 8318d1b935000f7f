"""`grid study` end to end with real `grid run` processes: a failed experiment, SIGINT, --resume, load_results."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import psutil
import pytest

from tests.procutil import kill_tree, wait_until

pytestmark = pytest.mark.processes

GRID = [sys.executable, "-m", "grid"]

# Two experiments of a 3-week smoke city: 200 doublets do not fit the aquifer (the experiment
# fails before any process starts), 3 buildings are a real multi-process run.
STUDY = """
name = "tiny"
base = "smoke"
seed = 5
seeds = 1
timeout_s = 120.0
[overrides]
periods = 3
[levers.city_size]
key = "buildings.count"
values = [200, 3]
[levers.coordination]
values = ["off"]
[uncertainties.seed]
"""


def _pids_of(folder: Path) -> list[int]:
    try:
        return [int(p) for p in json.loads((folder / "processes.json").read_text())["processes"].values()]
    except (OSError, ValueError, KeyError, TypeError):
        return []


def _descendants(pid: int) -> list[int]:
    try:
        return [c.pid for c in psutil.Process(pid).children(recursive=True)]
    except psutil.Error:
        return []


def test_failed_experiment_interrupt_and_resume(tmp_path):
    study = tmp_path / "tiny.toml"
    study.write_text(STUDY)
    out = tmp_path / "study"
    exp_dir = out / "experiments"
    cmd = [*GRID, "study", str(study), "--out", str(out), "--jobs", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    started: list[int] = []
    try:
        # the 200-building experiment fails at once; interrupt while the 3-building run is under way
        failed = wait_until(lambda: next(iter(exp_dir.glob("p00-*/experiment.json")), None), 60, what="first record")
        running = wait_until(
            lambda: next(iter(exp_dir.glob("p01-*/processes.json")), None), 60, what="second run started"
        )
        started = _pids_of(running.parent) + _descendants(proc.pid)
        os.kill(proc.pid, signal.SIGINT)
        stdout, _ = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            kill_tree([proc.pid, *started])
            proc.wait(timeout=10)
    assert proc.returncode == 130, stdout
    assert "interrupted: 1 of 2 experiments finished" in stdout
    rec = json.loads(failed.read_text())
    assert rec["status"] == "failed" and "doublets fit" in rec["reason"], rec
    assert not (running.parent / "experiment.json").exists()
    # every process of the interrupted run has ended
    wait_until(
        lambda: not any(psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE for p in started),
        30,
        what="interrupted run's processes gone",
    )
    rows = list(csv.DictReader(open(out / "study.csv")))
    assert [r["status"] for r in rows] == ["failed", "not run"]
    assert not (out / "results.tar.gz").exists()
    failed_mtime = failed.stat().st_mtime_ns

    # --resume runs only the missing experiment
    p = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=120, start_new_session=True)
    assert p.returncode == 1, p.stdout + p.stderr  # finished, one experiment failed
    assert "(1 finished earlier, 1 to run)" in p.stdout
    assert "finished earlier, kept" in p.stdout and "[2/2] city_size=3" in p.stdout
    assert "left, about" in p.stdout  # the progress line with the time to go
    assert failed.stat().st_mtime_ns == failed_mtime
    ok_rec = json.loads((running.parent / "experiment.json").read_text())
    assert ok_rec["status"] == "ok" and ok_rec["scalars"]["periods_completed"] == 3
    assert (running.parent / "scenario.toml").is_file() and (running.parent / "traffic.mcap").is_file()

    rows = list(csv.DictReader(open(out / "study.csv")))
    assert [r["status"] for r in rows] == ["failed", "ok"]
    assert rows[1]["city_size"] == "3" and rows[1]["coordination"] == "off" and rows[1]["seed"] == "5"
    assert float(rows[1]["ghg_reduction_t"]) > 0 and float(rows[1]["wall_s"]) > 0

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "ipyparallel not installed"
        from ema_workbench import load_results

    experiments, outcomes = load_results(str(out / "results.tar.gz"))
    assert len(experiments) == 2
    assert sorted(experiments["city_size"].astype(int)) == [3, 200]
    ok = dict(zip(experiments["city_size"].astype(int), outcomes["ok"]))
    assert ok == {200: 0.0, 3: 1.0}
    assert outcomes["series_ghg_reduction_pct"].shape == (2, 3)

    summary = json.loads((out / "summary.json").read_text())
    assert summary["experiments"] == 2 and summary["ok"] == 1
    assert summary["failed"][0]["experiment"].startswith("p00-200")
    pol = {p["levers"]["city_size"]: p for p in summary["policies"]}
    assert pol[3]["outcomes"]["ghg_reduction_t"]["n"] == 1 and pol[200]["outcomes"]["ghg_reduction_t"]["n"] == 0
    assert (out / "fig5.png").stat().st_size > 10_000 and (out / "tradeoff.png").is_file()

    # a second study into the same folder is refused before anything runs
    other = tmp_path / "other.toml"
    other.write_text(STUDY.replace("seeds = 1", "seeds = 2"))
    p = subprocess.run(
        [*GRID, "study", str(other), "--out", str(out), "--resume"], capture_output=True, text=True, timeout=60
    )
    assert p.returncode == 2 and "--out" in p.stderr and "another study" in p.stderr
