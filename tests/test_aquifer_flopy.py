"""MODFLOW 6 files through FloPy: (f) write and load back, (g) cross-check with mf6.

(g) needs the ``mf6`` executable and is skipped when it is not on PATH.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from aquifer.embedded import EmbeddedAquifer
from aquifer.flopy_backend import mf6_available
from aquifer.model import SECONDS_PER_DAY, Well, box_aquifer, seasonal_schedule
from grid.errors import AquiferError

WELLS = (Well("w", "b1", 110.0, 150.0, kind="warm"), Well("c", "b1", 190.0, 150.0, kind="cold"))


def _spec(cell_size_m: float = 30.0, periods: int = 4):
    sched = seasonal_schedule(WELLS, n_periods=periods, flow_m3_per_h=20.0, periods_per_year=periods)
    return box_aquifer(300.0, cell_size_m, wells=WELLS, schedule=sched, confining_above_m=(5.0,))


def _load(ws):
    import flopy

    return flopy.mf6.MFSimulation.load(sim_ws=str(ws), verbosity_level=0)


def test_f_written_files_load_back_with_gwf_and_gwe(tmp_path):
    """(f) 300 m box, 30 m cells, one confining layer above the aquifer, 4 weekly
    periods: the files load with MFSimulation.load and carry the model."""
    from aquifer.flopy_backend import to_flopy

    spec = _spec()
    to_flopy(spec, tmp_path / "mf6")
    assert (tmp_path / "mf6" / "mfsim.nam").is_file()
    sim = _load(tmp_path / "mf6")
    gwf, gwe = sim.get_model("gwf"), sim.get_model("gwe")
    assert (gwf.model_type, gwe.model_type) == ("gwf6", "gwe6")
    for model, packages in (
        (gwf, ("dis", "npf", "ic", "sto", "chd", "wel", "oc")),
        (gwe, ("dis", "ic", "adv", "cnd", "est", "ssm", "oc")),
    ):
        for name in packages:
            assert model.get_package(name) is not None, (model.name, name)
    exchanges = [tuple(str(v) for v in row) for row in sim.name_file.exchanges.get_data().tolist()]
    assert len(exchanges) == 1
    assert exchanges[0][0].upper() == "GWF6-GWE6" and exchanges[0][2:] == ("gwf", "gwe")

    # weekly stress periods with the model's substeps
    perioddata = sim.tdis.perioddata.get_data()
    assert sim.tdis.nper.get_data() == 4 and all(p[0] == 7.0 and p[1] >= 1 for p in perioddata)
    # layers: 5 m clay over the 20 m aquifer; clay nearly impermeable
    assert gwf.dis.nlay.get_data() == 2 and gwf.dis.top.get_data().max() == 5.0
    k = gwf.npf.k.get_data()
    assert k[1].min() == spec.properties.hydraulic_conductivity_m_per_d and k[0].max() < 1e-3
    assert int(np.max(gwf.npf.icelltype.get_data())) == 0  # confined
    # wells: injection temperature in the TEMPERATURE auxiliary, flows in m³/d
    rows = {r["boundname"]: r for r in gwf.wel.stress_period_data.get_data(0)}
    assert rows["w"]["q"] == pytest.approx(20.0 * 24.0) and rows["w"]["temperature"] == pytest.approx(16.0)
    assert rows["c"]["q"] == pytest.approx(-20.0 * 24.0)
    assert tuple(rows["w"]["cellid"]) == (1, 4, 3)  # aquifer layer, row counted from the north
    # heat transport settings
    assert gwe.adv.scheme.get_data().upper() == "TVD"
    assert gwe.cnd.ktw.get_data().ravel()[0] == pytest.approx(0.58 * SECONDS_PER_DAY)
    assert gwe.est.porosity.get_data()[1].ravel()[0] == pytest.approx(spec.properties.porosity)
    sources = {tuple(str(x).lower() for x in row) for row in gwe.ssm.sources.get_data().tolist()}
    assert {("wel", "aux", "temperature"), ("chd", "aux", "temperature")} <= sources


def test_flopy_is_imported_lazily():
    """Importing the aquifer library (the stepping model) must not import FloPy."""
    code = "import sys, aquifer.embedded, aquifer.flopy_backend, aquifer.interaction; print('flopy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.skipif(mf6_available() is not None, reason="mf6 is installed")
def test_run_mf6_without_executable_is_a_typed_error(tmp_path):
    from aquifer.flopy_backend import run_mf6

    with pytest.raises(AquiferError, match="not on PATH"):
        run_mf6(_spec(), tmp_path / "mf6")


@pytest.mark.mf6
def test_g_embedded_matches_mf6_well_temperatures(tmp_path):
    """(g) 300 m box, 10 m cells, a doublet 80 m apart, 8 weekly periods (4 storing,
    4 recovering): well temperatures at the end of every period agree with
    MODFLOW 6 (same TVD scheme and time steps) within 0.3 K."""
    from aquifer.flopy_backend import run_mf6

    sched = seasonal_schedule(WELLS, n_periods=8, flow_m3_per_h=30.0, periods_per_year=8)
    spec = box_aquifer(300.0, 10.0, wells=WELLS, schedule=sched)
    aq = EmbeddedAquifer(spec)
    embedded = {w.well_id: [] for w in WELLS}
    for res in aq.run():
        for wid, t in res.well_temp_c.items():
            embedded[wid].append(t)
    mf6 = run_mf6(spec, tmp_path / "mf6", substeps=aq.substeps)
    for wid, series in embedded.items():
        diff = np.abs(np.asarray(series) - mf6.well_temp_c[wid])
        assert diff.max() < 0.3, (wid, diff)
