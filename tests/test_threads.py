"""grid.threads: one BLAS / OpenMP thread per process, a value already set kept."""

from __future__ import annotations

import subprocess
import sys

from grid.threads import THREAD_VARS, one_blas_thread


def test_unset_variables_become_one_and_set_ones_are_kept():
    env = {"OMP_NUM_THREADS": "3", "PATH": "/bin"}
    assert one_blas_thread(env) is env
    assert env["OMP_NUM_THREADS"] == "3"
    assert all(env[v] == "1" for v in THREAD_VARS if v != "OMP_NUM_THREADS")
    assert env["PATH"] == "/bin"


def test_importing_it_loads_no_numpy():
    code = "import sys, grid.threads; print('numpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "False"
