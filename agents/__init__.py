"""The building agent: demand profiles, the ATES control model (paper eq. 1-3),
the MIQP model predictive controller (paper eq. 4, Algorithm 1) and the
agent process. Depends on ``grid`` only.

Exported here (see ``__all__``), for using the controller as a library:

* the controller (:mod:`agents.mpc`): :class:`MpcController`, its answer
  :class:`MpcPlan`, :class:`CostWeights` (:data:`DEFAULT_WEIGHTS`,
  :func:`default_weights`), :class:`CouplingTerms` (the ADMM term);
* the ATES model and its presets (:mod:`agents.ates_model`):
  :class:`AtesParams`, :data:`PAPER2016`, :data:`PHYSICAL`, :data:`PRESETS`,
  :func:`get_preset`, :func:`simulate`;
* the closed loop (:mod:`agents.closed_loop`): :func:`run_closed_loop`,
  :class:`ClosedLoopResult`;
* demand series (:mod:`agents.demand`): :func:`paper_profile`,
  :func:`paper_year_gj`, :func:`degree_day_demand`,
  :func:`synthetic_outdoor_temperature_c`.

The exports are imported on first use (PEP 562): ``import agents`` loads
neither numpy nor cvxpy until a name that needs them is touched.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from grid import __version__
from grid.lazy import lazy_exports

_MPC = ("MpcController", "MpcPlan", "CostWeights", "CouplingTerms", "DEFAULT_WEIGHTS", "default_weights")
_MODEL = ("AtesParams", "PAPER2016", "PHYSICAL", "PRESETS", "get_preset", "simulate")
_DEMAND = ("paper_profile", "paper_year_gj", "degree_day_demand", "synthetic_outdoor_temperature_c")

#: public name -> the module that defines it (imported on first access)
_EXPORTS: dict[str, str] = {
    **dict.fromkeys(_MPC, "agents.mpc"),
    **dict.fromkeys(_MODEL, "agents.ates_model"),
    "run_closed_loop": "agents.closed_loop",
    "ClosedLoopResult": "agents.closed_loop",
    **dict.fromkeys(_DEMAND, "agents.demand"),
}

__all__ = list(_EXPORTS)

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from agents.ates_model import PAPER2016, PHYSICAL, PRESETS, AtesParams, get_preset, simulate
    from agents.closed_loop import ClosedLoopResult, run_closed_loop
    from agents.demand import degree_day_demand, paper_profile, paper_year_gj, synthetic_outdoor_temperature_c
    from agents.mpc import DEFAULT_WEIGHTS, CostWeights, CouplingTerms, MpcController, MpcPlan, default_weights


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
