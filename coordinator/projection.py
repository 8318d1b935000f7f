"""The ADMM coordinator step: the projection onto the coupling set, and the solver settings.

* :class:`Projection` — z = argmin sum_a w_a ||z_a - v_a||^2 over a
  :class:`~coordinator.constraints.CouplingSet`, built once per set (``v`` a
  Parameter); the least-violating point when the set is empty;
* :class:`ActiveSetProjection` — the same by constraint generation (only the interaction
  rows near the limit, until every row holds), for large well sets;
* :func:`rows_near_limit` — the rows such a pass keeps;
* :func:`solve_clarabel` and :data:`CLARABEL_OPTS` — how every coupling problem is solved.
"""

from __future__ import annotations

import logging
import time
import warnings
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from coordinator.constraints import FEASIBLE_VIOLATION, SPARSE_MIN_WELLS, CouplingSet
from grid.errors import ConfigError, SolverError, require_finite_array, require_range

if TYPE_CHECKING:
    import cvxpy as cp

log = logging.getLogger(__name__)

#: cvxpy's statuses of an empty constraint set (cvxpy.INFEASIBLE, cvxpy.INFEASIBLE_INACCURATE)
_INFEASIBLE = ("infeasible", "infeasible_inaccurate")


class Projection:
    """z = argmin sum_a w_a ||z_a - v_a||^2 over the coupling set (Clarabel).

    Built once per :class:`CouplingSet` with ``v`` a Parameter. ``weights``
    (one positive number per agent, None: all 1) weigh the agents' distances
    (a neighbourhood's share of a consensus, :mod:`coordinator.neighbourhoods`).
    When the set is empty (the history already violates a limit beyond
    repair), the least-violating point is returned instead: first the
    smallest normalized violation, then the closest point with that violation.
    """

    def __init__(
        self,
        coupling: CouplingSet,
        solver: str = "CLARABEL",
        energy_scale_gj: float = 100.0,
        weights: ArrayLike | None = None,
    ) -> None:
        import cvxpy as cp

        self.coupling = coupling
        n, N = len(coupling.agents), coupling.N
        self.weights = _agent_weights(weights, n)
        self.solver = solver
        # solved in units of `energy_scale_gj` (about the size of a period's
        # energy) so that the solver's tolerances are small in GJ as well
        self.scale = float(require_range("energy_scale_gj", energy_scale_gj, 0.0, None, low_open=True))
        self.v = cp.Parameter((n, N), name="v_scaled", value=np.zeros((n, N)))
        t0 = time.perf_counter()
        z = cp.Variable((n, N), name="z_scaled")
        cons, _ = coupling.constraints({a: self.scale * z[i, :] for i, a in enumerate(coupling.agents)})
        self._z = z
        self._hard = cp.Problem(cp.Minimize(squared_distance(z, self.v, self.weights)), cons)
        z2 = cp.Variable((n, N), name="z_lv_scaled")
        cons2, viol = coupling.constraints(
            {a: self.scale * z2[i, :] for i, a in enumerate(coupling.agents)}, slack=True
        )
        self._z2 = z2
        self._viol_min = cp.Problem(cp.Minimize(viol), cons2)
        self.viol_cap = cp.Parameter(nonneg=True, name="violation_cap", value=0.0)
        self._closest = cp.Problem(
            cp.Minimize(squared_distance(z2, self.v, self.weights)), cons2 + [viol <= self.viol_cap]
        )
        self.build_ms = (time.perf_counter() - t0) * 1e3
        self.last_feasible = True
        self.last_ms = 0.0

    def project(self, v: Mapping[str, ArrayLike]) -> dict[str, np.ndarray]:
        """Projection of the per-agent vectors ``v`` (after ``coupling.set_period``)."""
        import cvxpy as cp

        c = self.coupling
        vals = np.vstack([require_finite_array(f"v[{a}]", v[a], c.N) for a in c.agents])
        scale = self.scale
        self.v.value = vals / scale
        t0 = time.perf_counter()
        status = _solve(self._hard, self.solver)
        if status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            self.last_feasible = True
            z = self._z.value
        else:
            # infeasible, or the interior-point method stopped (Clarabel's 'solver_error' on a
            # coupling set that is empty or nearly so, measured at d = 2.25): the slack form
            # is always feasible, so its least violation says which of the two it was
            st = _solve(self._viol_min, self.solver)
            if st not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
                what = "projection onto the coupling set" if status not in _INFEASIBLE else "least-violation projection"
                raise SolverError(f"{status}, then {st}", f"{what} failed")
            best = max(0.0, float(self._viol_min.value))
            self.viol_cap.value = best * (1.0 + 1e-6) + 1e-9
            st = _solve(self._closest, self.solver)
            if st not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
                raise SolverError(str(st), "closest least-violating projection failed")
            z = self._z2.value
            # an empty set stays reported as empty, as before; a stopped solver's answer is a point
            # of the set when its least violation is nil
            self.last_feasible = status not in _INFEASIBLE and best <= FEASIBLE_VIOLATION
            if status in _INFEASIBLE:
                log.info("coupling set empty this period: least-violating projection (violation %.3g)", best)
            else:
                log.warning(
                    "projection solver status %s: solved in slack form instead (least violation %.3g)", status, best
                )
        self.last_ms = (time.perf_counter() - t0) * 1e3
        if z is None:
            raise SolverError(str(status), "the projection's solver gave no point")
        return {a: scale * np.asarray(z[i], dtype=np.float64) for i, a in enumerate(c.agents)}


