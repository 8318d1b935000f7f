"""The live MODFLOW 6 backend (aquifer.mf6_live) and the embedded backend checked against it.

Tests marked ``mf6`` need ``mf6`` and ``libmf6`` (tests/conftest.py finds
them, else they are skipped with the reason). Grids are coarse and runs short
so that the suite stays within minutes; the tolerances are those of
docs/aquifer.md ("Validation against MODFLOW 6").
"""

from __future__ import annotations

import numpy as np
import pytest

from aquifer.demo import DemoConfig, demo_spec
from aquifer.embedded import EmbeddedAquifer
from aquifer.model import Schedule, Well, box_aquifer, seasonal_schedule
from grid.errors import AquiferError, ConfigError

DOUBLET = (Well("w", "b1", 110.0, 150.0, kind="warm"), Well("c", "b1", 190.0, 150.0, kind="cold"))


def _mf6(spec, periods, **kw):
    from aquifer.mf6_live import Mf6Aquifer

    return Mf6Aquifer(spec, periods, **kw)


def _temps(results, wid):
    return np.array([r.well_temp_c[wid] for r in results])


# --------------------------------------------------------------------------- without MODFLOW 6


def test_missing_library_is_a_typed_error_naming_the_fix(tmp_path, monkeypatch):
    """No process is started and no file written when libmf6 is missing: the error
    names the variable, the missing file and how to install MODFLOW 6."""
    from aquifer.mf6_live import Mf6Aquifer
    from grid.runtime.mf6_locate import require_mf6

    monkeypatch.setenv("LIBMF6", str(tmp_path / "nope" / "libmf6.so"))
    monkeypatch.setenv("MF6_EXE", str(tmp_path / "nope" / "mf6"))
    with pytest.raises(AquiferError, match="names no file.*get-modflow :flopy"):
        Mf6Aquifer(box_aquifer(300.0, 30.0, wells=DOUBLET), 4)
    with pytest.raises(ConfigError, match=r"aquifer.backend = 'mf6'.*MF6_EXE=.*names no file.*USGS release page"):
        require_mf6()
    monkeypatch.delenv("LIBMF6")
    monkeypatch.delenv("MF6_EXE")
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(ConfigError, match="mf6 is not on PATH.*libmf6.so is not set"):
        require_mf6()


def test_bad_arguments_are_config_errors():
    from aquifer.mf6_live import Mf6Aquifer

    spec = box_aquifer(300.0, 30.0, wells=DOUBLET)
    for kw in (dict(periods=0), dict(periods=2.5), dict(periods=4, substeps=0), dict(periods=4, period_h=-1.0)):
        with pytest.raises(ConfigError):
            Mf6Aquifer(spec, lib=__file__, **kw)


# --------------------------------------------------------------------------- with MODFLOW 6


@pytest.mark.mf6
def test_live_api_equals_file_driven_run_and_matches_embedded(tmp_path):
    """Doublet 80 m apart, 300 m box, 10 m cells, 8 weekly periods (4 storing, 4
    recovering). Rates and temperatures set through the API give the same
    result as the same schedule written into the WEL file and run by the mf6
    executable (< 1e-6 K: the API writes take effect); the energy balance from
    MODFLOW 6's state closes (< 1e-6); the embedded backend agrees within 0.3 K."""
    from aquifer.flopy_backend import run_mf6

    sched = seasonal_schedule(DOUBLET, n_periods=8, flow_m3_per_h=30.0, periods_per_year=8)
    spec = box_aquifer(300.0, 10.0, wells=DOUBLET, schedule=sched)
    live = _mf6(spec, 8, workspace=tmp_path / "live")
    res = live.run()
    assert live.period == 8 and len(res) == 8 and live.backend == "mf6"
    file_run = run_mf6(spec, tmp_path / "file", substeps=live.substeps)
    emb = EmbeddedAquifer(spec).run()
    for wid in ("w", "c"):
        assert np.abs(_temps(res, wid) - file_run.well_temp_c[wid]).max() < 1e-6
        assert np.abs(_temps(res, wid) - _temps(emb, wid)).max() < 0.3
    assert np.abs(live.temperature_c() - file_run.temperature_c[-1]).max() < 1e-6
    assert np.abs(live.heads_m() - file_run.head_m[-1]).max() < 1e-6
    assert 0 < live.max_energy_balance_error < 1e-6
    # the warm well actually stored heat and recovered part of it
    assert _temps(res, "w")[3] > 13.0 and 0.5 < live.metrics().wells["w"].recovery_efficiency < 1.0
    with pytest.raises(AquiferError, match="periods"):
        live.step({}, {}, 168.0)


