"""The ADMM projection split by neighbourhood, so that a round costs linear in the buildings.

The projection onto the coupling set C (:mod:`coordinator.constraints`) is one QP over
every building's horizon: its interaction rows link the wells in space and the held-energy
recursion links them in time, and an interior-point solver factorises that space x time
graph. Its cost grows faster than the buildings (exponent 1.8 measured from 100 to 1 000
buildings, docs/scaling.md). But the interaction row of a well reads only the wells within
the reach, so C is the intersection of

* one set C_m per *neighbourhood* m: the interaction rows of the wells of m's buildings
  (its *owned* buildings), which read the held energy of those and of a *halo* of
  buildings around them (the owners of every well a kept row reads), and
* one set for the area's balance (its rows read every building, but they are a handful).

ADMM in general-form consensus (Boyd et al. 2011, "Distributed optimization and
statistical learning via the alternating direction method of multipliers", §7.2) keeps a
copy z^m_a of building a's energy vector in every set m that reads it, with a scaled dual
w^m_a each, weighted by omega_{m,a} = 1 / (the number of sets that read a), so that a
building's weights sum to one::

    e_a   = argmin f_a(e) + rho/2 ||e - z_a + w_a||^2,  z_a = sum_m omega z^m_a,  w_a = sum_m omega w^m_a
    z^m   = argmin_{z in C_m} sum_a omega_{m,a} ||z_a - e_a - w^m_a||^2        (one small QP per set)
    w^m_a = w^m_a + e_a - z^m_a

The agents' step is the one they always solve: ``sum_m omega rho/2 ||e - z^m_a + w^m_a||^2``
is ``rho/2 ||e - z_a + w_a||^2`` plus a constant, so the Round message (target z_a,
dual w_a) does not change. Each set's QP has a fixed size for a fixed neighbourhood, so
a round's projections cost linear in the buildings, and they are independent of each
other (they could run in parallel, or on several machines). With one set (no split) this
is the ADMM of before, number for number.

The neighbourhoods come from the buildings' interaction graph (two buildings are
neighbours when a coefficient links their wells), split by recursive spectral bisection
(Pothen, Simon and Liou 1990): the buildings ordered along the second eigenvector of the
graph's Laplacian (the Fiedler vector) are cut in two, in proportion to the number of
parts each side gets, and each side again, until a part has at most the wanted number of
buildings. On the city's lattice of plots the cuts run straight across the city and then
across each part: compact neighbourhoods, so a small halo, and the same ones for the same
wells. Written here because the graph partitioners of the field (METIS and its Python
bindings) are not on the project's dependency list; the bisection needs only SciPy.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from coordinator.constraints import CouplingSet, HeldState, WellSet
from coordinator.projection import ACTIVE_SET_MIN_WELLS, ActiveSetProjection, Projection
from grid.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Block:
    """One set of the consensus: the agents it reads, their weights and its projection."""

    #: the agents whose energy vectors the set reads, in the whole coupling set's order
    agents: tuple[str, ...]
    coupling: CouplingSet
    projection: Projection | ActiveSetProjection
    #: omega per agent (None: one set only, every weight 1)
    weights: np.ndarray | None = None
    #: indices of this set's wells in the whole set's wells (None: the whole set, or no wells)
    well_index: np.ndarray | None = None
    #: per well of this set, True where the set carries its interaction rows (an owned well)
    owned_wells: np.ndarray | None = None


def projection_for(coupling: CouplingSet, weights: np.ndarray | None = None) -> Projection | ActiveSetProjection:
    """The whole QP below ``ACTIVE_SET_MIN_WELLS`` wells, constraint generation from there on."""
    if coupling.n_wells >= ACTIVE_SET_MIN_WELLS:
        return ActiveSetProjection(coupling, weights=weights)
    return Projection(coupling, weights=weights)


# --------------------------------------------------------------------------- the partition


def building_graph(coupling: CouplingSet) -> np.ndarray:
    """Symmetric boolean adjacency of the coupling set's agents (a coefficient links their wells)."""
    n = len(coupling.agents)
    adj = np.zeros((n, n), dtype=bool)
    ws = coupling.wells
    if ws is None:
        return adj
    owner = np.asarray([coupling.index[b] for b in ws.building_ids])
    g = ws.g_sparse().tocoo()
    nz = g.data != 0
    adj[owner[g.row[nz]], owner[g.col[nz]]] = True
    adj |= adj.T
    np.fill_diagonal(adj, False)
    return adj


#: parts up to this many buildings are split with a dense eigensolver, larger ones sparse
DENSE_EIGEN_MAX = 2500