#: From this many wells on, :class:`coordinator.period_coupling.CouplingCache` projects with
#: :class:`ActiveSetProjection` and the ADMM finish generates its interaction rows too
#: (:func:`coordinator.centralized.solve_joint`); below it the whole problems. The same
#: threshold as the sparse form: the shipped 10-building scenarios stay below it (at most
#: about 60 wells); the 30-building city crosses it in its second half. (It was 128: at 64-80
#: wells the 30-building city's whole finish took about 11 s of a 14 s coordinated period.)
ACTIVE_SET_MIN_WELLS = SPARSE_MIN_WELLS

#: an interaction row within this fraction of the limit is kept in the next solve
ACTIVE_NEAR_REL = 1e-2


def rows_near_limit(disturbance_k: np.ndarray, limit_k: float) -> np.ndarray:
    """Flat indices (``well * N + step``) of the interaction rows within ``ACTIVE_NEAR_REL`` of
    the limit: the rows a constraint-generation pass keeps (:class:`ActiveSetProjection`, the
    finish of :func:`coordinator.centralized.solve_joint`)."""
    return np.flatnonzero(np.ravel(disturbance_k) >= limit_k * (1.0 - ACTIVE_NEAR_REL))


class ActiveSetProjection:
    """The projection of :class:`Projection` by constraint generation (large sets).

    At a city's optimum only a few per cent of the interaction rows (well,
    step) are at their limit, and the interior-point solver's cost is the
    factorisation of the whole space x time graph the rows make. This
    projection solves the QP with only the rows that were within
    ``ACTIVE_NEAR_REL`` of the limit (in the previous round's answer, or in
    ``v`` itself at the first round), checks every row exactly with
    :meth:`CouplingSet.evaluate`, adds the violated ones and solves again
    until none is violated (``FEAS_TOL_K``). The answer of a relaxation that
    satisfies every row is the projection onto the whole set: the same point
    as :class:`Projection`, to the solver's tolerance. When the kept rows (or
    the balance, whose rows are always kept) cannot all hold, the same rows
    are solved with a slack each, in :class:`Projection`'s two stages (least
    normalized violation, then the closest point with it), and rows left out
    are added while the answer violates them: a left-out row that holds at the
    relaxation's answer needs no slack, so that answer is the whole problem's
    least-violating point. Each pass builds its problem anew, compiled with
    its Parameters as constants. When a pass fails otherwise (a solver
    failure), the whole problem is solved by :class:`Projection` as before.
    """

    #: rows violated by more than this count as violated [K]
    FEAS_TOL_K = 1e-9
    #: an empty set whose least-violating point needs more than this share of the rows is
    #: solved whole (its passes would cost more than the whole problem)
    RELAXED_MAX_ROW_SHARE = 0.5

    def __init__(
        self,
        coupling: CouplingSet,
        solver: str = "CLARABEL",
        energy_scale_gj: float = 100.0,
        max_passes: int = 8,
        weights: ArrayLike | None = None,
    ) -> None:
        import cvxpy as cp

        self.coupling = coupling
        self.solver = solver
        self.weights = _agent_weights(weights, len(coupling.agents))
        self.scale = float(require_range("energy_scale_gj", energy_scale_gj, 0.0, None, low_open=True))
        self.max_passes = int(max_passes)
        n, N = len(coupling.agents), coupling.N
        self.v = cp.Parameter((n, N), name="v_scaled", value=np.zeros((n, N)))
        self._rows: np.ndarray | None = None
        self._full: Projection | None = None
        self.build_ms = 0.0
        self.last_feasible = True
        self.last_ms = 0.0
        self.last_passes = 0
        self.last_rows = 0
        self.fallbacks = 0

    def _near(self, energies: Mapping[str, np.ndarray]) -> np.ndarray:
        """Flat indices of the rows within ACTIVE_NEAR_REL of the limit for these energies."""
        rep = self.coupling.evaluate(energies)
        limit = self.coupling.settings.interaction_limit_k
        return rows_near_limit(rep.disturbance_k, limit)

    def _fall_back(self, v: Mapping[str, ArrayLike], reason: str) -> dict[str, np.ndarray]:
        self.fallbacks += 1
        log.info("active-set projection: %s; the whole problem instead", reason)
        if self._full is None:
            self._full = Projection(self.coupling, self.solver, self.scale, self.weights)
        out = self._full.project(v)
        self.last_feasible = self._full.last_feasible
        self._rows = None
        return out

    def _point(self, z: cp.Variable) -> dict[str, np.ndarray]:
        value = np.asarray(z.value, dtype=np.float64)
        return {a: self.scale * value[i] for i, a in enumerate(self.coupling.agents)}

    def _closest(self, rows: np.ndarray) -> dict[str, np.ndarray] | str:
        """The closest point meeting the kept rows and the balance, or the solver's status."""
        import cvxpy as cp

        c = self.coupling
        z = cp.Variable(self.v.shape, name="z_scaled")
        cons, _ = c.constraints({a: self.scale * z[i, :] for i, a in enumerate(c.agents)}, interaction_rows=rows)
        status = _solve(
            cp.Problem(cp.Minimize(squared_distance(z, self.v, self.weights)), cons), self.solver, once=True
        )
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or z.value is None:
            return status
        return self._point(z)

    def _least_violating(self, rows: np.ndarray) -> dict[str, np.ndarray] | str:
        """:class:`Projection`'s two stages on the kept rows: the smallest normalized violation,
        then the closest point with it; or the failing stage's status."""
        import cvxpy as cp

        c = self.coupling
        z = cp.Variable(self.v.shape, name="z_lv_scaled")
        cons, viol = c.constraints(
            {a: self.scale * z[i, :] for i, a in enumerate(c.agents)}, slack=True, interaction_rows=rows
        )
        first = cp.Problem(cp.Minimize(viol), cons)
        status = _solve(first, self.solver, once=True)
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return f"least violation: {status}"
        cap = max(0.0, float(first.value)) * (1.0 + 1e-6) + 1e-9
        second = cp.Problem(cp.Minimize(squared_distance(z, self.v, self.weights)), cons + [viol <= cap])
        status = _solve(second, self.solver, once=True)
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or z.value is None:
            return f"closest least-violating point: {status}"
        return self._point(z)

    def project(self, v: Mapping[str, ArrayLike]) -> dict[str, np.ndarray]:
        """Projection of the per-agent vectors ``v`` (after ``coupling.set_period``)."""
        import cvxpy as cp

        c = self.coupling
        vals = np.vstack([require_finite_array(f"v[{a}]", v[a], c.N) for a in c.agents])
        t0 = time.perf_counter()
        self.v.value = vals / self.scale
        given = {a: vals[i] for i, a in enumerate(c.agents)}
        rows = self._near(given)
        if self._rows is not None:
            rows = np.union1d(rows, self._rows)
        limit = c.settings.interaction_limit_k
        out: dict[str, np.ndarray] | None = None
        relaxed = False  # the kept rows (or the balance) cannot all hold: the least-violating point
        for k in range(1, self.max_passes + 1):
            if relaxed and rows.size > self.RELAXED_MAX_ROW_SHARE * c.n_wells * c.N:
                # most rows violated at the least-violating point: the whole problem is cheaper
                out = self._fall_back(v, f"pass {k}: least-violating point needs {rows.size} rows")
                break
            if relaxed:
                cand_or_status = self._least_violating(rows)
            else:
                cand_or_status = self._closest(rows)
            if isinstance(cand_or_status, str):
                if not relaxed and cand_or_status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
                    relaxed = True  # the same rows again, each with its slack
                    cand_or_status = self._least_violating(rows)
                if isinstance(cand_or_status, str):
                    out = self._fall_back(v, f"pass {k} with {rows.size} rows: {cand_or_status}")
                    break
            cand = cand_or_status
            rep = c.evaluate(cand)
            dist = rep.disturbance_k.ravel()
            violated = np.setdiff1d(np.flatnonzero(dist > limit + self.FEAS_TOL_K), rows)
            self.last_passes, self.last_rows = k, int(rows.size)
            if violated.size == 0:
                # every row left out holds: the point of the whole problem (the kept rows'
                # problem is a relaxation of it, and its answer is feasible for the whole)
                self.last_feasible = not relaxed
                self._rows = np.union1d(rows, rows_near_limit(dist, limit))
                out = cand
                if relaxed:
                    log.info("coupling set empty this period: least-violating projection (%d rows kept)", rows.size)
                break
            rows = np.union1d(np.union1d(rows, violated), rows_near_limit(dist, limit))
        if out is None:
            out = self._fall_back(v, f"rows still violated after {self.max_passes} passes")
        self.last_ms = (time.perf_counter() - t0) * 1e3
        log.debug("active-set projection: %d passes, %d of %d rows", self.last_passes, self.last_rows, c.n_wells * c.N)
        return out


