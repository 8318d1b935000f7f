"""A killed aquifer (issue: no silent data loss): checkpoint every period, restart from it.

The in-process test steps one service straight through and another that is
replaced by a fresh one from its checkpoint halfway; their fields are equal.
The process tests kill the aquifer of a real run: the launcher restarts it,
the coordinator waits, every period has its physics, and the field equals that
of a run without the fault; a second failure soon after ends the run.
"""

from __future__ import annotations

import base64
import json
import os
import signal

import numpy as np
import pytest

from aquifer.service import AquiferService
from grid.errors import ConfigError
from grid.protocol import messages as m
from grid.protocol.scenario import load_scenario
from grid.record.mcap_reader import read_run
from grid.runtime.bus import InProcessHub
from grid.runtime.proc import StopFlag
from tests.procutil import run_pids, wait_until
from tests.test_faults_launcher import coord_periods, finish, scenario, start


def _applied(sc, k: int, b: str, u: float) -> m.Applied:
    site = sc.site(b)
    return m.Applied(
        sender=b,
        run_id="t",
        period=k,
        sim_time_h=k * sc.period_h,
        agent_id=b,
        u_m3_per_h=u,
        wells=[
            m.WellFlow(well_id=site.warm_well_id, kind="warm", flow_m3_per_h=u, inj_temp_c=16.0 if u > 0 else 12.0),
            m.WellFlow(well_id=site.cold_well_id, kind="cold", flow_m3_per_h=-u, inj_temp_c=8.0 if u < 0 else 12.0),
        ],
        demand_gj=0.0,
        delivered_heat_gj=0.0,
        delivered_cold_gj=0.0,
        backup_gj=0.0,
        electricity_gj=0.0,
        q_s_gj=0.0,
        s_h=0,
        s_n=0,
        status="optimal",
        solve_ms=1.0,
    )


def test_the_field_after_a_restart_from_the_checkpoint_equals_the_field_without_one(tmp_path):
    sc = load_scenario("smoke")
    hub = InProcessHub()
    ckpt = tmp_path / "aquifer.ckpt"
    straight = AquiferService(hub.session("a"), sc, "t")
    interrupted = AquiferService(hub.session("b"), sc, "t", checkpoint=ckpt)
    rng = np.random.default_rng(3)
    flows = [{b: float(rng.uniform(-80, 80)) for b in sc.building_ids} for _ in range(sc.periods)]
    for k in range(sc.periods):
        if k == 4:  # the process dies after period 3; a new one resumes from the checkpoint
            assert ckpt.exists()
            interrupted = AquiferService(hub.session("c"), sc, "t", checkpoint=ckpt)
            assert interrupted.restored_from_period == 3 and interrupted.state.stepped == 3
        for svc in (straight, interrupted):
            svc.state.applied[k] = {b: _applied(sc, k, b, u) for b, u in flows[k].items()}
        a, b = straight.step(k), interrupted.step(k)
        assert [w.temp_c for w in a.wells] == [w.temp_c for w in b.wells]
    field_a, field_b = straight.model.delta_t_field_k(), interrupted.model.delta_t_field_k()
    assert np.abs(field_a).max() > 0.1
    assert np.array_equal(field_a, field_b)
    assert interrupted.stats()["periods_stepped"] == sc.periods


