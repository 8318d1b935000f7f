"""Logs written before per-building keys (message schema version 2) still read, inspect and replay.

``tests/data/schema2/`` was written by the platform as it was before the
per-building keys, and is never rewritten:

* ``smoke-run.mcap``: the traffic of a real ``grid run`` of the smoke scenario
  cut to 4 periods (every key of a run: clock, plans, the broadcast
  ``coord/decision`` and ``aquifer/state``, applied moves, forecasts, fields);
* ``synthetic-rounds.mcap``: :func:`tests.mcap_fixtures.synthetic_run` of that
  day (3 buildings, 3 periods, ADMM rounds on the broadcast ``coord/round``,
  permits);
* ``<name>.inspect.txt``: what ``grid inspect`` printed for each;
* ``replay_content.json``: what the replay wrote into the .rrd for each, read
  back with Rerun's own reader (:func:`tests.mcap_fixtures.rrd_content`).

Today's readers must give the same: every record decodes (version 2 is still
a version the models take), ``grid inspect`` prints the same table and the
replay writes the same entities, times and values.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from grid.protocol import messages as m
from grid.protocol import privacy
from grid.record.mcap_reader import read_run
from grid.viewer import replay
from tests.mcap_fixtures import replay_cli, rrd_content, synthetic_run, write_mcap

DATA = Path(__file__).parent / "data" / "schema2"
LOGS = ("smoke-run", "synthetic-rounds")


@pytest.mark.parametrize("name", LOGS)
def test_every_record_of_an_old_log_decodes_on_its_key(name):
    types: dict[str, int] = {}
    for raw in read_run(DATA / f"{name}.mcap"):
        msg = m.decode_on_key(raw.topic, raw.data)
        assert msg.schema_version == 2
        types[msg.TYPE] = types.get(msg.TYPE, 0) + 1
    # the broadcast forms of the messages that have per-building keys today
    assert types["Decision"] >= 3 and types["AquiferState"] >= 3
    if name == "synthetic-rounds":
        assert types["Round"] == 4


@pytest.mark.parametrize("name", LOGS)
def test_inspect_prints_what_it_printed_before(name, capsys, monkeypatch):
    monkeypatch.chdir(DATA.parent.parent.parent)  # the file's name as it was given then
    assert replay_cli(["inspect", str(Path("tests/data/schema2") / f"{name}.mcap")]) == 0
    assert capsys.readouterr().out == (DATA / f"{name}.inspect.txt").read_text()


@pytest.mark.parametrize("name", LOGS)
def test_replay_writes_what_it_wrote_before(name, tmp_path):
    rrd = tmp_path / f"{name}.rrd"
    replay.replay_to_rerun(DATA / f"{name}.mcap", rrd)
    now = json.loads(json.dumps(rrd_content(rrd), sort_keys=True, default=str))
    before = json.loads((DATA / "replay_content.json").read_text())[name]
    assert sorted(now) == sorted(before)
    for entity, columns in before.items():
        assert now[entity] == columns, entity


def _with_parts(items):
    """A synthetic log as a grid with per-building keys records it: the per-building and public messages
    (grid.protocol.privacy) beside each full Round, Decision and AquiferState."""
    for key, msg in items:
        keys = m.Keys(msg.run_id)
        if isinstance(msg, m.Round):
            for a in sorted(msg.targets_gj):
                yield keys.round_of(a), privacy.round_for(msg, a)
        elif isinstance(msg, m.Decision):
            for a in sorted(msg.accepted_u_m3_per_h):
                part = privacy.decision_for(msg, a, {})
                assert part is not None
                yield keys.decision_of(a), part
            yield keys.decision_summary, privacy.decision_summary(msg)
        elif isinstance(msg, m.AquiferState):
            for b in sorted({w.building_id for w in msg.wells}):
                yield keys.wells_of(b), privacy.wells_for(msg, b)
            yield keys.aquifer_summary, privacy.aquifer_summary(msg)
        yield key, msg


def test_a_log_with_per_building_keys_replays_as_the_same_log_without_them(tmp_path):
    """The views read the full forms: the parts and summaries beside them change nothing drawn."""
    items = list(synthetic_run("pb", buildings=3, periods=3, horizon=4, max_rounds=2, field_every=3))
    plain, parted = tmp_path / "plain.mcap", tmp_path / "parted.mcap"
    write_mcap(plain, items)
    counts = write_mcap(parted, list(_with_parts(items)))
    assert counts["ates/pb/coord/decision/b02"] == 3 and counts["ates/pb/aquifer/wells/b01"] == 3
    out = {}
    for path in (plain, parted):
        replay.replay_to_rerun(path, tmp_path / f"{path.stem}.rrd")
        out[path.stem] = json.loads(json.dumps(rrd_content(tmp_path / f"{path.stem}.rrd"), sort_keys=True, default=str))
    assert out["parted"] == out["plain"]
