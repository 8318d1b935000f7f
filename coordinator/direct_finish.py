"""The ADMM finish's fixed-binary joint problem handed to Clarabel as conic data, without cvxpy.

The finish (:func:`coordinator.centralized.solve_joint` with the binaries fixed) stacks
the agents' shipped problems, which are conic standard form already
(:class:`grid.protocol.local_problem.ProblemArrays`: ``A x + s = b``, ``s`` in the zero,
non-negative and second-order cones, the same form Clarabel takes), and adds the coupling
rows of :class:`coordinator.constraints.CouplingSet` on the agents' energies ``e_a = B
x_a[flow]``. Written as cvxpy expressions and compiled anew every period, that cost more
than the solve itself (cvxpy's ``get_problem_data``: 55 % of the finish, Clarabel 32 %,
docs/scaling.md). Here

* the coupling rows are compiled **once per coupling set** by cvxpy, as a DPP problem on
  one energy variable per agent (:class:`CouplingForm`); a period only applies its
  Parameters (loss factors, held energies, offsets, balance rows) to the compiled form;
* the agents' blocks are stacked as sparse matrices, block-diagonal, with the fixed
  binaries and the bounds as rows and one linking row ``E_a[t] - B x_a[flow_t] = 0`` per
  agent and step (an agent held at its plan: ``E_a[t] = e_a[t]``);
* Clarabel solves that at the same settings as :func:`coordinator.projection.solve_clarabel`
  (:data:`~coordinator.projection.CLARABEL_OPTS`, once more at
  :data:`~coordinator.projection.CLARABEL_RETRY_OPTS` when it stalls).

The problem is the one the cvxpy path builds (same rows, same margin, same objective in
kilo-cost-units), so the answer is the same to the solver's tolerance
(``tests/test_direct_finish.py``). When it is not optimal (infeasible binaries, a solver
failure), :func:`solve_direct` returns None and the caller takes the cvxpy path, which
has the least-violating stages.
"""

from __future__ import annotations

import logging
import weakref
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from coordinator.constraints import CouplingSet
from coordinator.projection import CLARABEL_OPTS, CLARABEL_RETRY_OPTS
from grid.errors import SolverError
from grid.protocol.local_problem import ProblemArrays

log = logging.getLogger(__name__)

#: Clarabel statuses after which the solve is tried once more (solve_clarabel's rule: cvxpy's
#: user limit and solver error)
_RETRY = frozenset({"MaxIterations", "MaxTime", "NumericalError", "InsufficientProgress", "Unsolved"})
#: statuses with a usable point, as cvxpy names them
_OK = {"Solved": "optimal", "AlmostSolved": "optimal_inaccurate"}


@dataclass(frozen=True)
class CouplingRows:
    """The coupling set's rows at the current period's values: ``a y + s = b`` on the
    coupling variables ``y`` (``n_cols`` of them), ``n_zero`` equality rows first, then
    ``n_nonneg`` inequality rows, then the second-order cones ``soc_dims``;
    ``energy_cols[a]`` are the columns of agent a's energy over the horizon (None when
    no coupling row reads it)."""

    a: sp.csr_matrix
    b: np.ndarray
    n_cols: int
    n_zero: int
    n_nonneg: int
    soc_dims: tuple[int, ...]
    energy_cols: dict[str, np.ndarray | None]


