"""Attacks on a secure grid run that must fail (docs/security.md), with real processes on loopback.

During one `grid run` of the secure scenario: sessions without credentials, with
a wrong password, with a certificate of another CA (refused by the router at
session open); building b01's own credentials putting a plan on b02's key, a
decision and a clock tick, and the recorder's credentials putting anything
(the sessions open, the router drops the messages). Each attack counts what
reached the victims (the recorder receives everything the router forwards);
pass = zero, and the run still completes with published = recorded.
"""

from __future__ import annotations

import concurrent.futures
import json
import os
import signal
import time
from pathlib import Path

import pytest

from grid.protocol import messages as m
from grid.record.mcap_reader import iter_messages
from grid.runtime import security
from tests.secutil import open_session, put_and_flush, secure_scenario
from tests.test_failures import Run

pytestmark = pytest.mark.processes

MARK = 123.456  # the forged flow [m3/h]; an Applied or Plan with it means a forgery was acted on


def _conf(out: Path, role: str) -> dict:
    return json.loads((out / "security" / "zenoh" / f"{role}.json5").read_text())


def _refused(conf: dict, endpoint: str) -> bool:
    try:
        s = open_session(conf, endpoint)
    except Exception:
        return True
    s.close()
    return False


@pytest.fixture(scope="module")
def attacked_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("attacked")
    run = Run(secure_scenario(tmp, "attacked", periods=40), tmp / "run")
    result: dict = {}
    coord_pid: int | None = None
    try:
        pids = run.pids()
        run.wait_period(1)
        # the attacks must meet a live run: the coordinator is held (SIGSTOP) while they go on, so
        # the run cannot end before them however fast the machine is; it resumes right after
        # (a few seconds, well within the agents' coordinator timeout and the liveliness lease)
        coord_pid = pids["coordinator"]
        os.kill(coord_pid, signal.SIGSTOP)
        proc = json.loads((run.out / "processes.json").read_text())
        ep, run_id = proc["endpoint"], proc["run_id"]
        assert ep.startswith("tls/")
        keys = m.Keys(run_id)
        sec = run.out / "security"
        ca = str(sec / "ca.pem")
        b01 = _conf(run.out, "b01")
        # -- sessions the router must refuse
        wrong_pwd = json.loads(json.dumps(b01))
        wrong_pwd["transport"]["auth"]["usrpwd"]["password"] = "not-" + b01["transport"]["auth"]["usrpwd"]["password"]
        cert_no_pwd = json.loads(json.dumps(b01))
        del cert_no_pwd["transport"]["auth"]
        other = security.make_certs(tmp / "other-ca", ["b01"])
        foreign = json.loads(json.dumps(b01))  # the right password, a certificate of another CA
        foreign["transport"]["link"]["tls"].update(
            connect_private_key=str(other.key("b01")), connect_certificate=str(other.cert("b01"))
        )
        attempts = {
            "no credentials (TLS, CA only)": ({"transport": {"link": {"tls": {"root_ca_certificate": ca}}}}, ep),
            "no credentials (plain TCP)": ({}, ep.replace("tls/", "tcp/")),
            "b01 certificate, no password": (cert_no_pwd, ep),
            "b01, wrong password": (wrong_pwd, ep),
            "certificate from another CA": (foreign, ep),
            "control: b01's own credentials": (b01, ep),  # must open: the router is up meanwhile
        }
        # tried while the forged messages below are put (each refusal takes the 2 s connect timeout)
        ex = concurrent.futures.ThreadPoolExecutor(len(attempts))
        futs = {name: ex.submit(_refused, conf, e) for name, (conf, e) in attempts.items()}
        # -- authenticated sessions putting outside their policy
        env = dict(run_id=run_id, period=run.coord_periods() + 1, sim_time_h=0.0)
        forged = {
            "b01: plan on b02's key": (
                "b01",
                keys.plan("b02"),
                m.Plan(
                    sender="b02",
                    agent_id="b02",
                    round=0,
                    u_m3_per_h=[MARK] * 12,
                    energy_in_gj=[1.0] * 12,
                    q_s_gj=[0.0] * 13,
                    demand_gj=[0.0] * 12,
                    s_h=[1] * 12,
                    s_n=[0] * 12,
                    cost=0.0,
                    status="optimal",
                    solve_ms=1.0,
                    **env,
                ),
            ),
            "b01: decision on coord/decision": (
                "b01",
                keys.decision,
                m.Decision(
                    sender="coordinator",
                    rounds_used=0,
                    accepted_u_m3_per_h={"b01": MARK, "b02": MARK, "b03": MARK},
                    **env,
                ),
            ),
            "b01: clock tick": (
                "b01",
                keys.clock,
                m.Clock(
                    sender="coordinator",
                    period_h=168.0,
                    horizon=12,
                    agents=["b01", "b02", "b03"],
                    periods_total=40,
                    **dict(env, period=99999),
                ),
            ),
            "recorder: clock tick": (
                "recorder",
                keys.clock,
                m.Clock(
                    sender="coordinator",
                    period_h=168.0,
                    horizon=12,
                    agents=["b01"],
                    periods_total=40,
                    **dict(env, period=99998),
                ),
            ),
            "recorder: notice": (
                "recorder",
                keys.notice("recorder"),
                m.Notice(sender="recorder", text="forged by the recorder's credentials", **env),
            ),
        }
        # a control: b01 on its own notice key must arrive (the attacker's session really is connected)
        control = m.Notice(sender="b01", text="attack control: b01 on its own key", **env)
        sessions = {role: open_session(_conf(run.out, role), ep) for role in ("b01", "recorder")}
        try:
            for _name, (role, key, msg) in forged.items():
                put_and_flush(sessions[role], key, msg.to_bytes())
            put_and_flush(sessions["b01"], keys.notice("b01"), control.to_bytes())
            time.sleep(0.5)
        finally:
            for s in sessions.values():
                s.close()
        result["periods_when_done"] = run.coord_periods()
        result["t_forged"] = time.monotonic()
        result["refused"] = {name: f.result(timeout=30) for name, f in futs.items()}
        ex.shutdown()
        result["periods_after_refusals"] = run.coord_periods()
        result["t_refused"] = time.monotonic()
        os.kill(coord_pid, signal.SIGCONT)
        coord_pid = None
        result["forged"] = forged
        result["control"] = control
        summary = run.finish(timeout_s=120)
    finally:
        if coord_pid is not None:
            os.kill(coord_pid, signal.SIGCONT)
        run.cleanup()
    return run, summary, result


