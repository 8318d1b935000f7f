"""What security costs: the smoke scenario with security off and on (TLS, user/password, access control).

    python benchmarks/security.py [--repeat 1] [--live-view] [--only tls|per_building_keys]

Runs ``grid run smoke`` and ``grid run secure`` (the same scenario with the
``[security]`` section on) as child processes, without the live view unless
asked, and reports

* ``round_overhead_ms_plain`` / ``round_overhead_ms_tls``: the median over all
  rounds of (round wall time - the slowest agent's solve), from each run's
  ``summary.json`` (``round_overhead_ms_median``; the median over repeats);
* ``tls_overhead_ratio``: tls / plain of that figure;
* ``startup_s_plain`` / ``startup_s_tls``: from starting ``grid run`` to its
  first period line (certificates, configurations, router, recorder, aquifer,
  coordinator and agents up, the first decision made);
* ``published_equals_recorded``: for every run.

``per_building_keys_overhead`` (docs/security.md, "Who learns what"): the secure
scenario with ADMM rounds that bind (the area's net energy within 1 GJ over
4-period windows: about two rounds a period), run in pairs, with
``security.per_building_keys`` on (each building its own round, decision and
wells, and the public summaries) and off (every building receives the
broadcast), one after the other in each repeat:

* ``round_overhead_ms_per_building`` / ``_broadcast``: the median over the
  coordination rounds r >= 1 (the ones a ``Round`` starts) of the run's round
  overhead (round wall time - the slowest agent's solve); ``_all_rounds``
  the same with the rounds 0 (a ``Clock`` starts them) too;
* ``ratio_median``: the median over the pairs of per_building / broadcast;
  ``round_wall_ms_*``: the rounds' whole wall time (the solves included), for scale;
* ``bytes_to_b01_per_period_*``: the payload bytes b01 receives per period
  (its keys, or the broadcast ones, and the clock and public summaries), read
  from the recording; ``messages_per_period_*``: every message recorded.

The figures move with other load on the machine. The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def one_run(scenario: str, out: Path, live_view: bool) -> dict:
    argv = [sys.executable, "-m", "grid", "run", scenario, "--out", str(out)]
    if not live_view:
        argv.append("--no-live-view")
    t0 = time.monotonic()
    first = None
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    for line in proc.stdout:
        if first is None and line.startswith("period"):
            first = time.monotonic() - t0
    rc = proc.wait(timeout=600)
    summ = json.loads((out / "summary.json").read_text())
    return dict(
        rc=rc,
        startup_s=first,
        wall_s=time.monotonic() - t0,
        overhead_ms=summ.get("round_overhead_ms_median"),
        equal=summ["published_equals_recorded"],
        periods=summ["periods_completed"],
        secure=summ.get("security", {}).get("enabled", False),
    )


#: the coordination of the per-building-keys runs: ADMM with a net-zero balance that binds
ROUNDS_SECTION = (
    'algorithm = "admm"\nmax_rounds = 4\nfix_binaries_after = 3\nbalance_tolerance_gj = 1.0\n'
    "balance_window_periods = 4\n"
)


def keys_scenario(folder: Path, per_building_keys: bool, periods: int) -> Path:
    """The shipped secure scenario with binding rounds and per-building keys on or off."""
    import re

    from grid.protocol.scenario import scenario_path

    text = scenario_path("secure").read_text()
    text = re.sub(r"(?m)^periods = \d+$", f"periods = {periods}", text, count=1)
    assert "\n[coordination]\n" in text and "\n[security]\n" in text
    text = text.replace("\n[coordination]\n", "\n[coordination]\n" + ROUNDS_SECTION, 1)
    text = text.replace("\n[security]\n", f"\n[security]\nper_building_keys = {str(per_building_keys).lower()}\n", 1)
    path = folder / f"keys-{'per-building' if per_building_keys else 'broadcast'}.toml"
    path.write_text(text)
    return path


def keys_figures(out: Path, per_building_keys: bool) -> dict:
    """Round overheads from summary.json; what b01 receives and every message from the recording."""
    from grid.protocol import messages as m
    from grid.record.mcap_reader import read_run

    summ = json.loads((out / "summary.json").read_text())
    figs = [f for p in summ["coordination"] for f in p.get("round_figures", []) if f.get("overhead_ms") is not None]
    later = [f["overhead_ms"] for f in figs if f["round"] >= 1]
    k = m.Keys(summ["run_id"])
    if per_building_keys:
        to_b01 = {k.clock, k.round_of("b01"), k.decision_of("b01"), k.wells_of("b01"), k.decision_summary}
        to_b01 |= {k.aquifer_summary, k.run_end, k.permit_reply("b01")}
    else:
        to_b01 = {k.clock, k.round, k.decision, k.aquifer_state, k.run_end, k.permit_reply("b01")}
    n_bytes = n_msgs = 0
    for raw in read_run(out):
        n_msgs += 1
        if raw.topic in to_b01:
            n_bytes += len(raw.data)
    periods = max(1, int(summ["periods_completed"]))
    return dict(
        overhead_ms=statistics.median(later) if later else None,
        overhead_all_ms=statistics.median([f["overhead_ms"] for f in figs]) if figs else None,
        round_wall_ms=statistics.median([f["wall_ms"] for f in figs if f["round"] >= 1]) if later else None,
        rounds=len(later),
        bytes_to_b01_per_period=round(n_bytes / periods, 1),
        messages_per_period=round(n_msgs / periods, 2),
        equal=summ["published_equals_recorded"],
        exit_status=summ["exit_status"],
        periods=summ["periods_completed"],
    )


def per_building_keys_overhead(root: Path, repeat: int, periods: int, live_view: bool) -> dict:
    pairs: list[dict[str, dict]] = []
    for i in range(repeat):
        pair = {}
        for label, on in (("per_building", True), ("broadcast", False)):
            out = root / f"keys-{label}-{i}"
            r = one_run(str(keys_scenario(root, on, periods)), out, live_view)
            r.update(keys_figures(out, on))
            print(f"keys {label} run {i + 1}: {r}", flush=True)
            pair[label] = r
        pairs.append(pair)

    def med(label: str, key: str) -> float | None:
        xs = [p[label][key] for p in pairs if p[label][key] is not None]
        return round(statistics.median(xs), 3) if xs else None

    ratios = [
        p["per_building"]["overhead_ms"] / p["broadcast"]["overhead_ms"]
        for p in pairs
        if p["per_building"]["overhead_ms"] and p["broadcast"]["overhead_ms"]
    ]
    return {
        "round_overhead_ms_per_building": med("per_building", "overhead_ms"),
        "round_overhead_ms_broadcast": med("broadcast", "overhead_ms"),
        "ratio_median": round(statistics.median(ratios), 3) if ratios else None,
        "ratios": [round(x, 3) for x in ratios],
        "round_overhead_ms_all_rounds_per_building": med("per_building", "overhead_all_ms"),
        "round_overhead_ms_all_rounds_broadcast": med("broadcast", "overhead_all_ms"),
        "round_wall_ms_per_building": med("per_building", "round_wall_ms"),
        "round_wall_ms_broadcast": med("broadcast", "round_wall_ms"),
        "rounds_per_run_median": med("per_building", "rounds"),
        "bytes_to_b01_per_period_per_building": med("per_building", "bytes_to_b01_per_period"),
        "bytes_to_b01_per_period_broadcast": med("broadcast", "bytes_to_b01_per_period"),
        "messages_per_period_per_building": med("per_building", "messages_per_period"),
        "messages_per_period_broadcast": med("broadcast", "messages_per_period"),
        "published_equals_recorded": all(r["equal"] for p in pairs for r in p.values()),
        "exit_status_zero": all(r["exit_status"] == 0 for p in pairs for r in p.values()),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--live-view", action="store_true")
    ap.add_argument("--only", choices=("tls", "per_building_keys"), default=None, help="one of the two comparisons")
    ap.add_argument("--periods", type=int, default=8, help="periods of the per-building-keys runs (default 8)")
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="grid-bench-security-"))
    result: dict = {}
    if args.only != "tls":
        result["per_building_keys_overhead"] = per_building_keys_overhead(
            root, args.repeat, args.periods, args.live_view
        )
    if args.only == "per_building_keys":
        print(json.dumps(result))
        return 0
    runs: dict[str, list[dict]] = {"plain": [], "tls": []}
    for i in range(args.repeat):
        for label, scenario in (("plain", "smoke"), ("tls", "secure")):
            r = one_run(scenario, root / f"{label}-{i}", args.live_view)
            print(f"{label} run {i + 1}: {r}", flush=True)
            runs[label].append(r)

    def med(label: str, key: str) -> float | None:
        xs = [r[key] for r in runs[label] if r[key] is not None]
        return round(statistics.median(xs), 3) if xs else None

    plain, tls = med("plain", "overhead_ms"), med("tls", "overhead_ms")
    result |= {
        "round_overhead_ms_plain": plain,
        "round_overhead_ms_tls": tls,
        "tls_overhead_ratio": round(tls / plain, 3) if plain and tls else None,
        "startup_s_plain": med("plain", "startup_s"),
        "startup_s_tls": med("tls", "startup_s"),
        "published_equals_recorded": all(r["equal"] for rs in runs.values() for r in rs),
        "tls_runs_secure": all(r["secure"] for r in runs["tls"]),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
