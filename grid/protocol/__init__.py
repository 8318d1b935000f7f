"""The contract between processes: message schemas and key expressions, the
semantic checks every receiver applies, the local problem a building offers
the coordinator, and the scenario files (``scenarios/*.toml``).

Exported here (see ``__all__``; imported on first use, so ``import
grid.protocol`` loads neither numpy nor pydantic):

* scenarios (:mod:`grid.protocol.scenario`): :func:`load_scenario`,
  :func:`parse_scenario`, :func:`shipped_scenarios`, :func:`scenario_path`,
  :class:`Scenario`, :class:`BuildingSite`;
* messages (:mod:`grid.protocol.messages`): :class:`Keys`, every message
  type, :func:`decode`, :func:`decode_on_key`, :func:`json_schema`,
  :data:`SCHEMA_VERSION`, :data:`KEY_ROOT`;
* :class:`LocalProblem` and :class:`ProblemArrays`
  (:mod:`grid.protocol.local_problem`), :class:`MessageChecks`
  (:mod:`grid.protocol.checks`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from grid.lazy import lazy_exports

_SCENARIO = ("load_scenario", "parse_scenario", "shipped_scenarios", "scenario_path", "Scenario", "BuildingSite")
_MESSAGES = (
    "Keys",
    "Message",
    "Clock",
    "Round",
    "Plan",
    "Decision",
    "Applied",
    "RunEnd",
    "Notice",
    "PermitRequest",
    "PermitReply",
    "AquiferState",
    "AquiferField",
    "InteractionReply",
    "WellFlow",
    "WellState",
    "SystemState",
    "ConstraintReport",
    "decode",
    "decode_on_key",
    "json_schema",
    "SCHEMA_VERSION",
    "KEY_ROOT",
)

#: public name -> the module that defines it (imported on first access)
_EXPORTS: dict[str, str] = {
    **dict.fromkeys(_SCENARIO, "grid.protocol.scenario"),
    **dict.fromkeys(_MESSAGES, "grid.protocol.messages"),
    "LocalProblem": "grid.protocol.local_problem",
    "ProblemArrays": "grid.protocol.local_problem",
    "MessageChecks": "grid.protocol.checks",
}

__all__ = list(_EXPORTS)

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from grid.protocol.checks import MessageChecks
    from grid.protocol.local_problem import LocalProblem, ProblemArrays
    from grid.protocol.messages import (
        KEY_ROOT,
        SCHEMA_VERSION,
        Applied,
        AquiferField,
        AquiferState,
        Clock,
        ConstraintReport,
        Decision,
        InteractionReply,
        Keys,
        Message,
        Notice,
        PermitReply,
        PermitRequest,
        Plan,
        Round,
        RunEnd,
        SystemState,
        WellFlow,
        WellState,
        decode,
        decode_on_key,
        json_schema,
    )
    from grid.protocol.scenario import (
        BuildingSite,
        Scenario,
        load_scenario,
        parse_scenario,
        scenario_path,
        shipped_scenarios,
    )


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