def test_a_resumed_aquifer_sends_the_checkpointed_period_again_byte_for_byte_and_uncounted(tmp_path):
    """The period's messages are in the checkpoint, counted, before they go out: a successor sends
    them again (the dead one may have died before sending them) without counting them twice."""
    sc = load_scenario("smoke")
    hub = InProcessHub()
    ckpt = tmp_path / "aquifer.ckpt"
    first = AquiferService(hub.session("a"), sc, "t", checkpoint=ckpt)
    for k in range(2):
        first.state.applied[k] = {b: _applied(sc, k, b, 10.0 * (k + 1)) for b in sc.building_ids}
        hub.trace.clear()
        first.step(k)
    sent = list(hub.trace)  # period 1's messages (and the forecast for period 2)
    keys = m.Keys("t")
    assert {k for k, _ in sent} >= {keys.aquifer_state, keys.aquifer_summary, keys.wells_of("b02")}
    assert {json.loads(p)["period"] for k, p in sent if k != keys.aquifer_forecast} == {1}
    counts = dict(first.bus.published)
    assert counts[keys.aquifer_state] == 2
    hub.trace.clear()
    second = AquiferService(hub.session("b"), sc, "t", checkpoint=ckpt)
    assert dict(second.bus.published) == counts == second.published_inherited
    stop = StopFlag()
    stop.set()
    second.run(stop)
    assert hub.trace == sent  # the same bytes on the same keys, in the same order
    assert dict(second.bus.published) == counts
    assert second.state.stepped == 1 and second.stats()["published"] == counts


def test_a_checkpoint_of_another_run_is_refused(tmp_path):
    sc = load_scenario("smoke")
    hub = InProcessHub()
    ckpt = tmp_path / "aquifer.ckpt"
    svc = AquiferService(hub.session("a"), sc, "t", checkpoint=ckpt)
    svc.state.applied[0] = {}
    svc.step(0)
    with pytest.raises(ConfigError, match="--checkpoint"):
        AquiferService(hub.session("b"), sc, "other-run", checkpoint=ckpt)


def _last_field(out) -> np.ndarray:
    last = None
    for raw in read_run(out):
        if raw.topic.endswith("/aquifer/field"):
            last = json.loads(raw.data)
    assert last is not None
    return np.frombuffer(base64.b64decode(last["data_b64"]), dtype="<f4")


def _run(tmp_path, name: str, kills: list[int], *, lose_stats: bool = False):
    """A 14-period run whose aquifer is killed at the given periods; with ``lose_stats`` the killed
    incarnation's statistics file goes with it (as for a process killed before it first wrote it)."""
    out = tmp_path / name
    proc = start(scenario(tmp_path, "aq", 14), out)
    try:
        for i, period in enumerate(kills):
            wait_until(lambda k=period: coord_periods(out) >= k, 120.0, what=f"period {period}")
            name_i = "aquifer" if i == 0 else f"aquifer.{i}"
            pid = wait_until(lambda n=name_i: run_pids(out).get(n), 60.0, what=name_i)
            os.kill(pid, signal.SIGKILL)
            if lose_stats:
                wait_until(lambda p=pid: not _alive(p), 30.0, what=f"{name_i} gone")
                (out / "proc" / f"{name_i}.json").unlink()
    finally:
        rc, stdout = finish(proc, out, 180.0)
    return out, rc, stdout, json.loads((out / "summary.json").read_text())


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (not reaped yet) is gone too
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _assert_counts_exact(s: dict, out) -> None:
    """published = recorded on every key, exactly; each period's state at least once (a period the
    killed aquifer published but had not checkpointed yet is stepped and published again: both
    incarnations count it, and the log holds both)."""
    assert s["published_equals_recorded"], s["count_mismatch"]
    assert "messages_lost" not in s["losses"] and "messages_unaccounted" not in s["losses"], s["losses"]
    keys = m.Keys(s["run_id"])
    periods: dict[str, set[int]] = {}
    for raw in read_run(out):
        periods.setdefault(raw.topic, set()).add(int(json.loads(raw.data)["period"]))
    for key in (keys.aquifer_state, keys.aquifer_summary, keys.wells_of("b01"), keys.wells_of("b03")):
        assert s["published"][key] == s["recorded"][key] >= 14, (key, s["published"].get(key), s["recorded"][key])
        assert periods[key] == set(range(14)), key


