"""The envelope every message carries, and the field types the messages share (docs/protocol.md).

Every message type derives from :class:`Message`; the version of the contract is
:data:`SCHEMA_VERSION`.
"""

from __future__ import annotations

import time
from typing import Annotated, ClassVar, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
)

#: Version of the message contract, the one written. Bumped on any incompatible change.
#: Version 1 and 2 messages are still decoded (version 1 sent ``InteractionReply`` dense; version 3
#: added the per-building keys and their messages, :class:`BuildingDecision`, :class:`BuildingRound`,
#: :class:`BuildingWells`, and the public :class:`DecisionSummary` and :class:`AquiferSummary`;
#: docs/protocol.md).
SCHEMA_VERSION: Literal[3] = 3

#: an identifier: a building, well or run id (letters, digits and ``_.-``)
Id = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
#: a float >= 0
NonNeg = Annotated[float, Field(ge=0.0)]
#: 0 or 1
Binary = Annotated[int, Field(ge=0, le=1)]


class Message(BaseModel):
    """Common envelope of every message."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    #: The message type's name, also the MCAP schema name.
    TYPE: ClassVar[str] = ""

    schema_version: Literal[1, 2, 3] = SCHEMA_VERSION
    sender: Id
    run_id: Id
    period: Annotated[int, Field(ge=-1)] = Field(description="period index k (-1 before the first)")
    sim_time_h: NonNeg = Field(description="simulated time at the start of the period [h]")
    wall_time_ns: Annotated[int, Field(ge=0)] = Field(default_factory=time.time_ns)

    def to_bytes(self) -> bytes:
        return self.model_dump_json().encode("utf-8")
