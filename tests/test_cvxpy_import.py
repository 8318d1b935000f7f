"""``grid.lazy.import_cvxpy``: cvxpy without ``scipy.stats`` (the agent process's start-up),
the one name cvxpy takes from it still working (versions before 1.9.4; from 1.9.4
cvxpy imports no ``scipy.stats`` at all), and the real module afterwards."""

from __future__ import annotations

import subprocess
import sys

SCRIPT = """
import sys
from grid.lazy import import_cvxpy
import_cvxpy()
assert "cvxpy" in sys.modules and "scipy.stats" not in sys.modules
q = sys.modules["cvxpy.atoms.quantum_rel_entr"]
if hasattr(q, "entropy"):  # cvxpy < 1.9.4 takes entropy from scipy.stats; the stand-in's must work
    assert abs(q.entropy([0.5, 0.5]) - 0.6931471805599453) < 1e-12  # loads the real scipy.stats
import scipy.stats
assert type(scipy.stats).__name__ == "module" and scipy.stats.norm.cdf(0.0) == 0.5
import_cvxpy()  # a second call does nothing
import cvxpy as cp
x = cp.Variable()
cp.Problem(cp.Minimize((x - 1) ** 2)).solve()
assert abs(x.value - 1) < 1e-6
print("ok")
"""


def test_cvxpy_imports_without_scipy_stats_and_works():
    done = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr


def test_an_agent_process_imports_no_scipy_stats_before_its_first_solve():
    script = (
        "import sys\nfrom grid.lazy import import_cvxpy\nimport_cvxpy()\nimport agents.process, agents.mpc\n"
        "print('scipy.stats' in sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "False", done.stderr