def _reached(run: Run, msg: m.Message) -> int:
    """Messages in the MCAP equal to ``msg`` (same wall_time_ns and content)."""
    n = 0
    for _topic, _schema, *_, data in iter_messages(run.out / "traffic.mcap"):
        if data == msg.to_bytes():
            n += 1
    return n


def test_sessions_without_valid_credentials_are_refused(attacked_run):
    run, s, res = attacked_run
    expect = {name: not name.startswith("control") for name in res["refused"]}
    assert res["refused"] == expect, res["refused"]
    assert res["periods_after_refusals"] < 40


def test_forged_messages_from_authenticated_roles_are_dropped_by_the_router(attacked_run):
    run, s, res = attacked_run
    assert res["periods_when_done"] < 40, "the attacks ended after the run (not a test of a running grid)"
    assert _reached(run, res["control"]) == 1  # the attacker was connected; its own key works
    reached = {name: _reached(run, msg) for name, (_, _, msg) in res["forged"].items()}
    assert reached == {name: 0 for name in reached}
    # and nobody acted on them: no plan, decision or applied move with the forged flow
    for _topic, _schema, *_, data in iter_messages(run.out / "traffic.mcap"):
        msg = m.decode(data)
        if isinstance(msg, m.Applied):
            assert msg.u_m3_per_h != MARK
        if isinstance(msg, m.Decision):
            assert MARK not in msg.accepted_u_m3_per_h.values()
    assert s["dropped_invalid"] == 0 and not any(s["dropped_invalid_by_process"].values())


def test_the_attacked_run_completes_with_published_equal_recorded(attacked_run):
    run, s, res = attacked_run
    assert s["periods_completed"] == 40, run.stdout
    assert s["security"]["enabled"] and s["security"]["tls"]
    # published = recorded on every key; the attacker's control notice is the one extra message recorded
    notice_b01 = m.Keys(s["run_id"]).notice("b01")
    n = s["published"].get(notice_b01, 0)
    assert s["count_mismatch"] == {notice_b01: [n, n + 1]}, s["count_mismatch"]
    # recorded, but published by no process of the run: named with both numbers, and not "nothing lost"
    assert s["losses"]["messages_unaccounted"]["published_recorded"] == {notice_b01: [n, n + 1]}
    assert s["exit_status"] == 6 and not s["published_equals_recorded"]
    assert sum(s["published"].values()) + 1 == sum(s["recorded"].values())


def test_no_secret_in_the_summary_or_the_logs(attacked_run):
    run, s, res = attacked_run
    sec = run.out / "security"
    passwords = [line.split(":", 1)[1] for line in (sec / "credentials.txt").read_text().split()]
    assert len(passwords) == 8  # coordinator, aquifer, recorder, live_view, launcher, b01..b03 (not the router)
    assert not (sec / "ca.key").exists()  # a throw-away CA: nobody can issue another certificate it trusts
    files = [run.out / n for n in ("summary.json", "processes.json", "scenario.json")]
    files += sorted((run.out / "proc").glob("*"))
    for f in files:
        text = f.read_text(errors="replace")
        assert "PRIVATE KEY" not in text, f
        assert not [p for p in passwords if p in text], f
    assert "stdout" not in s and all(p not in run.stdout for p in passwords)