def _fiedler_order(adj: np.ndarray) -> np.ndarray:
    """The nodes ordered along the graph Laplacian's second eigenvector (ties by index).

    Its sign is fixed (the first nonzero entry negative). Where the second eigenvalue is
    degenerate, as on a square lattice of plots, which vector of its space comes out is
    the eigensolver's (the same for the same library and input)."""
    import scipy.sparse as sps
    from scipy.sparse.csgraph import laplacian

    n = adj.shape[0]
    if n <= 2:
        return np.arange(n)
    if n <= DENSE_EIGEN_MAX:
        lap = laplacian(adj.astype(float))
        vec = np.linalg.eigh(lap)[1][:, 1]
    else:
        from scipy.sparse.linalg import eigsh

        lap_sparse = laplacian(sps.csr_matrix(adj, dtype=float))
        values, vectors = eigsh(lap_sparse, k=2, sigma=-1e-3, which="LM")
        vec = vectors[:, int(np.argsort(values)[1])]
    vec = np.where(np.abs(vec) < 1e-12, 0.0, vec)
    first = np.flatnonzero(vec)
    if first.size and vec[first[0]] > 0:
        vec = -vec
    return np.lexsort((np.arange(n), vec))


def neighbourhoods(adj: np.ndarray, size: int) -> list[np.ndarray]:
    """Parts of at most ``size`` nodes (sorted index arrays) covering every node once,
    by recursive spectral bisection (see the module doc)."""
    if isinstance(size, bool) or not isinstance(size, int) or size < 1:
        raise ConfigError("neighbourhood_buildings", size, "an integer >= 1")
    out: list[np.ndarray] = []

    def split(nodes: np.ndarray) -> None:
        parts = math.ceil(nodes.size / size)
        if parts <= 1:
            out.append(np.sort(nodes))
            return
        order = nodes[_fiedler_order(adj[np.ix_(nodes, nodes)])]
        cut = round(nodes.size * (parts // 2) / parts)
        split(order[:cut])
        split(order[cut:])

    split(np.arange(adj.shape[0]))
    return out


# --------------------------------------------------------------------------- the split


class NeighbourhoodSplit:
    """The consensus sets of a coupling set: its neighbourhoods and the balance (module doc)."""

    def __init__(self, coupling: CouplingSet, size: int) -> None:
        ws = coupling.wells
        if ws is None:
            raise ConfigError("coupling set", "no wells", "wells to split by neighbourhood")
        self.coupling = coupling
        self.size = int(size)
        agents = coupling.agents
        owner = np.asarray([coupling.index[b] for b in ws.building_ids])
        g = ws.g_sparse()
        parts = neighbourhoods(building_graph(coupling), self.size)
        members: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        for owned in parts:
            own_wells = np.flatnonzero(np.isin(owner, owned))
            read = np.unique(g[own_wells].indices) if own_wells.size else np.zeros(0, int)
            block_agents = np.union1d(owned, owner[read])
            well_index = np.flatnonzero(np.isin(owner, block_agents))
            members.append((block_agents, well_index, np.isin(well_index, own_wells)))
        count = np.zeros(len(agents))
        for block_agents, _, _ in members:
            count[block_agents] += 1
        self._balance: CouplingSet | None = None
        if coupling.n_balance_rows:
            self._balance = CouplingSet(
                agents, None, coupling.N, dataclasses.replace(coupling.settings, interaction=False)
            )
            count += 1
        self.blocks: list[Block] = []
        only_rows = dataclasses.replace(coupling.settings, balance=False)
        for block_agents, well_index, owned_mask in members:
            g_block = ws.g_opposite_k_per_gj[np.ix_(well_index, well_index)] * owned_mask[:, None]
            sub_wells = WellSet(
                tuple(ws.well_ids[j] for j in well_index),
                tuple(ws.building_ids[j] for j in well_index),
                tuple(ws.kinds[j] for j in well_index),
                g_block,
                g_steps_k_per_gj=(
                    None
                    if ws.g_steps_k_per_gj is None
                    else ws.g_steps_k_per_gj[:, well_index][:, :, well_index] * owned_mask[None, :, None]
                ),
            )
            sub = CouplingSet([agents[i] for i in block_agents], sub_wells, coupling.N, only_rows)
            weights = 1.0 / count[block_agents]
            self.blocks.append(Block(sub.agents, sub, projection_for(sub, weights), weights, well_index, owned_mask))
        if self._balance is not None:
            weights = 1.0 / count
            self.blocks.append(Block(agents, self._balance, Projection(self._balance, weights=weights), weights))
        halo_share = sum(len(b.agents) for b in self.blocks[: len(parts)]) / max(len(agents), 1) - 1.0
        log.info(
            "projection split: %d neighbourhoods of at most %d buildings (halo %.0f %% more), balance %s",
            len(parts),
            self.size,
            100 * halo_share,
            "a set of its own" if self._balance is not None else "not enforced",
        )

    def set_period(
        self,
        period: int,
        loss_a: Mapping[str, float],
        applied_gj: Mapping[str, Sequence[float]],
        held: HeldState | None = None,
    ) -> None:
        """The period's values in every set (after the whole set's ``set_period``), and the whole
        set's offsets on the owned wells."""
        offset = self.coupling.offset_k
        for b in self.blocks:
            b.coupling.set_period(
                period, {a: loss_a[a] for a in b.agents}, {a: applied_gj.get(a, ()) for a in b.agents}, held
            )
            if b.well_index is not None and b.owned_wells is not None:
                b.coupling.set_offset(offset[b.well_index] * b.owned_wells[:, None])


__all__ = ["Block", "NeighbourhoodSplit", "building_graph", "neighbourhoods", "projection_for"]
