"""The recording a replay writes holds the same entities, times and values as before its speed-up.

``tests/data/replay_content.json`` is what :func:`grid.record.replay.replay_to_rerun`
wrote for two synthetic logs before the replay was batched into chunks, read
back from the .rrd with Rerun's own reader (:func:`tests.mcap_fixtures.rrd_content`).
A change of the views on purpose rewrites it:
``python -m tests.test_replay_content --write``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import pytest

from grid.record import replay
from tests.mcap_fixtures import rrd_content, synthetic_run, write_mcap

GOLDEN = Path(__file__).parent / "data" / "replay_content.json"


def _log(tmp: Path, case: str) -> Path:
    """The run folder of one case: a synthetic log, with a city scenario.json for ``layout``."""
    run = tmp / case
    run.mkdir(parents=True, exist_ok=True)
    if case == "plain":
        write_mcap(run / "traffic.mcap", synthetic_run("r1", buildings=3, periods=4, max_rounds=2))
    elif case == "layout":
        from grid.protocol.scenario import load_scenario

        write_mcap(run / "traffic.mcap", synthetic_run("r2", buildings=4, periods=5, max_rounds=3, late_from_period=2))
        (run / "scenario.json").write_text(json.dumps(load_scenario("city-smoke").to_dict()))
    else:  # pragma: no cover
        raise ValueError(case)
    return run


CASES = ("plain", "layout")


def _replayed(tmp: Path, case: str) -> dict[str, Any]:
    rrd = tmp / f"{case}.rrd"
    replay.replay_to_rerun(_log(tmp, case), rrd)
    return rrd_content(rrd)


def _differences(want: dict[str, Any], got: dict[str, Any]) -> list[str]:
    out = [f"{e}: missing" for e in sorted(want.keys() - got.keys())]
    out += [f"{e}: unexpected" for e in sorted(got.keys() - want.keys())]
    for e in sorted(want.keys() & got.keys()):
        for c in sorted(want[e].keys() | got[e].keys()):
            a, b = want[e].get(c), got[e].get(c)
            if a != b:
                out.append(f"{e} {c}: {json.dumps(b)[:300]}, want {json.dumps(a)[:300]}")
    return out


@pytest.mark.parametrize("case", CASES)
def test_replay_writes_the_same_entities_times_and_values_as_before(tmp_path, case):
    want = json.loads(GOLDEN.read_text())[case]
    got = json.loads(json.dumps(_replayed(tmp_path, case)))  # tuples to lists, as in the file
    diff = _differences(want, got)
    assert not diff, "\n".join(diff[:20])
    assert len(got) > 50


def test_live_views_flushing_often_write_what_the_replay_writes(tmp_path):
    """The live viewer flushes every few seconds: cut into many small batches, the recording is the same."""
    import rerun as rr

    from grid.ghg import GhgFactors
    from grid.record.mcap_reader import decode_raw, read_run
    from grid.viewer.blueprint import new_recording
    from grid.viewer.layout import RunLayout
    from grid.viewer.views import GridViews

    run = _log(tmp_path, "layout")
    rec = new_recording()
    live = tmp_path / "live.rrd"
    rec.set_sinks(rr.FileSink(str(live)))
    views = GridViews(rec, ghg=GhgFactors.from_run_dir(run), layout=RunLayout.from_run_dir(run), max_buffered_rows=1)
    for raw in read_run(run):
        views.log(decode_raw(raw, strict=False))
    views.close()
    rec.disconnect()
    diff = _differences(json.loads(GOLDEN.read_text())["layout"], json.loads(json.dumps(rrd_content(live))))
    assert not diff, "\n".join(diff[:20])


def main(argv: list[str]) -> int:  # pragma: no cover - rewrites the golden file on request
    import tempfile

    parser = argparse.ArgumentParser(description="rewrite tests/data/replay_content.json from today's replay")
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        content = {case: _replayed(Path(tmp), case) for case in CASES}
    text = json.dumps(content, sort_keys=True, separators=(",", ":"))
    if args.write:
        GOLDEN.write_text(text + "\n")
        print(f"wrote {GOLDEN} ({len(text) / 1e3:.0f} kB)")
    else:
        print(f"{len(text) / 1e3:.0f} kB; --write to store it")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(sys.argv[1:]))
