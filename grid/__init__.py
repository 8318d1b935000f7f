"""The platform core: scenario configuration, message schemas, the Zenoh bus,
the launcher, the recorder, replay, Rerun views and the ``grid`` command.

``grid`` is what every other package depends on; it never imports
``agents``, ``coordinator`` or ``aquifer`` (the dependency rule, README).

Exported here (see ``__all__``), for using the platform as a library:

* the exceptions of :mod:`grid.errors`: :class:`GridError` (the base of every
  error raised on purpose), :class:`ConfigError`, :class:`SolverError`,
  :class:`InfeasibleError`, :class:`MessageError`, :class:`AquiferError`,
  :class:`BusError`, :class:`LogFileError`, :class:`CallOrderError`;
* the scenario files (:mod:`grid.protocol.scenario`): :func:`load_scenario`,
  :func:`parse_scenario`, :func:`shipped_scenarios`, :class:`Scenario`,
  :class:`BuildingSite`;
* the message contract (:mod:`grid.protocol.messages`): :class:`Keys`, the
  message types (:class:`Plan`, :class:`Round`, :class:`Decision`, ...),
  :func:`decode` and :data:`SCHEMA_VERSION`.

``__version__`` is the project's one version number (``pyproject.toml``
reads it). The exports are imported on first use (PEP 562), so
``import grid`` stays cheap: no numpy, pydantic, Zenoh or Rerun until a name
that needs them is touched.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from grid.lazy import lazy_exports

__version__ = "0.1.0"

_ERRORS = (
    "GridError",
    "ConfigError",
    "SolverError",
    "InfeasibleError",
    "MessageError",
    "AquiferError",
    "BusError",
    "LogFileError",
    "CallOrderError",
)
_SCENARIO = ("load_scenario", "parse_scenario", "shipped_scenarios", "Scenario", "BuildingSite")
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
    "SCHEMA_VERSION",
)

#: public name -> the module that defines it (imported on first access)
_EXPORTS: dict[str, str] = {
    **dict.fromkeys(_ERRORS, "grid.errors"),
    **dict.fromkeys(_SCENARIO, "grid.protocol.scenario"),
    **dict.fromkeys(_MESSAGES, "grid.protocol.messages"),
}

__all__ = list(_EXPORTS)

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from grid.errors import (
        AquiferError,
        BusError,
        CallOrderError,
        ConfigError,
        GridError,
        InfeasibleError,
        LogFileError,
        MessageError,
        SolverError,
    )
    from grid.protocol.messages import (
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
    )
    from grid.protocol.scenario import BuildingSite, Scenario, load_scenario, parse_scenario, shipped_scenarios


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
