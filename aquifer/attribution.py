"""The source-attributed ΔT field on windows: each source group carried only near its wells.

:class:`aquifer.embedded.EmbeddedAquifer` can split its ΔT field by where the
heat came from (one *source group* per building and well kind in the
service). Carried on the whole grid, that is one transport right-hand side
of every cell per group: groups x cells, quadratic in the city's size. With
a thermal reach (``aquifer.interaction_reach_factor`` x R_th, the reach of
:class:`aquifer.interaction.SparseInteraction`), only the wells within the
reach of a group's wells can be disturbed by it, so :class:`WindowedAttribution`
carries a group's part only on its *window*: every cell (all layers) whose
column is within ``reach_m`` + :data:`WindowedAttribution.MARGIN_CELLS`
cells of the column of one of the group's wells (a disc around each well,
clipped to the grid). Every well within the reach of a group's well lies
inside that group's window.

Each part obeys the same implicit transport as the field (the same matrix,
restricted to the window; the part is zero outside it, so heat of the part
that reaches the window's edge leaves it), with the TVD limiter evaluated on
the summed parts and split over them exactly as
:meth:`aquifer.transport.TransportOperator.tvd_source_split` does. The
windows of all groups are solved as one block-diagonal system, with the
field's solver: Jacobi-preconditioned BiCGSTAB started from the parts'
previous values (the default, "krylov"), or one sparse LU per period (each
block in its minimum-degree order, computed when the windows change, i.e.
when wells are added, once per distinct window shape, reused by every
substep and TVD pass; "direct"). Its cost is
linear in the groups for a fixed reach. When every window covers the whole
grid, the parts equal the full attribution's to the solver's tolerance.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from aquifer.linsolve import bicgstab_jacobi
from aquifer.model import HOURS_PER_DAY
from grid.errors import ConfigError, require_range

if TYPE_CHECKING:
    from aquifer.transport import Geometry, TransportOperator

__all__ = ["WindowedAttribution", "AttributedWell"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AttributedWell:
    """What the windows need of a well: its position [m], cells, flow split and source group index."""

    x_m: float
    y_m: float
    cells: np.ndarray
    weights: np.ndarray
    group: int


class WindowedAttribution:
    """The parts of the ΔT field by source group, each on its window (see the module doc).

    ``op``: the field's transport operator (its grid and its fixed CSR
    pattern); ``x_centres_m`` (nx,) and ``y_centres_m`` (ny,): the grid's cell
    centres; ``groups``: the group labels (index = group); ``wells``: every well;
    ``solver``: "krylov" or "direct" (the field's, see :meth:`step`).
    """

    #: cells added around the reach (as :attr:`aquifer.interaction.SparseInteraction.WINDOW_MARGIN_CELLS`)
    MARGIN_CELLS = 2
    #: distinct block patterns whose order is kept
    MAX_ORDERS = 256

    def __init__(
        self,
        op: TransportOperator,
        x_centres_m: np.ndarray,
        y_centres_m: np.ndarray,
        reach_m: float,
        groups: Sequence[str],
        wells: Mapping[str, AttributedWell],
        *,
        solver: str = "krylov",
    ) -> None:
        if solver not in ("direct", "krylov"):
            raise ConfigError("solver", solver, "one of direct, krylov")
        self.solver = solver
        self.geom: Geometry = op.geom
        self._pattern = (np.asarray(op._indptr, dtype=np.int64), np.asarray(op._indices, dtype=np.int64))
        self.reach_m = require_range("attribution_reach_m", reach_m, 0.0, None, low_open=True)
        self._xc = np.asarray(x_centres_m, dtype=float)
        self._yc = np.asarray(y_centres_m, dtype=float)
        self.groups: tuple[str, ...] = ()
        self.wells: dict[str, AttributedWell] = {}
        # layout (natural order): gidx[r] global cell of local cell r, blk[r] its group
        self._keys = np.zeros(0, dtype=np.int64)
        self._pos = np.zeros(0, dtype=np.int64)
        self._dirty = True
        self.x = np.zeros(0)  # the parts, stored in the solver's order (self._pos)
        self.last_layout_s = 0.0
        self.layouts = 0
        self._orders: dict[tuple[int, int, int], np.ndarray] = {}
        self.update(groups, wells)

    # -- pickling (the service's checkpoint) ----------------------------------
    #: what the layout derives from the groups and wells (rebuilt after unpickling)
    _DERIVED = (
        "gidx",
        "blk",
        "_mat_src",
        "_mat_indices",
        "_mat_indptr",
        "_face",
        "_face_a",
        "_face_b",
        "_read_w",
        "_read_b",
        "_read_loc",
        "_read_wt",
        "_src_loc",
        "_well_index",
        "_orders",
    )

    def __getstate__(self) -> dict[str, Any]:
        """The parts in the natural order of their windows, without the derived layout (the
        next use lays the same windows out again, so the values come back exactly)."""
        state = {k: v for k, v in self.__dict__.items() if k not in self._DERIVED}
        if not self._dirty:
            state["x"] = self.x[self._pos]
            state["_pos"] = np.arange(self._keys.size, dtype=np.int64)
        state["_dirty"] = True
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._orders = {}

    # -- layout -------------------------------------------------------------
    @property
    def cells(self) -> int:
        """Cells carried over all windows (the size of the block system)."""
        self._ensure_layout()
        return int(self.gidx.size)

    def update(self, groups: Sequence[str], wells: Mapping[str, AttributedWell]) -> None:
        """New groups or wells: recompute the windows, keeping each part's values inside its new window.

        Groups keep their index (new ones are appended). A window only grows
        when wells are added, so no value is dropped.
        """
        groups = tuple(groups)
        if groups[: len(self.groups)] != self.groups:
            raise ConfigError("groups", groups, f"the previous groups {self.groups} followed by new ones")
        for wid, w in wells.items():
            if not 0 <= w.group < len(groups):
                raise ConfigError(f"wells[{wid}].group", w.group, f"a group index below {len(groups)}")
        self.groups = groups
        self.wells = dict(wells)
        self._dirty = True  # laid out when next needed: a doublet's two wells, or a city's, at once

    def _ensure_layout(self) -> None:
        if not self._dirty:
            return
        old_keys = self._keys
        old_nat = self.x[self._pos] if old_keys.size else np.zeros(0)
        t0 = time.perf_counter()
        self._layout()
        nat = np.zeros(self._keys.size)
        if old_keys.size:
            at = np.minimum(np.searchsorted(old_keys, self._keys), old_keys.size - 1)
            hit = old_keys[at] == self._keys
            nat[hit] = old_nat[at[hit]]
        self.x = np.zeros_like(nat)
        self.x[self._pos] = nat
        self._dirty = False
        self.last_layout_s = time.perf_counter() - t0
        self.layouts += 1
        log.debug(
            "attribution windows: %d groups on %d cells (%.1f x the grid) in %.3f s",
            len(self.groups),
            self.gidx.size,
            self.gidx.size / max(self.geom.n, 1),
            self.last_layout_s,
        )

    def _window_columns(self, members: list[AttributedWell]) -> np.ndarray:
        """Sorted 2-D column indices (i * nx + j) of the window of a group's wells."""
        g = self.geom
        if not members:
            return np.zeros(0, dtype=np.int64)
        rad = self.reach_m + self.MARGIN_CELLS * g.dx
        cols = np.zeros(g.ny * g.nx, dtype=bool)
        for w in members:
            # the disc around the well's column (integer offsets: every window of an
            # unclipped single well has the same shape)
            wj = int(np.clip(np.searchsorted(self._xc + 0.5 * g.dx, w.x_m), 0, g.nx - 1))
            wi = int(np.clip(np.searchsorted(self._yc + 0.5 * g.dx, w.y_m), 0, g.ny - 1))
            span = int(math.ceil(rad / g.dx))
            i0, i1 = max(0, wi - span), min(g.ny, wi + span + 1)
            j0, j1 = max(0, wj - span), min(g.nx, wj + span + 1)
            di = (np.arange(i0, i1) - wi)[:, None]
            dj = (np.arange(j0, j1) - wj)[None, :]
            inside = (di * di + dj * dj) * g.dx * g.dx <= rad * rad
            block = cols.reshape(g.ny, g.nx)[i0:i1, j0:j1]
            block |= inside
        return np.flatnonzero(cols)

    def _layout(self) -> None:
        g = self.geom
        n, nxy = g.n, g.ny * g.nx
        members: list[list[AttributedWell]] = [[] for _ in self.groups]
        for w in self.wells.values():
            members[w.group].append(w)
        per_group = []
        for k in range(len(self.groups)):
            c2 = self._window_columns(members[k])
            per_group.append((np.arange(g.nlay)[:, None] * nxy + c2[None, :]).ravel())
        sizes = np.array([c.size for c in per_group], dtype=np.int64)
        gidx = np.concatenate(per_group) if per_group else np.zeros(0, dtype=np.int64)
        blk = np.repeat(np.arange(len(self.groups), dtype=np.int64), sizes)
        self.gidx = gidx.astype(np.int64)
        self.blk = blk
        self._keys = blk * n + self.gidx  # ascending: groups in order, cells sorted within a group
        nw = gidx.size
        local = self._local

        # the transport matrix's fixed CSR pattern restricted to each window
        indptr, indices = self._pattern
        starts, counts = indptr[gidx], indptr[gidx + 1] - indptr[gidx]
        row = np.repeat(np.arange(nw, dtype=np.int64), counts)
        first = np.repeat(np.cumsum(counts) - counts, counts)
        entry = np.repeat(starts, counts) + (np.arange(row.size) - first)
        col = local(blk[row], indices[entry])
        keep = col >= 0
        row, col, entry = row[keep], col[keep], entry[keep]
        # faces with both cells in the same window (TVD correction)
        fa, fb = g.face_a, g.face_b
        order = np.argsort(fa, kind="stable")
        fptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(fa, minlength=n), out=fptr[1:])
        fstarts, fcounts = fptr[gidx], fptr[gidx + 1] - fptr[gidx]
        frow = np.repeat(np.arange(nw, dtype=np.int64), fcounts)
        ffirst = np.repeat(np.cumsum(fcounts) - fcounts, fcounts)
        face = order[np.repeat(fstarts, fcounts) + (np.arange(frow.size) - ffirst)]
        fbl = local(blk[frow], fb[face])
        fkeep = fbl >= 0
        face, fal, fbl = face[fkeep], frow[fkeep], fbl[fkeep]
        # a fill-reducing order of the block system for its LU (its pattern is fixed until
        # wells change); BiCGSTAB with a Jacobi preconditioner does not depend on the order
        if self.solver == "direct":
            perm = self._order(row, col, np.concatenate([[0], np.cumsum(sizes)]))
        else:
            perm = np.arange(nw, dtype=np.int64)
        pos = np.empty(nw, dtype=np.int64)
        pos[perm] = np.arange(nw)
        self._pos = pos  # natural local index -> stored (solver) index
        # everything below in the solver's order
        self.gidx = self.gidx[perm]
        self.blk = self.blk[perm]
        row, col = pos[row], pos[col]
        marker = np.arange(row.size, dtype=float) + 1.0
        csr = sp.csr_matrix((marker, (row, col)), shape=(nw, nw))
        self._mat_src = entry[csr.data.astype(np.int64) - 1]  # index into the global matrix's data
        self._mat_indices, self._mat_indptr = csr.indices, csr.indptr
        self._face, self._face_a, self._face_b = face, pos[fal], pos[fbl]
        self._layout_readout(pos)

    def _local(self, b: np.ndarray, cell: np.ndarray) -> np.ndarray:
        """The natural local index of global ``cell`` in group ``b``'s window (-1: outside it)."""
        n, nw = self.geom.n, self._keys.size
        key = b * n + cell
        at = np.minimum(np.searchsorted(self._keys, key), max(nw - 1, 0))
        ok = (self._keys[at] == key) if nw else np.zeros(key.shape, dtype=bool)
        return np.where(ok, at, -1)

    def _layout_readout(self, pos: np.ndarray) -> None:
        """Where each well is read in every window holding it, and where its sources go in its own
        group's (``pos``: natural local index -> stored index)."""
        local = self._local
        # readout: every (well, window containing it) pair
        read_w, read_b, read_loc, read_wt = [], [], [], []
        wids = list(self.wells)
        self._well_index = {wid: k for k, wid in enumerate(wids)}
        groups_all = np.arange(len(self.groups), dtype=np.int64)
        for k, wid in enumerate(wids):
            w = self.wells[wid]
            for c, wt in zip(w.cells, w.weights):
                loc = local(groups_all, np.full(groups_all.shape, c, dtype=np.int64))
                ok = loc >= 0
                read_w.append(np.full(int(ok.sum()), k, dtype=np.int64))
                read_b.append(groups_all[ok])
                read_loc.append(pos[loc[ok]])
                read_wt.append(np.full(int(ok.sum()), float(wt)))
        cat = np.concatenate if read_w else (lambda _: np.zeros(0))
        self._read_w = cat(read_w).astype(np.int64)
        self._read_b = cat(read_b).astype(np.int64)
        self._read_loc = cat(read_loc).astype(np.int64)
        self._read_wt = cat(read_wt).astype(float)
        # source cells of each well in its own group's window
        self._src_loc = {}
        for wid, w in self.wells.items():
            loc = local(np.full(w.cells.shape, w.group, dtype=np.int64), w.cells.astype(np.int64))
            if np.any(loc < 0):  # pragma: no cover - a window always holds its own wells
                raise ConfigError("wells", wid, "a well inside its group's window")
            self._src_loc[wid] = pos[loc]

    def _order(self, row: np.ndarray, col: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Minimum-degree order of each block (SuperLU's MMD on A^T + A), blocks kept in place.

        The order depends on a block's pattern only, so it is computed once per distinct
        pattern (every unclipped window of a single well has the same one) and cached.
        """
        perm = np.arange(offsets[-1], dtype=np.int64)
        cuts = np.searchsorted(row, offsets)  # entries are sorted by row, rows by block
        for k in range(offsets.size - 1):
            o0, o1 = int(offsets[k]), int(offsets[k + 1])
            if o1 - o0 < 2:
                continue
            r, c = row[cuts[k] : cuts[k + 1]] - o0, col[cuts[k] : cuts[k + 1]] - o0
            # (any order of a block is exact; a hash collision could only cost fill)
            key = (o1 - o0, hash(r.tobytes()), hash(c.tobytes()))
            order = self._orders.get(key)
            if order is None:
                size = o1 - o0
                # a diagonally dominant matrix of the pattern, only for SuperLU's ordering
                m = sp.csc_matrix((np.where(r == c, 10.0, -1.0), (r, c)), shape=(size, size))
                order = np.argsort(spla.splu(m, permc_spec="MMD_AT_PLUS_A").perm_c)
                if len(self._orders) >= self.MAX_ORDERS:
                    self._orders.clear()
                self._orders[key] = order
            perm[o0:o1] = o0 + order
        return perm

    # -- stepping -----------------------------------------------------------
    def step(
        self,
        op: TransportOperator,
        mat: sp.csr_matrix,
        s_dt: np.ndarray,
        flow: np.ndarray,
        flows: Mapping[str, float],
        temps: Mapping[str, float],
        amb: float,
        substeps: int,
        tvd_iterations: int,
        rtol: float = 1e-10,
    ) -> int:
        """Advance every part one period (the matrix and S/dt of the field's step).

        With ``solver`` "krylov": the field's Jacobi-preconditioned BiCGSTAB on
        the block system, started from the parts before the substep, ``rtol``
        its relative residual; "direct": one SuperLU factorisation of the block
        system, reused by every solve. Returns the Krylov iterations (1 per
        solve when direct).
        """
        geom = self.geom
        nw = self.cells  # lays the windows out if wells were added
        if nw == 0:
            return 0
        src = np.zeros(nw)
        for wid, q_h in flows.items():
            if q_h > 0 and wid in self.wells:
                w = self.wells[wid]
                np.add.at(src, self._src_loc[wid], geom.rho_c_w * q_h * HOURS_PER_DAY * w.weights * (temps[wid] - amb))
        block = sp.csr_matrix((mat.data[self._mat_src], self._mat_indices, self._mat_indptr), shape=(nw, nw))
        if self.solver == "direct":
            lu = spla.splu(block.tocsc(), permc_spec="NATURAL", diag_pivot_thresh=0.1, options=dict(SymmetricMode=True))

            def solve(rhs: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, int]:
                return lu.solve(rhs), 1
        else:
            inv_diag = 1.0 / block.diagonal()

            def solve(rhs: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, int]:
                return bicgstab_jacobi(block, inv_diag, rhs, x0, rtol)

        s_w = s_dt[self.gidx]
        x = self.x
        iterations = 0
        for _ in range(substeps):
            rhs = s_w * x + src
            new, its = solve(rhs, x)
            iterations += its
            for _ in range(tvd_iterations):
                new, its = solve(rhs + self._tvd_split(op, flow, new), new)
                iterations += its
            x = new
        self.x = x
        return iterations

    def _tvd_split(self, op: TransportOperator, flow: np.ndarray, x: np.ndarray) -> np.ndarray:
        """:meth:`TransportOperator.tvd_source_split` on the windows (faces inside a window)."""
        geom = self.geom
        _, _, num, den = op._tvd_differences(flow, self.total(x))
        with np.errstate(invalid="ignore", divide="ignore"):
            kappa = np.where(num * den > 0, num / (num + den), 0.0)
        f = self._face
        fw = flow[f]
        pos = fw > 0
        up = np.where(pos, self._face_a, self._face_b)
        down = np.where(pos, self._face_b, self._face_a)
        corr = geom.rho_c_w * fw * kappa[f] * (x[down] - x[up])
        nw = self.cells
        out: np.ndarray = np.bincount(self._face_b, weights=corr, minlength=nw) - np.bincount(
            self._face_a, weights=corr, minlength=nw
        )
        return out

    # -- views --------------------------------------------------------------
    def total(self, x: np.ndarray | None = None) -> np.ndarray:
        """The sum of the parts on the grid [K]."""
        self._ensure_layout()
        out: np.ndarray = np.bincount(self.gidx, weights=self.x if x is None else x, minlength=self.geom.n)
        return out

    def part(self, group: int) -> np.ndarray:
        """One group's part on the whole grid (zero outside its window) [K]."""
        self._ensure_layout()
        sel = self.blk == group
        out = np.zeros(self.geom.n)
        out[self.gidx[sel]] = self.x[sel]
        return out

    def at_wells(self) -> np.ndarray:
        """ΔT [K] at every well (rows, in ``wells`` order) by group (columns)."""
        self._ensure_layout()
        out = np.zeros((len(self._well_index), len(self.groups)))
        np.add.at(out, (self._read_w, self._read_b), self._read_wt * self.x[self._read_loc])
        return out

    def at_well(self, well_id: str) -> tuple[np.ndarray, np.ndarray]:
        """(groups whose window holds the well, their ΔT there [K]); every other group's is exactly 0."""
        self._ensure_layout()
        k = self._well_index[well_id]
        sel = self._read_w == k
        groups = self._read_b[sel]
        values = np.bincount(
            groups, weights=self._read_wt[sel] * self.x[self._read_loc[sel]], minlength=len(self.groups)
        )
        held = np.unique(groups)
        return held, values[held]
