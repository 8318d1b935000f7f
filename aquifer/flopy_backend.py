"""MODFLOW 6 backend: write the model description as a GWF + GWE simulation.

:func:`to_flopy` builds the simulation with FloPy and writes it;
:func:`run_mf6` also runs ``mf6`` (when it is on PATH) and reads heads and
temperatures back with FloPy's binary readers. FloPy is imported inside the
functions: it takes seconds to import, and processes that never write MF6
files must not pay for it.

Mapping of :class:`aquifer.model.AquiferSpec` (model units: m, day, J, °C):

* TDIS: one stress period per schedule period (``period_h / 24`` days,
  ``substeps`` time steps each); without a schedule ``n_periods`` idle
  periods (every well listed at zero flow, for the live backend
  :mod:`aquifer.mf6_live`, which sets rates and temperatures through the API).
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
* :func:`unit_responses_mf6`: one GWF and one GWE per injecting well (the
  interaction coefficients from MODFLOW 6, :mod:`aquifer.interaction`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from aquifer.embedded import DEFAULT_SUBSTEPS, build_geometry, well_cells
from aquifer.model import HOURS_PER_DAY, SECONDS_PER_DAY, AquiferSpec, Schedule, Well
from grid.errors import AquiferError
from grid.physics import PERIOD_H
from grid.runtime.mf6_locate import INSTALL_HINT, locate_mf6

if TYPE_CHECKING:  # pragma: no cover
    import flopy

__all__ = ["to_flopy", "run_mf6", "Mf6Result", "mf6_available", "unit_responses_mf6", "GWF_NAME", "GWE_NAME"]

log = logging.getLogger(__name__)

GWF_NAME = "gwf"
GWE_NAME = "gwe"
WEL_NAME = "wel"
CHD_NAME = "chd"


def mf6_available() -> str | None:
    """Path of the ``mf6`` executable (``MF6_EXE``, else PATH), or None (:mod:`grid.runtime.mf6_locate`)."""
    return locate_mf6().exe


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
    n_periods: int | None = None,
    period_h: float = PERIOD_H,
    strt_temp_c: np.ndarray | None = None,
    strt_head_m: np.ndarray | None = None,
) -> flopy.mf6.MFSimulation:
    """Build (and by default write) the MODFLOW 6 GWF + GWE simulation of ``spec``.

    ``schedule`` defaults to ``spec.schedule``. Without a schedule the
    simulation has ``n_periods`` (default 1) periods of ``period_h`` with
    every well of the spec listed at zero flow (the live backend,
    :mod:`aquifer.mf6_live`, sets rates and temperatures through the API).
    ``strt_temp_c`` / ``strt_head_m``: initial temperatures / heads, shape
    (nlay, ny, nx), row 0 = south (default ambient / ``boundary.head_m``).
    Returns the FloPy simulation; ``workspace/mfsim.nam`` is its name file.
    """
    schedule = schedule if schedule is not None else spec.schedule
    amb = spec.properties.ambient_temp_c
    if schedule is not None and schedule.n_periods:
        n_per, per_h = schedule.n_periods, schedule.period_h
    else:
        schedule = None
        n_per, per_h = (1 if n_periods is None else int(n_periods)), float(period_h)
    if n_per < 1:
        raise AquiferError(f"a MODFLOW 6 simulation needs at least one period (got {n_per})")
    geom = build_geometry(spec)
    cells = {w.well_id: well_cells(spec, geom, w) for w in spec.wells}
    wel_spd: dict[int, list[Any]] = {}
    for per in range(n_per if schedule is not None else 1):
        flows, temps = schedule.period(per) if schedule is not None else ({}, {})
        rows = []
        for w in spec.wells:
            q_h = flows.get(w.well_id, 0.0)
            t_in = temps.get(w.well_id, amb) if q_h > 0 else amb
            wc, wt = cells[w.well_id]
            for cell, frac in zip(wc, wt):
                rows.append((_cellid(spec, cell), q_h * HOURS_PER_DAY * float(frac), float(t_in), w.well_id))
        wel_spd[per] = rows
    strt = amb if strt_temp_c is None else _mf6_array(spec, strt_temp_c, "strt_temp_c")
    sim, _ = _build(
        spec,
        workspace,
        n_per,
        per_h,
        substeps,
        wel_spd,
        ["TEMPERATURE"],
        [(GWE_NAME, "TEMPERATURE", strt)],
        exe_name=exe_name,
        strt_head=None if strt_head_m is None else _mf6_array(spec, strt_head_m, "strt_head_m"),
    )
    if write:
        sim.write_simulation(silent=True)
        log.info("wrote MODFLOW 6 simulation %s (%d periods, %d cells) to %s", spec.name, n_per, geom.n, workspace)
    return sim


def _mf6_array(spec: AquiferSpec, arr: np.ndarray, name: str) -> np.ndarray:
    """A (nlay, ny, nx) array with row 0 = south in MODFLOW order (row 0 = north)."""
    g = spec.grid
    a = np.asarray(arr, dtype=float)
    if a.shape != (g.nlay, g.ny, g.nx) or not np.all(np.isfinite(a)):
        raise AquiferError(f"{name}: a finite array of shape {(g.nlay, g.ny, g.nx)} (got {a.shape})")
    return np.ascontiguousarray(a[:, ::-1, :])


def _build(
    spec: AquiferSpec,
    workspace: str | Path,
    n_per: int,
    period_h: float,
    substeps: int,
    wel_spd: Mapping[int, list[Any]],
    wel_aux: list[str],
    gwe_models: list[tuple[str, str, Any]],
    *,
    exe_name: str = "mf6",
    strt_head: Any = None,
) -> tuple[flopy.mf6.MFSimulation, Any]:
    """One GWF and one GWE per ``gwe_models`` entry (name, WEL auxiliary its SSM
    reads, initial temperature), all GWE models in one IMS solution."""
    import flopy  # lazy: slow to import

    ws = Path(workspace)
    ws.mkdir(parents=True, exist_ok=True)
    periods = [(period_h / HOURS_PER_DAY, substeps, 1.0)] * n_per

    sim = flopy.mf6.MFSimulation(sim_name=spec.name, sim_ws=str(ws), exe_name=exe_name, verbosity_level=0)
    flopy.mf6.ModflowTdis(sim, time_units="days", nper=n_per, perioddata=periods)
    dis_kw = _dis_kw(spec)
    _build_flow(sim, spec, dis_kw, wel_spd, wel_aux, strt_head)
    wells = any(wel_spd.values())
    gwes = [_build_heat(sim, spec, dis_kw, name, aux, strt, wells) for name, aux, strt in gwe_models]
    return sim, gwes


def _dis_kw(spec: AquiferSpec) -> dict[str, Any]:
    """The discretisation of the flow and the heat models (one DIS package each)."""
    g = spec.grid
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
    return dis_kw


def _build_flow(
    sim: Any,
    spec: AquiferSpec,
    dis_kw: dict[str, Any],
    wel_spd: Mapping[int, list[Any]],
    wel_aux: list[str],
    strt_head: Any,
) -> Any:
    """The GWF model: discretisation, conductivity, storage, the constant heads and the wells."""
    import flopy  # lazy: slow to import

    p, c = spec.properties, spec.confining
    geom = build_geometry(spec)
    amb = p.ambient_temp_c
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
    flopy.mf6.ModflowGwfdis(gwf, **dis_kw)
    flopy.mf6.ModflowGwfnpf(
        gwf,
        icelltype=0,
        k=_layer_values(spec, p.hydraulic_conductivity_m_per_d, c.hydraulic_conductivity_m_per_d),
        k33=_layer_values(spec, p.vertical_conductivity_m_per_d, c.hydraulic_conductivity_m_per_d),
        save_specific_discharge=True,
        save_flows=True,
    )
    flopy.mf6.ModflowGwfic(gwf, strt=spec.boundary.head_m if strt_head is None else strt_head)
    flopy.mf6.ModflowGwfsto(
        gwf,
        iconvert=0,
        ss=_layer_values(spec, p.specific_storage_per_m, p.specific_storage_per_m),
        sy=0.0,
        steady_state={0: True},
        save_flows=True,
    )
    chd_rows = [(_cellid(spec, cell), float(geom.chd_head[cell]), amb) for cell in np.flatnonzero(geom.chd).tolist()]
    flopy.mf6.ModflowGwfchd(
        gwf,
        pname=CHD_NAME,
        auxiliary=["TEMPERATURE"],
        stress_period_data={0: chd_rows},
        save_flows=True,
    )
    if any(wel_spd.values()):
        flopy.mf6.ModflowGwfwel(
            gwf,
            pname=WEL_NAME,
            auxiliary=list(wel_aux),
            boundnames=True,
            stress_period_data=dict(wel_spd),
            save_flows=True,
        )
    save = "LAST"
    flopy.mf6.ModflowGwfoc(
        gwf,
        head_filerecord=f"{GWF_NAME}.hds",
        budget_filerecord=f"{GWF_NAME}.cbc",
        saverecord=[("HEAD", save), ("BUDGET", save)],
    )
    return gwf


def _build_heat(
    sim: Any, spec: AquiferSpec, dis_kw: dict[str, Any], name: str, aux: str, strt: Any, wells: bool
) -> Any:
    """One GWE model (``aux``: the WEL auxiliary its SSM reads, when there are ``wells``), its exchange
    with the flow and its own IMS solution."""
    import flopy  # lazy: slow to import

    p, c = spec.properties, spec.confining
    save = "LAST"
    gwe = flopy.mf6.ModflowGwe(sim, modelname=name, save_flows=True)
    flopy.mf6.ModflowGwedis(gwe, **dis_kw)
    flopy.mf6.ModflowGweic(gwe, strt=strt)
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
            spec,
            p.thermal_conductivity_solid_w_per_m_k * SECONDS_PER_DAY,
            c.thermal_conductivity_solid_w_per_m_k * SECONDS_PER_DAY,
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
    if wells:
        sources.append((WEL_NAME, "AUX", aux))
    flopy.mf6.ModflowGwessm(gwe, sources=sources)
    flopy.mf6.ModflowGweoc(
        gwe,
        temperature_filerecord=f"{name}.ucn",
        budget_filerecord=f"{name}.cbc",
        saverecord=[("TEMPERATURE", save), ("BUDGET", save)],
    )
    flopy.mf6.ModflowGwfgwe(sim, exgtype="GWF6-GWE6", exgmnamea=GWF_NAME, exgmnameb=name, filename=f"{name}.gwfgwe")
    # one IMS per GWE model (FloPy 3.11 writes only the first model of a
    # solution registered with several; separate solutions are as exact)
    ims_gwe = flopy.mf6.ModflowIms(
        sim,
        filename=f"{name}.ims",
        complexity="MODERATE",
        linear_acceleration="BICGSTAB",
        inner_dvclose=1e-8,
        outer_dvclose=1e-8,
        inner_maximum=300,
        outer_maximum=50,
    )
    sim.register_ims_package(ims_gwe, [name])
    return gwe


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
    paths = locate_mf6()
    exe = paths.exe
    if exe is None:
        raise AquiferError(f"{paths.exe_problem} (the embedded backend needs none); {INSTALL_HINT}")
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


def unit_responses_mf6(
    spec: AquiferSpec,
    wells: Sequence[Well],
    kind: str,
    *,
    q_m3_per_h: float,
    season_h: float,
    steps: int,
    workspace: str | Path,
) -> dict[str, np.ndarray]:
    """ΔT field [K] (embedded order) at the end of one storage season per source well.

    The season's flow field: wells of ``kind`` inject ``q_m3_per_h``, the
    others extract it. One GWF and one GWE model per injecting well (its own
    WEL temperature auxiliary: ambient + 1 K at that well, ambient at every
    other well), all in one simulation run by the ``mf6`` executable, so it
    runs beside a live :class:`aquifer.mf6_live.Mf6Aquifer` of the same process.
    """
    paths = locate_mf6()
    if paths.exe is None:
        raise AquiferError(f"{paths.exe_problem}; {INSTALL_HINT}")
    spec = spec.with_wells(tuple(wells))
    amb = spec.properties.ambient_temp_c
    geom = build_geometry(spec)
    sources = [w for w in wells if w.kind == kind]
    if not sources:
        return {}
    aux = [f"T{k}" for k in range(len(sources))]
    rows = []
    for w in wells:
        q_d = (q_m3_per_h if w.kind == kind else -q_m3_per_h) * HOURS_PER_DAY
        wc, wt = well_cells(spec, geom, w)
        temps = [amb + 1.0 if w.well_id == s.well_id else amb for s in sources]
        for cell, frac in zip(wc, wt):
            rows.append((_cellid(spec, cell), q_d * float(frac), *temps, w.well_id))
    gwe_models = [(f"t{k}", aux[k], amb) for k in range(len(sources))]
    sim, gwes = _build(spec, workspace, 1, season_h, steps, {0: rows}, aux, gwe_models, exe_name=paths.exe)
    sim.write_simulation(silent=True)
    ok, out = sim.run_simulation(silent=True, report=True)
    if not ok:
        tail = "\n".join(str(line) for line in (out or [])[-10:])
        raise AquiferError(f"mf6 unit-response run failed in {workspace}:\n{tail}")
    result = {}
    for s, gwe in zip(sources, gwes):
        t = np.asarray(gwe.output.temperature().get_data())  # last time, (nlay, nrow, ncol), row 0 = north
        result[s.well_id] = (t[:, ::-1, :] - amb).ravel()
    return result
