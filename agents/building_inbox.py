"""What a message on a key is to one building: decoded, checked, and cut to its own part.

The driver (:class:`agents.process.BuildingAgent`) hands every sample it
receives here before a transition sees it: a message that fails decoding or
the checks of :mod:`grid.protocol.checks` (sender, run, period, bounds,
horizon) is dropped and counted; a broadcast round, decision or aquifer state
becomes the building's own part (the cut the coordinator and the aquifer make
for per-building keys, :mod:`grid.protocol.privacy`).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from typing import Any

from agents.building_state import BuildingSetup, BuildingState
from agents.building_step import note_newest
from grid.errors import MessageError
from grid.protocol import messages as m
from grid.protocol import privacy
from grid.protocol.checks import MessageChecks

log = logging.getLogger("agents.process")

__all__ = ["BuildingInbox", "own_part"]


def own_part(building_id: str, msg: m.Message) -> m.Message | None:
    """A broadcast round, decision or aquifer state as this building's own part; None: nothing of
    ours (a decision without our move) or a public summary (its period is decided: see
    :meth:`BuildingInbox.noted`). Any other message as it is."""
    if isinstance(msg, m.Round):
        return privacy.round_for(msg, building_id)
    if isinstance(msg, m.Decision):
        return privacy.decision_for(msg, building_id, {})
    if isinstance(msg, m.AquiferState):
        return privacy.wells_for(msg, building_id)
    if isinstance(msg, m.DecisionSummary):
        return None
    return msg


class BuildingInbox:
    """Decodes and checks the samples of one building, counting what it drops per key."""

    def __init__(self, setup: BuildingSetup, checks: MessageChecks) -> None:
        self.setup = setup
        self.checks = checks
        self.dropped_invalid: dict[str, int] = {}

    def decoded(self, key: str, payload: bytes) -> m.Message | None:
        """The message on ``key``, or None for one that fails decoding or the checks (counted)."""
        bid = self.setup.building_id
        try:
            msg = m.decode_on_key(key, payload, self.setup.run_id)
        except MessageError as exc:
            self.dropped_invalid[key] = self.dropped_invalid.get(key, 0) + 1
            log.warning("%s: dropped invalid message on %s: %s", bid, key, exc)
            self.checks.count_invalid(exc)
            return None
        why = self.checks.reason(key, msg)
        if why:
            self.dropped_invalid[key] = self.dropped_invalid.get(key, 0) + 1
            self.checks.drop(key, why, bid)
            return None
        return msg

    def noted(self, state: BuildingState, batch: Iterable[tuple[str, str, Any, int]]) -> BuildingState:
        """The state with the newest valid clock and the newest valid decision among queued events
        noted (a forged one fails the checks): a period whose Decision is already queued has passed
        too. Nothing is counted: each event is handled (and counted) on its own later."""
        keys = self.setup.keys
        watched = (keys.clock, self.setup.own_keys[1], keys.decision_summary)
        for kind, key, value, _losses in batch:
            if kind != "msg" or key not in watched:
                continue
            try:
                msg = m.decode_on_key(key, value, self.setup.run_id)
            except MessageError:
                continue
            if not self.checks.reason(key, msg):
                state = note_newest(state, msg)
        return state
