"""The coordination algorithms by name: the scenario's ``coordination.algorithm``
(one of :data:`grid.protocol.algorithms.ALGORITHM_NAMES`) to an instance with
that section's settings.

A module of its own above the algorithms (:mod:`coordinator.admm`,
:mod:`coordinator.centralized` build on :mod:`coordinator.algorithm`, so the
registry cannot live there). ``admm`` and ``centralized`` are imported only
when asked for: they import cvxpy, which the ``accept`` coordinator never
needs (about a second of a process's start-up).
"""

from __future__ import annotations

from collections.abc import Callable

from coordinator.algorithm import AcceptPlans, CoordinationAlgorithm, CoordinationSection
from grid.errors import ConfigError
from grid.protocol.algorithms import ALGORITHM_NAMES

#: builds an algorithm from the scenario's coordination settings (None: its defaults)
AlgorithmFactory = Callable[[CoordinationSection | None], CoordinationAlgorithm]


def _accept(coordination: CoordinationSection | None) -> CoordinationAlgorithm:
    return AcceptPlans()


def _admm(coordination: CoordinationSection | None) -> CoordinationAlgorithm:
    from coordinator.admm import AdmmCoordination, AdmmSettings

    if coordination is None:
        return AdmmCoordination()
    return AdmmCoordination(
        AdmmSettings(
            rho=coordination.rho,
            fix_round=coordination.fix_binaries_after,
            mip_gap=coordination.central_mip_gap,
            time_limit_s=coordination.central_time_limit_s,
            reference=coordination.compare_centralized,
            greedy_max_agents=coordination.finish_greedy_max_agents,
            neighbourhood_buildings=coordination.neighbourhood_buildings,
        )
    )


def _centralized(coordination: CoordinationSection | None) -> CoordinationAlgorithm:
    from coordinator.centralized import CentralizedCoordination

    if coordination is None:
        return CentralizedCoordination()
    return CentralizedCoordination(mip_gap=coordination.central_mip_gap, time_limit_s=coordination.central_time_limit_s)


#: name (grid.protocol.algorithms.ALGORITHM_NAMES) -> factory(coordination section
#: or None) of its class; cvxpy is imported only by the algorithms that solve something
ALGORITHMS: dict[str, AlgorithmFactory] = {"accept": _accept, "admm": _admm, "centralized": _centralized}


def make_algorithm(name: str, coordination: CoordinationSection | None = None) -> CoordinationAlgorithm:
    """The algorithm named in the scenario's ``coordination.algorithm``, with the
    settings of that section (``Scenario.coordination``) when given."""
    try:
        factory = ALGORITHMS[name]
    except KeyError:
        raise ConfigError("coordination.algorithm", name, "one of " + ", ".join(sorted(ALGORITHM_NAMES))) from None
    return factory(coordination)


__all__ = ["ALGORITHMS", "AlgorithmFactory", "make_algorithm"]
