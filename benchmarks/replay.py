"""Replay speed: MCAP log -> Rerun .rrd (issue 6, item 7).

    python benchmarks/replay.py [FILE.mcap] [--rrd OUT.rrd] [--keep]

Measures :func:`grid.replay.replay_to_rerun` on FILE.mcap (by default the
newest ``logs/*/traffic.mcap`` of a default-scenario run, if one exists;
otherwise a synthetic log of the default run's size — 10 buildings, 180
weekly periods, horizon 45, up to 8 coordination rounds, every message type,
one 100 x 100 field snapshot per period — written with the recorder's
convention). Target: >= 20 000 messages/s and the default run under 30 s.

The last line printed is one JSON object with ``messages``, ``replay_s``,
``messages_per_s`` (and what was measured).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _fixtures():
    spec = importlib.util.spec_from_file_location("mcap_fixtures", ROOT / "tests" / "mcap_fixtures.py")
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


def default_run_mcap() -> Path | None:
    """The newest recorded run of the default scenario under logs/, if any."""
    best: tuple[float, Path] | None = None
    for mcap in (ROOT / "logs").glob("*/traffic.mcap"):
        summary = mcap.parent / "summary.json"
        try:
            info = json.loads(summary.read_text())
        except (OSError, ValueError):
            continue
        if info.get("scenario") not in ("default", None):
            continue
        t = mcap.stat().st_mtime
        if best is None or t > best[0]:
            best = (t, mcap)
    return best[1] if best else None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mcap", nargs="?", type=Path, help="MCAP log to replay (default: see module doc)")
    parser.add_argument("--synthetic", action="store_true", help="measure the synthetic default-size log")
    parser.add_argument("--rrd", type=Path, help="where to write the .rrd (default: a temporary file)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")

    from grid.replay import replay_to_rerun

    tmp = tempfile.TemporaryDirectory(prefix="replay-bench-")
    source = args.mcap if args.mcap else (None if args.synthetic else default_run_mcap())
    if source is None:
        fx = _fixtures()
        source = Path(tmp.name) / "synthetic-default.mcap"
        t0 = time.perf_counter()
        counts = fx.write_mcap(source, fx.synthetic_run(
            "bench", buildings=10, periods=180, horizon=45, max_rounds=8, field_every=1,
            field_shape=(100, 100)), chunk_size=64 * 1024)
        what = "synthetic default-size log (10 buildings, 180 periods, every message type)"
        print(f"wrote {sum(counts.values())} messages to a synthetic log in {time.perf_counter() - t0:.1f} s "
              f"({source.stat().st_size / 1e6:.1f} MB)")
    else:
        what = str(source)
    rrd = args.rrd or Path(tmp.name) / "replay.rrd"
    result = replay_to_rerun(source, rrd)
    print(f"replayed {result.messages} messages ({result.invalid} invalid) of {what} "
          f"into {rrd.stat().st_size / 1e6:.1f} MB .rrd in {result.seconds:.2f} s")
    out = {
        "messages": result.messages,
        "replay_s": round(result.seconds, 3),
        "messages_per_s": round(result.messages / result.seconds, 1) if result.seconds > 0 else None,
        "source": "synthetic" if "synthetic" in what else "recorded",
        "mcap_mb": round(source.stat().st_size / 1e6, 2),
    }
    tmp.cleanup()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
