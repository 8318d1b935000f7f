"""The hierarchical coordinator: period cycle, coupling constraints
(thermal interaction, net-zero balance), coordination algorithm, well permits
and the coordinator process. Depends on ``grid`` only.

Exported here (see ``__all__``), for using the algorithms as a library:

* the coordination algorithms and their settings: :class:`AcceptPlans`
  (:mod:`coordinator.algorithm`), :class:`AdmmCoordination`,
  :class:`AdmmSettings`, :class:`PeriodOutcome` (:mod:`coordinator.admm`),
  :class:`CentralizedCoordination`, :func:`solve_joint`
  (:mod:`coordinator.centralized`), :class:`JointSolution`
  (:mod:`coordinator.period_coupling`), :func:`make_algorithm` (by the
  scenario's name, :mod:`coordinator.registry`);
* what an algorithm sees and answers (:mod:`coordinator.algorithm`):
  :class:`CoordinationAlgorithm` (the protocol), :class:`PeriodContext`,
  :class:`CouplingLimits`, :class:`Interaction`, :class:`RoundInput`,
  :class:`RoundRequest`, :class:`DecisionDraft`;
* the coupling constraints (:mod:`coordinator.constraints`):
  :class:`CouplingSet`, :class:`CouplingSettings`, :class:`CouplingReport`;
  the projection onto them (:mod:`coordinator.projection`): :class:`Projection`;
* array-facing helpers (:mod:`coordinator.arrays`): :func:`plan_from_arrays`,
  :func:`plan_from_solution`, :func:`interaction_from_pairs`,
  :func:`period_context`, :func:`run_period`, :class:`PeriodRun`.

The exports are imported on first use (PEP 562): ``import coordinator``
loads neither numpy nor cvxpy until a name that needs them is touched.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from grid import __version__
from grid.lazy import lazy_exports

_ALGORITHM = (
    "AcceptPlans",
    "CoordinationAlgorithm",
    "PeriodContext",
    "CouplingLimits",
    "Interaction",
    "RoundInput",
    "RoundRequest",
    "DecisionDraft",
)
_ARRAYS = (
    "plan_from_arrays",
    "plan_from_solution",
    "interaction_from_pairs",
    "period_context",
    "run_period",
    "PeriodRun",
)

#: public name -> the module that defines it (imported on first access)
_EXPORTS: dict[str, str] = {
    **dict.fromkeys(_ALGORITHM, "coordinator.algorithm"),
    **dict.fromkeys(("AdmmCoordination", "AdmmSettings", "PeriodOutcome"), "coordinator.admm"),
    **dict.fromkeys(("CentralizedCoordination", "solve_joint"), "coordinator.centralized"),
    "JointSolution": "coordinator.period_coupling",
    "make_algorithm": "coordinator.registry",
    **dict.fromkeys(("CouplingSet", "CouplingSettings", "CouplingReport"), "coordinator.constraints"),
    "Projection": "coordinator.projection",
    **dict.fromkeys(_ARRAYS, "coordinator.arrays"),
}

__all__ = list(_EXPORTS)

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from coordinator.admm import AdmmCoordination, AdmmSettings, PeriodOutcome
    from coordinator.algorithm import (
        AcceptPlans,
        CoordinationAlgorithm,
        CouplingLimits,
        DecisionDraft,
        Interaction,
        PeriodContext,
        RoundInput,
        RoundRequest,
    )
    from coordinator.arrays import (
        PeriodRun,
        interaction_from_pairs,
        period_context,
        plan_from_arrays,
        plan_from_solution,
        run_period,
    )
    from coordinator.centralized import CentralizedCoordination, solve_joint
    from coordinator.constraints import CouplingReport, CouplingSet, CouplingSettings
    from coordinator.period_coupling import JointSolution
    from coordinator.projection import Projection
    from coordinator.registry import make_algorithm


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