class CouplingForm:
    """The coupling rows of one :class:`CouplingSet` compiled once by cvxpy (DPP, one energy
    variable per agent); :meth:`rows` applies the set's current Parameters."""

    def __init__(self, coupling: CouplingSet, margin_rel: float) -> None:
        import cvxpy as cp

        self.coupling = coupling
        self.margin_rel = float(margin_rel)
        self._energy = {a: cp.Variable(coupling.N, name=f"finish_energy_{a}") for a in coupling.agents}
        cons, _ = coupling.constraints(dict(self._energy), margin_rel=self.margin_rel)
        self.problem = cp.Problem(cp.Minimize(0), cons)
        if not self.problem.is_dpp():
            raise SolverError("unsupported", "the coupling rows are not DPP")

    def rows(self) -> CouplingRows:
        import cvxpy as cp
        from cvxpy.reductions.dcp2cone.cone_matrix_stuffing import ConeMatrixStuffing
        from cvxpy.reductions.solvers.conic_solvers.conic_solver import ConicSolver

        data, chain, inverse = self.problem.get_problem_data(solver=cp.CLARABEL)
        dims = data[ConicSolver.DIMS]
        if dims.exp or dims.psd or dims.p3d or getattr(dims, "pnd", None):
            raise SolverError("unsupported", f"unexpected cones in the coupling rows: {dims}")
        stuffing = next(i for i, r in enumerate(chain.reductions) if isinstance(r, ConeMatrixStuffing))
        offsets = inverse[stuffing].var_offsets
        n_cols = int(np.asarray(data[cp.settings.C]).size)
        cols: dict[str, np.ndarray | None] = {}
        N = self.coupling.N
        for a, var in self._energy.items():
            cols[a] = offsets[var.id] + np.arange(N) if var.id in offsets else None
        return CouplingRows(
            a=sp.csr_matrix(data[cp.settings.A]),
            b=np.asarray(data[cp.settings.B], dtype=float),
            n_cols=n_cols,
            n_zero=int(dims.zero),
            n_nonneg=int(dims.nonneg),
            soc_dims=tuple(int(m) for m in dims.soc),
            energy_cols=cols,
        )


_FORMS: weakref.WeakKeyDictionary[CouplingSet, dict[float, CouplingForm]] = weakref.WeakKeyDictionary()


def coupling_form(coupling: CouplingSet, margin_rel: float) -> CouplingForm:
    """The compiled coupling rows of ``coupling`` (made on the first call for the set and
    margin, kept while the set lives: :class:`coordinator.period_coupling.CouplingCache` keeps
    a set while its structure and constants stay the same)."""
    per = _FORMS.setdefault(coupling, {})
    form = per.get(margin_rel)
    if form is None:
        form = per[margin_rel] = CouplingForm(coupling, margin_rel)
    return form


@dataclass
class DirectAnswer:
    """Each agent's columns of the optimum (``x[a]``) and Clarabel's status in cvxpy's terms."""

    x: dict[str, np.ndarray]
    status: str
    solver_status: str
    iterations: int


class _Rows:
    """Rows of one cone kind, gathered as coordinates on the stacked columns."""

    def __init__(self) -> None:
        self.r: list[np.ndarray] = []
        self.c: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        self.b: list[np.ndarray] = []
        self.n = 0

    def add(self, m: sp.spmatrix | sp.sparray, col0: int, b: np.ndarray) -> None:
        coo = sp.coo_matrix(m)
        self.r.append(coo.row.astype(np.int64) + self.n)
        self.c.append(coo.col.astype(np.int64) + col0)
        self.v.append(coo.data.astype(float))
        self.b.append(np.asarray(b, dtype=float))
        self.n += int(coo.shape[0])

    def add_coords(self, rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, n_rows: int, b: np.ndarray) -> None:
        self.r.append(np.asarray(rows, dtype=np.int64) + self.n)
        self.c.append(np.asarray(cols, dtype=np.int64))
        self.v.append(np.asarray(vals, dtype=float))
        self.b.append(np.asarray(b, dtype=float))
        self.n += int(n_rows)


