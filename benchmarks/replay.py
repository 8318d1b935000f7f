"""Replay speed: MCAP log -> Rerun .rrd (issue 6, item 7; replay at scale).

    python benchmarks/replay.py [LOG ...] [--synthetic] [--log-100 LOG]

A LOG is an MCAP file or a run folder (its ``traffic.mcap`` segments read as
one). Measures :func:`grid.viewer.replay.replay_to_rerun` (the code behind
``grid replay LOG --rrd OUT``) on

* each LOG given, else the newest ``logs/*/traffic.mcap`` whose
  ``summary.json`` names the ``default`` scenario (``grid run`` writes it);
* with ``--synthetic``, or when there is no such run, a synthetic log of the
  default run's size written with the recorder's convention: 10 buildings,
  180 weekly periods, horizon 45, 0-8 coordination rounds per period (each
  with a Round and 10 re-plans), every message type, a 100 x 100 field
  snapshot every period — heavier than today's default run, which has no
  rounds and a snapshot every 4th period;
* ``--log-100``: a 100-building run's log (``grid run`` of ``city-100``),
  measured the same way and reported as ``replay_s_100`` / ``messages_per_s_100``.

For every log it prints one line: messages, the warm replay's wall and CPU
time and messages/s (the median of ``--repeat`` replays in a process whose
libraries are already imported and warmed up; CPU: all the process's threads,
less sensitive to other jobs on the machine than the wall time), and the cold
replay's (the same replay in a fresh interpreter, imports and first-use costs
included: what a user of ``grid replay`` waits). Targets: >= 20 000
messages/s, and the 100-building run's replay in <= 30 s.

Calibrations from the same payloads (first log): ``json_loads_s``, the time
the standard library's ``json.loads`` takes merely to parse them, with
``replay_vs_json_loads`` = json_loads_s / replay_s (machines differ several
times in Python speed; the ratio travels better than messages/s); and
``decode_cpu_s``, the CPU time of the replay's own decoding of them
(:func:`grid.record.mcap_reader.decode_raw`, the fields the views show), with
``decode_share`` = decode_cpu_s / cpu_s: the most a cheaper encoding of the
messages could save.

The last line printed is one JSON object with ``messages``, ``replay_s``,
``messages_per_s``, ``replay_min_s``, ``cpu_s``, ``load_avg``, ``cold_s``,
``json_mb``, ``json_loads_s``, ``replay_vs_json_loads``, ``source``,
``mcap_mb`` (first log), ``decode_cpu_s``, ``decode_share``, ``logs`` (every
log's figures) and, with ``--log-100``, ``replay_s_100``,
``messages_per_s_100``, ``cpu_s_100``, ``cold_s_100``, ``messages_100``,
``decode_cpu_s_100``, ``decode_share_100``.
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


def cold_replay(source: Path, rrd: Path) -> tuple[float, float]:
    """Wall and CPU time [s] of one replay in a fresh interpreter (imports included)."""
    code = (
        "import sys, time; t, c = time.perf_counter(), time.process_time(); "
        "from grid.viewer.replay import replay_to_rerun; "
        f"replay_to_rerun({str(source)!r}, {str(rrd)!r}); "
        "print(time.perf_counter() - t, time.process_time() - c)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, cwd=ROOT)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    wall, cpu = out.stdout.strip().splitlines()[-1].split()
    return float(wall), float(cpu)


def log_mb(source: Path) -> float:
    """Size of a log [MB]: the file, or all segments of a run folder."""
    from grid.record.mcap_reader import run_segments

    return sum(p.stat().st_size for p in run_segments(source)) / 1e6


def measure(source: Path, tmpdir: Path, repeat: int, label: str) -> dict:
    """Warm (median of ``repeat``) and cold replay of one log; prints its line."""
    from grid.viewer.replay import replay_to_rerun

    rrd = tmpdir / "replay.rrd"
    times, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        result = replay_to_rerun(source, rrd)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    wall_s, cpu_s = statistics.median(times), statistics.median(cpu)
    cold_wall_s, cold_cpu_s = cold_replay(source, tmpdir / "cold.rrd")
    n = result.messages
    print(
        f"{label}: {n} messages ({result.invalid} invalid), {log_mb(source):.1f} MB MCAP -> "
        f"{rrd.stat().st_size / 1e6:.1f} MB .rrd | warm (median of {repeat}): {wall_s:.2f} s wall / {cpu_s:.2f} s CPU, "
        f"{n / wall_s:,.0f} / {n / cpu_s:,.0f} messages/s | cold: {cold_wall_s:.2f} s wall / {cold_cpu_s:.2f} s CPU, "
        f"{n / cold_wall_s:,.0f} messages/s | load average {os.getloadavg()[0]:.2f}"
    )
    return {
        "log": label,
        "messages": n,
        "replay_s": round(wall_s, 3),
        "replay_min_s": round(min(times), 3),
        "cpu_s": round(cpu_s, 3),
        "messages_per_s": round(n / wall_s, 1) if wall_s > 0 else None,
        "messages_per_cpu_s": round(n / cpu_s, 1) if cpu_s > 0 else None,
        "cold_s": round(cold_wall_s, 3),
        "cold_cpu_s": round(cold_cpu_s, 3),
        "load_avg": round(os.getloadavg()[0], 2),
        "mcap_mb": round(log_mb(source), 2),
    }


def calibrate(source: Path, repeat: int) -> dict:
    """``json.loads`` of the log's payloads, and the replay's own decoding of them (CPU)."""
    import gc

    from grid.errors import MessageError
    from grid.record.mcap_reader import decode_raw, read_run

    raws = list(read_run(source))
    payloads = [raw.data for raw in raws]
    parse, decode = [], []
    gc_was_enabled = gc.isenabled()
    gc.disable()  # as during a replay
    try:
        for _ in range(repeat):
            t0 = time.perf_counter()
            for data in payloads:
                json.loads(data)
            parse.append(time.perf_counter() - t0)
            c0 = time.process_time()
            for raw in raws:
                try:
                    decode_raw(raw, strict=False)
                except MessageError:
                    pass
            decode.append(time.process_time() - c0)
    finally:
        if gc_was_enabled:
            gc.enable()
    return {
        "json_mb": sum(len(d) for d in payloads) / 1e6,
        "json_loads_s": statistics.median(parse),
        "decode_cpu_s": statistics.median(decode),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("logs", nargs="*", type=Path, help="MCAP files or run folders (default: see module doc)")
    parser.add_argument("--synthetic", action="store_true", help="measure the synthetic default-size log")
    parser.add_argument("--log-100", type=Path, help="a 100-building run's log: replay_s_100, messages_per_s_100")
    parser.add_argument("--repeat", type=int, default=3, help="warm replays to take the median of (default 3)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")

    from grid.viewer.replay import replay_to_rerun

    fx = _fixtures()
    with tempfile.TemporaryDirectory(prefix="replay-bench-") as tmp:
        tmpdir = Path(tmp)
        sources: list[Path] = list(args.logs)
        if not sources and not args.synthetic and (found := default_run_mcap()) is not None:
            sources = [found]
        kind = "recorded"
        if not sources:
            synthetic = tmpdir / "synthetic-default.mcap"
            counts = fx.write_mcap(
                synthetic,
                fx.synthetic_run(
                    "bench", buildings=10, periods=180, horizon=45, max_rounds=8, field_every=1, field_shape=(100, 100)
                ),
                chunk_size=128 * 1024,
            )
            kind = "synthetic"
            print(
                f"wrote {sum(counts.values())} messages to a synthetic default-size log (10 buildings, 180 periods, "
                f"rounds, every message type; {synthetic.stat().st_size / 1e6:.1f} MB)"
            )
            sources = [synthetic]
        # warm up: imports and first-use costs of rerun, pydantic, zstd
        warm = tmpdir / "warm.mcap"
        fx.write_mcap(warm, fx.synthetic_run("warm", buildings=2, periods=2))
        replay_to_rerun(warm, tmpdir / "warm.rrd")

        logs = [measure(src, tmpdir, args.repeat, src.name if kind == "synthetic" else str(src)) for src in sources]
        city = measure(args.log_100, tmpdir, args.repeat, f"{args.log_100} (100 buildings)") if args.log_100 else None
        first = logs[0]
        cal = calibrate(sources[0], args.repeat)
        print(
            f"json.loads alone over the first log's {first['messages']} payloads ({cal['json_mb']:.1f} MB of JSON): "
            f"median {cal['json_loads_s']:.2f} s -> the replay runs at {cal['json_loads_s'] / first['replay_s']:.2f}x "
            f"the speed of merely parsing them; the replay's own decoding of them: {cal['decode_cpu_s']:.2f} s CPU, "
            f"{cal['decode_cpu_s'] / first['cpu_s']:.0%} of the replay's CPU time"
        )
        out = {
            "messages": first["messages"],
            "replay_s": first["replay_s"],
            "messages_per_s": first["messages_per_s"],
            "replay_min_s": first["replay_min_s"],
            "cpu_s": first["cpu_s"],
            "load_avg": round(os.getloadavg()[0], 2),
            "cold_s": first["cold_s"],
            "json_mb": round(cal["json_mb"], 2),
            "json_loads_s": round(cal["json_loads_s"], 3),
            "replay_vs_json_loads": round(cal["json_loads_s"] / first["replay_s"], 2),
            "source": kind,
            "mcap_mb": first["mcap_mb"],
            "decode_cpu_s": round(cal["decode_cpu_s"], 3),
            "decode_share": round(cal["decode_cpu_s"] / first["cpu_s"], 3),
            "logs": logs + ([city] if city else []),
        }
        if city is not None:
            cal_100 = calibrate(args.log_100, args.repeat)
            print(
                f"the replay's own decoding of the 100-building log's payloads ({cal_100['json_mb']:.1f} MB of JSON): "
                f"{cal_100['decode_cpu_s']:.2f} s CPU, {cal_100['decode_cpu_s'] / city['cpu_s']:.0%} of its replay's CPU time"
            )
            out.update(
                decode_cpu_s_100=round(cal_100["decode_cpu_s"], 3),
                decode_share_100=round(cal_100["decode_cpu_s"] / city["cpu_s"], 3),
                replay_s_100=city["replay_s"],
                messages_per_s_100=city["messages_per_s"],
                cpu_s_100=city["cpu_s"],
                cold_s_100=city["cold_s"],
                messages_100=city["messages"],
            )
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
