"""The names of the coordination algorithms, the one list of them.

``grid`` does not import ``coordinator`` (the dependency rule, README), so the
names live here: the scenario's ``coordination.algorithm``, ``grid run
--algorithm`` and the launcher check against :data:`ALGORITHM_NAMES`, and
``coordinator.registry.ALGORITHMS`` maps each of them to its class (a test
keeps the two in step).
"""

from __future__ import annotations

#: ``accept``: the agents' plans as they are (coordination off); ``admm`` and
#: ``centralized``: the coupling constraints enforced (docs/coordination.md)
ALGORITHM_NAMES: tuple[str, ...] = ("accept", "admm", "centralized")
