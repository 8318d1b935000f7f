"""The reorganisation changed no result: ``grid mpc``, ``grid aquifer demo`` and ``grid run smoke``
give the figures recorded before it (``tests/data/behaviour_baseline.json``, see
``tests/behaviour_figures.py``)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.behaviour_figures import BASELINE, figures_of_aquifer_demo, figures_of_mpc, figures_of_smoke_run

REPO = Path(__file__).resolve().parent.parent


def _differences(want: Any, got: Any, where: str = "") -> list[str]:
    """Every place where ``got`` differs from ``want`` (floats to 1e-7 relative)."""
    if isinstance(want, dict) and isinstance(got, dict):
        out = [f"{where}.{k}: missing" for k in want if k not in got]
        out += [f"{where}.{k}: unexpected" for k in got if k not in want]
        for k in want.keys() & got.keys():
            out += _differences(want[k], got[k], f"{where}.{k}")
        return out
    if isinstance(want, list) and isinstance(got, list):
        if len(want) != len(got):
            return [f"{where}: {len(got)} items, want {len(want)}"]
        return [d for i, (a, b) in enumerate(zip(want, got)) for d in _differences(a, b, f"{where}[{i}]")]
    if isinstance(want, float) or isinstance(got, float):
        if want is None or got is None or not math.isclose(want, got, rel_tol=1e-7, abs_tol=1e-9):
            return [f"{where}: {got!r}, want {want!r}"]
        return []
    return [] if want == got else [f"{where}: {got!r}, want {want!r}"]


@pytest.fixture(scope="module")
def baseline() -> dict[str, Any]:
    return json.loads(BASELINE.read_text())


def _grid(args: list[str]) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "grid", "--log-level", "WARNING", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_grid_mpc_figures_unchanged(baseline, tmp_path):
    _grid(["mpc", "--preset", "paper2016", "--weeks", "104", "--out", str(tmp_path)])
    assert _differences(baseline["mpc"], figures_of_mpc(tmp_path)) == []


def test_grid_aquifer_demo_figures_unchanged(baseline, tmp_path):
    _grid(["aquifer", "demo", "--no-mf6", "--out", str(tmp_path)])  # the embedded figures; MODFLOW 6 has its own tests
    assert _differences(baseline["aquifer_demo"], figures_of_aquifer_demo(tmp_path)) == []


@pytest.mark.processes
def test_grid_run_smoke_figures_unchanged(baseline, smoke_run_once):
    assert smoke_run_once.rc == 0, smoke_run_once.stdout[-3000:]
    assert _differences(baseline["smoke_run"], figures_of_smoke_run(smoke_run_once.out)) == []


def test_the_comparison_can_fail(baseline):
    changed = json.loads(json.dumps(baseline["mpc"]))
    changed["backup_total_gj"] *= 1.001
    assert _differences(baseline["mpc"], changed) == [
        f".backup_total_gj: {changed['backup_total_gj']!r}, want {baseline['mpc']['backup_total_gj']!r}"
    ]
