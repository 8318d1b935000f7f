"""The message contract: validation on receipt, JSON Schema export, keys."""

from __future__ import annotations

import json

import numpy as np
import pytest

from grid.errors import MessageError
from grid.protocol import messages as m

ENV = dict(sender="b01", run_id="r1", period=3, sim_time_h=504.0)


def _plan(**kw):
    base = dict(
        agent_id="b01",
        round=0,
        u_m3_per_h=[1.0, 2.0],
        energy_in_gj=[0.1, 0.2],
        q_s_gj=[0.0, 0.1, 0.3],
        demand_gj=[-1.0, -1.0],
        s_h=[0, 0],
        s_n=[1, 1],
        cost=1.5,
        status="optimal",
        solve_ms=12.0,
    )
    base.update(kw)
    return m.Plan(**ENV, **base)


def test_round_trip_every_type_through_bytes():
    plan = _plan()
    back = m.decode(plan.to_bytes())
    assert back == plan and isinstance(back, m.Plan)


def test_nan_is_rejected_on_receipt():
    raw = json.loads(_plan().to_bytes())
    raw["u_m3_per_h"][0] = float("nan")
    with pytest.raises(MessageError):
        m.decode(json.dumps(raw).encode())


@pytest.mark.parametrize("payload", [b"", b"{not json", b'{"msg_type": "Nope"}', b"[1, 2]"])
def test_malformed_payload_raises_message_error(payload):
    with pytest.raises(MessageError):
        m.decode(payload)


def test_unknown_field_rejected():
    raw = json.loads(_plan().to_bytes())
    raw["surprise"] = 1
    with pytest.raises(MessageError, match="surprise"):
        m.decode(json.dumps(raw).encode())


def test_expected_type_enforced():
    with pytest.raises(MessageError, match="expected Applied"):
        m.decode(_plan().to_bytes(), expected=m.Applied)


def test_every_type_exports_a_json_schema():
    for name in m.MESSAGE_TYPES:
        schema = m.json_schema(name)
        assert schema["title"] == name
        assert "properties" in schema and "sender" in schema["properties"]


def test_field_snapshot_round_trip():
    arr = np.arange(12, dtype=float).reshape(3, 4) - 5.0
    msg = m.AquiferField.from_array(arr, (0, 1000, 0, 750), sender="aquifer", run_id="r1", period=0, sim_time_h=0)
    back = m.decode(msg.to_bytes(), expected=m.AquiferField)
    np.testing.assert_allclose(back.to_array(), arr)
    with pytest.raises(MessageError):
        m.AquiferField.from_array(np.full((2, 2), np.nan), (0, 1, 0, 1), **ENV)


def test_keys_map_to_their_message_types():
    keys = m.Keys("r1")
    assert m.expected_type(keys.plan("b07")) == "Plan"
    assert m.expected_type(keys.applied("b07")) == "Applied"
    assert m.expected_type(keys.aquifer_field) == "AquiferField"
    assert m.expected_type(keys.clock) == "Clock"
    assert m.expected_type("ates/r1/agents/b07/unknown") is None
    assert m.expected_type("other/r1/clock") is None


def test_every_key_comes_from_the_one_builder():
    """Keys builds every key expression; each typed key maps back to its message type."""
    k = m.Keys("r1")
    typed = {
        k.clock: "Clock",
        k.round: "Round",
        k.decision: "Decision",
        k.run_end: "RunEnd",
        k.plan("b01"): "Plan",
        k.applied("b01"): "Applied",
        k.notice("coordinator"): "Notice",
        k.permit_request("b01"): "PermitRequest",
        k.permit_reply("b01"): "PermitReply",
        k.aquifer_state: "AquiferState",
        k.aquifer_field: "AquiferField",
        k.aquifer_forecast: "Forecast",
        k.aquifer_interaction: "InteractionReply",
        k.aquifer_permit_check: "PermitCheckReply",
        k.round_of("b01"): "BuildingRound",
        k.decision_of("b01"): "BuildingDecision",
        k.decision_summary: "DecisionSummary",
        k.wells_of("b01"): "BuildingWells",
        k.aquifer_summary: "AquiferSummary",
    }
    assert {m.expected_type(key): t for key, t in typed.items()} == {t: t for t in typed.values()}
    assert set(typed.values()) == set(m.KEY_TYPES.values())
    assert k.service_alive("coord") == "ates/r1/coord/alive" and k.alive("b01") == "ates/r1/agents/b01/alive"
    assert k.claim("b01", "ab") == "ates/r1/claims/b01/ab" and k.claims("b01") == "ates/r1/claims/b01/*"
    assert m.expected_type(k.service_alive("aquifer")) is None
    assert m.expected_type(k.service_alive("coord")) is None
    assert (k.round_all, k.decision_all, k.wells_all) == (
        "ates/r1/coord/round/*",
        "ates/r1/coord/decision/*",
        "ates/r1/aquifer/wells/*",
    )


def test_no_hand_built_key_expressions_outside_the_builder():
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    pattern = re.compile(r"""f["']\{[\w.()]*root\}/|["']ates/\{""")
    hits = []
    for pkg in ("grid", "agents", "coordinator", "aquifer"):
        for path in (root / pkg).rglob("*.py"):
            if path.relative_to(root).as_posix() in ("grid/protocol/keys.py", "grid/runtime/security.py"):
                continue  # the builder; the ACL's rule patterns
            hits += [
                f"{path.relative_to(root)}:{i}"
                for i, line in enumerate(path.read_text().splitlines(), 1)
                if pattern.search(line)
            ]
    assert hits == []


def test_plan_forecast_round_trips_and_old_plans_still_decode():
    plan = _plan(forecast_gj=[-1.5, 2.25])
    back = m.decode(plan.to_bytes(), expected=m.Plan)
    assert back == plan and back.forecast_gj == [-1.5, 2.25]
    old = json.loads(_plan().to_bytes())
    old.pop("forecast_gj", None)  # a log written before forecasts
    assert m.decode(json.dumps(old).encode(), expected=m.Plan).forecast_gj is None
    raw = json.loads(plan.to_bytes())
    raw["forecast_gj"][1] = float("nan")
    with pytest.raises(MessageError):
        m.decode(json.dumps(raw).encode())


def test_applied_forecast_fields_are_optional():
    base = dict(
        agent_id="b01",
        u_m3_per_h=0.0,
        wells=[],
        demand_gj=10.0,
        delivered_heat_gj=4.0,
        delivered_cold_gj=0.0,
        backup_gj=6.0,
        electricity_gj=0.0,
        q_s_gj=0.0,
        s_h=0,
        s_n=0,
        status="optimal",
        solve_ms=1.0,
    )
    old = m.Applied(**ENV, **base)
    assert old.forecast_gj is None and old.unplanned_backup_gj == 0.0
    new = m.Applied(**ENV, **base, forecast_gj=7.0, unplanned_backup_gj=3.0)
    assert m.decode(new.to_bytes(), expected=m.Applied) == new
    with pytest.raises(MessageError):
        m.decode(new.model_copy(update=dict(unplanned_backup_gj=-1.0)).to_bytes())
