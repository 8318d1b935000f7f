"""MODFLOW 6 backend: write the model description as a GWF + GWE simulation.

:func:`to_flopy` builds the simulation with FloPy and writes it;
:func:`run_mf6` also runs ``mf6`` (when it is on PATH) and reads heads and
temperatures back with FloPy's binary readers. FloPy is imported inside the
functions: it takes seconds to import, and processes that never write MF6
files must not pay for it.

Mapping of :class:`aquifer.model.AquiferSpec` (model units: m, day, J, °C):

* TDIS: one stress period per schedule period (``period_h / 24`` days,
  ``substeps`` time steps each); a single idle period without a schedule.
* GWF: DIS (confining beds above, aquifer layers, confining beds below;
  row 0 is the northern row, as MODFLOW counts), NPF (confined,
  ``icelltype = 0``), IC, STO (steady state in every period: the confined
  storage response time, S L² / T, is hours, much shorter than a week; the
  embedded solver makes the same choice), CHD on the outer ring of aquifer
  cells with a TEMPERATURE auxiliary at ambient, WEL with a TEMPERATURE
  auxiliary and the well id as boundname, OC.
* GWE: DIS, IC (ambient), ADV (TVD), CND (dispersivities, water and solid
  conductivities in J/(d m K)), EST (porosity, solid and water density and
  heat capacity), SSM (WEL and CHD temperatures), OC; GWF6-GWE6 exchange.
"""

from __future__ import annotations

import logging
import math
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from aquifer.embedded import DEFAULT_SUBSTEPS, build_geometry, well_cells
from aquifer.model import HOURS_PER_DAY, SECONDS_PER_DAY, AquiferSpec, Schedule
from grid.errors import AquiferError

if TYPE_CHECKING:  # pragma: no cover
    import flopy

__all__ = ["to_flopy", "run_mf6", "Mf6Result", "mf6_available", "GWF_NAME", "GWE_NAME"]

log = logging.getLogger(__name__)

GWF_NAME = "gwf"
GWE_NAME = "gwe"
WEL_NAME = "wel"
CHD_NAME = "chd"


def mf6_available() -> str | None:
    """Path of the ``mf6`` executable, or None when it is not on PATH."""
    return shutil.which("mf6")


def _cellid(spec: AquiferSpec, cell: int) -> tuple[int, int, int]:
    g = spec.grid
    k, rest = divmod(int(cell), g.ny * g.nx)
    i, j = divmod(rest, g.nx)
    return (k, g.ny - 1 - i, j)  # MODFLOW row 0 is the north edge


def _layer_values(spec: AquiferSpec, aquifer_value: float, confining_value: float) -> list[float]:
    g = spec.grid
    aq = set(g.aquifer_layers)
    return [aquifer_value if k in aq else confining_value for k in range(g.nlay)]


