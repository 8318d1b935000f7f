"""The size limit on every message, enforced before parsing; the recorder keeps size and reason only."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from grid.protocol import messages as m
from grid.runtime.bus import BusConfig, InProcessHub, ZenohBus
from tests.procutil import kill_tree, router, wait_until


def test_in_process_bus_drops_oversize_samples_before_the_callback():
    hub = InProcessHub()
    rx = hub.session("rx")
    rx.max_payload = 2048
    got, big = [], []
    rx.subscribe("ates/r/**", lambda k, p: got.append(len(p)), on_oversize=lambda k, n: big.append((k, n)))
    tx = hub.session("tx")
    tx.publish_raw("ates/r/clock", b"x" * 4096)
    tx.publish_raw("ates/r/clock", b"y" * 100)
    assert got == [100] and big == [("ates/r/clock", 4096)]
    assert rx.dropped_oversize == {"ates/r/clock": 1}


@pytest.mark.processes
def test_recorder_stores_size_and_reason_of_an_oversize_payload_not_the_payload(tmp_path: Path):
    from mcap.reader import make_reader

    run_id = "limit1"
    keys = m.Keys(run_id)
    out = tmp_path / "traffic.mcap"
    with router() as ep:
        env = dict(os.environ, GRID_MAX_PAYLOAD_BYTES="4096")
        rec = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "grid.record.recorder",
                "--connect",
                ep,
                "--run-id",
                run_id,
                "--out",
                str(out),
                "--stats-file",
                str(tmp_path / "recorder.json"),
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        try:
            probe = ZenohBus(BusConfig.client(ep), "probe")
            try:
                wait_until(lambda: probe.alive(keys.service_alive("recorder")), 30.0, what="recorder token")
                probe.publish_raw(keys.clock, b"{" + b" " * 20_000 + b"}")
                probe.publish(
                    keys.notice("probe"),
                    m.Notice(sender="probe", run_id=run_id, period=0, sim_time_h=0.0, text="small"),
                )
                probe.flush()
                time.sleep(0.5)
            finally:
                probe.close()
            rec.send_signal(signal.SIGTERM)
            assert rec.wait(timeout=30) == 0
        finally:
            if rec.poll() is None:
                kill_tree([rec.pid])
                rec.wait(timeout=5)
    with open(out, "rb") as f:
        reader = make_reader(f)
        atts = list(reader.iter_attachments())
        msgs = [ch.topic for _, ch, _ in reader.iter_messages()]
    assert msgs == [keys.notice("probe")]
    assert [a.name for a in atts] == [f"oversize/{keys.clock}"]
    note = json.loads(atts[0].data)
    assert note["size_bytes"] == 20_002 and note["limit_bytes"] == 4096 and "before parsing" in note["reason"]
    assert len(atts[0].data) < 300  # the size and the reason, not the payload
    stats = json.loads((tmp_path / "recorder.json").read_text())
    assert stats["dropped_oversize"] == {keys.clock: 1} and stats["dropped_invalid"] == {}
