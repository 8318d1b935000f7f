"""``grid report RUN_DIR|STUDY_DIR --out REPORT.html``: one self-contained HTML page of a run or a study.

See :mod:`grid.study.html_report` and docs/planning.md. Nothing heavy is
imported at registration.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "report",
        help="write a self-contained HTML report of a run or a study (map, KPIs, policies, figures)",
        description="One HTML file with every figure inline, readable offline and printable: for a run the map of "
        "wells, thermal radii, spacing rings and the disturbance field, the KPI table, the buildings and wells; "
        "for a study the policy table, the paired comparisons, the checks in words and the experiments.",
    )
    p.add_argument("folder", type=Path, metavar="RUN_DIR|STUDY_DIR", help="a grid run or grid study output folder")
    p.add_argument(
        "--out", type=Path, default=None, metavar="REPORT.html", help="the HTML file (default FOLDER/report.html)"
    )
    p.set_defaults(func=_report)


def _report(args: argparse.Namespace) -> int:
    from grid.study.html_report import write_report

    out = args.out if args.out is not None else args.folder / "report.html"
    write_report(args.folder, out)
    print(f"report: {out} ({out.stat().st_size} bytes)")
    return 0
