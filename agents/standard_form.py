"""Export an agent's period MIQP as a :class:`grid.protocol.local_problem.LocalProblem`.

The coordinator solves the joint problem of all buildings (centralized mode)
and the fixed-binary remainder of the ADMM finish from what the agents ship,
without importing the agents' code. What is shipped is the canonical conic
data cvxpy hands to SCIP for the agent's own DPP problem at the current
parameter values (the same matrices the agent's solver sees), with the
coupling term switched off, plus the columns of the pump flows u (energy_in
= B u) and the binaries of the latest solution. The ATES formulation lives
only in :mod:`agents.mpc`.
"""

from __future__ import annotations

from typing import Protocol

import cvxpy as cp
import cvxpy.settings as s
import numpy as np
from cvxpy.reductions.dcp2cone.cone_matrix_stuffing import ConeMatrixStuffing
from cvxpy.reductions.solvers.conic_solvers.conic_solver import dims_to_solver_dict

from agents.ates_model import AtesParams
from grid.errors import SolverError
from grid.protocol.local_problem import LocalProblem, from_conic_data
from grid.scip import ScipAdapter


class PeriodProblem(Protocol):
    """What :func:`export` reads of an agent's period problem (``agents.mpc._Problem`` has these)."""

    #: the coupling term's parameters, switched off for the export
    coupling_gain: cp.Parameter
    w: cp.Parameter
    #: the pump flows, whose columns the coordinator needs (energy_in = B u)
    u: cp.Variable
    problem: cp.Problem
    scip: ScipAdapter
    #: the objective's divisor (energy scale squared)
    scale2: float


def export(prob: PeriodProblem, horizon: int, params: AtesParams) -> LocalProblem:
    """The standard form of the MIQP ``prob`` (an ``agents.mpc._Problem``) as last prepared.

    Used through :meth:`agents.mpc.MpcController.local_problem`, after an
    MIQP solve of the period: the state and forecast parameters are the ones
    of that solve; the coupling term is set to zero (the shipped objective is
    the local cost only); ``bool_values`` are that solve's binaries. Raises
    :class:`SolverError` when there is no solution to take the binaries from.
    """
    prob.coupling_gain.value = 0.0
    prob.w.value = np.zeros(horizon)
    problem = prob.problem
    data, chain, inverse = problem.get_problem_data(solver=prob.scip)
    stuffing = next(i for i, r in enumerate(chain.reductions) if isinstance(r, ConeMatrixStuffing))
    offsets = inverse[stuffing].var_offsets
    _, offset, _, _ = data[s.PARAM_PROB].apply_parameters()
    dims = dims_to_solver_dict(data[s.DIMS])
    n = int(np.asarray(data[s.C]).size)
    x = np.full(n, np.nan)
    names = [""] * n
    for var in problem.variables():
        if var.id in offsets:
            k = offsets[var.id]
            # the binary blocks are s_h_int / s_n_int: column k + i is mode s_h / s_n of step i
            names[k : k + var.size] = [f"{var.name().removesuffix('_int')}[{i}]" for i in range(var.size)]
            if var.value is not None:
                x[k : k + var.size] = np.asarray(var.value, dtype=float).ravel(order="F")
    bool_cols = sorted(int(j) for j in data[s.BOOL_IDX])
    if data[s.INT_IDX]:
        raise SolverError("unsupported", "integer (non-binary) columns in the local problem")
    values = x[bool_cols]
    if not np.all(np.isfinite(values)):
        raise SolverError("no_solution", "no MIQP solution to take the binaries from")
    flow_cols = offsets[prob.u.id] + np.arange(horizon)
    return from_conic_data(
        data[s.A],
        data[s.B],
        data[s.C],
        float(offset),
        dims[s.EQ_DIM],
        dims[s.LEQ_DIM],
        dims[s.SOC_DIM],
        data.get(s.LOWER_BOUNDS),
        data.get(s.UPPER_BOUNDS),
        bool_cols,
        np.clip(np.round(values), 0, 1),
        flow_cols,
        params.b_gj_h_per_m3,
        objective_scale=prob.scale2,
        bool_labels=[names[j] for j in bool_cols],
    )


__all__ = ["PeriodProblem", "export"]
