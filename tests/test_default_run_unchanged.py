"""No behaviour change: the default scenario, cut to ``tests.default_run_baseline.PERIODS``
periods, gives the ``kpis.csv`` and KPI totals recorded before the reorganisation
(``tests/data/default_run/``; how they were made and how to make them again:
``tests/default_run_baseline.py``)."""

from __future__ import annotations

import json
import shutil

import pytest

from tests.default_run_baseline import DATA, TOTALS_REL_TOL, differences, kpi_totals, run_cut_default


@pytest.mark.processes
def test_the_cut_default_run_gives_the_recorded_kpis(tmp_path):
    out, rc, stdout = run_cut_default(tmp_path)
    assert rc == 0, stdout[-3000:]
    got = tmp_path / "got"
    got.mkdir()
    shutil.copyfile(out / "kpis.csv", got / "kpis.csv")
    (got / "kpi_totals.json").write_text(json.dumps(kpi_totals(out)))
    assert differences(DATA, got) == []


def test_the_comparison_can_fail(tmp_path):
    got = tmp_path / "got"
    got.mkdir()
    rows = (DATA / "kpis.csv").read_text().splitlines()
    header, first = rows[0].split(","), rows[1].split(",")
    col = header.index("backup_gj")
    first[col] = str(float(first[col]) + 1.0)
    (got / "kpis.csv").write_text("\n".join([rows[0], ",".join(first), *rows[2:]]) + "\n")
    totals = json.loads((DATA / "kpi_totals.json").read_text())
    totals["ates_delivered_gj"] *= 1 + 10 * TOTALS_REL_TOL
    (got / "kpi_totals.json").write_text(json.dumps(totals))
    diff = differences(DATA, got)
    assert len(diff) == 2 and "period 0 backup_gj" in diff[0] and "kpi_totals.ates_delivered_gj" in diff[1], diff
