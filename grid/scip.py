"""The one SCIP adapter of the packages: :class:`ScipAdapter`, SCIP through cvxpy with what
cvxpy's own SCIP interface does not offer (hand-written for that reason: neither cvxpy nor
PySCIPOpt has either mode, and cvxpy's interface is the base class).

``ScipAdapter(persistent=True)`` — the agents' MPC (:mod:`agents.mpc`) keeps one SCIP model
alive across DPP re-solves. cvxpy's stock SCIP interface builds a fresh PySCIPOpt model on
every ``solve()``: for the paper's MIQP that Python-side construction (one ``quicksum`` per
row) costs ~30 ms per period, more than half the solve. With DPP the problem's *structure*
never changes between periods, only the numbers do. The adapter therefore builds the SCIP
model on the first call and afterwards only

* returns the model to its problem stage (``freeTransform``),
* changes the linear coefficients, sides and objective entries that differ
  from the previous call,

then optimises again. Any change of shape, cone sizes, integrality or
variable bounds rebuilds the model. SCIP restarts from scratch each time
(presolve included), exactly like the stock interface; there is no warm
start. ``solver_stats.solve_time`` is SCIP's own solving time, as with the
stock interface.

``ScipAdapter(disaggregate_cones=True)`` — the coordinator's joint MIQP
(:mod:`coordinator.centralized`) gets the agents' squared-cost cones disaggregated. Each
agent's objective reaches the solver as one second-order cone of dimension ~180 (``t >=
sum_i z_i^2`` through cvxpy's quad_over_lin, rows ``(1 + t, 1 - t, 2 z)``). SCIP
outer-approximates a cone with tangent planes; in that dimension they are weak and the
joint MIQP of six buildings ran into its time limit with an incumbent 0.3 % worse than the
ADMM answer. The extended formulation ``v_i = z_i, v_i^2 <= y_i, sum_i y_i <= t`` (Vielma,
Dunning, Huchette, Lubin, Math. Prog. Comp. 2017) is exact and each 1-D square is
approximated well: the same period was proven within the 1e-3 gap in 2.7 s (build and
polish included) at a 0.31 % lower cost. Cones of any other shape are passed as they are.
The model is built afresh on every call.

Both modes build the model the same way otherwise: the variables, the linear rows from the
CSR matrix (cvxpy's interface walks a dok_array) and every other cone row-for-row as cvxpy's
interface does (auxiliary variables ``t_i = b_i - A_i x`` with ``sum t_i^2 <= t_0^2, t_0 >=
0``; tests check both give the same optimum), infinite bounds as SCIP's infinity. They read
SCIP's answer the same way (:meth:`ScipAdapter._optimize`), as cvxpy's interface does but
for one case: a solver-error status with a solution counts as optimal_inaccurate whether
or not SCIP counted that solution.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cvxpy.settings as s
import numpy as np
import scipy.sparse as sp
from cvxpy.reductions.solvers.conic_solvers.conic_solver import dims_to_solver_dict
from cvxpy.reductions.solvers.conic_solvers.scip_conif import SCIP, STATUS_MAP

from grid.errors import ConfigError

if TYPE_CHECKING:
    from pyscipopt import Constraint, Expr, Model, Variable

log = logging.getLogger(__name__)


@dataclass
class _State:
    key: tuple[object, ...]
    model: Model
    x: list[Variable]  # SCIP variables of cvxpy's x, in column order
    conss: list[Constraint | None]  # one constraint per row of A (None for rows built empty)
    n_eq: int
    n_lin: int  # eq + leq rows
    A: sp.csr_matrix
    b: np.ndarray
    c: np.ndarray


class ScipAdapter(SCIP):
    """SCIP through cvxpy, the model kept between DPP re-solves (``persistent``) or the
    squared-cost cones disaggregated (``disaggregate_cones``); see the module doc.

    Use one instance per cvxpy problem: ``prob.solve(solver=ScipAdapter(persistent=True))``
    (cvxpy accepts solver instances). Options as for ``cp.SCIP`` (``scip_params={...}``).
    """

    def __init__(self, *, persistent: bool = False, disaggregate_cones: bool = False) -> None:
        super().__init__()
        if persistent and disaggregate_cones:
            raise ConfigError(
                "ScipAdapter",
                "persistent and disaggregate_cones",
                "one of them (a kept model updates stock cones only)",
            )
        self.persistent = persistent
        self.disaggregate_cones = disaggregate_cones
        self._state: _State | None = None
        self.builds = 0
        self.free_ms = 0.0

    def name(self) -> str:
        if self.persistent:
            return "SCIP_PERSISTENT"
        return "SCIP_DISAGGREGATED" if self.disaggregate_cones else "SCIP_ADAPTER"

    # cvxpy calls apply() then solve_via_data(); apply() is the stock one.

    # cvxpy's SCIP.solve_via_data is annotated `-> Solution` but returns (and its
    # invert() takes) the raw result dict, as this one does
    def solve_via_data(  # type: ignore[override]
        self,
        data: dict[str, Any],
        warm_start: bool,
        verbose: bool,
        solver_opts: dict[str, Any] | None,
        solver_cache: dict[str, Any] | None = None,
    ) -> dict[str, Any]:
        A = sp.csr_matrix(data[s.A])
        A.sum_duplicates()
        A.sort_indices()
        b = np.asarray(data[s.B], dtype=float)
        c = np.asarray(data[s.C], dtype=float)
        dims = dims_to_solver_dict(data[s.DIMS])
        lb = data.get(s.LOWER_BOUNDS)
        ub = data.get(s.UPPER_BOUNDS)
        key = (
            A.shape,
            dims[s.EQ_DIM],
            dims[s.LEQ_DIM],
            tuple(dims[s.SOC_DIM]),
            tuple(sorted(data[s.BOOL_IDX])),
            tuple(sorted(data[s.INT_IDX])),
            None if lb is None else np.asarray(lb, dtype=float).tobytes(),
            None if ub is None else np.asarray(ub, dtype=float).tobytes(),
        )
        st = self._state if self.persistent else None
        if st is None or st.key != key or not self._update(st, A, b, c):
            st = self._build(key, data, A, b, c, dims)
            if self.persistent:
                self._state = st
        model = st.model
        opts = dict(solver_opts or {})
        self._set_params(model, verbose, opts, data, dims)
        return self._optimize(st, data, dims)

    # -- building -----------------------------------------------------------------
    def _build(
        self,
        key: tuple[object, ...],
        data: dict[str, Any],
        A: sp.csr_matrix,
        b: np.ndarray,
        c: np.ndarray,
        dims: dict[str, Any],
    ) -> _State:
        from pyscipopt import Model, quicksum

        self.builds += 1
        model = Model()
        model.redirectOutput()
        model.hideOutput(True)
        lb_arr = data.get(s.LOWER_BOUNDS)
        ub_arr = data.get(s.UPPER_BOUNDS)
        x: list[Variable] = []
        lo: float | None
        hi: float | None
        for j, obj in enumerate(c):
            vtype = _vtype(j, data)
            if vtype == "BINARY":
                lo, hi = 0, 1
            else:
                lo = lb_arr[j] if lb_arr is not None else None
                hi = ub_arr[j] if ub_arr is not None else None
                lo = None if lo is not None and not np.isfinite(lo) else lo
                hi = None if hi is not None and not np.isfinite(hi) else hi
            x.append(model.addVar(name=f"x_{j}", vtype=vtype, lb=lo, ub=hi, obj=float(obj)))

        n_eq, n_leq = dims[s.EQ_DIM], dims[s.LEQ_DIM]
        n_lin = n_eq + n_leq
        conss: list[Constraint | None] = []
        indptr, indices, vals = A.indptr, A.indices, A.data
        for i in range(n_lin):
            lo_, hi_ = indptr[i], indptr[i + 1]
            if lo_ == hi_:
                conss.append(None)
                continue
            expr = quicksum(float(vals[k]) * x[indices[k]] for k in range(lo_, hi_))
            conss.append(model.addCons(expr == float(b[i]) if i < n_eq else expr <= float(b[i])))
        start = n_lin
        for size in dims[s.SOC_DIM]:
            if not (self.disaggregate_cones and _disaggregated_cone(model, x, A, b, start, size)):
                conss += _stock_cone(model, x, A, b, start, size)
            start += size
        return _State(
            key=key, model=model, x=x, conss=conss, n_eq=n_eq, n_lin=n_lin, A=A.copy(), b=b.copy(), c=c.copy()
        )

    def _update(self, st: _State, A: sp.csr_matrix, b: np.ndarray, c: np.ndarray) -> bool:
        """Apply the changed numbers to the kept model; False if it must be rebuilt."""
        model = st.model
        t0 = time.perf_counter()
        model.freeTransform()
        self.free_ms = (time.perf_counter() - t0) * 1e3
        same_pattern = (
            A.nnz == st.A.nnz and np.array_equal(A.indptr, st.A.indptr) and np.array_equal(A.indices, st.A.indices)
        )
        if same_pattern:
            k = np.flatnonzero(A.data != st.A.data)
            rows = np.searchsorted(A.indptr, k, side="right") - 1
            cols = A.indices[k]
            new_vals = A.data[k]
        else:
            diff = (A - st.A).tocoo()
            mask = diff.data != 0
            rows, cols = diff.row[mask], diff.col[mask]
            new_vals = np.asarray(A[rows, cols]).ravel() if rows.size else np.zeros(0)
        for i, j, v in zip(rows.tolist(), cols.tolist(), new_vals.tolist()):
            cons = st.conss[i]
            if cons is None:
                return False
            model.chgCoefLinear(cons, st.x[j], v)
        for i in np.flatnonzero(b != st.b).tolist():
            cons = st.conss[i]
            if cons is None:
                return False
            v = float(b[i])
            if i < st.n_eq or i >= st.n_lin:  # equality row (incl. cone links)
                if v > st.b[i]:
                    model.chgRhs(cons, v)
                    model.chgLhs(cons, v)
                else:
                    model.chgLhs(cons, v)
                    model.chgRhs(cons, v)
            else:
                model.chgRhs(cons, v)
        changed = np.flatnonzero(c != st.c)
        if changed.size:
            from pyscipopt import quicksum

            model.setObjective(quicksum(float(c[j]) * st.x[j] for j in changed.tolist()), clear=False)
        st.A, st.b, st.c = A.copy(), b.copy(), c.copy()
        return True

    # -- solving ------------------------------------------------------------------
    def _optimize(self, st: _State, data: dict[str, Any], dims: dict[str, Any]) -> dict[str, Any]:
        model = st.model
        try:
            model.optimize()
        except Exception as exc:  # pragma: no cover - pyscipopt raises plain Exception for SCIP's error codes
            log.warning("SCIP failed: %s", exc)
        status = model.getStatus()
        solution: dict[str, Any] = {
            s.SOLVE_TIME: model.getSolvingTime(),
            s.NUM_ITERS: model.getNLPIterations(),
            "scip_status": status,
            "model": model,
        }
        has_sol = max(model.getNSols(), model.getNCountedSols()) > 0
        if has_sol:
            sol = model.getBestSol()
            if sol is not None:  # there is one (has_sol)
                solution["primal"] = np.array([sol[v] for v in st.x])
            solution["value"] = np.nan if status == "timelimit" else model.getObjVal()
        mapped = STATUS_MAP.get(status, s.SOLVER_ERROR)
        if mapped == s.SOLVER_ERROR and has_sol:
            mapped = s.OPTIMAL_INACCURATE
        if status == "timelimit":
            mapped = s.OPTIMAL_INACCURATE if has_sol else s.SOLVER_ERROR
        solution["status"] = mapped
        return solution


def _stock_cone(
    model: Model, x: list[Variable], A: sp.csr_matrix, b: np.ndarray, start: int, size: int
) -> list[Constraint | None]:
    """The cone of rows ``start`` .. ``start + size - 1`` as cvxpy's interface builds it:
    ``t_r + A_r x = b_r`` and ``sum t_r^2 <= t_0^2``, ``t_0 >= 0``; returns the rows' constraints."""
    from pyscipopt import quicksum

    indptr, indices, vals = A.indptr, A.indices, A.data
    t = [
        model.addVar(name=f"soc_t_{start + r}", vtype="CONTINUOUS", lb=(0 if r == 0 else None), ub=None)
        for r in range(size)
    ]
    conss: list[Constraint | None] = []
    for r in range(size):
        i = start + r
        lo_, hi_ = indptr[i], indptr[i + 1]
        expr = t[r] + quicksum(float(vals[k]) * x[indices[k]] for k in range(lo_, hi_))
        conss.append(model.addCons(expr == float(b[i])))
    model.addCons(quicksum(v * v for v in t[1:]) <= t[0] * t[0])
    return conss


