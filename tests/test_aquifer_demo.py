"""`grid aquifer demo --out DIR` end to end, as a user runs it (default settings:
paper grid, 10 m cells, 104 weekly periods, two doublets)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest

from aquifer.demo import CSV_COLUMNS


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("aqdemo")
    proc = subprocess.run(
        # the MODFLOW 6 run of the same model is tests/test_aquifer_mf6.py's (on 20 m cells)
        [sys.executable, "-m", "grid", "aquifer", "demo", "--no-mf6-run", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.strip().splitlines()[-1])["backend"] == "embedded"
    return out


def test_demo_writes_all_files(demo_dir):
    png = (demo_dir / "field.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert (demo_dir / "mf6" / "mfsim.nam").is_file()


def test_wells_csv_one_row_per_well_and_week(demo_dir):
    with open(demo_dir / "wells.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0].keys()) == CSV_COLUMNS
    assert len(rows) == 104 * 4
    assert {r["well"] for r in rows} == {"b01_w", "b01_c", "b02_w", "b02_c"}
    assert sorted({int(r["week"]) for r in rows}) == list(range(1, 105))
    warm = [r for r in rows if r["well"] == "b01_w"]
    # summer: injecting, stored volume and radius grow; the warm well is above ambient
    assert float(warm[10]["flow_m3_per_h"]) > 0 and float(warm[40]["flow_m3_per_h"]) < 0
    assert float(warm[25]["stored_volume_m3"]) > float(warm[10]["stored_volume_m3"]) > 0
    assert float(warm[25]["temp_c"]) > 14.0
    r_vol, r_field = float(warm[25]["thermal_radius_volume_m"]), float(warm[25]["thermal_radius_field_m"])
    assert abs(r_field / r_vol - 1) < 0.15
    cold = [r for r in rows if r["well"] == "b02_c"]
    # cold stored at the end of each winter (weeks 52 and 104), recovered by the end of summer (week 78)
    assert float(cold[51]["temp_c"]) < 9.0 and float(cold[103]["temp_c"]) < 9.0
    assert float(cold[77]["stored_volume_m3"]) == 0.0 and float(cold[51]["stored_volume_m3"]) > 1e5


def test_summary_contents(demo_dir):
    s = json.loads((demo_dir / "summary.json").read_text())
    assert s["backend"] == "embedded"
    assert s["max_energy_balance_error"] < 1e-8
    for wid, w in s["wells"].items():
        assert w["recovery_efficiency"], wid
        for eta in w["recovery_efficiency"]:
            assert 0.5 < eta < 0.95, (wid, eta)
    # warm wells have two complete years of operation, the cold wells (first injection in winter) one
    assert len(s["wells"]["b01_w"]["recovery_efficiency"]) == 2
    assert s["wells"]["b01_w"]["recovery_efficiency"][1] > s["wells"]["b01_w"]["recovery_efficiency"][0]
    inter = s["interaction"]
    assert inter["well_ids"] == ["b01_w", "b01_c", "b02_w", "b02_c"]
    g = inter["G"]
    assert len(g) == 4 and all(len(row) == 4 for row in g)
    assert g[0][0] > 0 and g[1][1] < 0  # warm heats, cold cools
    assert s["mf6"]["input"] == "mf6/mfsim.nam"


def test_demo_mf6_files_load_with_both_models(demo_dir):
    import flopy

    sim = flopy.mf6.MFSimulation.load(sim_ws=str(demo_dir / "mf6"), verbosity_level=0)
    assert sorted(sim.model_names) == ["gwe", "gwf"]
    assert sim.tdis.nper.get_data() == 104
    assert sim.get_model("gwf").model_type == "gwf6" and sim.get_model("gwe").model_type == "gwe6"
