"""The default scenario cut short, run as ``grid run`` does, for the no-behaviour-change test.

``tests/test_default_run_unchanged.py`` runs :func:`cut_scenario_text` (the shipped
``default`` scenario with :data:`PERIODS` periods instead of 180) and compares its
``kpis.csv`` and the ``kpi_totals`` of its ``summary.json`` with the files in
:data:`DATA` (``kpis.csv``, ``kpi_totals.json``), recorded from the code before a
reorganisation. To record them again, deliberately (a change that is meant to change
results), from the repository root::

    python -m tests.default_run_baseline            # writes tests/data/default_run/
    python -m tests.default_run_baseline --check    # runs it twice, compares the two (determinism)

What is cut and why (nothing of it changes what a period computes):

* ``periods``: :data:`PERIODS` instead of 180, to keep the test near a minute. The
  first buildings adopt, ask for permits (the spacing rule), and their doublets pump
  and join the aquifer and the ADMM coupling set within these periods;
* the deadlines: ``tests.procutil.GENEROUS_DEADLINES``, so that a loaded machine
  misses none and gives the same run as an idle one;
* ``[security]`` off: TLS and access control change the transport only, and their
  start-up (a throw-away CA, one certificate per process) is a third of the test's time;
* no live view (``--no-live-view``): an observer only;
* all ten buildings in one agent host (``--per-host``): the host imports once and forks one
  process per building, each with its own Zenoh session, as one ``python -m agents`` per
  building would run it; ten imports of the solver stack are most of the start-up.

Compared (:func:`differences`): every column of ``kpis.csv`` as written, except ``wall_ms``
(the coordinator's wall time of a period), and every KPI total to 1e-9 relative: the files
were recorded when a row's figures summed the buildings' ``Applied`` in the order they
arrived, which moved the last bits of a total from run to run (never ``kpis.csv``'s six
digits); the sums run in building order now (``tests/test_city_run.py`` holds a process run
to the in-process driver's totals exactly).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from grid.protocol.scenario import scenario_path
from tests.procutil import generous_deadlines, run_grid

DATA = Path(__file__).parent / "data" / "default_run"
#: periods of the cut default run
PERIODS = 24
#: buildings per agent host process (the default scenario has ten)
PER_HOST = 10
#: kpis.csv columns that are timings, not results
TIMING_COLUMNS = ("wall_ms",)
#: KPI totals agree to this (the recorded files summed the buildings' messages in arrival order)
TOTALS_REL_TOL = 1e-9
#: a bound on the run (it takes well under one on an idle machine)
TIMEOUT_S = 400.0


def cut_scenario_text(periods: int = PERIODS) -> str:
    """The shipped default scenario's TOML with ``periods``, generous deadlines and security off."""
    text = scenario_path("default").read_text()
    text, n = re.subn(r"(?m)^periods = \d+$", f"periods = {periods}", text)
    assert n == 1, "periods"
    text = generous_deadlines(text)
    text, n = re.subn(r"(?m)^(\[security\]\n)enabled = true$", r"\1enabled = false", text)
    assert n == 1, "security"
    return text


def run_cut_default(workdir: Path, periods: int = PERIODS) -> tuple[Path, int, str]:
    """Run the cut default scenario in ``workdir``; returns (output folder, exit code, output)."""
    path = workdir / "default-cut.toml"
    path.write_text(cut_scenario_text(periods))
    out = workdir / "run"
    args = ["run", str(path), "--out", str(out), "--no-live-view", "--per-host", str(PER_HOST)]
    rc, stdout = run_grid(args, out, TIMEOUT_S)
    return out, rc, stdout


def comparable_rows(kpis_csv: Path) -> list[dict[str, str]]:
    """The rows of a ``kpis.csv`` as written (text), without the timing columns."""
    with open(kpis_csv, newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in csv.DictReader(f)]


def kpi_totals(out: Path) -> dict[str, Any]:
    totals: dict[str, Any] = json.loads((out / "summary.json").read_text())["kpi_totals"]
    return totals


def differences(want: Path, got: Path) -> list[str]:
    """Where the files in ``got`` (``kpis.csv``, ``kpi_totals.json``) differ from those in ``want``."""
    out = []
    a, b = comparable_rows(want / "kpis.csv"), comparable_rows(got / "kpis.csv")
    if len(a) != len(b):
        out.append(f"kpis.csv: {len(b)} rows, want {len(a)}")
    for ra, rb in zip(a, b):
        out += [
            f"kpis.csv period {ra.get('period')} {k}: {rb.get(k)!r}, want {v!r}"
            for k, v in ra.items()
            if rb.get(k) != v
        ]
        out += [f"kpis.csv period {ra.get('period')} {k}: unexpected column" for k in rb.keys() - ra.keys()]
    ta, tb = (json.loads((d / "kpi_totals.json").read_text()) for d in (want, got))
    if ta.keys() != tb.keys():
        out.append(f"kpi_totals: keys {sorted(tb)}, want {sorted(ta)}")
    for k in ta.keys() & tb.keys():
        if not math.isclose(ta[k], tb[k], rel_tol=TOTALS_REL_TOL, abs_tol=1e-12):
            out.append(f"kpi_totals.{k}: {tb[k]!r}, want {ta[k]!r}")
    return out


def _record(target: Path) -> Path:
    with tempfile.TemporaryDirectory(prefix="default-cut-") as tmp:
        out, rc, stdout = run_cut_default(Path(tmp))
        if rc != 0:
            raise SystemExit(f"the cut default run failed (exit {rc}):\n{stdout[-3000:]}")
        target.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(out / "kpis.csv", target / "kpis.csv")
        (target / "kpi_totals.json").write_text(json.dumps(kpi_totals(out), indent=1, sort_keys=True) + "\n")
    return target


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="run twice into a temporary folder and compare")
    ap.add_argument("--out", type=Path, default=DATA, help=f"where to write the files (default {DATA})")
    args = ap.parse_args(argv)
    if not args.check:
        print(f"recorded {_record(args.out)}")
        return 0
    with tempfile.TemporaryDirectory(prefix="default-twice-") as tmp:
        a, b = _record(Path(tmp) / "a"), _record(Path(tmp) / "b")
        diff = differences(a, b)
        print("\n".join(diff) if diff else "the two runs agree")
        return 1 if diff else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