def to_flopy(
    spec: AquiferSpec,
    workspace: str | Path,
    *,
    schedule: Schedule | None = None,
    substeps: int = DEFAULT_SUBSTEPS,
    write: bool = True,
    exe_name: str = "mf6",
) -> "flopy.mf6.MFSimulation":
    """Build (and by default write) the MODFLOW 6 GWF + GWE simulation of ``spec``.

    ``schedule`` defaults to ``spec.schedule``. Returns the FloPy simulation;
    ``workspace/mfsim.nam`` is its name file.
    """
    import flopy  # lazy: slow to import

    schedule = schedule if schedule is not None else spec.schedule
    g, p, c = spec.grid, spec.properties, spec.confining
    ws = Path(workspace)
    ws.mkdir(parents=True, exist_ok=True)
    geom = build_geometry(spec)
    amb = p.ambient_temp_c

    if schedule is None or schedule.n_periods == 0:
        periods = [(168.0 / HOURS_PER_DAY, substeps, 1.0)]
        n_per = 1
    else:
        n_per = schedule.n_periods
        periods = [(schedule.period_h / HOURS_PER_DAY, substeps, 1.0)] * n_per

    sim = flopy.mf6.MFSimulation(sim_name=spec.name, sim_ws=str(ws), exe_name=exe_name, verbosity_level=0)
    flopy.mf6.ModflowTdis(sim, time_units="days", nper=n_per, perioddata=periods)

    # ---- flow ------------------------------------------------------------
    gwf = flopy.mf6.ModflowGwf(sim, modelname=GWF_NAME, save_flows=True)
    ims_gwf = flopy.mf6.ModflowIms(
        sim,
        filename=f"{GWF_NAME}.ims",
        complexity="SIMPLE",
        linear_acceleration="CG",
        inner_dvclose=1e-8,
        outer_dvclose=1e-8,
        inner_maximum=300,
        outer_maximum=50,
    )
    sim.register_ims_package(ims_gwf, [GWF_NAME])
    tops = g.layer_tops_m()
    botm = [t - dz for t, dz in zip(tops, g.layer_thicknesses_m())]
    dis_kw: dict[str, Any] = dict(
        length_units="meters",
        nlay=g.nlay,
        nrow=g.ny,
        ncol=g.nx,
        delr=g.cell_size_m,
        delc=g.cell_size_m,
        top=tops[0],
        botm=botm,
        xorigin=g.x_min_m,
        yorigin=g.y_min_m,
    )
    flopy.mf6.ModflowGwfdis(gwf, **dis_kw)
    flopy.mf6.ModflowGwfnpf(
        gwf,
        icelltype=0,
        k=_layer_values(spec, p.hydraulic_conductivity_m_per_d, c.hydraulic_conductivity_m_per_d),
        k33=_layer_values(spec, p.vertical_conductivity_m_per_d, c.hydraulic_conductivity_m_per_d),
        save_specific_discharge=True,
        save_flows=True,
    )
    flopy.mf6.ModflowGwfic(gwf, strt=spec.boundary.head_m)
    flopy.mf6.ModflowGwfsto(
        gwf,
        iconvert=0,
        ss=_layer_values(spec, p.specific_storage_per_m, p.specific_storage_per_m),
        sy=0.0,
        steady_state={0: True},
        save_flows=True,
    )
    chd_rows = [
        (_cellid(spec, cell), float(geom.chd_head[cell]), amb) for cell in np.flatnonzero(geom.chd)
    ]
    flopy.mf6.ModflowGwfchd(
        gwf,
        pname=CHD_NAME,
        auxiliary=["TEMPERATURE"],
        stress_period_data={0: chd_rows},
        save_flows=True,
    )
    cells = {w.well_id: well_cells(spec, geom, w) for w in spec.wells}
    wel_spd: dict[int, list] = {}
    for per in range(n_per):
        flows, temps = schedule.period(per) if schedule is not None and schedule.n_periods else ({}, {})
        rows = []
        for w in spec.wells:
            q_h = flows.get(w.well_id, 0.0)
            t_in = temps.get(w.well_id, amb) if q_h > 0 else amb
            wc, wt = cells[w.well_id]
            for cell, frac in zip(wc, wt):
                rows.append((_cellid(spec, cell), q_h * HOURS_PER_DAY * float(frac), float(t_in), w.well_id))
        wel_spd[per] = rows
    if spec.wells:
        flopy.mf6.ModflowGwfwel(
            gwf,
            pname=WEL_NAME,
            auxiliary=["TEMPERATURE"],
            boundnames=True,
            stress_period_data=wel_spd,
            save_flows=True,
        )
    flopy.mf6.ModflowGwfoc(
        gwf,
        head_filerecord=f"{GWF_NAME}.hds",
        budget_filerecord=f"{GWF_NAME}.cbc",
        saverecord=[("HEAD", "LAST"), ("BUDGET", "LAST")],
    )

    # ---- heat ------------------------------------------------------------
    gwe = flopy.mf6.ModflowGwe(sim, modelname=GWE_NAME, save_flows=True)
    ims_gwe = flopy.mf6.ModflowIms(
        sim,
        filename=f"{GWE_NAME}.ims",
        complexity="MODERATE",
        linear_acceleration="BICGSTAB",
        inner_dvclose=1e-8,
        outer_dvclose=1e-8,
        inner_maximum=300,
        outer_maximum=50,
    )
    sim.register_ims_package(ims_gwe, [GWE_NAME])
    flopy.mf6.ModflowGwedis(gwe, **dis_kw)
    flopy.mf6.ModflowGweic(gwe, strt=amb)
    flopy.mf6.ModflowGweadv(gwe, scheme="TVD")
    flopy.mf6.ModflowGwecnd(
        gwe,
        alh=p.dispersivity_long_m,
        alv=p.dispersivity_long_m,
        ath1=p.dispersivity_trans_m,
        ath2=p.dispersivity_trans_m,
        atv=p.dispersivity_trans_m,
        ktw=p.thermal_conductivity_water_w_per_m_k * SECONDS_PER_DAY,
        kts=_layer_values(
            spec, p.thermal_conductivity_solid_w_per_m_k * SECONDS_PER_DAY, c.thermal_conductivity_solid_w_per_m_k * SECONDS_PER_DAY
        ),
    )
    flopy.mf6.ModflowGweest(
        gwe,
        porosity=_layer_values(spec, p.porosity, c.porosity),
        heat_capacity_solid=_layer_values(spec, p.solid_heat_capacity_j_per_kg_k, c.solid_heat_capacity_j_per_kg_k),
        density_solid=_layer_values(spec, p.solid_density_kg_per_m3, c.solid_density_kg_per_m3),
        heat_capacity_water=p.water_heat_capacity_j_per_kg_k,
        density_water=p.water_density_kg_per_m3,
    )
    sources = [(CHD_NAME, "AUX", "TEMPERATURE")]
    if spec.wells:
        sources.append((WEL_NAME, "AUX", "TEMPERATURE"))
    flopy.mf6.ModflowGwessm(gwe, sources=sources)
    flopy.mf6.ModflowGweoc(
        gwe,
        temperature_filerecord=f"{GWE_NAME}.ucn",
        budget_filerecord=f"{GWE_NAME}.cbc",
        saverecord=[("TEMPERATURE", "LAST"), ("BUDGET", "LAST")],
    )
    flopy.mf6.ModflowGwfgwe(sim, exgtype="GWF6-GWE6", exgmnamea=GWF_NAME, exgmnameb=GWE_NAME)
    if write:
        sim.write_simulation(silent=True)
        log.info("wrote MODFLOW 6 simulation %s (%d periods, %d cells) to %s", spec.name, n_per, geom.n, ws)
    return sim