def solve_direct(
    arrays: Mapping[str, ProblemArrays],
    coupling: CouplingSet,
    energy_fixed: Mapping[str, np.ndarray],
    binaries: Mapping[str, np.ndarray],
    margin_rel: float,
    objective_unit: float,
) -> DirectAnswer | None:
    """The fixed-binary joint problem of ``arrays`` (agents with a problem; binaries
    ``binaries[a]``) and ``energy_fixed`` (agents held at their energies) on the whole
    coupling set, by Clarabel on stacked conic data. None when the answer is not optimal
    (the caller then solves it through cvxpy, least-violating stages included) or when the
    coupling rows cannot be written this way."""
    try:
        rows = coupling_form(coupling, margin_rel).rows()
    except (SolverError, ValueError) as exc:  # ValueError: cvxpy's own, on rows it cannot compile
        log.info("direct finish not possible (%s): the cvxpy path instead", exc)
        return None
    agents = [a for a in coupling.agents if a in arrays]
    col0: dict[str, int] = {}
    n = 0
    for a in agents:
        col0[a] = n
        n += arrays[a].n_cols
    on_columns = _coupling_on_columns(rows, coupling, arrays, energy_fixed, col0, n)
    if on_columns is None:
        return None
    coup_a, coup_b, n_total = on_columns
    zero, nonneg = _Rows(), _Rows()
    socs: list[tuple[_Rows, int]] = []
    q = np.zeros(n_total)
    if not _agent_rows(arrays, agents, col0, binaries, objective_unit, q, zero, nonneg, socs):
        return None
    split = np.cumsum([rows.n_zero, rows.n_nonneg, *rows.soc_dims])
    parts = np.split(np.arange(coup_a.shape[0]), split[:-1]) if coup_a.shape[0] else []
    if rows.n_zero:
        zero.add(coup_a[parts[0]], 0, coup_b[parts[0]])
    if rows.n_nonneg:
        nonneg.add(coup_a[parts[1]], 0, coup_b[parts[1]])
    for kk, m in enumerate(rows.soc_dims):
        idx = parts[2 + kk]
        blk = _Rows()
        blk.add(coup_a[idx], 0, coup_b[idx])
        socs.append((blk, m))
    status, it, x = _solve_stacked(q, zero, nonneg, socs, n_total)
    if status not in _OK or x is None or not np.all(np.isfinite(x)):
        log.info("direct finish: Clarabel %s; the cvxpy path instead", status)
        return None
    out = {a: x[col0[a] : col0[a] + arrays[a].n_cols] for a in agents}
    return DirectAnswer(out, _OK[status], status, it)


def _coupling_on_columns(
    rows: CouplingRows,
    coupling: CouplingSet,
    arrays: Mapping[str, ProblemArrays],
    energy_fixed: Mapping[str, np.ndarray],
    col0: Mapping[str, int],
    n: int,
) -> tuple[sp.csr_matrix, np.ndarray, int] | None:
    """The coupling rows on the stacked columns: (A, b, column count); None when an agent has
    neither a problem nor fixed energies.

    The coupling rows read the energies E_a: written on the agents' flows (E_a = B x_a[flow]),
    or moved into b for an agent held at its energies, as cvxpy's path substitutes them. Their
    other columns (held energies, positive parts, ...) follow the agents' ``n`` columns."""
    aux = np.ones(rows.n_cols, dtype=bool)
    const = np.zeros(rows.n_cols)
    m_r: list[np.ndarray] = []
    m_c: list[np.ndarray] = []
    m_v: list[np.ndarray] = []
    for a in coupling.agents:
        ecols = rows.energy_cols.get(a)
        if ecols is None:
            continue
        aux[ecols] = False
        if a in arrays:
            pa = arrays[a]
            m_r.append(ecols)
            m_c.append(pa.flow_cols + col0[a])
            m_v.append(np.full(ecols.size, pa.energy_per_flow_gj))
        elif a in energy_fixed:
            const[ecols] = np.asarray(energy_fixed[a], dtype=float)
        else:
            return None
    aux_cols = np.flatnonzero(aux)
    m_r.append(aux_cols)
    m_c.append(n + np.arange(aux_cols.size))
    m_v.append(np.ones(aux_cols.size))
    n_total = n + aux_cols.size
    to_cols = sp.csr_matrix(
        (np.concatenate(m_v), (np.concatenate(m_r), np.concatenate(m_c))), shape=(rows.n_cols, n_total)
    )
    coup_a = sp.csr_matrix(rows.a @ to_cols)
    coup_b = rows.b - rows.a @ const
    return coup_a, coup_b, n_total


