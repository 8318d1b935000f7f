"""`grid study --evaluator mpi`: the workbench's MPI evaluator under mpiexec (skips without mpi4py / mpiexec)."""

from __future__ import annotations

import csv
import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.procutil import kill_tree

pytestmark = pytest.mark.processes

STUDY = """
name = "tiny-mpi"
base = "smoke"
seed = 2
seeds = 1
timeout_s = 120.0
[overrides]
periods = 3
[levers.spacing_factor]
values = [3.0]
[levers.coordination]
values = ["off", "admm"]
[uncertainties.seed]
"""


def _mpiexec() -> str | None:
    beside = Path(sys.executable).parent / "mpiexec"  # e.g. from `pip install mpich` in the same venv
    return str(beside) if beside.is_file() else shutil.which("mpiexec")


@pytest.mark.skipif(
    importlib.util.find_spec("mpi4py") is None, reason="mpi4py is not installed (pip install mpi4py mpich)"
)
@pytest.mark.skipif(_mpiexec() is None, reason="no mpiexec on PATH or beside the Python executable (pip install mpich)")
def test_study_on_the_mpi_evaluator(tmp_path):
    study = tmp_path / "tiny.toml"
    study.write_text(STUDY)
    out = tmp_path / "study"
    # one MPI process; the pool spawns its two workers (MPI_Comm_spawn), each runs grid runs
    cmd = [
        _mpiexec(),
        "-n",
        "1",
        sys.executable,
        "-m",
        "grid",
        "study",
        str(study),
        "--evaluator",
        "mpi",
        "--jobs",
        "2",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        stdout, _ = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            kill_tree([proc.pid])
            proc.wait(timeout=10)
    assert proc.returncode == 0, stdout
    assert "evaluator mpi" in stdout and "MPI pool with 2 workers" in stdout
    rows = list(csv.DictReader(open(out / "study.csv")))
    assert sorted(r["coordination"] for r in rows) == ["admm", "off"]
    assert all(r["status"] == "ok" for r in rows)
    # the two runs ran in different worker processes
    import json

    pids = {json.loads(p.read_text())["pid"] for p in (out / "experiments").glob("*/experiment.json")}
    assert len(pids) == 2
    assert (out / "results.tar.gz").is_file()