def _agent_weights(weights: ArrayLike | None, n: int) -> np.ndarray | None:
    """Validated per-agent weights of a projection's distance (None: all 1)."""
    if weights is None:
        return None
    w = require_finite_array("weights", weights, n)
    if np.any(w <= 0):
        raise ConfigError("weights", w.tolist(), "positive numbers, one per agent")
    return w


def squared_distance(z: cp.Expression, v: cp.Expression, weights: np.ndarray | None) -> cp.Expression:
    """sum_a weights[a] ||z[a, :] - v[a, :]||^2 (rows are agents); the plain sum of squares
    without weights."""
    import cvxpy as cp

    diff = z - v if weights is None else cp.multiply(np.sqrt(weights)[:, None], z - v)
    out: cp.Expression = cp.sum_squares(diff)
    return out


#: Clarabel tolerances tighter than its defaults (1e-8): the projections and
#: finishes are small, and their answers are compared at 1e-6.
CLARABEL_OPTS = {"tol_gap_abs": 1e-9, "tol_gap_rel": 1e-9, "tol_feas": 1e-9}


#: Clarabel's second try when the first stalls (NumericalError, InsufficientProgress or its
#: iteration limit): ten times its default static regularisation of the KKT system. On the
#: dense city's finishes that failed it came back AlmostSolved (cvxpy: optimal_inaccurate) in
#: 40 iterations where the first try stalled at 93; the answer is then scored exactly by the
#: coupling report like any other.
CLARABEL_RETRY_OPTS = dict(CLARABEL_OPTS, static_regularization_constant=1e-7)


