"""``grid inspect``: channels, schemas, counts, time span, and the run's dropped/invalid counts."""

from __future__ import annotations

import json
import logging

import pytest

from grid.errors import LogFileError
from grid.protocol import messages as m
from grid.record.inspect import format_report, inspect_mcap
from tests.mcap_fixtures import T0_NS, replay_cli, synthetic_run, truncate, write_mcap


@pytest.fixture()
def log_file(tmp_path):
    path = tmp_path / "traffic.mcap"
    items = list(synthetic_run("r9", buildings=2, periods=3, max_rounds=1, step_ns=1_000_000))
    counts = write_mcap(path, items, receive_delay_ns=0)
    return path, items, counts


def test_channels_with_schema_counts_and_time_span(log_file):
    path, items, counts = log_file
    report = inspect_mcap(path)
    assert report.status.complete
    assert {c.topic: c.count for c in report.channels} == counts
    by_topic = {c.topic: c for c in report.channels}
    assert by_topic["ates/r9/clock"].schema == "Clock" and by_topic["ates/r9/clock"].message_encoding == "json"
    assert by_topic["ates/r9/agents/b02/applied"].schema == "Applied"
    clocks = [msg.wall_time_ns for key, msg in items if key == "ates/r9/clock"]
    assert by_topic["ates/r9/clock"].first_ns == clocks[0] and by_topic["ates/r9/clock"].last_ns == clocks[-1]
    assert by_topic["ates/r9/clock"].span_s == pytest.approx((clocks[-1] - clocks[0]) / 1e9)
    assert report.messages == len(items)
    assert report.first_ns == items[0][1].wall_time_ns and report.last_ns == items[-1][1].wall_time_ns


def test_table_and_json_output(log_file, capsys):
    path, items, counts = log_file
    assert replay_cli(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "ates/r9/coord/decision" in out and "Decision" in out
    assert f"{len(counts)} channels, {len(items)} messages" in out
    assert "no summary.json beside the file" in out
    assert replay_cli(["inspect", str(path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["messages"] == len(items) and data["complete"] is True and data["summary"] is None
    assert {c["topic"]: c["count"] for c in data["channels"]} == counts


def test_summary_json_beside_the_file_gives_dropped_counts(log_file):
    path, items, counts = log_file
    summary = {
        "run_id": "r9",
        "scenario": {"name": "smoke"},
        "periods_completed": 3,
        "published": {k: n for k, n in counts.items()},
        "recorded": dict(counts),
        "dropped_invalid": 4,
        "dropped_invalid_by_process": {"recorder": 4, "coordinator": 0},
        "lost_agents": [{"agent": "b02", "period": 1}],
    }
    (path.parent / "summary.json").write_text(json.dumps(summary))
    report = inspect_mcap(path)
    text = format_report(report)
    assert "dropped invalid 4" in text and "recorder: 4" in text and "coordinator" not in text.split("by process:")[1]
    assert "lost agents: b02@1" in text
    assert f"recorded {len(items)}" in text and "note:" not in text
    assert report.to_dict()["summary"]["dropped_invalid"] == 4
    summary["recorded"] = {"ates/r9/clock": 1}
    (path.parent / "summary.json").write_text(json.dumps(summary))
    assert f"the file holds {len(items)}" in format_report(inspect_mcap(path))


def test_invalid_payloads_kept_by_the_recorder_are_counted(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "traffic.mcap"
    notice = m.Notice(sender="x", run_id="r1", period=0, sim_time_h=0.0, text="hi", wall_time_ns=T0_NS)
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("Notice", "jsonschema", m.json_schema_bytes("Notice"))
        cid = w.register_channel("ates/r1/notice/x", "json", sid)
        w.add_message(cid, log_time=T0_NS, data=notice.to_bytes(), publish_time=T0_NS)
        w.add_message(cid, log_time=T0_NS + 1, data=b'{"msg_type": "Notice"}', publish_time=T0_NS)
        for _ in range(2):
            w.add_attachment(T0_NS, T0_NS, "invalid/ates/r1/agents/b01/plan", "application/octet-stream", b"{bad")
        w.finish()
    report = inspect_mcap(path, validate=True)
    assert report.invalid_attachments == {"ates/r1/agents/b01/plan": 2}
    assert report.channels[0].count == 2 and report.channels[0].invalid == 1
    text = format_report(report)
    assert "invalid payloads kept by the recorder: 2" in text and "invalid on decoding: 1" in text


def test_truncated_file_is_inspected_as_far_as_readable(tmp_path, caplog):
    path = tmp_path / "killed.mcap"
    counts = write_mcap(path, synthetic_run("r1", buildings=2, periods=5), chunk_size=4096, finish=False)
    truncate(path, 0.6)
    with caplog.at_level(logging.WARNING, logger="grid.record.mcap_reader"):
        report = inspect_mcap(path)
    assert not report.status.complete and 0 < report.messages < sum(counts.values())
    assert "TRUNCATED" in format_report(report)
    assert sum("recovered" in r.getMessage() for r in caplog.records) == 1


def test_not_mcap_is_a_clear_error(tmp_path, capsys):
    path = tmp_path / "x.mcap"
    path.write_text("{}")
    with pytest.raises(LogFileError):
        inspect_mcap(path)
    assert replay_cli(["inspect", str(path)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
