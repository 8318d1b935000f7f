"""Replay of MCAP logs: into .rrd, truncated and non-MCAP files, back onto Zenoh, and a real recorded run."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from grid.errors import GridError, LogFileError
from grid.protocol import messages as m
from grid.record import mcap_reader, republish
from grid.viewer import replay
from tests.mcap_fixtures import (
    building_ids,
    replay_cli,
    rrd_content,
    rrd_entity_paths,
    rrd_verify,
    synthetic_run,
    truncate,
    write_mcap,
)
from tests.procutil import kill_tree, router, wait_until

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture()
def small_log(tmp_path):
    path = tmp_path / "traffic.mcap"
    counts = write_mcap(path, synthetic_run("r1", buildings=3, periods=4, max_rounds=2))
    return path, counts


def test_replay_builds_a_verified_recording_from_the_file_alone(small_log, tmp_path):
    path, counts = small_log
    out = tmp_path / "out.rrd"
    res = replay.replay_to_rerun(path, out)
    assert res.messages == res.logged == sum(counts.values()) and res.invalid == 0
    assert res.run_id == "r1" and res.status.complete
    rrd_verify(out)
    paths = rrd_entity_paths(out)
    assert {"/aquifer/map/field", "/aquifer/map/wells", "/coordinator/rounds_used", "/kpi/ghg_reduction_pct"} <= paths
    assert "/buildings/demand_gj" in paths  # every building's series, one instance each
    for b in building_ids(3):
        assert f"/buildings/{b}/mode" in paths


@pytest.mark.parametrize("compression, chunked", [("zstd", True), ("lz4", True), ("none", True), ("none", False)])
def test_read_order_and_records_match_the_seeking_reader(tmp_path, compression, chunked):
    from mcap.reader import make_reader

    path = tmp_path / "traffic.mcap"
    counts = write_mcap(
        path, synthetic_run("r1", buildings=3, periods=4, max_rounds=2), compression=compression, chunked=chunked
    )
    ours = [
        (r.topic, r.schema_name, r.log_time_ns, r.publish_time_ns, r.sequence, r.data)
        for r in mcap_reader.read_mcap(path)
    ]
    with open(path, "rb") as f:
        theirs = [
            (c.topic, s.name, msg.log_time, msg.publish_time, msg.sequence, msg.data)
            for s, c, msg in make_reader(f).iter_messages(log_time_order=False)
        ]
    assert ours == theirs and len(ours) == sum(counts.values())


def test_invalid_records_are_skipped_and_counted(tmp_path):
    from mcap.writer import Writer

    items = list(synthetic_run("r1", buildings=2, periods=2))
    path = tmp_path / "bad.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("Plan", "jsonschema", m.json_schema_bytes("Plan"))
        cid = w.register_channel("ates/r1/agents/b01/plan", "json", sid)
        w.add_message(cid, log_time=1, data=b'{"msg_type": "Plan", "broken": true}', publish_time=1)
        w.add_message(cid, log_time=2, data=items[0][1].to_bytes(), publish_time=2)  # a PermitRequest on a Plan channel
        w.finish()
    for strict in (False, True):
        res = replay.replay_to_rerun(path, tmp_path / f"bad-{strict}.rrd", strict=strict)
        assert res.messages == 2 and res.invalid == 2 and res.logged == 0


def test_summary_decoding_checks_the_fields_it_shows():
    plan = next(msg for _, msg in synthetic_run("r1", buildings=1, periods=1) if msg.TYPE == "Plan")
    raw = mcap_reader.RawMessage("ates/r1/agents/b01/plan", "Plan", "json", 1, 1, 1, plan.to_bytes())
    light = mcap_reader.decode_raw(raw, strict=False)
    assert light.TYPE == "Plan" and light.solve_ms == plan.solve_ms and not hasattr(light, "u_m3_per_h")
    bad = json.loads(plan.to_bytes())
    bad["solve_ms"] = -1.0
    raw_bad = raw._replace(data=json.dumps(bad).encode())
    with pytest.raises(GridError):
        mcap_reader.decode_raw(raw_bad, strict=False)
    assert mcap_reader.decode_raw(raw) == plan  # strict is the full message


def test_summary_decoding_of_a_plan_skips_what_it_does_not_draw_only_when_that_gives_the_same_summary():
    plan = next(msg for _, msg in synthetic_run("r1", buildings=1, periods=1) if msg.TYPE == "Plan")
    plan = plan.model_copy(update={"solve_ms": 7.25, "status": "optimal"})
    data = plan.to_bytes()
    cut = mcap_reader.SUMMARY_CUTS["Plan"]
    assert all(data.count(key) == 1 for key in cut)
    model = mcap_reader.SUMMARY_MODELS["Plan"]
    whole = model.model_validate_json(data)
    raw = mcap_reader.RawMessage("ates/r1/agents/b01/plan", "Plan", "json", 1, 1, 1, data)
    assert mcap_reader._decode_cut(model, data, cut) == whole  # the shortcut is taken
    assert mcap_reader.decode_raw(raw, strict=False) == whole
    fields = json.loads(data)

    def moved(name: str, value) -> bytes:
        """The plan with field ``name`` (set to ``value``) written last, after the problem."""
        out = {k: v for k, v in fields.items() if k != name} | {name: value}
        return json.dumps(out, separators=(",", ":")).encode()

    # a field of the summary after the problem, or in the skipped span: the whole object is read
    for name, value in (("solve_ms", 12.5), ("wall_time_ns", 123)):  # the wall time has a default (now)
        text = moved(name, value)
        assert mcap_reader._decode_cut(model, text, cut) is None, name
        assert getattr(mcap_reader.decode_raw(raw._replace(data=text), strict=False), name) == value
    keys = [k for k in fields if k != "status"]
    keys.insert(keys.index("u_m3_per_h") + 1, "status")  # the status inside the skipped span
    text = json.dumps({k: fields[k] for k in keys}, separators=(",", ":")).encode()
    assert mcap_reader._decode_cut(model, text, cut) is None
    assert mcap_reader.decode_raw(raw._replace(data=text), strict=False) == whole
    # the keys in another order, or a nested key of a cut's name first: not places to cut
    reordered = {"cost": fields["cost"]} | {k: v for k, v in fields.items() if k != "cost"}
    nested = {"schema_version": fields["schema_version"], "extra": {"a": 1, "problem": 2}} | fields
    for other in (reordered, nested):
        text = json.dumps(other, separators=(",", ":")).encode()
        assert mcap_reader._decode_cut(model, text, cut) is None
        assert mcap_reader.decode_raw(raw._replace(data=text), strict=False) == whole
    # a brace in a string before the cut's end: the shortcut is not taken, the summary is the whole one
    text = json.dumps(fields | {"status": "optimal {x}"}, separators=(",", ":")).encode()
    assert mcap_reader._decode_cut(model, text, cut) is None
    assert mcap_reader.decode_raw(raw._replace(data=text), strict=False) == model.model_validate_json(text)


def test_a_plan_has_no_field_that_is_an_object_before_its_problem():
    """What makes the shortcut apply to every Plan written (no object opens before the cut's end)."""
    import typing

    from pydantic import BaseModel

    def objects(tp) -> bool:
        if tp is dict or typing.get_origin(tp) is dict or (isinstance(tp, type) and issubclass(tp, BaseModel)):
            return True
        return any(objects(a) for a in typing.get_args(tp))

    names = list(m.Plan.model_fields)
    assert names.index("u_m3_per_h") < names.index("cost") < names.index("problem")
    before = names[: names.index("problem")]
    assert not [n for n in before if objects(m.Plan.model_fields[n].annotation)]
    assert objects(m.Plan.model_fields["problem"].annotation)  # the check sees an object


def _round_and_decision() -> list[m.Message]:
    """A Round and a Decision of a synthetic run, with values of their own in the fields the views show."""
    items = [msg for _, msg in synthetic_run("r1", buildings=3, periods=2, max_rounds=2)]
    rnd = next(msg for msg in items if msg.TYPE == "Round")
    decision = next(msg for msg in items if msg.TYPE == "Decision")
    return [
        rnd.model_copy(update={"rho": 2.5, "primal_residual": 0.125, "dual_residual": 0.0625}),
        decision.model_copy(update={"note": "a note, with a comma", "missing_agents": ["b02"]}),
    ]


@pytest.mark.parametrize("msg", _round_and_decision(), ids=lambda msg: msg.TYPE)
def test_summary_decoding_of_a_round_or_decision_skips_the_per_agent_vectors_only_when_that_gives_the_same_summary(
    msg,
):
    data = msg.to_bytes()
    cut = mcap_reader.SUMMARY_CUTS[msg.TYPE]
    assert cut.end is None and data.count(cut.start) == data.count(cut.resume) == 1
    model = mcap_reader.SUMMARY_MODELS[msg.TYPE]
    whole = model.model_validate_json(data)
    raw = mcap_reader.RawMessage(f"ates/r1/coordinator/{msg.TYPE.lower()}", msg.TYPE, "json", 1, 1, 1, data)
    assert mcap_reader._decode_cut(model, data, cut) == whole  # the shortcut is taken
    assert mcap_reader.decode_raw(raw, strict=False) == whole
    fields = json.loads(data)
    start, resume = (key.strip(b',":').decode() for key in (cut.start, cut.resume))
    agents = fields[start]

    def written(out: dict) -> bytes:
        return json.dumps(out, separators=(",", ":")).encode()

    # a field of the summary inside the skipped span: the whole object is read
    names = [name for name in model.model_fields if name in fields and name != resume]  # (that one moves the cut)
    for name in names:
        keys = [k for k in fields if k != name]
        keys.insert(keys.index(start) + 1, name)
        text = written({k: fields[k] for k in keys})
        assert mcap_reader._decode_cut(model, text, cut) is None, name
        assert mcap_reader.decode_raw(raw._replace(data=text), strict=False) == whole, name
    # the keys in another order, an object before the start, the last resume key nested: the whole object is read
    some = agents[next(iter(agents))]
    reordered = {resume: fields[resume]} | {k: v for k, v in fields.items() if k != resume}
    late = {k: v for k, v in fields.items() if k != start} | {start: {start: some, resume: some}}
    extra = {k: v for k, v in fields.items() if k != start} | {"extra": {"a": 1, start: 2, resume: 3}}
    nested = reordered | {start: {**agents, resume: some}}  # the top-level resume key first, a nested one last
    for other in (reordered, late, extra, nested):
        assert mcap_reader._decode_cut(model, written(other), cut) is None
        assert mcap_reader.decode_raw(raw._replace(data=written(other)), strict=False) == whole
    # agents named after the cut's keys: the shortcut is taken, the summary is the same
    named = fields | {start: {**agents, start: some, resume: some}}
    assert mcap_reader._decode_cut(model, written(named), cut) == whole
    # a damaged summary field after the cut is still seen
    bad = fields | {"primal_residual": -1.0}
    with pytest.raises(GridError):
        mcap_reader.decode_raw(raw._replace(data=written(bad)), strict=False)


@pytest.mark.parametrize("name", ["Round", "Decision"])
def test_a_round_or_decision_has_no_field_that_is_an_object_before_its_cut(name):
    """What makes the shortcut apply to every Round and Decision written (no object opens before the cut's start)."""
    import typing

    from pydantic import BaseModel

    def objects(tp) -> bool:
        if tp is dict or typing.get_origin(tp) is dict or (isinstance(tp, type) and issubclass(tp, BaseModel)):
            return True
        return any(objects(a) for a in typing.get_args(tp))

    cut = mcap_reader.SUMMARY_CUTS[name]
    full, model = m.MESSAGE_TYPES[name], mcap_reader.SUMMARY_MODELS[name]
    names = list(full.model_fields)
    start, resume = (names.index(key.strip(b',":').decode()) for key in (cut.start, cut.resume))
    assert cut.end is None and start < resume
    assert not [n for n in names[:start] if objects(full.model_fields[n].annotation)]
    assert not set(names[start:resume]) & set(model.model_fields)  # the skipped members are not read
    assert objects(full.model_fields[names[start]].annotation)  # the check sees an object


def test_summary_decoding_keeps_the_new_applied_and_aquifer_fields():
    items = list(synthetic_run("r1", buildings=2, periods=4, late_from_period=2))
    applied = next(msg for _, msg in items if msg.TYPE == "Applied" and any(w.extract_temp_c for w in msg.wells))
    light = mcap_reader.decode_raw(
        mcap_reader.RawMessage("ates/r1/agents/b01/applied", "Applied", "json", 1, 1, 1, applied.to_bytes()),
        strict=False,
    )
    assert [(w.well_id, w.kind, w.extract_temp_c) for w in light.wells] == [
        (w.well_id, w.kind, w.extract_temp_c) for w in applied.wells
    ]
    assert not hasattr(light.wells[0], "inj_temp_c")  # not drawn, not decoded
    for name in ("ground_energy_gj", "clamped_gj", "unmet_gj", "doublets"):
        assert getattr(light, name) == getattr(applied, name), name
    state = next(msg for _, msg in items if msg.TYPE == "AquiferState" and msg.period == 3)
    signed = state.model_copy(
        update={
            "wells": [
                w.model_copy(update={"recovery_efficiency": -0.4, "recovery_efficiency_year": -0.2})
                for w in state.wells
            ]
        }
    )
    raw = mcap_reader.RawMessage("ates/r1/aquifer/state", "AquiferState", "json", 1, 1, 1, signed.to_bytes())
    for strict in (False, True):
        got = mcap_reader.decode_raw(raw, strict=strict)
        assert [w.recovery_efficiency for w in got.wells] == [-0.4] * len(state.wells)
        assert [w.recovery_efficiency_year for w in got.wells] == [-0.2] * len(state.wells)
        assert [(x.building_id, x.doublets, x.recovery_efficiency) for x in got.systems] == [
            (x.building_id, x.doublets, x.recovery_efficiency) for x in state.systems
        ]
    bad = json.loads(applied.to_bytes())
    bad["wells"][0]["extract_temp_c"] = 500.0  # out of the contract's range: a shown field is checked
    with pytest.raises(GridError):
        mcap_reader.decode_raw(
            mcap_reader.RawMessage("ates/r1/agents/b01/applied", "Applied", "json", 1, 1, 1, json.dumps(bad).encode()),
            strict=False,
        )


def test_replay_draws_plots_and_spacing_rings_from_the_runs_scenario_json(tmp_path):
    from grid.protocol.scenario import load_scenario

    run = tmp_path / "run"
    run.mkdir()
    path = run / "traffic.mcap"
    write_mcap(path, synthetic_run("r1", buildings=3, periods=4, late_from_period=2))
    plain = replay.replay_to_rerun(path, tmp_path / "plain.rrd")  # no scenario.json: no rings, no plots
    assert "aquifer/map/wells" in plain.entities
    assert not {"aquifer/map/plots", "aquifer/map/spacing_opposite"} & plain.entities
    (run / "scenario.json").write_text(json.dumps(load_scenario("city-smoke").to_dict()))
    out = tmp_path / "out.rrd"
    res = replay.replay_to_rerun(path, out)
    assert {
        "aquifer/map/plots",
        "aquifer/map/spacing_opposite",
        "aquifer/map/spacing_same",
        "log/permits",
    } <= res.entities
    rrd_verify(out)
    assert {
        "/aquifer/map/plots",
        "/aquifer/map/spacing_opposite",
        "/wells/extract_temp_c",
    } <= rrd_entity_paths(out)


@pytest.mark.parametrize("chunked", [True, False])
def test_truncated_file_is_replayed_as_far_as_readable(tmp_path, caplog, chunked):
    path = tmp_path / "killed.mcap"
    counts = write_mcap(
        path, synthetic_run("r1", buildings=3, periods=6), chunk_size=4096, finish=False, chunked=chunked
    )
    total = sum(counts.values())
    size = truncate(path, 0.7)
    with caplog.at_level(logging.WARNING, logger="grid.record.mcap_reader"):
        res = replay.replay_to_rerun(path, tmp_path / "killed.rrd")
    assert not res.status.complete
    assert 0 < res.messages < total and res.invalid == 0
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1
    assert f"recovered {res.messages} messages" in warnings[0] and f"of {size} bytes" in warnings[0]
    assert res.status.readable_bytes <= size
    rrd_verify(tmp_path / "killed.rrd")


def test_file_cut_inside_the_header_recovers_nothing_but_does_not_crash(tmp_path, caplog):
    path = tmp_path / "stub.mcap"
    write_mcap(path, synthetic_run("r1", buildings=1, periods=1))
    truncate(path, 0.002)
    with caplog.at_level(logging.WARNING, logger="grid.record.mcap_reader"):
        assert list(mcap_reader.read_mcap(path)) == []
    assert "recovered 0 messages" in caplog.text


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04 a zip, not a log", b"\x89MCA"])
def test_not_mcap_is_a_clear_error(tmp_path, content):
    path = tmp_path / "notes.mcap"
    path.write_bytes(content)
    with pytest.raises(LogFileError, match="not an MCAP|empty"):
        replay.replay_to_rerun(path, tmp_path / "x.rrd")
    assert not (tmp_path / "x.rrd").exists()


def test_missing_file_is_a_log_file_error(tmp_path):
    with pytest.raises(LogFileError, match="no such file"):
        list(mcap_reader.read_mcap(tmp_path / "nope.mcap"))


def test_cli_replay_defaults_to_an_rrd_beside_the_file(small_log, capsys):
    path, counts = small_log
    assert replay_cli(["replay", str(path)]) == 0
    assert path.with_suffix(".rrd").exists()
    assert f"replayed {sum(counts.values())} messages" in capsys.readouterr().out


def test_cli_errors_exit_2_with_one_line(tmp_path, small_log, capsys):
    junk = tmp_path / "junk.mcap"
    junk.write_text("hello")
    assert replay_cli(["replay", str(junk), "--rrd", str(tmp_path / "o.rrd")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not an MCAP file" in err[0]
    assert replay_cli(["replay", str(small_log[0]), "--republish", "--speed", "-1"]) == 2
    assert "--speed = -1.0" in capsys.readouterr().err


def test_rekey_moves_a_topic_to_the_new_run():
    assert republish.rekey("ates/old/agents/b01/plan", "new") == "ates/new/agents/b01/plan"
    assert republish.rekey("other/topic", "new") == "other/topic"
    assert len(republish.new_run_id("x" * 64)) <= 64


# --------------------------------------------------------------------------- republish over a real router


class _Counter:
    """A subscriber on ``ates/<run>/**`` that counts what arrives (probe samples aside)."""

    def __init__(self, ep: str, run_id: str) -> None:
        from grid.runtime.bus import BusConfig, ZenohBus

        self.got: list[tuple[str, bytes]] = []
        self.probes = 0
        self.lock = threading.Lock()
        self.probe_key = f"ates/{run_id}/test-probe"
        self.bus = ZenohBus(BusConfig.client(ep), "test-subscriber")
        self.bus.subscribe(f"ates/{run_id}/**", self._on)
        # the subscription is routed once a probe from another session comes back
        probe = ZenohBus(BusConfig.client(ep), "test-probe")
        try:

            def routed() -> bool:
                probe.publish_raw(self.probe_key, b"probe")
                time.sleep(0.05)
                return self.probes > 0

            wait_until(routed, 10.0, what="subscription routed")
        finally:
            probe.close()

    def _on(self, key: str, payload: bytes) -> None:
        with self.lock:
            if key == self.probe_key:
                self.probes += 1
            else:
                self.got.append((key, payload))

    def __len__(self) -> int:
        with self.lock:
            return len(self.got)


@pytest.mark.processes
def test_republish_delivers_every_message_in_order_under_a_new_run_id(tmp_path):
    path = tmp_path / "traffic.mcap"
    items = list(synthetic_run("old", buildings=3, periods=4, max_rounds=2))
    write_mcap(path, items)
    with router() as ep:
        sub = _Counter(ep, "new1")
        try:
            res = republish.republish(path, connect=[ep], run_id="new1", speed=0)
            wait_until(lambda: len(sub) >= len(items), 10.0, what="every republished message")
            time.sleep(0.2)
            assert res.messages == len(sub) == len(items) and res.source_run_id == "old"
            keys = [k for k, _ in sub.got]
            assert keys == [k.replace("ates/old/", "ates/new1/") for k, _ in items]
            msgs = [m.decode(p) for _, p in sub.got]
            assert all(x.run_id == "new1" for x in msgs)
            assert [x.model_copy(update={"run_id": "old"}) for x in msgs] == [msg for _, msg in items]
        finally:
            sub.bus.close()


@pytest.mark.processes
def test_republish_keeps_relative_timing_scaled_by_speed(tmp_path, monkeypatch):
    path = tmp_path / "slow.mcap"
    base = 1_767_225_600_000_000_000
    notices = [
        (
            "ates/old/notice/x",
            m.Notice(
                sender="x", run_id="old", period=0, sim_time_h=0.0, wall_time_ns=base + i * 100_000_000, text=f"n{i}"
            ),
        )
        for i in range(6)
    ]
    write_mcap(path, notices, receive_delay_ns=0)  # log_time 0, 0.1, ..., 0.5 s

    class Clock:
        """The replay's clock, moved only by its sleeps: the pacing it asks for, however fast the machine."""

        now = 0.0
        released: list[float] = []

        @classmethod
        def perf_counter(cls) -> float:
            return cls.now

        @classmethod
        def sleep(cls, s: float) -> None:
            cls.now += s
            cls.released.append(cls.now)

    monkeypatch.setattr(republish, "time", Clock)
    with router() as ep:
        sub = _Counter(ep, "new2")
        try:
            res = republish.republish(path, connect=[ep], run_id="new2", speed=2.0, sleep=Clock.sleep)
            wait_until(lambda: len(sub) == 6, 5.0, what="6 notices")
            assert res.messages == 6
            # 0.5 s of log time at twice the speed: each notice waits for its log time / 2
            assert Clock.released == pytest.approx([0.05, 0.1, 0.15, 0.2, 0.25])
            assert res.seconds == pytest.approx(0.25)
            assert [m.decode(p).text for _, p in sub.got] == [f"n{i}" for i in range(6)]
        finally:
            sub.bus.close()


# --------------------------------------------------------------------------- a real recorded run (grid run smoke)


def _grid_run_available() -> bool:
    import importlib.util

    return (
        importlib.util.find_spec("grid.launch.launcher") is not None
        and importlib.util.find_spec("grid.record.recorder") is not None
    )


@pytest.fixture
def smoke_run(smoke_run_once):
    """The session's ``grid run smoke`` (tests/conftest.py): its folder (traffic.mcap, recording.rrd, summary.json)."""
    if not _grid_run_available():
        pytest.skip("grid run not available")
    assert smoke_run_once.rc == 0, smoke_run_once.stdout[-3000:]
    out = smoke_run_once.out
    assert (out / "traffic.mcap").exists() and (out / "summary.json").exists()
    return out


@pytest.mark.processes
def test_recorded_smoke_run_replays_to_a_verified_rrd_with_every_entity(smoke_run, tmp_path):
    summary = json.loads((smoke_run / "summary.json").read_text())
    out = tmp_path / "replayed.rrd"
    res = replay.replay_to_rerun(smoke_run / "traffic.mcap", out)
    assert res.status.complete and res.invalid == 0
    assert res.messages == sum(summary["recorded"].values())
    rrd_verify(out)
    paths = rrd_entity_paths(out)
    assert {
        "/aquifer/map/field",
        "/aquifer/map/legend",
        "/aquifer/map/wells",
        "/kpi/active_wells",
        "/kpi/ghg_reduction_pct",
        "/coordinator/rounds_used",
        "/coordinator/primal_residual",
    } <= paths
    buildings = json.loads((smoke_run / "scenario.json").read_text())["sites"]
    assert len(buildings) == summary["scenario"]["buildings"] > 0
    content = rrd_content(out)
    for q in ("demand_gj", "delivered_heat_gj", "backup_gj", "stored_energy_gj", "pump_flow_m3_per_h", "solve_ms"):
        # one entity per quantity, a series named by each building
        names = content[f"/buildings/{q}"]["SeriesLines:names"]["static"][-1]
        assert sorted(names) == sorted(site["building_id"] for site in buildings), q
    for site in buildings:
        b = site["building_id"]
        for q in ("mode", "solver_status"):
            assert f"/buildings/{b}/{q}" in paths, (b, q)


@pytest.mark.processes
def test_live_recording_and_replay_hold_the_same_entity_paths(smoke_run, tmp_path):
    live = smoke_run / "recording.rrd"
    if not live.exists():
        pytest.fail("grid run wrote no recording.rrd (live view not started?)")
    rrd_verify(live)
    stats = json.loads((smoke_run / "proc" / "live_view.json").read_text())  # the launcher gave it a stats file
    recorded = sum(json.loads((smoke_run / "summary.json").read_text())["recorded"].values())
    assert stats["logged"] == recorded and stats["dropped_invalid"] == {}
    out = tmp_path / "replayed.rrd"
    replay.replay_to_rerun(smoke_run / "traffic.mcap", out)
    live_paths, replay_paths = rrd_entity_paths(live), rrd_entity_paths(out)
    assert len(live_paths) > 30
    assert live_paths == replay_paths, sorted(live_paths ^ replay_paths)


@pytest.mark.processes
def test_republished_smoke_run_delivers_as_many_messages_as_recorded(smoke_run):
    summary = json.loads((smoke_run / "summary.json").read_text())
    recorded = sum(summary["recorded"].values())
    with router() as ep:
        sub = _Counter(ep, "smoke-again")
        try:
            res = republish.republish(smoke_run / "traffic.mcap", connect=[ep], run_id="smoke-again", speed=0)
            wait_until(lambda: len(sub) >= recorded, 20.0, what=f"{recorded} republished messages")
            time.sleep(0.2)
            assert res.messages == len(sub) == recorded, (res.messages, len(sub), recorded)
            per_key: dict[str, int] = {}
            for k, _ in sub.got:
                per_key[k] = per_key.get(k, 0) + 1
            old = summary["run_id"]
            assert per_key == {
                k.replace(f"ates/{old}/", "ates/smoke-again/"): n for k, n in summary["recorded"].items()
            }
        finally:
            sub.bus.close()


@pytest.mark.processes
def test_live_view_process_saves_its_recording_on_sigterm(tmp_path):
    import signal

    from grid.runtime.bus import BusConfig, ZenohBus

    rrd = tmp_path / "recording.rrd"
    with router() as ep:
        pub = ZenohBus(BusConfig.client(ep), "test-publisher")
        seen = []
        pub.subscribe_liveliness("ates/lv/*/alive", lambda k, alive: seen.append((k, alive)))
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "grid.viewer.live_view",
                "--connect",
                ep,
                "--run-id",
                "lv",
                "--rrd",
                str(rrd),
                "--log-level",
                "WARNING",
            ],
            cwd=REPO,
            start_new_session=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        try:
            wait_until(lambda: ("ates/lv/live_view/alive", True) in seen, 20.0, what="live view token")
            for key, msg in synthetic_run("lv", buildings=2, periods=2):
                if msg.TYPE != "RunEnd":  # no end: only the signal stops it
                    pub.publish(key, msg)
            time.sleep(1.5)
            assert proc.poll() is None
            proc.send_signal(signal.SIGTERM)
            out, _ = proc.communicate(timeout=20)
            assert proc.returncode == 0, out.decode(errors="replace")
        finally:
            kill_tree([proc.pid])
            pub.close()
    rrd_verify(rrd)
    assert {"/buildings/demand_gj", "/buildings/b01/mode", "/aquifer/map/wells"} <= rrd_entity_paths(rrd)


def test_damaged_chunk_stops_the_read_there_with_a_warning(tmp_path, caplog):
    """A chunk whose compressed bytes are garbage (disk damage) ends the read at that chunk, like a cut file."""
    path = tmp_path / "damaged.mcap"
    counts = write_mcap(path, synthetic_run("r1", buildings=3, periods=6), chunk_size=4096)
    data = bytearray(path.read_bytes())
    pos, chunks = len(mcap_reader.MCAP_MAGIC), []
    while pos + 9 <= len(data):
        op, length = mcap_reader._REC_HEAD.unpack_from(data, pos)
        if op == mcap_reader._OP_CHUNK:
            chunks.append(pos)
        pos += 9 + length
    assert len(chunks) > 4
    victim = chunks[3] + 9 + mcap_reader._CHUNK_HEAD.size + 4 + 8 + 30  # inside the third chunk's zstd frame
    data[victim : victim + 64] = bytes(64)
    path.write_bytes(bytes(data))
    status = mcap_reader.ReadStatus(path)
    with caplog.at_level(logging.WARNING, logger="grid.record.mcap_reader"):
        got = list(mcap_reader.read_mcap(path, status))
    assert not status.complete and status.error
    assert 0 < len(got) == status.messages < sum(counts.values())
    assert status.readable_bytes == chunks[3]  # everything before the damaged chunk, nothing of it
    assert f"recovered {len(got)} messages" in caplog.text