@pytest.mark.mf6
def test_demo_two_doublets_104_weeks_on_20m_cells():
    """The demo's two doublets (100 000 and 150 000 m³ a season, sine-shaped
    flows) over 104 weeks, on 20 m cells instead of the demo's 10 m (a third
    of the time of the full model; the full model is in docs/aquifer.md):
    well temperatures within 0.2 K, yearly recovery efficiencies within 0.02,
    thermal radius from the field (end of the first warm season, week 26,
    and at the end) within 20 % or one cell (R of one more cell)."""
    spec = demo_spec(DemoConfig(cell_size_m=20.0, weeks=104, write_mf6=False))
    mf6, emb = _mf6(spec, 104), EmbeddedAquifer(spec)
    sched = spec.schedule
    radii = []
    worst = 0.0
    for k in range(sched.n_periods):
        flows, temps = sched.period(k)
        a, b = mf6.step(flows, temps, sched.period_h), emb.step(flows, temps, sched.period_h)
        worst = max(worst, max(abs(a.well_temp_c[w] - b.well_temp_c[w]) for w in a.well_temp_c))
        if k + 1 in (26, 104):
            radii.append((mf6.metrics(), emb.metrics()))
    assert worst < 0.2, worst
    assert mf6.max_energy_balance_error < 1e-5
    cell_r = 20.0 / np.sqrt(np.pi)
    for mm, me in radii:
        for wid, a in mm.wells.items():
            b = me.wells[wid]
            assert len(a.recovery_efficiency_by_year) == len(b.recovery_efficiency_by_year)
            assert np.allclose(a.recovery_efficiency_by_year, b.recovery_efficiency_by_year, atol=0.02, rtol=0)
            ra, rb = a.thermal_radius_field_m, b.thermal_radius_field_m
            # one cell more or less changes R = sqrt(A / pi) by about cell²/(2 pi R)
            assert abs(ra - rb) <= max(0.2 * rb, cell_r**2 / max(rb, cell_r)), (wid, ra, rb)
    m_end, _ = radii[-1]
    assert all(len(w.recovery_efficiency_by_year) >= 1 for w in m_end.wells.values())
    w26 = radii[0][0].wells["b02_w"]
    assert w26.thermal_radius_field_m > 30.0  # a real plume, not an empty comparison


def _interacting(cell_m: float = 10.0):
    """Doublets a and b in a row; a's cold well 60 m from b's warm well (victim: a_c)."""
    return (
        Well("a_w", "a", 140.0, 200.0, kind="warm"),
        Well("a_c", "a", 240.0, 200.0, kind="cold"),
        Well("b_w", "b", 300.0, 200.0, kind="warm"),
        Well("b_c", "b", 400.0, 200.0, kind="cold"),
    )


@pytest.mark.mf6
def test_interacting_doublets_disturbance_at_the_victim_well():
    """Two doublets whose opposite wells are 60 m apart (b's warm well next to
    a's cold well), 540 m box, 10 m cells, 26 weeks of storage at 25 m³/h: the
    disturbance at a's cold well (its temperature with b operating minus
    without) agrees within 15 % of its size (and 0.1 K), and is a real one (> 0.1 K)."""
    wells = _interacting()
    n = 26
    sched = seasonal_schedule(wells, n_periods=n, flow_m3_per_h=25.0, periods_per_year=2 * n)
    spec = box_aquifer(540.0, 10.0, wells=wells, schedule=sched)
    alone_sched = Schedule(
        {w: q for w, q in sched.flows_m3_per_h.items() if w.startswith("a_")},
        {w: t for w, t in sched.inj_temp_c.items() if w.startswith("a_")},
        sched.period_h,
    )
    dist = {}
    for name, make in (("mf6", lambda s: _mf6(s, n)), ("embedded", EmbeddedAquifer)):
        both = make(spec).run(sched)[-1].well_temp_c["a_c"]
        alone = make(spec).run(alone_sched)[-1].well_temp_c["a_c"]
        dist[name] = both - alone
    assert dist["mf6"] > 0.1, dist  # b's warm plume reaches a's cold well
    assert abs(dist["mf6"] - dist["embedded"]) < max(0.1, 0.15 * dist["mf6"]), dist