def _disaggregated_cone(model: Model, x: list[Variable], a: sp.csr_matrix, b: np.ndarray, r: int, m: int) -> bool:
    """The cone of rows ``r`` .. ``r + m - 1`` disaggregated when it has quad_over_lin's shape
    (see the module doc); False (nothing added) for any other cone.

    ``s - A x`` in SOC: rows r (t), r+1.. (w). quad_over_lin shape: rows r and r+1 are
    (c0 - q) and (c1 + q) with c0 + c1 = k > 0, so ||w_rest||^2 <= k (t - w_0), t - w_0 affine.
    """
    from pyscipopt import quicksum

    if m <= 2:
        return False
    k = float(b[r] + b[r + 1])
    if (a[r] + a[r + 1]).nnz != 0 or not k > 0:
        return False
    lin = _expr(a, b, r, x) - _expr(a, b, r + 1, x)  # t - w_0
    ys = []
    for i in range(r + 2, r + m):
        v = model.addVar(lb=None, ub=None)
        y = model.addVar(lb=0.0, ub=None)
        model.addCons(v == _expr(a, b, i, x))
        model.addCons(v * v <= y)
        ys.append(y)
    model.addCons(quicksum(ys) <= k * lin)
    return True


def _expr(a: sp.csr_matrix, b: np.ndarray, i: int, x: list[Variable], sign: float = -1.0) -> Expr:
    """b[i] + sign * (A[i] @ x) as a SCIP expression."""
    from pyscipopt import quicksum

    lo, hi = a.indptr[i], a.indptr[i + 1]
    expr: Expr = float(b[i]) + quicksum(sign * float(a.data[k]) * x[a.indices[k]] for k in range(lo, hi))
    return expr


def _vtype(j: int, data: dict[str, Any]) -> str:
    if j in data[s.BOOL_IDX]:
        return "BINARY"
    if j in data[s.INT_IDX]:
        return "INTEGER"
    return "CONTINUOUS"


__all__ = ["ScipAdapter"]
