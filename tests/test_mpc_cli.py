"""``grid mpc`` end to end: output files, their contents, bad input -> exit 2."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from importlib.metadata import entry_points

import pytest

import grid.cli.main as grid_cli

REQUIRED_COLUMNS = ["week", "demand", "q_s", "q_th", "u", "s_h", "s_n", "status", "solve_ms"]
REQUIRED_SUMMARY = [
    "preset",
    "energy_unit",
    "A",
    "B",
    "alpha",
    "weights",
    "warm_season_rel_gap",
    "cold_season_rel_gap_qth",
    "cold_season_rel_gap_qs",
    "solve_ms_median",
    "status_counts",
]


@pytest.fixture
def mpc_only(monkeypatch):
    """grid.cli.main with only this package's sub-command registered (the other
    packages' commands are not under test here)."""
    real = entry_points

    def only_mpc(group):
        return [ep for ep in real(group=group) if ep.name == "mpc"]

    monkeypatch.setattr(grid_cli, "entry_points", only_mpc)
    return grid_cli.main


def test_mpc_command_writes_trajectory_summary_and_figure(mpc_only, tmp_path, capsys):
    out = tmp_path / "run"
    code = mpc_only(["mpc", "--preset", "paper2016", "--weeks", "30", "--horizon", "12", "--out", str(out)])
    assert code == 0
    with (out / "trajectory.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 30
    assert set(REQUIRED_COLUMNS) <= set(rows[0])
    assert [int(r["week"]) for r in rows] == list(range(30))
    assert {r["status"] for r in rows} == {"optimal"}
    assert all(r["s_h"] in ("0", "1") and r["s_n"] in ("0", "1") for r in rows)
    assert not any(r["s_h"] == r["s_n"] == "1" for r in rows)
    summary = json.loads((out / "summary.json").read_text())
    for key in REQUIRED_SUMMARY:
        assert key in summary, key
    assert summary["preset"] == "paper2016" and summary["energy_unit"] == "GJ"
    assert summary["A"] == 0.65 and summary["B"] == pytest.approx(7.056)
    assert summary["status_counts"] == {"optimal": 30}
    assert summary["warm_season_rel_gap"] <= 0.01
    assert summary["cold_season_rel_gap_qth"] < summary["cold_season_rel_gap_qs"]
    png = (out / "fig3.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert "warm_season_rel_gap" in capsys.readouterr().out


def test_physical_preset_runs_and_reports_volumes(mpc_only, tmp_path):
    out = tmp_path / "phys"
    assert mpc_only(["mpc", "--preset", "physical", "--weeks", "8", "--horizon", "8", "--out", str(out)]) == 0
    with (out / "trajectory.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert "v_warm_m3" in rows[0] and "backup" in rows[0]
    assert json.loads((out / "summary.json").read_text())["preset"] == "physical"


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--preset", "nope"], ["preset", "nope", "paper2016", "physical"]),
        (["--weeks", "0"], ["weeks", "0", ">= 1"]),
        (["--horizon", "0"], ["horizon", "0", ">= 1"]),
        (["--demand", "sunspots"], ["demand", "sunspots", "paper"]),
        (["--q0", "nan"], ["q0", "nan", "finite"]),
    ],
)
def test_bad_input_is_one_line_and_exit_2(mpc_only, tmp_path, capsys, argv, words):
    out = tmp_path / "bad"
    code = mpc_only(["mpc", "--out", str(out), *argv])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    for w in words:
        assert w in err[0]
    assert not (out / "trajectory.csv").exists()


def test_console_script_end_to_end(tmp_path):
    """The real ``grid`` entry point in a child process (needs every package's
    sub-command to import; skipped while another package's is missing)."""
    try:
        grid_cli.build_parser()
    except ImportError as exc:  # pragma: no cover - depends on the other packages
        pytest.skip(f"grid parser incomplete: {exc}")
    out = tmp_path / "cli"
    proc = subprocess.run(
        [sys.executable, "-m", "grid", "mpc", "--weeks", "6", "--horizon", "6", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert (out / "trajectory.csv").exists() and (out / "summary.json").exists() and (out / "fig3.png").exists()
    assert "warm_season_rel_gap" in proc.stdout
