"""Algorithm 1 in closed loop: the paper's Fig. 3 findings, plant consistency, fallback."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents import ates_model as am
from agents.ates_model import get_preset
from agents.closed_loop import CSV_COLUMNS, rel_gap, run_closed_loop
from agents.demand import paper_profile
from agents.mpc import MpcController
from grid.errors import ConfigError, SolverError

PAPER = get_preset("paper2016")


@pytest.fixture(scope="module")
def paper_run():
    """The paper setting: N = 45, two years of weekly periods."""
    weeks, n = 104, PAPER.horizon
    return run_closed_loop(PAPER, paper_profile(weeks + n - 1), weeks)


def test_reproduces_the_papers_findings(paper_run):
    s = paper_run.summary()
    assert s["horizon"] == 45 and s["weeks"] == 104
    assert s["status_counts"] == {"optimal": 104}
    # warm weeks: the ATES meets the surplus (Q_th = Q_s, no heat pump)
    assert s["warm_season_rel_gap"] <= 0.01
    # cold weeks: Q_s alone leaves a clear gap; the heat pump closes most of it
    assert s["cold_season_rel_gap_qs"] > 0.1
    assert s["cold_season_rel_gap_qth"] < s["cold_season_rel_gap_qs"]
    assert s["cold_season_rel_gap_qth"] < 0.1  # "small gap" (Fig. 3c)
    assert s["warm_weeks"] > 0 and s["cold_weeks"] > 0 and s["storing_weeks"] > 0
    assert s["both_modes_weeks"] == 0


def test_closed_loop_obeys_the_plant_and_the_modes(paper_run):
    r = paper_run
    q_next = np.append(r.q_s_gj[1:], r.q_s_final_gj)
    np.testing.assert_allclose(q_next, am.next_state(r.q_s_gj, r.u_m3_per_h, PAPER), atol=1e-9)
    s_h, s_n = am.modes_from_demand(r.demand_gj, PAPER)
    np.testing.assert_array_equal(r.s_h, s_h)
    np.testing.assert_array_equal(r.s_n, s_n)
    np.testing.assert_allclose(r.q_th_gj, am.thermal_output(r.q_s_gj, r.u_m3_per_h, r.s_h, r.s_n, PAPER))
    np.testing.assert_allclose(r.u_m3_per_h[(s_h + s_n) == 0], 0.0, atol=1e-9)
    assert np.all(np.abs(r.u_m3_per_h) <= PAPER.u_max_m3_per_h + 1e-6)


def test_rows_and_csv(paper_run, tmp_path):
    rows = paper_run.rows()
    assert len(rows) == 104
    assert list(rows[0])[: len(CSV_COLUMNS)] == list(CSV_COLUMNS)
    path = paper_run.write_csv(tmp_path / "t.csv")
    lines = path.read_text().splitlines()
    assert lines[0].split(",")[:9] == ["week", "demand", "q_s", "q_th", "u", "s_h", "s_n", "status", "solve_ms"]
    assert len(lines) == 105


def test_infeasible_state_falls_back_to_storing_then_recovers():
    n, weeks = 8, 12
    d = paper_profile(weeks + n, start_week=5)
    q0 = 10 * PAPER.q_max_gj  # no single move brings this back inside (4d)
    r = run_closed_loop(PAPER, d, weeks, q_s0_gj=q0, horizon=n)
    fb = [i for i, s in enumerate(r.status) if s.startswith("fallback")]
    assert fb and fb[0] == 0 and r.status[0] == "fallback:infeasible"
    assert r.status[-1] == "optimal"
    for i in fb:
        assert r.u_m3_per_h[i] == 0 and r.s_h[i] == 0 and r.s_n[i] == 0
        assert r.backup_gj[i] == pytest.approx(r.demand_gj[i])  # backup covers the demand
    # the store decays with A while falling back, until a move is feasible again
    assert r.q_s_gj[fb[-1] + 1] == pytest.approx(q0 * PAPER.loss_a ** (fb[-1] + 1))
    assert r.summary()["status_counts"]["fallback:infeasible"] == len(fb)


class _FailingController(MpcController):
    def __init__(self, fail_weeks, *args, **kw):
        super().__init__(*args, **kw)
        self.fail_weeks = set(fail_weeks)
        self.calls = 0

    def solve(self, *args, **kw):
        k = self.calls
        self.calls += 1
        if k in self.fail_weeks:
            raise SolverError("timelimit", "no incumbent")
        return super().solve(*args, **kw)


def test_solver_failure_gives_fallback_row_with_its_status():
    n, weeks = 6, 8
    ctrl = _FailingController({2, 3}, PAPER, horizon=n)
    d = paper_profile(weeks + n, start_week=6)
    r = run_closed_loop(PAPER, d, weeks, controller=ctrl)
    assert r.status[2] == r.status[3] == "fallback:timelimit"
    assert r.status[1] == r.status[4] == "optimal"
    assert r.u_m3_per_h[2] == 0.0 and r.q_th_gj[2] == 0.0
    assert math.isnan(r.solver_ms[2]) and r.solve_ms[2] >= 0


def test_bad_inputs_are_config_errors():
    d = paper_profile(60)
    with pytest.raises(ConfigError) as info:
        run_closed_loop(PAPER, d[:50], 10)  # 10 + 45 - 1 = 54 values needed
    assert info.value.field == "len(demand_gj)"
    bad = d.copy()
    bad[7] = np.nan
    with pytest.raises(ConfigError) as info:
        run_closed_loop(PAPER, bad, 5, horizon=4)
    assert info.value.field == "demand_gj[7]"
    with pytest.raises(ConfigError):
        run_closed_loop(PAPER, d, 0, horizon=4)
    with pytest.raises(ConfigError):
        run_closed_loop(PAPER, d, 5, horizon=0)


def test_rel_gap_definition():
    d = np.array([-10.0, -20.0, 30.0, 0.0])
    x = np.array([9.0, 20.0, -27.0, 0.0])
    assert rel_gap(d, x, d < 0) == pytest.approx(0.5 / 15.0)  # mean 0.5 over mean 15
    assert rel_gap(d, x, d > 0) == pytest.approx(0.1)
    assert math.isnan(rel_gap(d, x, d > 100))


def test_physical_closed_loop_uses_backup_and_reports_volumes():
    p = get_preset("physical")
    n, weeks = 12, 30
    d = paper_profile(weeks + n, heat_peak_gj=480.0, surplus_peak_gj=360.0)
    r = run_closed_loop(p, d, weeks, horizon=n)
    assert all(s == "optimal" for s in r.status)
    running = (r.s_h + r.s_n) > 0
    assert np.all(np.abs(r.u_m3_per_h[running]) >= p.u_run_min_m3_per_h - 1e-6)
    assert np.all(r.backup_gj * np.sign(r.demand_gj) >= -1e-6)
    assert np.all(r.q_s_gj <= p.q_max_gj + 1e-3)
    row = r.rows()[10]
    assert row["v_warm_m3"] + row["v_cold_m3"] == pytest.approx(2 * p.well_volume_m3)
