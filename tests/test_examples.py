"""The scripts in examples/ run (library only: no Zenoh, no processes) and print what they promise."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
TIMEOUT_S = 180


def run_example(name: str, tmp_path: Path) -> str:
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / name)], cwd=tmp_path, capture_output=True, text=True, timeout=TIMEOUT_S
    )
    assert proc.returncode == 0, proc.stderr
    assert not list(tmp_path.iterdir()), "an example wrote files"
    return proc.stdout


def figure(out: str, name: str) -> float:
    """The last ``name=<number>`` printed."""
    found = re.findall(rf"\b{re.escape(name)}=(-?[0-9.]+(?:e[-+]?[0-9]+)?)", out)
    assert found, f"{name} not printed:\n{out}"
    return float(found[-1])


@pytest.mark.parametrize("name", sorted(p.name for p in EXAMPLES.glob("*.py")))
def test_each_example_is_short_and_documented(name):
    text = (EXAMPLES / name).read_text()
    assert text.startswith('"""'), "module docstring first"
    assert len(text.splitlines()) <= 90  # formatted by ruff (one argument per line where a call is long)
    for heavy in ("zenoh", "rerun", "grid.runtime", "subprocess", "multiprocessing"):
        assert heavy not in text


def test_closed_loop_mpc(tmp_path):
    out = run_example("closed_loop_mpc.py", tmp_path)
    assert figure(out, "weeks") == 52
    # the paper's finding: the ATES absorbs the warm-season surplus (gap below 1 %)
    assert 0.0 <= figure(out, "warm_season_rel_gap") <= 0.01
    assert 0.0 <= figure(out, "cold_season_rel_gap_qth") < 1.0
    assert figure(out, "electricity_total_gj") > 0.0
    assert "status_counts={'optimal': 52}" in out


def test_two_doublets(tmp_path):
    out = run_example("two_doublets.py", tmp_path)
    a_at_b = figure(out, "max_disturbance_A_at_B_cold_k")
    # A's heat reaches B's cold well 90 m away: clearly felt, far below the 4 K injected
    assert 0.05 < a_at_b < 2.0
    assert abs(figure(out, "max_disturbance_B_at_A_warm_k")) < a_at_b
    assert figure(out, "max_energy_balance_error") < 1e-6
    assert figure(out, "max_attribution_error_k") < 1e-6
    # the linear model's estimate is of the same order as the simulated disturbance
    linear = figure(out, "disturbance_k")
    assert a_at_b / 3 < linear < 3 * a_at_b


def test_admm_period(tmp_path):
    out = run_example("admm_period.py", tmp_path)
    primal = [float(x) for x in re.findall(r"primal_residual_gj=([0-9.e+-]+)", out)]
    assert len(primal) >= 3
    assert primal[-1] < primal[0] / 10, primal  # the ADMM residual goes down
    own, accepted = (line for line in out.splitlines() if line.startswith(("own plans", "accepted")))
    assert figure(own, "interaction_violation_k") > 0.1 and figure(own, "balance_violation_gj") > 100.0
    assert figure(accepted, "interaction_violation_k") <= 1e-6
    assert figure(accepted, "balance_violation_gj") <= 1e-6
    assert figure(accepted, "max_disturbance_k") <= 0.5 + 1e-6
    assert "coupling_feasible=True" in out


def test_inprocess_grid(tmp_path):
    out = run_example("inprocess_grid.py", tmp_path)
    assert "8 Clock" in out and "1 RunEnd" in out  # the smoke city's 8 periods, then the run's end
    assert figure(out, "ates_delivered_gj") > 0.0
    assert figure(out, "ghg_saved_t") > 0.0
    assert 0.999 <= figure(out, "demand_met_frac") <= 1.001