def solve_clarabel(problem: cp.Problem, once: bool = False) -> str:
    """Solve with Clarabel at :data:`CLARABEL_OPTS`, once more at :data:`CLARABEL_RETRY_OPTS`
    when that stalls; the status (``"solver_error"`` when both raise). ``once`` for a problem
    built for a single solve: its Parameters are taken as constants (``ignore_dpp``), which
    compiles faster and in far less memory."""
    import cvxpy as cp

    status = "solver_error"
    for opts in (CLARABEL_OPTS, CLARABEL_RETRY_OPTS):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # optimal_inaccurate is said by the status
                problem.solve(solver=cp.CLARABEL, ignore_dpp=once, **opts)
        except cp.error.SolverError as exc:
            log.warning("Clarabel failed (%s): %s", "first try" if opts is CLARABEL_OPTS else "retry", exc)
            status = "solver_error"
            continue
        status = problem.status
        if status != cp.USER_LIMIT:
            break
    return status


def _solve(problem: cp.Problem, solver: str, once: bool = False) -> str:
    """Solve; ``once``: see :func:`solve_clarabel`."""
    import cvxpy as cp

    if solver == "CLARABEL":
        return solve_clarabel(problem, once)
    try:
        problem.solve(solver=solver, ignore_dpp=once)
    except cp.error.SolverError as exc:
        log.warning("%s failed: %s", solver, exc)
        return "solver_error"
    status: str = problem.status
    return status


__all__ = [
    "Projection",
    "ActiveSetProjection",
    "ACTIVE_SET_MIN_WELLS",
    "ACTIVE_NEAR_REL",
    "rows_near_limit",
    "solve_clarabel",
    "squared_distance",
    "CLARABEL_OPTS",
    "CLARABEL_RETRY_OPTS",
]
