"""The recorder's MCAP convention, read-back, and recovery of a killed recorder's file."""

from __future__ import annotations

import io
import json
import signal
import subprocess
import sys
import time

import pytest
from mcap.reader import make_reader

from grid.errors import LogFileError
from grid.protocol import messages as m
from grid.record.mcap_reader import count_messages, iter_messages, read_metadata
from grid.record.recorder import McapLog
from grid.runtime.bus import BusConfig, ZenohBus
from tests.procutil import kill_tree, router, wait_until

ENV = dict(run_id="r1", sim_time_h=0.0)


def _plan(agent="b01", period=0):
    return m.Plan(
        sender=agent,
        period=period,
        agent_id=agent,
        round=0,
        u_m3_per_h=[1.0],
        energy_in_gj=[0.5],
        q_s_gj=[0.0, 0.5],
        demand_gj=[-1.0],
        s_h=[0],
        s_n=[1],
        cost=1.0,
        status="optimal",
        solve_ms=3.0,
        **ENV,
    )


def test_convention_channels_schemas_times_sequences(tmp_path):
    keys = m.Keys("r1")
    path = tmp_path / "t.mcap"
    with open(path, "wb") as f:
        log = McapLog(f, "r1")
        p1, p2 = _plan(), _plan(period=1)
        assert log.write(keys.plan("b01"), p1.to_bytes(), 111)
        assert log.write(keys.plan("b01"), p2.to_bytes(), 222)
        clock = m.Clock(sender="coordinator", period=0, period_h=168, horizon=4, agents=["b01"], periods_total=2, **ENV)
        assert log.write(keys.clock, clock.to_bytes(), 333)
        assert not log.write(keys.plan("b02"), b"{garbage", 444)
        assert not log.write(keys.clock, p1.to_bytes(), 555)  # a Plan on the clock key
        log.finish()
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {keys.plan("b01"), keys.clock}
        assert all(c.message_encoding == "json" for c in topics.values())
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {"Plan", "Clock"}
        assert schemas["Plan"].encoding == "jsonschema"
        assert json.loads(schemas["Plan"].data) == m.json_schema("Plan")
        msgs = [(c.topic, x.log_time, x.publish_time, x.sequence) for _, c, x in reader.iter_messages()]
        assert msgs == [
            (keys.plan("b01"), 111, p1.wall_time_ns, 1),
            (keys.plan("b01"), 222, p2.wall_time_ns, 2),
            (keys.clock, 333, clock.wall_time_ns, 1),
        ]
        names = [a.name for a in reader.iter_attachments()]
        assert names == [f"invalid/{keys.plan('b02')}", f"invalid/{keys.clock}"]
    meta = read_metadata(path)
    assert json.loads(meta["recorded"]) == {keys.plan("b01"): 2, keys.clock: 1}
    assert json.loads(meta["dropped_invalid"]) == {keys.plan("b02"): 1, keys.clock: 1}
    assert count_messages(path) == {keys.plan("b01"): 2, keys.clock: 1}


def test_unfinished_file_is_recovered_up_to_the_open_chunk(tmp_path):
    keys = m.Keys("r1")
    buf = io.BytesIO()
    log = McapLog(buf, "r1", chunk_size=2048)
    for k in range(40):
        log.write(keys.plan("b01"), _plan(period=k).to_bytes(), 1000 + k)
    data = buf.getvalue()  # never finished: no summary, no footer
    path = tmp_path / "cut.mcap"
    path.write_bytes(data)
    with open(path, "rb") as f, pytest.raises(Exception):  # noqa: B017 - the mcap library's own error types vary
        list(make_reader(f).iter_messages())
    got = [t for t, *_ in iter_messages(path)]
    assert 20 <= len(got) < 40 and set(got) == {keys.plan("b01")}
    with pytest.raises(LogFileError):
        list(iter_messages(tmp_path / "missing.mcap"))


@pytest.mark.processes
def test_recorder_process_records_everything_and_finishes_on_sigterm(tmp_path):
    out = tmp_path / "traffic.mcap"
    keys = m.Keys("r1")
    with router() as ep:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "grid.record.recorder",
                "--connect",
                ep,
                "--run-id",
                "r1",
                "--out",
                str(out),
                "--stats-file",
                str(tmp_path / "rec.json"),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        bus = ZenohBus(BusConfig.client(ep), "pub")
        try:
            wait_until(lambda: bus.alive(keys.service_alive("recorder")), 20.0, what="recorder token")
            for k in range(200):
                bus.publish(keys.plan(f"b0{k % 3 + 1}"), _plan(f"b0{k % 3 + 1}", k))
            bus.publish_raw(keys.plan("b01"), b"not json")
            bus.publish_raw("ates/other-run/clock", b"{}")  # another run's key space: not ours
            time.sleep(0.5)
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=15) == 0
        finally:
            bus.close()
            if proc.poll() is None:
                kill_tree([proc.pid])
    counts = count_messages(out)
    published = {k: n for k, n in bus.published.items() if k.startswith(keys.root) and n}
    published[keys.plan("b01")] -= 1  # the invalid one is dropped, not recorded
    assert counts == published
    stats = json.loads((tmp_path / "rec.json").read_text())
    assert stats["dropped_invalid"] == {keys.plan("b01"): 1}
    with open(out, "rb") as f:  # a properly finished file: the seeking reader accepts it
        assert make_reader(f).get_summary().statistics.message_count == 200
