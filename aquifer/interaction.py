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

import dataclasses
import logging
import math
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from aquifer.embedded import FlowSolver, TransportOperator, build_geometry, well_cells, well_terms
from aquifer.model import HOURS_PER_DAY, WELL_KINDS, AquiferSpec, Well
from grid.errors import ConfigError, require_range
from grid.physics import PERIOD_H

__all__ = ["interaction_matrix", "SparseInteraction", "DEFAULT_VOLUME_M3", "DEFAULT_SEASON_H", "BACKENDS"]

log = logging.getLogger(__name__)

#: Reference storage volume per well and season [m³] (order of Dutch systems, Bloemendal & Hartog 2018).
DEFAULT_VOLUME_M3 = 100_000.0
#: Storage season: 26 weekly periods [h].
DEFAULT_SEASON_H = 26 * PERIOD_H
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
    reach_m: float | None = None,
) -> tuple[list[str], np.ndarray]:
    """(well ids, G [K per GJ], shape (n, n), G[j, i] = signed effect of i on j).

    ``wells`` defaults to ``spec.wells`` (pass candidate wells to evaluate a
    placement). ``steps`` implicit steps over the season; ``tvd`` applies the
    same TVD advection correction as the stepping model (once per step).
    ``backend``: "embedded" (default) or "mf6": the same unit-response runs
    in MODFLOW 6 (:func:`aquifer.flopy_backend.unit_responses_mf6`, the
    ``mf6`` executable, files in ``workspace`` or a temporary folder; TVD
    always), same query, same units. ``reach_m``: the thermal reach of
    :class:`SparseInteraction` (windowed unit responses, exactly zero beyond
    the reach; embedded only); None = the whole aquifer (dense).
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
        if reach_m is not None:
            raise ConfigError("reach_m", reach_m, "None with backend mf6 (windowed responses are embedded only)")
        return _interaction_mf6(spec, wells, volume_m3, season_h, steps, workspace)
    if reach_m is not None:
        return ids_of(wells), SparseInteraction(
            spec, reach_m, volume_m3=volume_m3, season_h=season_h, steps=steps, tvd=tvd
        ).update(wells)
    t0 = time.perf_counter()
    ids = ids_of(wells)
    n = len(wells)
    g = np.zeros((n, n))
    n_cells = 0
    for kind in WELL_KINDS:
        sources = [k for k, w in enumerate(wells) if w.kind == kind]
        if not sources:
            continue
        g[:, sources], n_cells = _season_columns(spec, wells, kind, sources, volume_m3, season_h, steps, tvd)
    log.info("interaction matrix of %d wells on %d cells in %.2f s", n, n_cells, time.perf_counter() - t0)
    return ids, g


def ids_of(wells: Sequence[Well]) -> list[str]:
    return [w.well_id for w in wells]


def _season_columns(
    spec: AquiferSpec,
    wells: Sequence[Well],
    kind: str,
    sources: list[int],
    volume_m3: float,
    season_h: float,
    steps: int,
    tvd: bool,
) -> tuple[np.ndarray, int]:
    """G[:, sources] (rows: every well of ``wells``) of the ``kind`` season, and the cell count.

    Every well of ``wells`` pumps (injecting if of ``kind``, else extracting) on
    ``spec``'s grid; the sources' unit responses are independent right-hand
    sides of the same matrix (factorised once).
    """
    spec = spec.with_wells(wells)
    geom = build_geometry(spec)
    flow_solver = FlowSolver(geom)
    op = TransportOperator(geom)
    cells = [well_cells(spec, geom, w) for w in wells]
    n = len(wells)
    q_d = volume_m3 / season_h * HOURS_PER_DAY  # m³/d
    dt_d = season_h / HOURS_PER_DAY / steps
    rc = geom.rho_c_w
    e_unit_gj = rc * volume_m3 * 1.0 / 1e9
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
    out = np.zeros((n, len(sources)))
    for j in range(n):
        c, wt = cells[j]
        out[j, :] = sign * (wt @ theta[c, :]) / e_unit_gj
    return out, geom.n


@dataclasses.dataclass(frozen=True)
class _Column:
    """One well's column: the neighbours it was computed with (ids, in order) and G[neighbour, well]."""

    neighbours: tuple[str, ...]
    values: np.ndarray


