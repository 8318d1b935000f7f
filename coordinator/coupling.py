"""Coupling figures reported with every decision (pure functions).

These measure the two coupling constraints of docs/coordination.md for a set of
plans; the default algorithm only reports them, an enforcing algorithm
(ADMM, ...) drives them to their limits.

* **Interaction**: the temperature disturbance at well ``j`` caused by the
  *other* buildings' wells of the opposite kind,
  ``dT_j = sum_i |G[j, i]| * E_i``, with ``E_i`` the largest energy the plan
  keeps in well ``i`` over the horizon: for a warm well the peak of the
  planned stored energy ``max(0, max_k Q_s[k])``, for a cold well
  ``max(0, -min_k Q_s[k])`` (``Q_s > 0`` is net warm storage, ``< 0`` net
  cold, see agents.ates_model). Its residual is ``max(0, max_j dT_j - limit)`` [K].
* **Net-zero balance**: the cumulative applied net energy ``sum B*u`` of the
  area since the start of the balancing window; residual
  ``max(0, |net| - tolerance)`` [GJ].
"""

from __future__ import annotations

import numpy as np

from coordinator.algorithm import Interaction
from grid.protocol.messages import Plan


def well_energies_gj(interaction: Interaction, plans: dict[str, Plan]) -> np.ndarray:
    """E_i per well of ``interaction.well_ids`` [GJ] (0 for buildings without a plan)."""
    e = np.zeros(len(interaction.well_ids))
    for i, (bid, kind) in enumerate(zip(interaction.building_ids, interaction.kinds)):
        plan = plans.get(bid)
        if plan is None:
            continue
        q = np.asarray(plan.q_s_gj, dtype=float)
        e[i] = max(0.0, float(q.max())) if kind == "warm" else max(0.0, float(-q.min()))
    return e


def planned_disturbance_k(interaction: Interaction | None, plans: dict[str, Plan]) -> tuple[float, str]:
    """(largest dT_j [K], the well where it occurs) for these plans."""
    if interaction is None or not interaction.well_ids:
        return 0.0, ""
    g = np.abs(np.asarray(interaction.g_k_per_gj, dtype=float))
    e = well_energies_gj(interaction, plans)
    b = np.asarray(interaction.building_ids)
    k = np.asarray(interaction.kinds)
    # only other buildings' wells of the opposite kind count
    mask = (b[:, None] != b[None, :]) & (k[:, None] != k[None, :])
    dt = (g * mask) @ e
    j = int(np.argmax(dt))
    return float(dt[j]), interaction.well_ids[j]


def interaction_residual_k(disturbance_k: float, limit_k: float) -> float:
    return max(0.0, disturbance_k - limit_k)


def balance_residual_gj(cumulative_net_energy_gj: float, tolerance_gj: float) -> float:
    return max(0.0, abs(cumulative_net_energy_gj) - tolerance_gj)
