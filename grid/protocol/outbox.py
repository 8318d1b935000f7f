"""What a pure step hands back to its driver: the new state and the messages to send.

The building's period, the coordinator's period and the aquifer service are
each a state dataclass plus pure transition functions (docs/architecture.md).
A transition takes the state and one input (a message, or an event the driver
observed, such as a round's deadline passing) and returns a :class:`Step`: the
new state and the :class:`Outgoing` messages, in the order they must go out.
The process drivers publish ``Step.send`` on Zenoh; the in-process driver
delivers it directly. Nothing here touches a bus, a clock or a thread.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generic, TypeVar

from grid.protocol.messages import Message

S = TypeVar("S")


@dataclass(frozen=True)
class Outgoing:
    """One message to publish, on its full key (``ates/<run_id>/...``)."""

    key: str
    message: Message


@dataclass(frozen=True)
class Step(Generic[S]):
    """A transition's result: the new state and what to send, in order."""

    state: S
    send: tuple[Outgoing, ...] = ()

    def then(self, other: Step[S]) -> Step[S]:
        """This step followed by ``other``: ``other``'s state, both steps' messages in order."""
        return Step(other.state, self.send + other.send)