@dataclass(frozen=True)
class Mf6Result:
    """MODFLOW 6 output at the end of every period, in the embedded orientation.

    Arrays are (nper, nlay, ny, nx) with row 0 = south; ``well_temp_c`` maps
    well id -> per-period temperature at its cell(s) (flow-weighted) [°C].
    """

    head_m: np.ndarray
    temperature_c: np.ndarray
    well_temp_c: Mapping[str, np.ndarray]
    workspace: Path


def run_mf6(
    spec: AquiferSpec,
    workspace: str | Path,
    *,
    schedule: Schedule | None = None,
    substeps: int = DEFAULT_SUBSTEPS,
) -> Mf6Result:
    """Write, run ``mf6`` and read heads and temperatures back.

    Raises :class:`AquiferError` when ``mf6`` is not on PATH or the run fails.
    """
    exe = mf6_available()
    if exe is None:
        raise AquiferError("the MODFLOW 6 executable 'mf6' is not on PATH (the embedded backend needs none)")
    sim = to_flopy(spec, workspace, schedule=schedule, substeps=substeps, exe_name=exe)
    ok, out = sim.run_simulation(silent=True, report=True)
    if not ok:
        tail = "\n".join(str(line) for line in (out or [])[-10:])
        raise AquiferError(f"mf6 run failed in {workspace}:\n{tail}")
    gwf = sim.get_model(GWF_NAME)
    gwe = sim.get_model(GWE_NAME)
    head = np.asarray(gwf.output.head().get_alldata())
    temp = np.asarray(gwe.output.temperature().get_alldata())
    # MODFLOW rows run north to south; flip to row 0 = south
    head = head[:, :, ::-1, :]
    temp = temp[:, :, ::-1, :]
    geom = build_geometry(spec)
    flat = temp.reshape(temp.shape[0], -1)
    well_temp = {}
    for w in spec.wells:
        wc, wt = well_cells(spec, geom, w)
        well_temp[w.well_id] = flat[:, wc] @ wt
    if not (np.all(np.isfinite(temp)) and math.isfinite(float(head.sum()))):
        raise AquiferError("mf6 returned non-finite heads or temperatures")
    return Mf6Result(head_m=head, temperature_c=temp, well_temp_c=well_temp, workspace=Path(workspace))
