"""The recording a replay writes holds the same entities, times and values as before its speed-up.

``tests/data/replay_content.json`` is what :func:`grid.viewer.replay.replay_to_rerun`
wrote for two synthetic logs before the replay was batched into chunks, read
back from the .rrd with Rerun's own reader (:func:`tests.mcap_fixtures.rrd_content`),
when every building's (well's) series was an entity of its own,
``buildings/<b>/<quantity>`` (``buildings/<b>/<quantity>/<w>``). Today those
series are instances of one entity per quantity, ``buildings/<quantity>``
(``wells/<quantity>``), named by a static ``SeriesLines``; the tests map the
old entities onto the new instances by the series' names and compare every
value, week and wall time, and every other entity as it was.
A change of the views on purpose rewrites the file:
``python -m tests.test_replay_content --write`` (it then holds today's entities,
which the mapping leaves as they are).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from grid.viewer import replay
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


#: the state lanes stay one entity per building
_PER_BUILDING_STATES = ("mode", "solver_status")


def _multi_entity(old: str) -> str | None:
    """The entity of today that holds an old per-building (per-well) series, else ``None``."""
    parts = old.strip("/").split("/")
    if parts[0] != "buildings" or len(parts) < 3 or parts[2] in _PER_BUILDING_STATES:
        return None
    return f"/buildings/{parts[2]}" if len(parts) == 3 else f"/wells/{parts[2]}"


def _times(row: list) -> dict[str, int]:
    return {name: t for name, t in row[:-1]}


def _split(content: dict[str, Any]) -> tuple[dict[str, Any], list[tuple], dict[tuple[str, str], int]]:
    """``(other entities, series values, series colours)`` of a recording, old or new.

    Series values are ``(entity of today, series name, week, wall time, value, row)``
    for every non-NaN value of a building's or well's series (``row``: the row's
    index in its entity, so the values of one row can be told apart); colours are
    ``(entity of today, series name) -> RGBA``.
    """
    other, values, colours = {}, [], {}
    for entity, components in content.items():
        target = _multi_entity(entity)
        if target is None and not (
            entity.startswith("/wells/") or entity.count("/") == 2 and entity.startswith("/buildings/")
        ):
            other[entity] = components
            continue
        target = target or entity
        names = components["SeriesLines:names"]["static"][-1]
        for name, colour in zip(names, components["SeriesLines:colors"]["static"][-1]):
            colours[(target, name)] = colour
        for r, row in enumerate(components["Scalars:scalars"]["temporal"]):
            times = _times(row)
            for name, value in zip(names, row[-1]):
                if not math.isnan(value):
                    values.append((target, name, times["week"], times["wall_time"], value, (entity, r)))
    return other, values, colours


def _series_differences(want: dict[str, Any], got: dict[str, Any]) -> list[str]:
    """What ``got`` (today's recording) lacks or adds against ``want`` (an old one), series mapped by name."""
    want_other, want_values, want_colours = _split(want)
    got_other, got_values, got_colours = _split(got)
    out = _differences(want_other, got_other)
    # every value of every series, at its week, and nothing else
    old = Counter((e, n, week, v) for e, n, week, _, v, _ in want_values)
    new = Counter((e, n, week, v) for e, n, week, _, v, _ in got_values)
    out += [f"{key}: missing" for key in sorted(old - new, key=str)]
    out += [f"{key}: unexpected" for key in sorted(new - old, key=str)]
    # a row's wall time is the latest of its values' old wall times
    old_walls: dict[tuple, list[int]] = {}
    for e, n, week, wall, v, _ in want_values:
        old_walls.setdefault((e, n, week, v), []).append(wall)
    rows: dict[tuple, list[tuple]] = {}
    for e, n, week, wall, v, row in got_values:
        rows.setdefault(row, []).append((wall, (e, n, week, v)))
    for row, cells in rows.items():
        (wall,) = {w for w, _ in cells}
        # a value that occurs once in its series and week has one old wall time
        latest = max(max(old_walls.get(key, [0])) for _, key in cells)
        if all(len(old_walls.get(key, ())) == 1 for _, key in cells) and wall != latest:
            out.append(f"{row}: wall time {wall}, want {latest}")
        if any(wall < min(old_walls.get(key, [wall])) for _, key in cells):
            out.append(f"{row}: wall time {wall} before a value's own")
    out += [
        f"{key} colour {got_colours.get(key)}, want {c}" for key, c in want_colours.items() if got_colours.get(key) != c
    ]
    return out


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
    diff = _series_differences(want, got)
    assert not diff, "\n".join(diff[:20])
    assert len(got) > 30
    # the old per-building and per-well entities are instances of one entity per quantity now
    targets = {_multi_entity(e) for e in want} - {None}
    assert targets == {e for e in got if e.startswith("/wells/") or (e.startswith("/buildings/") and e.count("/") == 2)}
    assert len([e for e in want if _multi_entity(e)]) > 2 * len(targets)
    assert len(_split(want)[1]) > 100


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
    diff = _series_differences(json.loads(GOLDEN.read_text())["layout"], json.loads(json.dumps(rrd_content(live))))
    assert not diff, "\n".join(diff[:20])


def test_the_comparison_of_series_sees_a_changed_value_time_or_colour():
    """The mapping by names is no blind spot: a value, week, wall time or colour changed is reported."""
    want = json.loads(GOLDEN.read_text())["plain"]
    series = next(e for e in want if _multi_entity(e) == "/buildings/demand_gj")
    for change in ("value", "week", "wall", "colour"):
        got = json.loads(json.dumps(want))
        rows = got[series]["Scalars:scalars"]["temporal"]
        if change == "value":
            rows[1][-1] = [rows[1][-1][0] + 0.5]
        elif change == "week":
            rows[1][1][1] += 1
        elif change == "wall":
            rows[1][0][1] -= 1
        else:
            got[series]["SeriesLines:colors"]["static"][-1] = [0]
        assert _series_differences(want, got), change
    assert not _series_differences(want, json.loads(json.dumps(want)))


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
