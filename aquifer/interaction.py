"""Interaction coefficients G[j, i] between wells from unit-response runs.

G[j, i] is the temperature change at well j [K] per unit of thermal energy
[GJ] stored at well i, computed with the embedded model (same grid, same
discretisation as :class:`aquifer.embedded.EmbeddedAquifer`):

1. Two storage seasons are simulated, one per well kind: in the *warm*
   season every warm well injects ``volume_m3`` over ``season_h`` and every
   cold well extracts at the same rate (the summer flow field of doublets);
   the *cold* season is the reverse.
2. In each season's flow field, well i of the injecting kind injects water
   1 K above ambient while every other well injects at ambient; since the
   transport equation is linear in ΔT for a given flow field, all wells of
   that kind are solved at once as independent right-hand sides of the same
   matrix (factorised once per season). Each column is exactly the
   unit-response run of well i alone in that flow field.
3. G[j, i] = sign_i * ΔT at well j at the end of the season / E_i, where
   E_i = rho_w c_w * volume_m3 * 1 K / 1e9 is the energy stored at well i
   and sign_i = +1 for a warm well, -1 for a cold well.

So G is a signed temperature change per GJ of (positive) stored energy: a
cold well cools its neighbours (G[j, i] <= 0), a warm well heats them
(G[j, i] >= 0). The coordinator uses G linearly,
disturbance_j = sum_i G[j, i] E_i with E_i >= 0 the energy held at well i
(c_w V |T - T_amb|), and bounds |disturbance_j|. The coefficient depends on
the reference volume (the flow field) but not on the temperature difference.
"""

from __future__ import annotations

import logging
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import scipy.sparse.linalg as spla

from aquifer.embedded import FlowSolver, TransportOperator, build_geometry, well_cells, well_terms
from aquifer.model import HOURS_PER_DAY, WELL_KINDS, AquiferSpec, Well
from grid.errors import ConfigError, require_range

__all__ = ["interaction_matrix", "DEFAULT_VOLUME_M3", "DEFAULT_SEASON_H", "BACKENDS"]

log = logging.getLogger(__name__)

#: Reference storage volume per well and season [m³] (order of Dutch systems, Bloemendal & Hartog 2018).
DEFAULT_VOLUME_M3 = 100_000.0
#: Storage season: 26 weekly periods [h].
DEFAULT_SEASON_H = 26 * 168.0
#: Models that can compute G.
BACKENDS = ("embedded", "mf6")


