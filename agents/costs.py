"""The MPC's cost weights and the cost of an applied period, without cvxpy.

:class:`agents.mpc.MpcController` minimises these terms; a building whose plans need no
MPC (no doublet yet: the conventional plan) still prices its applied periods with them,
and so does not import cvxpy and SCIP until its first doublet pumps (``agents.process``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents import ates_model as am
from agents.ates_model import AtesParams
from grid.errors import require_range


@dataclass(frozen=True)
class CostWeights:
    """Objective weights of (4a), all >= 0.

    ``c1`` weighs the squared tracking gap (Q_b + Q_th)^2, ``c2`` the squared
    heat-pump electricity, ``c3`` the squared groundwater-pump electricity,
    each per GJ^2 (energies in GJ per period). ``c_backup`` is a linear cost
    per GJ of demand left to the backup boiler/chiller (0 = the paper's
    objective). Costs are in arbitrary "cost units".
    """

    c1: float = 1.0
    c2: float = 0.5
    c3: float = 1e-3
    c_backup: float = 0.0

    def __post_init__(self) -> None:
        for name in ("c1", "c2", "c3", "c_backup"):
            require_range(f"weights.{name}", getattr(self, name), 0.0, None)

    def as_dict(self) -> dict[str, float]:
        return {"c1": self.c1, "c2": self.c2, "c3": self.c3, "c_backup": self.c_backup}


#: Default weights per preset name (documented in docs/mpc.md).
DEFAULT_WEIGHTS: dict[str, CostWeights] = {
    "paper2016": CostWeights(c1=1.0, c2=0.5, c3=1e-3, c_backup=0.0),
    "physical": CostWeights(c1=1e-3, c2=1e-3, c3=1e-3, c_backup=1.0),
}


def default_weights(params: AtesParams) -> CostWeights:
    """The preset's documented default weights (paper2016's for unknown names)."""
    return DEFAULT_WEIGHTS.get(params.name, DEFAULT_WEIGHTS["paper2016"])


def stage_cost(
    weights: CostWeights, params: AtesParams, backup_gj: float, q_s_gj: float, u_m3_per_h: float, s_h: float
) -> float:
    """The objective's terms (4a) + backup for one applied period [cost units]."""
    return local_cost(
        weights, np.array([backup_gj]), np.array([q_s_gj]), np.array([u_m3_per_h]), np.array([s_h]), params
    )


def local_cost(
    w: CostWeights, gap: np.ndarray, q_s: np.ndarray, u: np.ndarray, s_h: np.ndarray, p: AtesParams
) -> float:
    """(4a) (+ backup term) evaluated on a plan, without the coupling term."""
    p_hp = am.heat_pump_electricity_gj(q_s, u, s_h, p)
    p_s = am.pump_electricity_gj(u, p)
    return float(
        w.c1 * np.sum(gap**2) + w.c2 * np.sum(p_hp**2) + w.c3 * np.sum(p_s**2) + w.c_backup * np.sum(np.abs(gap))
    )


__all__ = ["CostWeights", "DEFAULT_WEIGHTS", "default_weights", "stage_cost", "local_cost"]