def _agent_rows(
    arrays: Mapping[str, ProblemArrays],
    agents: list[str],
    col0: Mapping[str, int],
    binaries: Mapping[str, np.ndarray],
    objective_unit: float,
    q: np.ndarray,
    zero: _Rows,
    nonneg: _Rows,
    socs: list[tuple[_Rows, int]],
) -> bool:
    """Each agent's objective (into ``q``), rows, bounds and fixed binaries into the cones'
    rows; False when an agent's binaries do not fit its problem."""
    for a in agents:
        pa, o = arrays[a], col0[a]
        ne, nl = pa.n_eq, pa.n_leq
        q[o : o + pa.n_cols] = (pa.objective_scale / objective_unit) * pa.c
        if ne:
            zero.add(pa.a[:ne], o, pa.b[:ne])
        if nl:
            nonneg.add(pa.a[ne : ne + nl], o, pa.b[ne : ne + nl])
        r = ne + nl
        for m in pa.soc_dims:
            blk = _Rows()
            blk.add(pa.a[r : r + m], o, pa.b[r : r + m])
            socs.append((blk, m))
            r += m
        lo = np.flatnonzero(np.isfinite(pa.lb))
        hi = np.flatnonzero(np.isfinite(pa.ub))
        if lo.size:  # x >= lb: -x + s = -lb, s >= 0
            nonneg.add_coords(np.arange(lo.size), lo + o, -np.ones(lo.size), lo.size, -pa.lb[lo])
        if hi.size:  # x <= ub
            nonneg.add_coords(np.arange(hi.size), hi + o, np.ones(hi.size), hi.size, pa.ub[hi])
        bc = pa.bool_cols
        if bc.size:
            vals = np.asarray(binaries[a], dtype=float)
            if vals.size != bc.size:
                return False
            zero.add_coords(np.arange(bc.size), bc + o, np.ones(bc.size), bc.size, vals)
    return True


def _solve_stacked(
    q: np.ndarray, zero: _Rows, nonneg: _Rows, socs: list[tuple[_Rows, int]], n_total: int
) -> tuple[str, int, np.ndarray | None]:
    """Clarabel on the stacked rows (zero cone, non-negative cone, second-order cones, in that
    order), once more at the retry settings when it stalls: (status, iterations, x)."""
    import clarabel  # type: ignore[import-untyped]

    blocks = [zero, nonneg] + [blk for blk, _ in socs]
    r_all, c_all, v_all, b_all = [], [], [], []
    shift = 0
    for blk in blocks:
        for rr, cc, vv in zip(blk.r, blk.c, blk.v):
            r_all.append(rr + shift)
            c_all.append(cc)
            v_all.append(vv)
        b_all.extend(blk.b)
        shift += blk.n
    A = sp.csc_matrix((np.concatenate(v_all), (np.concatenate(r_all), np.concatenate(c_all))), shape=(shift, n_total))
    b = np.concatenate(b_all) if b_all else np.zeros(0)
    cones = []
    if zero.n:
        cones.append(clarabel.ZeroConeT(zero.n))
    if nonneg.n:
        cones.append(clarabel.NonnegativeConeT(nonneg.n))
    cones += [clarabel.SecondOrderConeT(m) for _, m in socs]
    P = sp.csc_matrix((n_total, n_total))
    status, it, x = "Unsolved", 0, None
    for opts in (CLARABEL_OPTS, CLARABEL_RETRY_OPTS):
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        for key, val in opts.items():
            setattr(settings, key, val)
        try:
            sol = clarabel.DefaultSolver(P, q, A, b, cones, settings).solve()
        except Exception as exc:  # clarabel raises plain exceptions on bad data
            log.warning("direct finish: Clarabel failed (%s)", exc)
            status = "Unsolved"
            continue
        status, it = str(sol.status), int(sol.iterations)
        x = np.asarray(sol.x, dtype=float) if sol.x is not None else None
        if status not in _RETRY:
            break
    return status, it, x


__all__ = ["CouplingForm", "CouplingRows", "DirectAnswer", "coupling_form", "solve_direct"]
