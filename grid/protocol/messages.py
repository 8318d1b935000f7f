"""Every message of the platform, defined once (docs/protocol.md), and the one place to import them from.

All processes import these classes; nothing builds message dicts by hand.
Each message is a pydantic model that

* carries the common envelope (``schema_version``, ``msg_type``, ``sender``,
  ``run_id``, ``period``, ``sim_time_h``, ``wall_time_ns``),
* is validated on receipt by :func:`decode` (types, ranges, and no NaN or
  infinity anywhere: ``allow_inf_nan=False``), which raises
  :class:`grid.errors.MessageError` on failure — the receiver drops the
  message, counts it and logs it, never crashes,
* exports its JSON Schema (:func:`json_schema`), which the recorder registers
  in the MCAP file, one schema per message type.

Wire format: UTF-8 JSON of :meth:`pydantic.BaseModel.model_dump_json`.
The key expressions are built by :class:`Keys`; the full contract is written
down in ``docs/protocol.md``.

The types live in modules by role (:mod:`grid.protocol.envelope`,
:mod:`grid.protocol.period_messages`, :mod:`grid.protocol.permit_messages`,
:mod:`grid.protocol.aquifer_messages`, :mod:`grid.protocol.keys`); every
package imports them from here (``from grid.protocol import messages as m``).

Units are in the field names. Sign conventions: a pump flow ``u > 0`` charges
the doublet (cold well -> warm well), ``u < 0`` discharges; a well flow
``flow_m3_per_h > 0`` is injection into the aquifer, ``< 0`` extraction;
demand ``> 0`` is heat demand, ``< 0`` surplus heat to store.
"""

from __future__ import annotations

import json
from typing import Annotated, Any

from pydantic import Field, TypeAdapter, ValidationError

from grid.errors import MessageError
from grid.protocol.aquifer_messages import (
    AquiferField,
    AquiferState,
    AquiferSummary,
    BuildingWells,
    Forecast,
    ForecastSource,
    InteractionReply,
    SystemState,
    WellState,
)
from grid.protocol.envelope import (
    SCHEMA_VERSION,
    Message,
)
from grid.protocol.keys import (
    KEY_ROOT,
    KEY_TYPES,
    Keys,
    expected_type,
)
from grid.protocol.period_messages import (
    Applied,
    BuildingDecision,
    BuildingRound,
    Clock,
    ConstraintReport,
    Decision,
    DecisionSummary,
    Notice,
    NoticeLevel,
    Plan,
    Round,
    RunEnd,
    WellFlow,
)
from grid.protocol.permit_messages import (
    PermitCheck,
    PermitCheckReply,
    PermitReply,
    PermitRequest,
    PermitWell,
)

__all__ = [
    "AnyMessage",
    "Applied",
    "AquiferField",
    "AquiferState",
    "AquiferSummary",
    "BuildingDecision",
    "BuildingRound",
    "BuildingWells",
    "Clock",
    "ConstraintReport",
    "Decision",
    "DecisionSummary",
    "Forecast",
    "ForecastSource",
    "InteractionReply",
    "KEY_ROOT",
    "KEY_TYPES",
    "Keys",
    "MESSAGE_TYPES",
    "Message",
    "Notice",
    "NoticeLevel",
    "PermitCheck",
    "PermitCheckReply",
    "PermitReply",
    "PermitRequest",
    "PermitWell",
    "Plan",
    "Round",
    "RunEnd",
    "SCHEMA_VERSION",
    "SystemState",
    "WellFlow",
    "WellState",
    "decode",
    "decode_on_key",
    "expected_type",
    "invalid_message",
    "json_schema",
    "json_schema_bytes",
]

# --------------------------------------------------------------------------- registry

AnyMessage = Annotated[
    Clock
    | Round
    | Decision
    | RunEnd
    | Plan
    | Applied
    | Notice
    | PermitRequest
    | PermitReply
    | AquiferState
    | AquiferField
    | Forecast
    | InteractionReply
    | PermitCheck
    | PermitCheckReply
    | BuildingRound
    | BuildingDecision
    | DecisionSummary
    | BuildingWells
    | AquiferSummary,
    Field(discriminator="msg_type"),
]

#: message type name -> class
MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls
    for cls in (
        Clock,
        Round,
        Decision,
        RunEnd,
        Plan,
        Applied,
        Notice,
        PermitRequest,
        PermitReply,
        AquiferState,
        AquiferField,
        Forecast,
        InteractionReply,
        PermitCheck,
        PermitCheckReply,
        BuildingRound,
        BuildingDecision,
        DecisionSummary,
        BuildingWells,
        AquiferSummary,
    )
}

_ADAPTER: TypeAdapter[Any] = TypeAdapter(AnyMessage)


def decode(payload: bytes | bytearray | memoryview | str, expected: type[Message] | None = None) -> Message:
    """Parse and validate one message; raise :class:`MessageError` if invalid.

    With ``expected`` the message must be of that type.
    """
    try:
        if isinstance(payload, (bytearray, memoryview)):
            payload = bytes(payload)
        msg = _ADAPTER.validate_json(payload)
    except ValidationError as exc:
        raise invalid_message(exc) from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise MessageError(f"not a JSON message: {exc}") from None
    if expected is not None and not isinstance(msg, expected):
        raise MessageError(f"expected {expected.TYPE}, got {msg.TYPE}")
    decoded: Message = msg
    return decoded


def decode_on_key(key: str, payload: bytes | bytearray | memoryview | str, run_id: str | None = None) -> Message:
    """:func:`decode` a sample received on ``key``: it must be of the type the key carries
    (:func:`expected_type`) and, with ``run_id``, of that run; else :class:`MessageError`."""
    msg = decode(payload)
    want = expected_type(key)
    if want is not None and msg.TYPE != want:
        raise MessageError(f"{msg.TYPE} on a key that carries {want}")
    if run_id is not None and msg.run_id != run_id:
        raise MessageError(f"run_id {msg.run_id!r} is not this run's")
    return msg


def invalid_message(exc: ValidationError) -> MessageError:
    """The :class:`MessageError` of a failed validation: where, and why (its first error)."""
    first = exc.errors()[0]
    where = ".".join(str(p) for p in first.get("loc", ())) or "message"
    return MessageError(f"invalid message at {where}: {first.get('msg')}")


def json_schema(message_type: str | type[Message]) -> dict[str, Any]:
    """The JSON Schema of one message type (registered in MCAP files)."""
    cls = MESSAGE_TYPES[message_type] if isinstance(message_type, str) else message_type
    schema = cls.model_json_schema()
    schema.setdefault("title", cls.TYPE)
    return schema


def json_schema_bytes(message_type: str | type[Message]) -> bytes:
    return json.dumps(json_schema(message_type), sort_keys=True).encode("utf-8")
