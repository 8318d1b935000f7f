"""The cvxpy rows of a :class:`~coordinator.constraints.CouplingSet` (docs/coordination.md).

:meth:`CouplingSet.constraints` writes the coupling constraints on the agents' energy
expressions with these functions:

* :func:`interaction_constraints` — the held-energy recursion of every well and
  ``dT_j[t] <= limit``: per well (small sets), vectorised with sparse matrices
  (:func:`held_recursion_sparse`, from ``SPARSE_MIN_WELLS`` wells on), with per-step
  sensitivities (:func:`step_rows`), or only some rows (:func:`kept_rows`, constraint
  generation);
* :func:`balance_constraints` — the balancing windows' rows;
* :func:`positive_parts` — ``e+ >= max(e, 0)``, which the held energy reads.

Each takes the set's cvxpy ``Parameter``s (``par``), so a problem built on them is built
once and re-valued every period.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Protocol

import numpy as np

from grid.errors import ConfigError

if TYPE_CHECKING:
    import cvxpy as cp
    import scipy.sparse as sps

__all__ = [
    "interaction_constraints",
    "balance_constraints",
    "kept_rows",
    "step_rows",
    "held_recursion_sparse",
    "positive_parts",
]


class _Wells(Protocol):
    """What the rows read of a :class:`coordinator.constraints.WellSet`."""

    @property
    def building_ids(self) -> tuple[str, ...]: ...
    @property
    def g_opposite_k_per_gj(self) -> np.ndarray: ...
    @property
    def g_steps_k_per_gj(self) -> np.ndarray | None: ...
    def g_sparse(self) -> sps.csr_matrix: ...
    def row_coefficients(self, wells: np.ndarray, steps: np.ndarray) -> sps.coo_matrix: ...


class _Settings(Protocol):
    """What the rows read of a :class:`coordinator.constraints.CouplingSettings`."""

    @property
    def interaction_limit_k(self) -> float: ...
    @property
    def balance_tolerance_gj(self) -> float: ...
    @property
    def balance_scope(self) -> str: ...


class CouplingSet(Protocol):
    """What the rows read of a :class:`coordinator.constraints.CouplingSet` (its structure;
    named here as a protocol, so that this module needs nothing of the one that uses it)."""

    @property
    def agents(self) -> tuple[str, ...]: ...
    @property
    def index(self) -> dict[str, int]: ...
    @property
    def N(self) -> int: ...
    @property
    def H(self) -> int: ...
    @property
    def R(self) -> int: ...
    @property
    def n_wells(self) -> int: ...
    @property
    def n_balance_rows(self) -> int: ...
    @property
    def wells(self) -> _Wells | None: ...
    @property
    def settings(self) -> _Settings: ...


def interaction_constraints(
    cs: CouplingSet,
    energy: Mapping[str, cp.Expression],
    par: dict[str, cp.Parameter],
    slack: bool,
    margin_rel: float,
    interaction_rows: np.ndarray | None,
    large: bool,
) -> tuple[list[cp.Constraint], list[cp.Expression]]:
    """The interaction rows of :meth:`CouplingSet.constraints` (the set has wells): the held-energy
    recursion and dT <= limit (with ``slack``, the slack's normalized sum); ``interaction_rows``
    keeps only those rows (:func:`kept_rows`); ``large``: the sparse, vectorised form."""
    import cvxpy as cp

    assert cs.wells is not None
    s = cs.settings
    N = cs.N
    cons: list[cp.Constraint] = []
    viol: list[cp.Expression] = []
    if interaction_rows is not None:
        limit = s.interaction_limit_k * (1.0 - margin_rel)
        kept_cons, kept_viol = kept_rows(cs, energy, par, np.asarray(interaction_rows, dtype=int), limit, slack)
        cons += kept_cons
        viol += kept_viol
    else:
        held = cp.Variable((cs.n_wells, N), nonneg=True, name="held")
        if large:
            cons += held_recursion_sparse(cs, held, energy, par)
        else:
            plus, plus_cons = positive_parts(cs, energy, N)
            cons += plus_cons
            for j, b in enumerate(cs.wells.building_ids):
                i = cs.index[b]
                # slopes on e and on e+ (HeldShares: intake and give-back of measured temperatures)
                gain = par["coef_e"][j] * energy[b] + par["coef_p"][j] * plus[i, :]
                # step 1 from the known start (A * held0 is one parameter: DPP), then the recursion
                cons.append(held[j, 0] >= par["held_start"][j] + gain[0])
                if N > 1:
                    cons.append(held[j, 1:] >= par["loss"][i] * held[j, : N - 1] + gain[1:])
        if cs.wells.g_steps_k_per_gj is None:
            g = cs.wells.g_sparse() if large else cs.wells.g_opposite_k_per_gj
            # a well no other well reaches has constant rows (its offset): left out, see step_rows
            reached = np.flatnonzero(np.asarray(abs(g).sum(axis=1)).ravel() > 0)
            dist = g[reached] @ held + par["offset"][reached, :] if reached.size else None
        else:  # per-step sensitivities: one sparse matrix on vec(held), rows (well, step < H)
            dist = step_rows(cs, held, par)
        limit = s.interaction_limit_k * (1.0 - margin_rel)
        if dist is None:
            pass
        elif slack:
            sl = cp.Variable(dist.shape, nonneg=True, name="interaction_slack")
            cons.append(dist <= limit + sl)
            viol.append(cp.sum(sl) / s.interaction_limit_k)
        else:
            cons.append(dist <= limit)
    return cons, viol


def balance_constraints(
    cs: CouplingSet,
    energy: Mapping[str, cp.Expression],
    par: dict[str, cp.Parameter],
    slack: bool,
    margin_rel: float,
) -> tuple[list[cp.Constraint], list[cp.Expression]]:
    """The balance rows of :meth:`CouplingSet.constraints` (the set has some): |history + planned|
    within the tolerance (with ``slack``, the slack's normalized sum)."""
    import cvxpy as cp

    s = cs.settings
    cons: list[cp.Constraint] = []
    viol: list[cp.Expression] = []
    if s.balance_scope == "area":
        total = sum(energy[a] for a in cs.agents)
        value = par["history"] + par["mask"] @ total
    else:
        n = len(cs.agents)
        parts = []
        for r in range(cs.R):
            for i, a in enumerate(cs.agents):
                row = r * n + i
                parts.append(par["mask"][row, :] @ energy[a])
        value = par["history"] + cp.hstack(parts)
    tol = s.balance_tolerance_gj - margin_rel * max(s.balance_tolerance_gj, 1.0)
    tol = max(tol, 0.0)
    if slack:
        sl = cp.Variable(cs.n_balance_rows, nonneg=True, name="balance_slack")
        cons += [value <= tol + sl, value >= -tol - sl]
        viol.append(cp.sum(sl) / max(s.balance_tolerance_gj, 1.0))
    else:
        cons += [value <= tol, value >= -tol]
    return cons, viol


def kept_rows(
    cs: CouplingSet,
    energy: Mapping[str, cp.Expression],
    par: dict[str, cp.Parameter],
    rows: np.ndarray,
    limit_k: float,
    slack: bool,
) -> tuple[list[cp.Constraint], list[cp.Expression]]:
    """Only the interaction rows ``rows`` (flat ``well * N + step``), and only the held
    energy they read.

    A kept row (j, t) reads the held energy of the wells i with G[j, i] != 0 up to step t;
    every other well's held energy appears in no other constraint and can always follow
    its recursion, so it is left out, and so are the steps after the last kept one. The
    rows are written as one sparse matrix on the kept wells' held energies. The same set
    of points as the whole recursion with these rows; with no row kept there is no held
    energy at all (the balance alone).
    """
    import cvxpy as cp
    import scipy.sparse as sps

    assert cs.wells is not None
    s, N = cs.settings, cs.N
    if rows.size == 0:
        return [], []
    if rows.min() < 0 or rows.max() >= cs.n_wells * N:
        raise ConfigError("interaction_rows", (int(rows.min()), int(rows.max())), f"in [0, {cs.n_wells * N})")
    j_r, t_r = np.divmod(rows, N)
    if cs.H < N:  # rows beyond the forecast's horizon are not constrained
        keep = t_r < cs.H
        rows, j_r, t_r = rows[keep], j_r[keep], t_r[keep]
        if rows.size == 0:
            return [], []
    sub = cs.wells.row_coefficients(j_r, t_r)
    moved = np.unique(sub.row)  # a row no plan can move is left out (see step_rows)
    if moved.size < rows.size:
        remap = np.full(rows.size, -1)
        remap[moved] = np.arange(moved.size)
        rows, j_r, t_r = rows[moved], j_r[moved], t_r[moved]
        sub = sps.coo_matrix((sub.data, (remap[sub.row], sub.col)), shape=(moved.size, sub.shape[1]))
        if rows.size == 0:
            return [], []
    wells = np.unique(sub.col)
    offset = cp.vec(par["offset"], order="C")[rows]
    steps = int(t_r.max()) + 1
    held = cp.Variable((wells.size, steps), nonneg=True, name="held")
    cons: list[cp.Constraint] = held_recursion_sparse(cs, held, energy, par, wells)
    pos = np.full(cs.n_wells, -1)
    pos[wells] = np.arange(wells.size)
    # held is (wells, steps); vec(held, order="C") has the column well * steps + step
    coef = sps.csr_matrix(
        (sub.data, (sub.row, pos[sub.col] * steps + t_r[sub.row])), shape=(rows.size, wells.size * steps)
    )
    dist = coef @ cp.vec(held, order="C") + offset
    if slack:
        sl = cp.Variable(rows.size, nonneg=True, name="interaction_slack")
        cons.append(dist <= limit_k + sl)
        return cons, [cp.sum(sl) / s.interaction_limit_k]
    cons.append(dist <= limit_k)
    return cons, []


def step_rows(cs: CouplingSet, held: cp.Variable, par: dict[str, cp.Parameter]) -> cp.Expression | None:
    """dT_j[t] for the wells j and steps t < H that some plan can move, with per-step
    sensitivities: one sparse matrix on ``vec(held)`` plus the offsets (None: no such row).

    A row with no coefficient is its offset, whatever the plans: no plan can make it hold
    or break it, and as an empty row of the cone program it stalled the interior-point
    solver (Clarabel NumericalError on the dense city's finish), so it is left out. The
    report (:meth:`evaluate`) still scores every row, so a plume already in the ground
    shows as a violation of the plans that were chosen around it."""
    import cvxpy as cp
    import scipy.sparse as sps

    assert cs.wells is not None and cs.wells.g_steps_k_per_gj is not None
    nw, N, H = cs.n_wells, cs.N, cs.H
    j_r, t_r = np.divmod(np.arange(nw * H), H)
    sub = cs.wells.row_coefficients(j_r, t_r)
    coef = sps.csr_matrix((sub.data, (sub.row, sub.col * N + t_r[sub.row])), shape=(nw * H, nw * N))
    moved = np.flatnonzero(np.diff(coef.indptr) > 0)
    if moved.size == 0:
        return None
    rows: cp.Expression = coef[moved] @ cp.vec(held, order="C") + cp.vec(par["offset"][:, :H], order="C")[moved]
    return rows


def held_recursion_sparse(
    cs: CouplingSet,
    held: cp.Variable,
    energy: Mapping[str, cp.Expression],
    par: dict[str, cp.Parameter],
    wells: np.ndarray | None = None,
) -> list[cp.Constraint]:
    """The held-energy recursion of every well (or of ``wells``, indices into the well set,
    for the steps ``held`` has) as two vectorised constraints (large sets).

    The same inequalities as the per-well loop, written with a sparse
    wells x agents share matrix, so that building the problem costs a
    constant number of cvxpy expressions instead of two per well.
    """
    import cvxpy as cp
    import scipy.sparse as sps

    assert cs.wells is not None
    n = len(cs.agents)
    idx = np.arange(cs.n_wells) if wells is None else np.asarray(wells, dtype=int)
    nw, steps = int(held.shape[0]), int(held.shape[1])
    owner = np.asarray([cs.index[cs.wells.building_ids[j]] for j in idx])
    p_owner = sps.csr_matrix((np.ones(nw), (np.arange(nw), owner)), shape=(nw, n))
    e = cp.vstack(
        [cp.reshape(energy[a] if steps == cs.N else energy[a][:steps], (1, steps), order="C") for a in cs.agents]
    )
    start = par["held_start"] if wells is None else par["held_start"][idx]
    plus, cons = positive_parts(cs, energy, steps)
    ones = np.ones((1, steps))
    ce = cp.reshape(par["coef_e"][idx], (nw, 1), order="C") @ ones
    cp_ = cp.reshape(par["coef_p"][idx], (nw, 1), order="C") @ ones
    # slopes on e and on e+ of each well's owner (HeldShares), (wells, steps)
    gain = cp.multiply(ce, p_owner @ e) + cp.multiply(cp_, p_owner @ plus)
    cons.append(held[:, 0] >= start + gain[:, 0])
    if steps > 1:
        loss_w = cp.reshape(p_owner @ par["loss"], (nw, 1), order="C") @ np.ones((1, steps - 1))
        cons.append(held[:, 1:] >= cp.multiply(loss_w, held[:, : steps - 1]) + gain[:, 1:])
    return cons


def positive_parts(
    cs: CouplingSet, energy: Mapping[str, cp.Expression], steps: int
) -> tuple[cp.Variable, list[cp.Constraint]]:
    """e+ >= max(e, 0) of every agent's first ``steps`` steps, (agents, steps): the held energy
    reads it with a non-negative slope, so its smallest value, max(e, 0), is the one that counts."""
    import cvxpy as cp

    plus = cp.Variable((len(cs.agents), steps), nonneg=True, name="energy_plus")
    cons = [plus[i, :] >= (energy[a] if steps == cs.N else energy[a][:steps]) for i, a in enumerate(cs.agents)]
    return plus, cons