def interaction_matrix(
    spec: AquiferSpec,
    wells: Sequence[Well] | None = None,
    *,
    volume_m3: float = DEFAULT_VOLUME_M3,
    season_h: float = DEFAULT_SEASON_H,
    steps: int = 13,
    tvd: bool = True,
    backend: str = "embedded",
    workspace: str | Path | None = None,
) -> tuple[list[str], np.ndarray]:
    """(well ids, G [K per GJ], shape (n, n), G[j, i] = signed effect of i on j).

    ``wells`` defaults to ``spec.wells`` (pass candidate wells to evaluate a
    placement). ``steps`` implicit steps over the season; ``tvd`` applies the
    same TVD advection correction as the stepping model (once per step).
    ``backend``: "embedded" (default) or "mf6": the same unit-response runs
    in MODFLOW 6 (:func:`aquifer.flopy_backend.unit_responses_mf6`, the
    ``mf6`` executable, files in ``workspace`` or a temporary folder; TVD
    always), same query, same units.
    """
    wells = tuple(spec.wells if wells is None else wells)
    if not wells:
        raise ConfigError("wells", wells, "at least one well")
    volume_m3 = require_range("volume_m3", volume_m3, 0.0, None, low_open=True)
    season_h = require_range("season_h", season_h, 0.0, None, low_open=True)
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ConfigError("steps", steps, "an integer >= 1")
    if backend not in BACKENDS:
        raise ConfigError("backend", backend, "one of " + ", ".join(BACKENDS))
    spec = spec.with_wells(wells)  # validates positions and unique ids
    if backend == "mf6":
        return _interaction_mf6(spec, wells, volume_m3, season_h, steps, workspace)
    t0 = time.perf_counter()
    geom = build_geometry(spec)
    flow_solver = FlowSolver(geom)
    op = TransportOperator(geom)
    cells = [well_cells(spec, geom, w) for w in wells]
    ids = [w.well_id for w in wells]
    n = len(wells)
    q_d = volume_m3 / season_h * HOURS_PER_DAY  # m³/d
    dt_d = season_h / HOURS_PER_DAY / steps
    rc = geom.rho_c_w
    e_unit_gj = rc * volume_m3 * 1.0 / 1e9
    g = np.zeros((n, n))
    for kind in WELL_KINDS:
        sources = [k for k, w in enumerate(wells) if w.kind == kind]
        if not sources:
            continue
        q_cell, sink = well_terms(geom.n, cells, [q_d if w.kind == kind else -q_d for w in wells])
        _, flow, q_chd = flow_solver.solve(q_cell)
        mat, s_dt = op.matrix(dt_d, flow, sink + np.maximum(-q_chd, 0.0))
        lu = spla.splu(mat.tocsc(), permc_spec="MMD_AT_PLUS_A")
        src = np.zeros((geom.n, len(sources)))
        for col, k in enumerate(sources):
            c, wt = cells[k]
            np.add.at(src[:, col], c, rc * q_d * wt * 1.0)
        theta = np.zeros_like(src)
        for _ in range(steps):
            rhs = s_dt[:, None] * theta + src
            new = lu.solve(rhs)
            if tvd:
                corr = np.column_stack([op.tvd_source(flow, new[:, col]) for col in range(len(sources))])
                new = lu.solve(rhs + corr)
            theta = new
        # The response to a positive tracer is non-negative (maximum principle of
        # the upwind operator); the deferred TVD correction can leave values of
        # order -1e-6 K/GJ at the far edge of a plume, which are set to zero.
        theta = np.maximum(theta, 0.0)
        sign = 1.0 if kind == "warm" else -1.0
        for j in range(n):
            c, wt = cells[j]
            g[j, sources] = sign * (wt @ theta[c, :]) / e_unit_gj
    log.info("interaction matrix of %d wells on %d cells in %.2f s", n, geom.n, time.perf_counter() - t0)
    return ids, g


def _interaction_mf6(
    spec: AquiferSpec,
    wells: Sequence[Well],
    volume_m3: float,
    season_h: float,
    steps: int,
    workspace: str | Path | None,
) -> tuple[list[str], np.ndarray]:
    """G from MODFLOW 6 unit-response runs (one simulation per season kind)."""
    from aquifer.flopy_backend import unit_responses_mf6  # lazy: flopy

    t0 = time.perf_counter()
    geom = build_geometry(spec)
    cells = [well_cells(spec, geom, w) for w in wells]
    ids = [w.well_id for w in wells]
    n = len(wells)
    e_unit_gj = geom.rho_c_w * volume_m3 * 1.0 / 1e9
    q_h = volume_m3 / season_h
    g = np.zeros((n, n))
    with tempfile.TemporaryDirectory(prefix="aquifer-g-mf6-") as tmp:
        root = Path(workspace) if workspace is not None else Path(tmp)
        for kind in WELL_KINDS:
            resp = unit_responses_mf6(
                spec, wells, kind, q_m3_per_h=q_h, season_h=season_h, steps=steps, workspace=root / kind
            )
            sign = 1.0 if kind == "warm" else -1.0
            for i, w in enumerate(wells):
                if w.well_id not in resp:
                    continue
                theta = np.maximum(resp[w.well_id], 0.0)  # as the embedded path: TVD round-off below zero
                for j in range(n):
                    c, wt = cells[j]
                    g[j, i] = sign * float(wt @ theta[c]) / e_unit_gj
    log.info("interaction matrix of %d wells on %d cells from MODFLOW 6 in %.2f s", n, geom.n, time.perf_counter() - t0)
    return ids, g
