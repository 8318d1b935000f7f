"""Flaky-test hunt: the tests marked ``processes`` K times in a row, outcomes compared per test.

    python benchmarks/flakes.py [--runs 3] [-k EXPR] [PATH ...] [--workers N] [-- PYTEST-ARGS]

Each run is one ``python -m pytest -m processes`` (with ``-k EXPR`` and the
given test paths, default the whole ``tests`` folder; ``--workers N`` adds
``-n N --dist loadfile``, as the README's test command), writing a JUnit XML report into a temporary folder; the outcome of
every test node (``passed``, ``failed``, ``error``, ``skipped``) is read off
that report, so no pytest plugin is needed. Runs are sequential: they share
the machine's cores with nothing of this script's.

Prints one line per run (its wall time and outcome counts), then every test
whose outcome differed between runs or that failed in some run, with its
outcomes in run order. The last line printed is one JSON object:

* ``runs``: how many runs were made; ``tests``: test nodes seen;
* ``flaky_tests``: node ids (``tests/test_x.py::test_y[param]``) whose outcome
  differed between runs or was ``failed``/``error`` in some run — a test that
  fails every run is listed too (it is not flaky, it is broken; ``broken_tests``
  names those);
* ``broken_tests``: the subset that failed in every run;
* ``outcomes``: per listed test, its outcomes in run order;
* ``failures``: per listed test that failed in some run, the failure's message and the last
  lines of its text per run (None where it did not fail), also printed as the run ends;
* ``run_wall_s``: wall time of each run [s]; ``exit_codes``: pytest's per run.

Exit status 0 when ``flaky_tests`` is empty and every run exited 0, else 1.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
BAD = {"failed", "error"}
#: how much of a failure's text is printed and kept in the JSON line
FAILURE_CHARS = 600


def node_id(case: ET.Element) -> str:
    """``tests/test_x.py::test_y[param]`` from a JUnit ``testcase`` (classname ``tests.test_x``)."""
    classname, name = case.get("classname", ""), case.get("name", "")
    parts = classname.split(".")
    # the module is the longest prefix that names a file; the rest are classes
    for i in range(len(parts), 0, -1):
        path = Path(*parts[:i]).with_suffix(".py")
        if (REPO / path).is_file():
            return "::".join([path.as_posix(), *parts[i:], name])
    return f"{classname}::{name}"


def outcomes(report: Path) -> dict[str, str]:
    """Node id -> outcome, from a pytest JUnit XML report."""
    got: dict[str, str] = {}
    for case in ET.parse(report).getroot().iter("testcase"):
        tags = {child.tag for child in case}
        if "error" in tags:
            outcome = "error"
        elif "failure" in tags:
            outcome = "failed"
        elif "skipped" in tags:
            outcome = "skipped"
        else:
            outcome = "passed"
        nid = node_id(case)
        # a setup error and a teardown error are reported as extra entries of the same node
        if got.get(nid) not in BAD:
            got[nid] = outcome
    return got


def failures(report: Path) -> dict[str, str]:
    """Node id -> the first failure or error of that node in a JUnit XML report: its message and
    the last lines of its text (the assertion pytest printed), at most :data:`FAILURE_CHARS`."""
    got: dict[str, str] = {}
    for case in ET.parse(report).getroot().iter("testcase"):
        for child in case:
            if child.tag in ("failure", "error"):
                lines = (child.text or "").strip().splitlines()
                text = " | ".join([child.get("message", ""), *lines[-6:]])
                got.setdefault(node_id(case), text[-FAILURE_CHARS:])
    return got


def pytest_cmd(args: argparse.Namespace, report: Path) -> list[str]:
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "processes"]
    cmd += [f"--junitxml={report}", "-o", "junit_family=xunit2"]
    if args.k:
        cmd += ["-k", args.k]
    if args.workers:  # a file per worker, as the README's test command: a module's shared run happens once
        cmd += ["-n", str(args.workers), "--dist", "loadfile"]
    return cmd + list(args.pytest_args) + (list(args.paths) or ["tests"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="how many runs in a row (default 3)")
    ap.add_argument("-k", default=None, help="pytest -k expression")
    ap.add_argument("--workers", type=int, default=0, help="pytest-xdist workers per run (default: none)")
    ap.add_argument("paths", nargs="*", help="test files or node ids (default: tests)")
    argv = sys.argv[1:]
    cut = argv.index("--") if "--" in argv else len(argv)
    args = ap.parse_args(argv[:cut])
    args.pytest_args = argv[cut + 1 :]  # after --: passed to pytest as they are
    if args.runs < 1:
        ap.error("--runs must be at least 1")
    per_run: list[dict[str, str]] = []
    texts: dict[str, list[str | None]] = {}
    walls: list[float] = []
    codes: list[int] = []
    with tempfile.TemporaryDirectory(prefix="flakes-") as tmp:
        for i in range(args.runs):
            report = Path(tmp) / f"run{i}.xml"
            t0 = time.perf_counter()
            proc = subprocess.run(pytest_cmd(args, report), cwd=REPO, capture_output=True, text=True)
            walls.append(round(time.perf_counter() - t0, 1))
            codes.append(proc.returncode)
            got = outcomes(report) if report.exists() else {}
            if not got:
                tail = "\n".join((proc.stdout + proc.stderr).splitlines()[-15:])
                print(f"run {i + 1}: no test outcomes (pytest exit {proc.returncode}):\n{tail}")
            per_run.append(got)
            failed = failures(report) if report.exists() else {}
            for nid, text in failed.items():
                texts.setdefault(nid, [None] * args.runs)[i] = text
                print(f"run {i + 1}: {nid}: {text}")
            counts = Counter(got.values())
            print(
                f"run {i + 1}/{args.runs}: {walls[-1]:.1f} s, exit {proc.returncode}, "
                + ", ".join(f"{n} {k}" for k, n in sorted(counts.items()))
            )
    nodes = sorted(set().union(*per_run))
    table = {n: [r.get(n, "absent") for r in per_run] for n in nodes}
    flaky = [n for n, seq in table.items() if len(set(seq)) > 1 or BAD & set(seq)]
    broken = [n for n in flaky if all(o in BAD for o in table[n])]
    for n in flaky:
        print(f"{'broken' if n in broken else 'flaky '}  {n}: {' '.join(table[n])}")
    if not flaky:
        print(f"no flaky test among {len(nodes)} over {args.runs} runs")
    result = {
        "runs": args.runs,
        "tests": len(nodes),
        "flaky_tests": flaky,
        "broken_tests": broken,
        "outcomes": {n: table[n] for n in flaky},
        "failures": {n: texts[n] for n in flaky if n in texts},
        "run_wall_s": walls,
        "exit_codes": codes,
    }
    print(json.dumps(result))
    return 0 if not flaky and all(c == 0 for c in codes) else 1


if __name__ == "__main__":
    sys.exit(main())