@pytest.mark.mf6
def test_interaction_matrix_column_from_mf6_matches_embedded():
    """The interaction coefficients G [K/GJ] of b's warm well (column) from
    MODFLOW 6 unit-response runs and from the embedded model: 540 m box, 10 m
    cells, 100 000 m³ reference season: every entry within 3 % of the column's
    largest |G| (its own well), and the neighbour's entry within 15 %."""
    from aquifer.interaction import interaction_matrix

    wells = _interacting()
    spec = box_aquifer(540.0, 10.0, wells=wells)
    ids, g_emb = interaction_matrix(spec)
    ids_m, g_mf6 = interaction_matrix(spec, backend="mf6")
    assert ids == ids_m
    i, j = ids.index("b_w"), ids.index("a_c")
    col_e, col_m = g_emb[:, i], g_mf6[:, i]
    assert col_m[i] > 0 and col_m[j] > 0.01 * col_m[i]  # the victim well does see b's warm well
    assert np.abs(col_e - col_m).max() < 0.03 * abs(col_m[i]), (col_e, col_m)
    assert abs(col_e[j] - col_m[j]) < 0.15 * col_m[j]
    with pytest.raises(ConfigError):
        interaction_matrix(spec, backend="seawat")


@pytest.mark.mf6
def test_well_added_mid_run_restarts_exactly(tmp_path):
    """A doublet runs 6 weeks, then a second doublet is added (a restart of the
    MODFLOW 6 simulation at the period boundary from the current field) and
    all four run 6 more weeks. The restarted run equals one MODFLOW 6 run with
    the late wells declared from the start and idle for 6 weeks (< 1e-5 K),
    and the embedded backend, with the well added the same way, agrees within 0.3 K."""
    from aquifer.flopy_backend import run_mf6

    late = (Well("x_w", "x", 110.0, 230.0, kind="warm"), Well("x_c", "x", 190.0, 230.0, kind="cold"))
    n, k_add = 12, 6
    base = seasonal_schedule(DOUBLET, n_periods=n, flow_m3_per_h=25.0, periods_per_year=n)
    flows = dict(
        base.flows_m3_per_h, x_w=(0.0,) * k_add + (30.0,) * (n - k_add), x_c=(0.0,) * k_add + (-30.0,) * (n - k_add)
    )
    temps = dict(base.inj_temp_c, x_w=(16.0,) * n, x_c=(8.0,) * n)
    sched = Schedule(flows, temps, 168.0)  # the late doublet stores heat once it is there
    spec0 = box_aquifer(300.0, 10.0, wells=DOUBLET)
    live, emb = _mf6(spec0, n, workspace=tmp_path / "live"), EmbeddedAquifer(spec0)
    out_live, out_emb = [], []
    for k in range(n):
        if k == k_add:
            for w in late:
                live.add_well(w)
                emb.add_well(w)
        flows, temps = sched.period(k)
        known = {w.well_id for w in live.wells}
        flows = {w: q for w, q in flows.items() if w in known}
        temps = {w: t for w, t in temps.items() if w in known}
        out_live.append(live.step(flows, temps, 168.0))
        out_emb.append(emb.step(flows, temps, 168.0))
    assert live.restarts == 1 and len(live.wells) == 4
    ref = run_mf6(box_aquifer(300.0, 10.0, wells=DOUBLET + late), tmp_path / "ref", schedule=sched)
    for wid in ("w", "c", "x_w", "x_c"):
        got = np.array([r.well_temp_c[wid] for r in out_live[k_add:]])
        assert np.abs(got - ref.well_temp_c[wid][k_add:]).max() < 1e-5, wid
        assert np.abs(got - np.array([r.well_temp_c[wid] for r in out_emb[k_add:]])).max() < 0.3, wid
    assert len(live.well_history("x_w")["flow_m3_per_h"]) == n - k_add
    assert live.max_energy_balance_error < 1e-6
    assert live.metrics().wells["x_w"].injected_energy_gj > 0


@pytest.mark.mf6
def test_one_live_simulation_per_process():
    spec = box_aquifer(300.0, 30.0, wells=DOUBLET)
    first, second = _mf6(spec, 3), _mf6(spec, 3)
    first.step({"w": 10.0, "c": -10.0}, {"w": 16.0})
    with pytest.raises(AquiferError, match="one live MODFLOW 6 simulation per process"):
        second.step({"w": 10.0, "c": -10.0}, {"w": 16.0})
    first.close()
    second.step({"w": 10.0, "c": -10.0}, {"w": 16.0})  # free again after close()
    second.close()
