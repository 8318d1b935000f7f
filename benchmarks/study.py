"""`grid study` throughput: the same small study with one and with two jobs.

The study: the Fig. 5 levers (d in {2.25, 2.75, 3} R_th x coordination off /
ADMM) on one seed of a shortened smoke city, i.e. 6 experiments, each a real
multi-process ``grid run``. It is run twice, ``--jobs 1`` and ``--jobs 2``,
each as a whole ``grid study`` command (start-up, design, workbench, reading
the outputs, figures included):

* ``wall_s_jobs1``, ``wall_s_jobs2``: wall time of the two commands;
* ``speedup`` = wall_s_jobs1 / wall_s_jobs2 (target >= 1.5 on two cores);
* ``overhead_s_per_experiment``: (wall_s_jobs1 - the runs' own wall times) /
  experiments, a run's own time being the lifetime of its ``grid run``
  process (``experiment.json`` → ``subprocess_wall_s``); what the study adds
  per experiment (target <= 2 s).

    python benchmarks/study.py [--periods 6] [--out DIR]

The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STUDY = """
name = "bench"
base = "smoke"
seed = 1
seeds = 1
timeout_s = 600.0
[overrides]
periods = {periods}
[levers.spacing_factor]
values = [2.25, 2.75, 3.0]
[levers.coordination]
values = ["off", "admm"]
[uncertainties.seed]
"""


def run(study: Path, out: Path, jobs: int) -> tuple[float, list[dict]]:
    if out.exists():
        shutil.rmtree(out)
    cmd = [sys.executable, "-m", "grid", "study", str(study), "--jobs", str(jobs), "--out", str(out)]
    t0 = time.monotonic()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    wall = time.monotonic() - t0
    if p.returncode != 0:
        print(p.stdout, p.stderr, file=sys.stderr)
        raise SystemExit(f"grid study --jobs {jobs} ended with {p.returncode}")
    print(p.stdout.strip().splitlines()[-1])
    recs = [json.loads(f.read_text()) for f in sorted((out / "experiments").glob("*/experiment.json"))]
    return wall, recs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=6)
    ap.add_argument("--out", type=Path, default=None, help="keep the two study folders here")
    args = ap.parse_args()
    base = args.out or Path(tempfile.mkdtemp(prefix="bench-study-"))
    base.mkdir(parents=True, exist_ok=True)
    study = base / "bench.toml"
    study.write_text(STUDY.format(periods=args.periods))
    try:
        wall1, recs1 = run(study, base / "jobs1", 1)
        wall2, recs2 = run(study, base / "jobs2", 2)
    finally:
        if args.out is None:
            shutil.rmtree(base, ignore_errors=True)
    n = len(recs1)
    runs_s = sum(float(r["subprocess_wall_s"]) for r in recs1)
    result = {
        "experiments": n,
        "periods": args.periods,
        "wall_s_jobs1": round(wall1, 2),
        "wall_s_jobs2": round(wall2, 2),
        "speedup": round(wall1 / wall2, 3),
        "runs_wall_s_jobs1": round(runs_s, 2),
        "overhead_s_per_experiment": round((wall1 - runs_s) / n, 3),
        "ok": sum(r["status"] == "ok" for r in recs1 + recs2),
        "targets": {"speedup": ">= 1.5", "overhead_s_per_experiment": "<= 2"},
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