@pytest.mark.processes
def test_a_killed_aquifer_is_restarted_from_its_checkpoint_and_no_period_lacks_physics(tmp_path):
    out, rc, stdout, s = _run(tmp_path, "faulty", [5])
    (restart,) = [r for r in s["restarts"] if r["service"] == "aquifer"]
    assert restart["exit_status"] == -signal.SIGKILL and restart["recovery_s"] is not None
    assert rc == 0 == s["exit_status"], (stdout, s["losses"])
    assert s["periods_completed"] == 14 and "periods_without_physics" not in s["losses"]
    assert all(p["aquifer_state"] for p in s["coordination"])
    assert s["aquifer"]["restored_from_period"] is not None
    _assert_counts_exact(s, out)
    assert "nothing lost" in stdout.splitlines()[-1]
    clean_out, clean_rc, _, clean = _run(tmp_path, "clean", [])
    assert clean_rc == 0 and clean["restarts"] == []
    assert np.array_equal(_last_field(out), _last_field(clean_out))  # the same physics as without the fault


@pytest.mark.processes
def test_a_second_aquifer_failure_soon_after_ends_the_run_with_the_reason(tmp_path):
    out, rc, stdout, s = _run(tmp_path, "twice", [3, 4])
    assert s["end_reason"].startswith("aquifer failed again"), s["end_reason"]
    assert rc != 0 and s["exit_status"] == rc, stdout
    assert s["periods_completed"] < 14


@pytest.mark.processes
def test_a_restarted_aquifer_counts_on_from_its_checkpoint(tmp_path):
    """The killed incarnation's statistics are gone: what it published up to its checkpoint comes
    with the checkpoint, so the counts still equal the recorded ones exactly (before, the dead
    incarnation's counts were lost with it and published < recorded went unnoticed)."""
    out, rc, stdout, s = _run(tmp_path, "lost-stats", [6], lose_stats=True)
    assert not (out / "proc" / "aquifer.json").exists()
    restored = s["aquifer"]["restored_from_period"]
    assert (
        restored is not None and s["aquifer"]["published_inherited"][m.Keys(s["run_id"]).aquifer_state] == restored + 1
    )
    _assert_counts_exact(s, out)
    assert rc == 0 == s["exit_status"], (stdout, s["losses"])


def test_an_aquifer_that_died_between_a_periods_state_and_its_forecast_sends_the_forecast_on_resume(
    tmp_path, monkeypatch
):
    """The state goes out before the forecast (the next clock need not wait for it): a successor of
    a service that died between the two sends the state again, uncounted, then the forecast, counted."""
    import aquifer.service as service

    sc = load_scenario("smoke")
    hub = InProcessHub()
    ckpt = tmp_path / "aquifer.ckpt"
    first = AquiferService(hub.session("a"), sc, "t", checkpoint=ckpt)
    keys = m.Keys("t")
    first.state.applied[0] = {b: _applied(sc, 0, b, 10.0) for b in sc.building_ids}
    first.step(0)
    assert first.bus.published[keys.aquifer_forecast] == 1

    class Died(Exception):
        pass

    def die(*args: object, **kwargs: object) -> None:
        raise Died

    first.state.applied[1] = {b: _applied(sc, 1, b, 20.0) for b in sc.building_ids}
    hub.trace.clear()
    with monkeypatch.context() as patch:
        patch.setattr(service, "period_forecast", die)
        with pytest.raises(Died):
            first.step(1)
    state_only = list(hub.trace)
    assert keys.aquifer_state in {k for k, _ in state_only} and keys.aquifer_forecast not in {k for k, _ in state_only}
    counts = dict(first.bus.published)

    hub.trace.clear()
    second = AquiferService(hub.session("b"), sc, "t", checkpoint=ckpt)
    stop = StopFlag()
    stop.set()
    second.run(stop)
    again, forecast = hub.trace[: len(state_only)], hub.trace[len(state_only) :]
    assert again == state_only  # the period's state again, byte for byte
    assert [k for k, _ in forecast] == [keys.aquifer_forecast]
    assert json.loads(forecast[0][1])["period"] == 2  # the forecast from the end of period 1, for period 2
    assert second.bus.published[keys.aquifer_state] == counts[keys.aquifer_state]  # not counted twice
    assert second.bus.published[keys.aquifer_forecast] == counts[keys.aquifer_forecast] + 1
