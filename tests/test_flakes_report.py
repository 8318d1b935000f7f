"""benchmarks/flakes.py reads each run's JUnit XML report: outcomes per node, and the failure's text."""

from __future__ import annotations

import importlib.util
from pathlib import Path

REPORT = """<?xml version="1.0" encoding="utf-8"?>
<testsuites><testsuite name="pytest">
<testcase classname="tests.test_bus" name="test_ok" time="0.1"/>
<testcase classname="tests.test_bus" name="test_bad[2]" time="0.2">
<failure message="AssertionError: periods_least_violating 1, want 0">def test_bad():
&gt;       assert got == 0
E       AssertionError: periods_least_violating 1, want 0</failure></testcase>
<testcase classname="tests.test_bus" name="test_skip" time="0.0"><skipped message="no mf6"/></testcase>
</testsuite></testsuites>
"""


def _flakes():
    path = Path(__file__).resolve().parent.parent / "benchmarks" / "flakes.py"
    spec = importlib.util.spec_from_file_location("flakes", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_a_report_gives_each_nodes_outcome_and_the_failures_text(tmp_path):
    flakes = _flakes()
    report = tmp_path / "run0.xml"
    report.write_text(REPORT)
    assert flakes.outcomes(report) == {
        "tests/test_bus.py::test_ok": "passed",
        "tests/test_bus.py::test_bad[2]": "failed",
        "tests/test_bus.py::test_skip": "skipped",
    }
    (text,) = flakes.failures(report).values()
    assert text.startswith("AssertionError: periods_least_violating 1, want 0 | ")
    assert "E       AssertionError" in text and len(text) <= flakes.FAILURE_CHARS
