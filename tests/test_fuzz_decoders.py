"""Hypothesis fuzzing of the decoders and the semantic checks: any payload on any key is either a
message or a MessageError, and the checks never raise (a reason or None)."""

from __future__ import annotations

import json

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from grid.errors import MessageError
from grid.protocol import messages as m
from grid.protocol.checks import MessageChecks
from grid.protocol.scenario import load_scenario

RUN = "r1"
KEYS = m.Keys(RUN)
ALL_KEYS = [
    KEYS.clock,
    KEYS.round,
    KEYS.decision,
    KEYS.run_end,
    KEYS.plan("b01"),
    KEYS.applied("b02"),
    KEYS.notice("b03"),
    KEYS.permit_request("b01"),
    KEYS.permit_reply("b01"),
    KEYS.aquifer_state,
    KEYS.aquifer_field,
    KEYS.aquifer_interaction,
    "ates/r1/agents/b99/plan",
    "ates/other/clock",
]
CHECKS = MessageChecks(load_scenario("smoke"), RUN)

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**12), 10**12)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=13) | st.dictionaries(st.text(max_size=12), inner, max_size=8),
    max_leaves=40,
)


def _envelope_like(draw_type: str, extra: dict) -> bytes:
    return json.dumps(
        {
            "msg_type": draw_type,
            "schema_version": 1,
            "sender": "coordinator",
            "run_id": RUN,
            "period": 0,
            "sim_time_h": 0.0,
            **extra,
        }
    ).encode()


def _decode_and_check(key: str, payload: bytes) -> None:
    try:
        msg = m.decode_on_key(key, payload, RUN)
    except MessageError:
        return
    why = CHECKS.reason(key, msg)
    assert why is None or isinstance(why, str)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(key=st.sampled_from(ALL_KEYS), payload=st.binary(max_size=300))
def test_random_bytes_are_rejected_cleanly(key, payload):
    _decode_and_check(key, payload)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    key=st.sampled_from(ALL_KEYS),
    msg_type=st.sampled_from(sorted(m.MESSAGE_TYPES)),
    extra=st.dictionaries(
        st.sampled_from(
            [
                "period",
                "agents",
                "horizon",
                "u_m3_per_h",
                "accepted_u_m3_per_h",
                "agent_id",
                "targets_gj",
                "wells",
                "periods_completed",
                "round",
                "g_k_per_gj",
                "rows",
                "cols",
                "well_ids",
                "sender",
                "run_id",
                "period_h",
            ]
        ),
        json_values,
        max_size=6,
    ),
)
def test_envelope_shaped_json_is_a_message_or_a_message_error(key, msg_type, extra):
    _decode_and_check(key, _envelope_like(msg_type, extra))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    period=st.integers(-1, 10**6),
    horizon=st.integers(1, 100),
    n=st.integers(1, 30),
    u=st.floats(-1e9, 1e9, allow_nan=False),
    agents=st.lists(st.sampled_from(["b01", "b02", "b03", "b99"]), max_size=4),
)
def test_schema_valid_messages_never_make_the_checks_raise(period, horizon, n, u, agents):
    env = dict(sender="coordinator", run_id=RUN, period=period, sim_time_h=0.0)
    msgs = [
        (KEYS.clock, m.Clock(**env, period_h=168.0, horizon=horizon, agents=agents, periods_total=8)),
        (
            KEYS.decision,
            m.Decision(
                **env,
                rounds_used=0,
                accepted_u_m3_per_h={a: u for a in agents},
                accepted_energy_gj={a: [u] * n for a in agents},
            ),
        ),
        (KEYS.round, m.Round(**env, round=1, rho=1.0, targets_gj={a: [u] * n for a in agents})),
        (
            KEYS.plan("b01"),
            m.Plan(
                **dict(env, sender="b01"),
                agent_id="b01",
                round=0,
                u_m3_per_h=[u] * n,
                energy_in_gj=[u] * n,
                q_s_gj=[u] * (n + 1),
                demand_gj=[0.0] * n,
                s_h=[0] * n,
                s_n=[1] * n,
                cost=u,
                status="x",
                solve_ms=0.0,
            ),
        ),
        (KEYS.run_end, m.RunEnd(**env, periods_completed=max(period, 0))),
        (
            KEYS.aquifer_interaction,
            m.InteractionReply.from_matrix(
                np.diag([u] * len(agents)),
                well_ids=[f"{a}-{i}" for i, a in enumerate(agents)],
                building_ids=agents,
                kinds=["warm"] * len(agents),
                **dict(env, sender="aquifer"),
            ),
        ),
    ]
    for key, msg in msgs:
        why = CHECKS.reason(key, m.decode_on_key(key, msg.to_bytes(), RUN), doublets=n % 3)
        assert why is None or isinstance(why, str)
