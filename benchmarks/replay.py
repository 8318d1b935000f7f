"""Replay speed: MCAP log -> Rerun .rrd (issue 6, item 7).

    python benchmarks/replay.py [FILE.mcap] [--synthetic]

Measures :func:`grid.record.replay.replay_to_rerun` (the code behind ``grid replay
FILE --rrd OUT``) on

* FILE.mcap if given, else the newest ``logs/*/traffic.mcap`` whose
  ``summary.json`` names the ``default`` scenario (``grid run`` writes it);
* with ``--synthetic``, or when there is no such run, a synthetic log of the
  default run's size written with the recorder's convention: 10 buildings,
  180 weekly periods, horizon 45, 0-8 coordination rounds per period (each
  with a Round and 10 re-plans), every message type, a 100 x 100 field
  snapshot every period — heavier than today's default run, which has no
  rounds and a snapshot every 4th period.

Two figures: ``replay_s`` is the median of ``--repeat`` replays in a process
whose libraries are already imported and warmed up (one small replay
first), i.e. the per-message cost the target is about (``cpu_s``: CPU time of all the
process's threads for it, less sensitive to other jobs on the machine than
the wall time); ``cold_s`` is the same replay in a
fresh interpreter, imports and first-use costs included (what a user of
``grid replay`` waits). Target: >= 20 000 messages/s, and the default run's
replay in under 30 s.

A calibration from the same run: ``json_loads_s``, the time the standard
library's ``json.loads`` takes merely to parse the same payloads, and
``replay_vs_json_loads`` = json_loads_s / replay_s (machines differ several
times in Python speed; the ratio travels better than messages/s).

The last line printed is one JSON object with ``messages``, ``replay_s``,
``messages_per_s``, ``cold_s``, ``json_loads_s``, ``replay_vs_json_loads``,
``source``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import os
import statistics
import subprocess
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
        try:
            info = json.loads((mcap.parent / "summary.json").read_text())
        except (OSError, ValueError):
            continue
        scen = info.get("scenario")
        name = scen.get("name") if isinstance(scen, dict) else scen
        if name != "default":
            continue
        t = mcap.stat().st_mtime
        if best is None or t > best[0]:
            best = (t, mcap)
    return best[1] if best else None


def cold_replay_s(source: Path, rrd: Path) -> float:
    """Wall time of one replay in a fresh interpreter (imports included)."""
    code = (
        "import sys, time; t = time.perf_counter(); "
        "from grid.record.replay import replay_to_rerun; "
        f"replay_to_rerun({str(source)!r}, {str(rrd)!r}); "
        "print(time.perf_counter() - t)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, cwd=ROOT)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    return float(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mcap", nargs="?", type=Path, help="MCAP log to replay (default: see module doc)")
    parser.add_argument("--synthetic", action="store_true", help="measure the synthetic default-size log")
    parser.add_argument("--repeat", type=int, default=3, help="warm replays to take the median of (default 3)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")

    from grid.record.replay import replay_to_rerun

    fx = _fixtures()
    with tempfile.TemporaryDirectory(prefix="replay-bench-") as tmp:
        tmpdir = Path(tmp)
        source = args.mcap if args.mcap else (None if args.synthetic else default_run_mcap())
        if source is None:
            source = tmpdir / "synthetic-default.mcap"
            counts = fx.write_mcap(
                source,
                fx.synthetic_run(
                    "bench", buildings=10, periods=180, horizon=45, max_rounds=8, field_every=1, field_shape=(100, 100)
                ),
                chunk_size=128 * 1024,
            )
            kind = "synthetic"
            what = "a synthetic default-size log (10 buildings, 180 periods, rounds, every message type)"
            print(f"wrote {sum(counts.values())} messages to {what} ({source.stat().st_size / 1e6:.1f} MB)")
        else:
            kind = "recorded"
            what = str(source)
        # warm up: imports and first-use costs of rerun, pydantic, zstd
        warm = tmpdir / "warm.mcap"
        fx.write_mcap(warm, fx.synthetic_run("warm", buildings=2, periods=2))
        replay_to_rerun(warm, tmpdir / "warm.rrd")

        rrd = tmpdir / "replay.rrd"
        times, cpu = [], []
        for _ in range(args.repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            result = replay_to_rerun(source, rrd)
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        replay_s = statistics.median(times)
        cpu_s = statistics.median(cpu)
        print(
            f"replayed {result.messages} messages ({result.invalid} invalid) of {what} "
            f"into a {rrd.stat().st_size / 1e6:.1f} MB .rrd: median {replay_s:.2f} s of {args.repeat} "
            f"(min {min(times):.2f} s, max {max(times):.2f} s); load average {os.getloadavg()[0]:.2f}"
        )
        # calibration, same run: only parsing the payloads with the standard library's json
        from grid.record.mcap_reader import read_mcap

        payloads = [raw.data for raw in read_mcap(source)]
        parse = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            for data in payloads:
                json.loads(data)
            parse.append(time.perf_counter() - t0)
        json_s = statistics.median(parse)
        mb = sum(len(d) for d in payloads) / 1e6
        print(
            f"json.loads alone over the same {len(payloads)} payloads ({mb:.1f} MB of JSON): median {json_s:.2f} s "
            f"-> the replay runs at {json_s / replay_s:.2f}x the speed of merely parsing them"
        )
        cold_s = cold_replay_s(source, tmpdir / "cold.rrd")
        print(f"the same replay in a fresh interpreter, imports included: {cold_s:.2f} s")
        out = {
            "messages": result.messages,
            "replay_s": round(replay_s, 3),
            "messages_per_s": round(result.messages / replay_s, 1) if replay_s > 0 else None,
            "replay_min_s": round(min(times), 3),
            "cpu_s": round(cpu_s, 3),
            "load_avg": round(os.getloadavg()[0], 2),
            "cold_s": round(cold_s, 3),
            "json_mb": round(mb, 2),
            "json_loads_s": round(json_s, 3),
            "replay_vs_json_loads": round(json_s / replay_s, 2),
            "source": kind,
            "mcap_mb": round(source.stat().st_size / 1e6, 2),
        }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
