"""``grid study [STUDY] [--seeds N] [--jobs J] [--out DIR] [--quick] [--resume]`` — many grid runs on the EMA Workbench."""

from __future__ import annotations

import argparse
from pathlib import Path

from grid.errors import ConfigError


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "study",
        help="a policy study over many seeds: one grid run per experiment, on the EMA Workbench",
        description="Run a study (shipped name or TOML path; default fig5, the paper's well-spacing policies "
        "with and without coordination): every lever combination on every seed as a separate "
        "`grid run`; writes results.tar.gz (EMA Workbench), study.csv, summary.json, fig5.png and "
        "tradeoff.png into DIR. See docs/study.md.",
    )
    p.add_argument("study", nargs="?", default="fig5", help="shipped study name or .toml path (default: fig5)")
    p.add_argument("--seeds", type=int, default=None, help="seeds (scenarios) per policy (default: the study's)")
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="grid runs at a time (default: one per core, as many as fit in 80 %% of the free memory)",
    )
    p.add_argument("--out", type=Path, default=None, help="study folder (default logs/study-<name>/)")
    p.add_argument("--quick", action="store_true", help="the study's [quick] variant: a small city, few periods")
    p.add_argument(
        "--resume", action="store_true", help="continue the study in --out: run only the missing experiments"
    )
    p.add_argument(
        "--evaluator",
        default="auto",
        choices=("auto", "sequential", "multiprocessing", "mpi"),
        help="the workbench evaluator (auto: sequential for --jobs 1, else multiprocessing; mpi: "
        "MPIEvaluator, start under mpiexec ... python -m mpi4py.futures -m grid study ...)",
    )
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from grid.study.design import load_study_spec, resolve_study
    from grid.study.runner import StudyOptions, default_jobs, run_study

    if args.jobs is not None and args.jobs < 1:
        raise ConfigError("--jobs", args.jobs, "an integer >= 1")
    spec, path = load_study_spec(args.study)
    study = resolve_study(spec, spec_path=path, seeds=args.seeds, quick=args.quick)
    jobs = args.jobs if args.jobs is not None else default_jobs(study.buildings)
    out = args.out if args.out is not None else Path("logs") / f"study-{study.name}"
    return run_study(study, StudyOptions(out=out, jobs=jobs, resume=args.resume, evaluator=args.evaluator))
