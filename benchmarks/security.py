"""What security costs: the smoke scenario with security off and on (TLS, user/password, access control).

    python benchmarks/security.py [--repeat 1] [--live-view]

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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--live-view", action="store_true")
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="grid-bench-security-"))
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
    result = {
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
