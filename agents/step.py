"""The agent's step without transport: forecast -> MPC -> plan, and plan -> plant.

One implementation of what a building does in a period, shared by the
building process (:mod:`agents.process`), the single-building closed loop
(:mod:`agents.closed_loop`) and the in-process coordination tests:

* :func:`solve_plan` solves the MPC over the forecast (optionally with the
  coordinator's coupling terms or fixed modes) and returns a
  :class:`PlanResult`; a failed solve gives the safe fallback (storing mode,
  zero flow, the backup covers the demand) with the solver's status;
* :func:`conventional_plan` is the zero plan of a building without a doublet;
* :func:`plan_message` turns a result into the wire ``Plan``;
* the plant step itself is :func:`agents.plant.apply_flow`.

Pure functions over arrays and small records; no bus, no clock.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from grid.errors import ConfigError, MessageError, SolverError
from grid.protocol import messages as m

log = logging.getLogger(__name__)

__all__ = ["PlanResult", "solve_plan", "fallback_plan", "conventional_plan", "plan_message", "binary"]


def binary(values: Any) -> list[int]:
    """Mode values as 0/1 integers (a relaxed 0.4999 is 0)."""
    return [int(float(v) >= 0.5) for v in np.asarray(values, dtype=float).ravel()]


@dataclass(frozen=True)
class PlanResult:
    """One period's plan over the horizon N (arrays of length N; ``q_s_gj`` N + 1)."""

    u_m3_per_h: np.ndarray
    energy_in_gj: np.ndarray
    q_s_gj: np.ndarray
    s_h: list[int]
    s_n: list[int]
    #: objective as minimised (with any coupling term); 0 for fallback and conventional plans
    cost: float
    #: objective without the coupling term (NaN when unknown)
    local_cost: float
    status: str
    solve_ms: float
    solver_ms: float
    #: True when the solve failed and this is the safe fallback
    failed: bool = False


def _decaying_store(q_s_gj: float, horizon: int, loss_a: float) -> np.ndarray:
    """Q_s over the horizon with no flow: Q_s,t = A^t Q_s,0 (N + 1 values)."""
    q = [float(q_s_gj)]
    for _ in range(horizon):
        q.append(loss_a * q[-1])
    return np.asarray(q)


def fallback_plan(q_s_gj: float, horizon: int, loss_a: float, status: str, solve_ms: float = 0.0) -> PlanResult:
    """The safe fallback: storing mode, no flow, the backup covers the demand."""
    zeros = np.zeros(horizon)
    return PlanResult(
        zeros,
        zeros.copy(),
        _decaying_store(q_s_gj, horizon, loss_a),
        [0] * horizon,
        [0] * horizon,
        0.0,
        math.nan,
        f"fallback:{status}"[:64],
        solve_ms,
        math.nan,
        failed=True,
    )


def conventional_plan(q_s_gj: float, horizon: int, loss_a: float) -> PlanResult:
    """A building without an active doublet: nothing to pump, the conventional system serves."""
    zeros = np.zeros(horizon)
    q = np.asarray([q_s_gj * loss_a**t for t in range(horizon + 1)])
    return PlanResult(zeros, zeros.copy(), q, [0] * horizon, [0] * horizon, 0.0, 0.0, "conventional", 0.0, 0.0)


def solve_plan(
    controller: Any,
    q_s_gj: float,
    forecast_gj: np.ndarray,
    *,
    coupling: Any = None,
    fixed_modes: tuple[np.ndarray, np.ndarray] | None = None,
    volume_cap: Any = None,
    label: str = "",
) -> PlanResult:
    """Solve the MPC (``agents.mpc.MpcController``) from the measured state over the forecast.

    ``volume_cap`` (an ``agents.mpc.VolumeCap``) keeps the wells' yearly permit volumes.

    A :class:`SolverError` (infeasible, time limit without a solution, ...)
    or invalid input gives :func:`fallback_plan` with the reason as status;
    ``label`` names the building and period in that log line.
    """
    t0 = time.perf_counter()
    try:
        extra = {} if volume_cap is None else {"volume_cap": volume_cap}
        res = controller.solve(q_s_gj, forecast_gj, coupling=coupling, fixed_modes=fixed_modes, **extra)
    except (SolverError, ConfigError, MessageError, ValueError) as exc:
        log.warning("%sMPC failed (%s); fallback plan", f"{label}: " if label else "", exc)
        status = getattr(exc, "status", type(exc).__name__)
        return fallback_plan(
            q_s_gj, controller.horizon, controller.params.loss_a, str(status), (time.perf_counter() - t0) * 1000.0
        )
    local = float(res.cost) - (coupling.penalty(res.energy_in_gj) if coupling is not None else 0.0)
    return PlanResult(
        np.asarray(res.u_m3_per_h, dtype=float),
        np.asarray(res.energy_in_gj, dtype=float),
        np.asarray(res.q_s_gj, dtype=float),
        binary(res.s_h),
        binary(res.s_n),
        float(res.cost),
        local,
        str(res.status)[:64],
        float(res.solve_ms),
        float(res.solver_ms or 0.0),
    )


def plan_message(
    result: PlanResult,
    envelope: dict[str, Any],
    agent_id: str,
    round_no: int,
    forecast_gj: np.ndarray,
    loss_a: float,
    problem: Any = None,
    permit_requests_sent: int = 0,
) -> m.Plan:
    """The wire ``Plan`` of a result (``envelope``: sender, run_id, period, sim_time_h;
    ``permit_requests_sent``: the building's permit requests so far)."""
    local = None if math.isnan(result.local_cost) else result.local_cost
    solver_ms = 0.0 if math.isnan(result.solver_ms) else result.solver_ms
    return m.Plan(
        **envelope,
        agent_id=agent_id,
        round=round_no,
        u_m3_per_h=[float(x) for x in result.u_m3_per_h],
        energy_in_gj=[float(x) for x in result.energy_in_gj],
        q_s_gj=[float(x) for x in result.q_s_gj],
        demand_gj=[float(x) for x in forecast_gj],
        forecast_gj=[float(x) for x in forecast_gj],
        s_h=list(result.s_h),
        s_n=list(result.s_n),
        cost=result.cost,
        status=result.status,
        solve_ms=result.solve_ms,
        solver_ms=solver_ms,
        loss_a=loss_a,
        local_cost=local,
        problem=problem,
        permit_requests_sent=permit_requests_sent,
    )
