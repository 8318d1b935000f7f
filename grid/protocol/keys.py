"""The key expressions of a run (``ates/<run_id>/...``) and which message type travels on each
(docs/protocol.md).
"""

from __future__ import annotations

#: Root of every key expression: ``ates/<run_id>/...``.
KEY_ROOT = "ates"


class Keys:
    """The key expressions of one run (``ates/<run_id>/...``); see docs/protocol.md."""

    def __init__(self, run_id: str) -> None:
        self.run_id = run_id
        self.root = f"{KEY_ROOT}/{run_id}"

    @property
    def all(self) -> str:
        return f"{self.root}/**"

    @property
    def clock(self) -> str:
        return f"{self.root}/clock"

    @property
    def round(self) -> str:
        return f"{self.root}/coord/round"

    @property
    def decision(self) -> str:
        return f"{self.root}/coord/decision"

    def round_of(self, agent_id: str) -> str:
        """One building's targets and duals (``BuildingRound``)."""
        return f"{self.root}/coord/round/{agent_id}"

    @property
    def round_all(self) -> str:
        return f"{self.root}/coord/round/*"

    def decision_of(self, agent_id: str) -> str:
        """One building's accepted move (``BuildingDecision``)."""
        return f"{self.root}/coord/decision/{agent_id}"

    @property
    def decision_all(self) -> str:
        return f"{self.root}/coord/decision/*"

    @property
    def decision_summary(self) -> str:
        """The public summary of a period's decision (``DecisionSummary``)."""
        return f"{self.root}/coord/summary"

    @property
    def run_end(self) -> str:
        return f"{self.root}/coord/end"

    def alive(self, agent_id: str) -> str:
        return f"{self.root}/agents/{agent_id}/alive"

    @property
    def alive_all(self) -> str:
        return f"{self.root}/agents/*/alive"

    def plan(self, agent_id: str) -> str:
        return f"{self.root}/agents/{agent_id}/plan"

    @property
    def plan_all(self) -> str:
        return f"{self.root}/agents/*/plan"

    def applied(self, agent_id: str) -> str:
        return f"{self.root}/agents/{agent_id}/applied"

    @property
    def applied_all(self) -> str:
        return f"{self.root}/agents/*/applied"

    def notice(self, sender: str) -> str:
        return f"{self.root}/notice/{sender}"

    @property
    def aquifer_state(self) -> str:
        return f"{self.root}/aquifer/state"

    def wells_of(self, agent_id: str) -> str:
        """One building's wells after a step (``BuildingWells``)."""
        return f"{self.root}/aquifer/wells/{agent_id}"

    @property
    def wells_all(self) -> str:
        return f"{self.root}/aquifer/wells/*"

    @property
    def aquifer_summary(self) -> str:
        """The public summary of the aquifer after a step (``AquiferSummary``)."""
        return f"{self.root}/aquifer/summary"

    @property
    def aquifer_field(self) -> str:
        return f"{self.root}/aquifer/field"

    @property
    def aquifer_forecast(self) -> str:
        return f"{self.root}/aquifer/forecast"

    @property
    def aquifer_interaction(self) -> str:
        return f"{self.root}/aquifer/interaction"

    @property
    def aquifer_permit_check(self) -> str:
        """Queried by the permit authority with a ``PermitCheck``; answered with a ``PermitCheckReply``."""
        return f"{self.root}/aquifer/permit_check"

    def permit_request(self, agent_id: str) -> str:
        return f"{self.root}/permits/{agent_id}/request"

    def permit_reply(self, agent_id: str) -> str:
        return f"{self.root}/permits/{agent_id}/reply"

    @property
    def permit_request_all(self) -> str:
        return f"{self.root}/permits/*/request"

    @property
    def permit_reply_all(self) -> str:
        return f"{self.root}/permits/*/reply"

    @property
    def notice_all(self) -> str:
        return f"{self.root}/notice/*"

    def service_alive(self, service: str) -> str:
        """Liveliness token of a service process: ``coord``, ``aquifer``, ``recorder``, ``live_view``."""
        return f"{self.root}/{service}/alive"

    @property
    def services_alive(self) -> str:
        """Every service's liveliness token (``ates/<run>/*/alive``; agents' tokens are one level deeper)."""
        return f"{self.root}/*/alive"

    def claim(self, agent_id: str, nonce: str) -> str:
        """A replica's claim on a building id (``--id auto``)."""
        return f"{self.root}/claims/{agent_id}/{nonce}"

    def claims(self, agent_id: str) -> str:
        return f"{self.root}/claims/{agent_id}/*"


#: Which message type travels on which key (pattern with the run root removed).
KEY_TYPES: dict[str, str] = {
    "clock": "Clock",
    "coord/round": "Round",
    "coord/decision": "Decision",
    "coord/round/*": "BuildingRound",
    "coord/decision/*": "BuildingDecision",
    "coord/summary": "DecisionSummary",
    "coord/end": "RunEnd",
    "agents/*/plan": "Plan",
    "agents/*/applied": "Applied",
    "notice/*": "Notice",
    "permits/*/request": "PermitRequest",
    "permits/*/reply": "PermitReply",
    "aquifer/state": "AquiferState",
    "aquifer/wells/*": "BuildingWells",
    "aquifer/summary": "AquiferSummary",
    "aquifer/field": "AquiferField",
    "aquifer/forecast": "Forecast",
    "aquifer/interaction": "InteractionReply",
    "aquifer/permit_check": "PermitCheckReply",
}


def expected_type(key: str) -> str | None:
    """The message type expected on ``key`` (a full key under ``ates/<run>/``)."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != KEY_ROOT:
        return None
    rest = parts[2:]
    for pattern, type_name in KEY_TYPES.items():
        pat = pattern.split("/")
        if len(pat) == len(rest) and all(p == "*" or p == r for p, r in zip(pat, rest)):
            return type_name
    return None