class SparseInteraction:
    """G computed column by column on windows, incrementally, and sparse.

    **Reach.** Well i's coefficient on well j is exactly zero when the two
    are farther apart than ``reach_m`` (the scenario states it as a multiple
    of the design thermal radius, ``aquifer.interaction_reach_factor``).
    Within the reach, column i is the unit response of well i (as in
    :func:`interaction_matrix`) on a window of the grid: the cells within
    ``reach_m`` + :data:`WINDOW_MARGIN_CELLS` cells of well i (clipped to the
    aquifer), with the aquifer's constant-head edges at the window's edges,
    and with every well within ``reach_m`` of well i pumping its season's
    flow (its *neighbours*). A heat plume of one season travels about one
    thermal radius, so a reach of a few radii loses nothing above the
    threshold the tests state (``tests/test_aquifer_interaction.py``). When
    the window covers the whole aquifer and every well is a neighbour, the
    column is the dense computation's (to rounding: one right-hand side instead of a batch).

    **Incremental.** A column depends only on the well's neighbours, so
    :meth:`update` with a longer well list computes the new wells' columns
    and those of the existing wells that have a new well within their reach
    (its pumping changes their flow field, and it adds a row); every other
    column is kept as it was. The result equals a full recomputation
    (``update`` on a fresh object) exactly. The cost of an update is linear
    in the new wells for a fixed neighbourhood size, and a column's cost
    does not grow with the city (its window has a fixed size).
    """

    #: cells added around the reach on each side of a window
    WINDOW_MARGIN_CELLS = 2

    def __init__(
        self,
        spec: AquiferSpec,
        reach_m: float,
        *,
        volume_m3: float = DEFAULT_VOLUME_M3,
        season_h: float = DEFAULT_SEASON_H,
        steps: int = 13,
        tvd: bool = True,
    ) -> None:
        self.spec = spec
        self.reach_m = require_range("reach_m", reach_m, 0.0, None, low_open=True)
        self.volume_m3 = volume_m3
        self.season_h = season_h
        self.steps = steps
        self.tvd = tvd
        self.columns: dict[str, _Column] = {}
        #: well ids whose column the last update computed
        self.last_computed: list[str] = []
        self.last_update_s = 0.0
        self.columns_computed = 0

    def neighbours(self, wells: Sequence[Well], i: int) -> list[int]:
        """Indices (in ``wells`` order) of the wells within the reach of well i, i included."""
        w = wells[i]
        r2 = self.reach_m**2
        return [k for k, o in enumerate(wells) if (o.x_m - w.x_m) ** 2 + (o.y_m - w.y_m) ** 2 <= r2]

    def window(self, well: Well) -> AquiferSpec:
        """The grid window of a well's column (aligned with the aquifer's cells)."""
        g = self.spec.grid
        cell = g.cell_size_m
        half = self.reach_m + self.WINDOW_MARGIN_CELLS * cell
        ix0 = max(0, math.floor((well.x_m - half - g.x_min_m) / cell))
        ix1 = min(g.nx, math.ceil((well.x_m + half - g.x_min_m) / cell))
        iy0 = max(0, math.floor((well.y_m - half - g.y_min_m) / cell))
        iy1 = min(g.ny, math.ceil((well.y_m + half - g.y_min_m) / cell))
        if (ix0, ix1, iy0, iy1) == (0, g.nx, 0, g.ny):
            return self.spec
        grid = dataclasses.replace(
            g,
            nx=max(ix1 - ix0, 3),
            ny=max(iy1 - iy0, 3),
            x_min_m=g.x_min_m + ix0 * cell,
            y_min_m=g.y_min_m + iy0 * cell,
        )
        return dataclasses.replace(self.spec, grid=grid, wells=())

    def _column(self, wells: Sequence[Well], i: int, neigh: list[int]) -> np.ndarray:
        local = [wells[k] for k in neigh]
        src = neigh.index(i)
        col, _ = _season_columns(
            self.window(wells[i]),
            local,
            wells[i].kind,
            [src],
            self.volume_m3,
            self.season_h,
            self.steps,
            self.tvd,
        )
        return col[:, 0]

    def update(self, wells: Sequence[Well]) -> np.ndarray:
        """G of ``wells`` (dense array, zeros beyond the reach), reusing every column still valid."""
        t0 = time.perf_counter()
        wells = tuple(wells)
        self.spec.with_wells(wells)  # validates positions and unique ids
        ids = ids_of(wells)
        index = {w: k for k, w in enumerate(ids)}
        self.last_computed = []
        for i, w in enumerate(wells):
            neigh = self.neighbours(wells, i)
            key = tuple(ids[k] for k in neigh)
            old = self.columns.get(w.well_id)
            if old is None or old.neighbours != key:
                self.columns[w.well_id] = _Column(key, self._column(wells, i, neigh))
                self.last_computed.append(w.well_id)
        for gone in set(self.columns) - set(ids):
            del self.columns[gone]
        self.columns_computed += len(self.last_computed)
        g = np.zeros((len(wells), len(wells)))
        for i, wid in enumerate(ids):
            col = self.columns[wid]
            g[[index[x] for x in col.neighbours], i] = col.values
        self.last_update_s = time.perf_counter() - t0
        log.info(
            "interaction: %d of %d columns computed (reach %.0f m) in %.2f s",
            len(self.last_computed),
            len(wells),
            self.reach_m,
            self.last_update_s,
        )
        return g

    def sparse(self, wells: Sequence[Well]) -> sp.csr_matrix:
        """:meth:`update` as a sparse matrix."""
        return sp.csr_matrix(self.update(wells))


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
