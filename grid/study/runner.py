"""Running a study (``grid study``): every experiment of the design (:mod:`grid.study.design`)
as one ``grid run`` subprocess on an EMA Workbench evaluator, resumable, then the
study's tables and figures (:mod:`grid.study.report`).

An experiment's folder ``experiments/<name>`` holds its derived scenario, the
run and ``experiment.json`` (status ``ok`` or ``failed`` with the reason), which
is what ``--resume`` skips.
"""

from __future__ import annotations

import contextlib
import copy
import ctypes
import dataclasses
import importlib.util
import json
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import tomli_w

from grid.errors import ConfigError
from grid.launch.launcher import EXIT_STATUS
from grid.protocol.scenario import parse_scenario
from grid.study import report as study_report
from grid.study.design import (
    DESIGN_JSON,
    EXPERIMENT_JSON,
    EXPERIMENTS_DIR,
    RUN_LOG,
    STOP_FILE,
    STUDY_JSON,
    Study,
    build_design,
    canon,
    fixed_values,
    fmt_value,
    plain,
    safe_name,
    set_key,
    workbench,
    workbench_parameters,
)
from grid.study.outcomes import SCALAR_OUTCOMES, SERIES_OUTCOMES, STATUS_OUTCOMES, empty_outcomes, read_outcomes

log = logging.getLogger(__name__)

#: memory of one agent process and of the rest of a run [MB] (docs/runtime.md), for the default --jobs
AGENT_RSS_MB = 170.0
RUN_BASE_RSS_MB = 400.0


# --------------------------------------------------------------------------- one experiment


_design_cache: dict[str, tuple[float, dict[str, Any], dict[str, dict[str, Any]]]] = {}


def _load_design(study_dir: Path) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    path = study_dir / DESIGN_JSON
    mtime = path.stat().st_mtime
    hit = _design_cache.get(str(path))
    if hit is None or hit[0] != mtime:
        design = json.loads(path.read_text())
        hit = (mtime, design, {e["key"]: e for e in design["experiments"]})
        _design_cache[str(path)] = hit
    return hit[1], hit[2]


def _write_json_atomic(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, default=_json_default, allow_nan=False) + "\n")
    os.replace(tmp, path)


def _json_default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return [None if not math.isfinite(v) else float(v) for v in x.tolist()]
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return plain(x)
    return str(x)


def _finite_or_none(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (v if isinstance(v, (int, float)) and math.isfinite(v) else None) for k, v in d.items()}


def _set_parent_death_signal() -> None:  # pragma: no cover - runs in the child before exec
    """Linux: the grid run gets SIGTERM (a clean stop) when the process that started it dies."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def run_experiment(study_dir: str, session: str, main_pid: int, **values: Any) -> dict[str, Any]:
    """The workbench model function: one ``grid run`` for these lever and uncertainty values.

    Never raises for a failed run: the failure is recorded in the experiment's
    ``experiment.json`` (status ``failed``, ``reason``) and its outcomes are NaN
    (``ok`` = 0). An experiment already finished (by an earlier session) is read
    back, not run again. When the study is being interrupted the experiment is
    not started (or its run is stopped) and nothing is recorded for it.
    """
    if os.getpid() != main_pid and threading.current_thread() is threading.main_thread():
        # a worker process: the main process handles SIGINT (it asks the workers to stop through a file)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    sdir = Path(study_dir)
    design, by_key = _load_design(sdir)
    periods = int(design["periods"])
    exp = by_key.get(canon(values))
    if exp is None:  # values the design does not hold: not ours
        log.error("experiment %s is not in the study design", canon(values))
        return empty_outcomes(periods)
    folder = sdir / EXPERIMENTS_DIR / exp["folder"]
    record = _read_record(folder)
    if record is not None:
        return _outcomes_of(folder, record, periods)
    if (sdir / STOP_FILE).exists():
        return empty_outcomes(periods)
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    t0 = time.monotonic()
    started = time.time()
    try:
        status, reason, exit_code, run_s = _execute(sdir, folder, exp, design)
    except Exception as exc:  # noqa: BLE001 - recorded as this experiment's failure; the study goes on
        log.exception("experiment %s", exp["folder"])
        status, reason, exit_code, run_s = "failed", f"{type(exc).__name__}: {exc}", None, None
    wall_s = time.monotonic() - t0
    if status == "interrupted":
        return empty_outcomes(periods)
    outcomes, sources = read_outcomes(folder, periods)
    if status == "ok" and not (outcomes["periods_completed"] == periods):
        status, reason = "failed", f"summary.json: periods_completed = {outcomes['periods_completed']} of {periods}"
    record = {
        "folder": exp["folder"],
        "policy": exp["policy"],
        "scenario": exp["scenario"],
        "levers": exp["levers"],
        "uncertainties": exp["uncertainties"],
        "scenario_values": exp["scenario_values"],
        "status": status,
        "reason": reason,
        "exit_code": exit_code,
        "wall_s": round(wall_s, 3),
        "subprocess_wall_s": run_s,
        "started_unix": round(started, 3),
        "session": session,
        "pid": os.getpid(),
        "scalars": _finite_or_none({k: outcomes[k] for k in SCALAR_OUTCOMES + ("periods_completed", "run_wall_s")}),
        "sources": sources,
    }
    _write_json_atomic(folder / EXPERIMENT_JSON, record)
    return _outcomes_of(folder, record, periods, outcomes)


def _read_record(folder: Path) -> dict[str, Any] | None:
    try:
        rec = json.loads((folder / EXPERIMENT_JSON).read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and rec.get("status") in ("ok", "failed") else None


def _outcomes_of(
    folder: Path, record: dict[str, Any], periods: int, outcomes: dict[str, Any] | None = None
) -> dict[str, Any]:
    if outcomes is None:
        outcomes, _ = read_outcomes(folder, periods)
    outcomes = dict(outcomes)
    outcomes["ok"] = 1.0 if record["status"] == "ok" else 0.0
    return outcomes


def _execute(
    sdir: Path, folder: Path, exp: dict[str, Any], design: dict[str, Any]
) -> tuple[str, str, int | None, float | None]:
    """Write the derived scenario and run it; (status, reason, exit code, subprocess wall s)."""
    raw = copy.deepcopy(design["base_raw"])
    for key, value in exp["scenario_values"].items():
        set_key(raw, key, value)
    toml_path = folder / "scenario.toml"
    toml_path.write_text(
        f"# experiment {exp['folder']} of study {design['study']}: the base scenario with\n"
        f"# {json.dumps(exp['scenario_values'])}\n" + tomli_w.dumps(raw)
    )
    try:
        parse_scenario(copy.deepcopy(raw))
    except ConfigError as exc:
        return "failed", f"invalid scenario: {exc}", None, None
    run_id = safe_name(f"{design['study']}-{exp['folder']}")[:80]
    cmd = [
        sys.executable,
        "-m",
        "grid",
        "--log-level",
        "WARNING",
        "run",
        str(toml_path),
        "--out",
        str(folder),
        "--no-live-view",
        "--run-id",
        run_id,
    ]
    timeout_s = float(design["timeout_s"])
    stop = sdir / STOP_FILE
    t0 = time.monotonic()
    with open(folder / RUN_LOG, "wb") as logf:
        try:
            proc = subprocess.Popen(
                cmd,
                stdout=logf,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
                preexec_fn=_set_parent_death_signal if sys.platform.startswith("linux") else None,
            )
        except OSError as exc:
            return "failed", f"could not start grid run: {exc}", None, None
        why = ""
        while True:
            try:
                code = proc.wait(timeout=0.2)
                break
            except subprocess.TimeoutExpired:
                pass
            if stop.exists() and not why:
                why = "interrupted"
            elif time.monotonic() - t0 > timeout_s and not why:
                why = f"timeout: still running after {timeout_s:g} s"
            if why:
                code = _stop(proc)
                break
    run_s = round(time.monotonic() - t0, 3)
    if why == "interrupted":
        return "interrupted", why, code, run_s
    if why:
        return "failed", why, code, run_s
    if code == 0:
        return "ok", "", code, run_s
    tail = _last_line(folder / RUN_LOG)

    # a run that lost physics, messages or coordination fails its experiment: its outcomes
    # would mix coordinated and uncoordinated periods, or miss data (docs/runtime.md)
    meanings = {status: kind.replace("_", " ") for kind, status in EXIT_STATUS.items()}
    meanings.update({1: "the run ended early", 2: "invalid scenario"})
    meaning = meanings.get(code) or (f"ended by signal {code - 128}" if code is not None and code > 128 else "error")
    return "failed", f"grid run exit {code} ({meaning}): {tail}", code, run_s


def _stop(proc: subprocess.Popen[bytes]) -> int:
    """SIGINT (grid run stops every process in order), then SIGKILL of its process group after 60 s."""
    try:
        proc.send_signal(signal.SIGINT)
        return proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except OSError:
            proc.kill()
        return proc.wait(timeout=30)


def _last_line(path: Path) -> str:
    try:
        lines = [x for x in path.read_text(errors="replace").splitlines() if x.strip()]
    except OSError:
        return ""
    return lines[-1][-300:] if lines else ""


# --------------------------------------------------------------------------- the study run


@dataclasses.dataclass
class StudyOptions:
    out: Path
    jobs: int
    resume: bool = False
    evaluator: str = "auto"  # auto | sequential | multiprocessing | mpi
    progress: Callable[[str], None] = print


def default_jobs(buildings: int, cores: int | None = None, available_mb: float | None = None) -> int:
    """One job per core, at most what fits in 80 % of the available memory.

    A grid run keeps about one core busy on average (its processes take turns
    within each period: measured CPU time ≈ wall time), so one run per core.
    """
    if cores is None:
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:  # pragma: no cover - not Linux
            cores = os.cpu_count() or 1
    if available_mb is None:
        available_mb = psutil.virtual_memory().available / 2**20
    per_run_mb = RUN_BASE_RSS_MB + AGENT_RSS_MB * buildings
    return max(1, min(int(cores), int(0.8 * available_mb // per_run_mb)))


def prepare_folder(study: Study, out: Path, resume: bool) -> tuple[dict[str, Any], int]:
    """Check the output folder, write study.json and design.json; (design, experiments already finished)."""
    out = Path(out)
    sj = out / STUDY_JSON
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", str(out), "a folder (this is a file)")
    if sj.is_file():
        try:
            held = json.loads(sj.read_text())
        except ValueError:
            held = {}
        if held.get("identity_sha256") != study.identity_sha256:
            raise ConfigError(
                "--out",
                str(out),
                f"a new folder or one holding this same study: it holds another study "
                f"({held.get('name', '?')!r}, {held.get('seeds', '?')} seeds"
                f"{', quick' if held.get('quick') else ''})",
            )
        if not resume:
            raise ConfigError(
                "--resume",
                False,
                f"given to continue the study in {out} (it holds this study already), or another --out",
            )
        design = json.loads((out / DESIGN_JSON).read_text())
    else:
        if out.is_dir() and any(out.iterdir()):
            raise ConfigError(
                "--out",
                str(out),
                "a new or empty folder, or one holding this same study (it holds other files and no study.json)",
            )
        out.mkdir(parents=True, exist_ok=True)
        design = build_design(study)
        _write_json_atomic(out / DESIGN_JSON, design)
        _write_json_atomic(
            sj,
            {
                "name": study.name,
                "description": study.spec.description,
                "quick": study.quick,
                "seeds": study.seeds,
                "seed": study.spec.seed,
                "base": study.base_name,
                "identity_sha256": study.identity_sha256,
                "identity": study.identity,
                "experiments": len(design["experiments"]),
            },
        )
    (out / STOP_FILE).unlink(missing_ok=True)
    done = sum(1 for e in design["experiments"] if _read_record(out / EXPERIMENTS_DIR / e["folder"]) is not None)
    return design, done


def workbench_model(study: Study, out: Path, session: str) -> Any:
    ema, _ = workbench()
    model = ema.Model("gridstudy", function=run_experiment)
    unc, lev = workbench_parameters(study)
    model.uncertainties = unc
    model.levers = lev
    model.constants = [
        ema.Constant("study_dir", str(Path(out).resolve())),
        ema.Constant("session", session),
        ema.Constant("main_pid", os.getpid()),
    ]
    model.constants += [ema.Constant(n, v) for n, v in fixed_values(study).items()]
    outs = [ema.ScalarOutcome(n) for n in SCALAR_OUTCOMES + STATUS_OUTCOMES]
    outs += [ema.TimeSeriesOutcome(n) for n in SERIES_OUTCOMES]
    model.outcomes = outs
    return model


def _progress_callback(
    out: Path, design: dict[str, Any], fixed: dict[str, Any], session: str, jobs: int, progress: Callable[[str], None]
) -> type[Any]:
    from ema_workbench.em_framework.callbacks import DefaultCallback

    by_key = {e["key"]: e for e in design["experiments"]}
    total = len(design["experiments"])
    names = design["lever_names"] + design["uncertainty_names"]

    class Progress(DefaultCallback):  # type: ignore[misc]  # ema_workbench ships no types: its classes are Any
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            kwargs["log_progress"] = True  # no tqdm bar: one line per experiment
            super().__init__(*args, **kwargs)
            self.run_walls: list[float] = []
            self.reused = 0
            self.t0 = time.monotonic()
            self.not_run = 0

        def __call__(self, experiment: Any, outcomes: dict[str, Any]) -> None:
            self.i += 1
            self._store_case(experiment)
            self._store_outcomes(experiment.experiment_id, outcomes)
            values = {
                n: (
                    fixed[n]
                    if n in fixed
                    else experiment.policy[n]
                    if n in design["lever_names"]
                    else experiment.scenario[n]
                )
                for n in names
            }
            exp = by_key.get(canon(values))
            rec = _read_record(out / EXPERIMENTS_DIR / exp["folder"]) if exp else None
            label = ", ".join(f"{n}={fmt_value(plain(values[n]))}" for n in names)
            if rec is None:
                self.not_run += 1
                return
            if rec.get("session") != session:
                self.reused += 1
                progress(f"[{self.i}/{total}] {label}: {rec['status']} (finished earlier, kept)")
                return
            self.run_walls.append(float(rec.get("wall_s") or 0.0))
            left = total - self.i
            eta = left * float(np.mean(self.run_walls)) / max(1, jobs)
            what = "ok" if rec["status"] == "ok" else f"FAILED: {rec.get('reason', '')}"
            progress(
                f"[{self.i}/{total}] {label}: {what} in {rec['wall_s']:.1f} s; {left} left, "
                f"about {_fmt_duration(eta)} to go"
            )

    return Progress


def _fmt_duration(s: float) -> str:
    s = max(0.0, s)
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


def _mpi_worker_init(models: Any) -> None:
    """MPI worker: the workbench's experiment runner for its ``run_experiment_mpi`` (no log forwarding)."""
    workbench()  # imports it without its "ipyparallel not installed" warning
    from ema_workbench.em_framework import futures_mpi
    from ema_workbench.em_framework.experiment_runner import ExperimentRunner
    from ema_workbench.em_framework.model import AbstractModel
    from ema_workbench.em_framework.util import NamedObjectMap

    msis = NamedObjectMap(AbstractModel)
    msis.extend(models)
    futures_mpi.experiment_runner = ExperimentRunner(msis)


def _mpi_evaluator_class() -> type:
    """The workbench's MPIEvaluator without its log-forwarding server.

    ema-workbench 2.5 forwards the workers' log records through an
    ``MPI.Publish_name`` / ``Accept`` server thread. With mpi4py 4 the call
    has another argument order (a TypeError, then a hang), and with MPICH a
    blocking ``Accept`` in one thread dead-locks the ``MPI_Comm_spawn`` of the
    pool in another. This subclass starts the same ``MPIPoolExecutor`` and
    runs the experiments with the workbench's own ``run_experiment_mpi``
    (``evaluate_experiments`` is inherited); the workers' logs go to their
    stderr, which mpiexec forwards.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from ema_workbench.em_framework.futures_mpi import MPIEvaluator

    class GridMPIEvaluator(MPIEvaluator):  # type: ignore[misc]  # ema_workbench ships no types: its classes are Any
        def initialize(self) -> GridMPIEvaluator:
            from mpi4py.futures import MPIPoolExecutor

            # main=False: the workers do not import `python -m grid`'s __main__ (it would run the CLI)
            self._pool = MPIPoolExecutor(
                max_workers=self.n_processes, main=False, initializer=_mpi_worker_init, initargs=(self._msis,)
            )
            log.info("MPI pool with %s workers", getattr(self._pool, "_max_workers", self.n_processes))
            return self

        def finalize(self) -> None:
            self._pool.shutdown()

    return GridMPIEvaluator


def make_evaluator(kind: str, model: Any, jobs: int) -> Any:
    ema, _ = workbench()
    if kind == "auto":
        kind = "sequential" if jobs <= 1 else "multiprocessing"
    if kind == "sequential":
        return ema.SequentialEvaluator(model)
    if kind == "multiprocessing":
        return ema.MultiprocessingEvaluator(model, n_processes=jobs)
    if kind == "mpi":
        if importlib.util.find_spec("mpi4py") is None:
            raise ConfigError("--evaluator", "mpi", "needs mpi4py and an MPI library (pip install -e '.[mpi]')")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # "the MPIEvaluator is experimental"
            return _mpi_evaluator_class()(model, n_processes=jobs)
    raise ConfigError("--evaluator", kind, "one of auto, sequential, multiprocessing, mpi")


def run_study(study: Study, opts: StudyOptions) -> int:
    """Run (or resume) a study; write results.tar.gz, study.csv, summary.json, fig5.png, tradeoff.png.

    Returns 0 (all experiments ok), 1 (finished, some failed), 130 (interrupted;
    the finished experiments are kept and ``--resume`` runs the rest).
    """
    out = Path(opts.out)
    design, done = prepare_folder(study, out, opts.resume)
    ema, _ = workbench()
    if not log.isEnabledFor(logging.DEBUG):
        logging.getLogger("EMA").setLevel(logging.WARNING)  # the workbench's own progress lines
    session = uuid.uuid4().hex
    total = len(design["experiments"])
    kind = opts.evaluator if opts.evaluator != "auto" else ("sequential" if opts.jobs <= 1 else "multiprocessing")
    opts.progress(
        f"study {study.name}: {len(design['policies'])} policies x {len(design['scenarios'])} scenarios = "
        f"{total} experiments ({done} finished earlier, {total - done} to run) of {study.base_name} "
        f"({study.buildings} buildings, {study.periods} periods); evaluator {kind}"
        f"{f' with {opts.jobs} jobs' if kind == 'multiprocessing' else ''}; folder {out}"
    )
    model = workbench_model(study, out, session)
    fixed = fixed_values(study)
    scenarios = [
        ema.Scenario(s["name"], **{k: v for k, v in s["uncertainties"].items() if k not in fixed})
        for s in design["scenarios"]
    ]
    policies = [
        ema.Policy(p["name"], **{k: v for k, v in p["levers"].items() if k not in fixed}) for p in design["policies"]
    ]
    with _stop_on_sigint(out, opts.progress):
        t0 = time.monotonic()
        evaluator = make_evaluator(opts.evaluator, model, opts.jobs)
        callback = _progress_callback(out, design, fixed, session, opts.jobs, opts.progress)
        with evaluator:
            results = evaluator.perform_experiments(scenarios=scenarios, policies=policies, callback=callback)
    wall_s = time.monotonic() - t0
    return _write_study_outputs(study, opts, design, results, wall_s, kind)


@contextlib.contextmanager
def _stop_on_sigint(out: Path, progress: Callable[[str], None]) -> Iterator[None]:
    """Inside: a first SIGINT writes the stop file (the running experiments stop, the finished ones are
    kept), a second one aborts at once (KeyboardInterrupt). Only in the main thread."""
    interrupted = threading.Event()
    old = None

    def on_sigint(signum: int, frame: Any) -> None:  # noqa: ARG001
        if interrupted.is_set():
            raise KeyboardInterrupt
        interrupted.set()
        (out / STOP_FILE).write_text(f"{time.time()}\n")
        progress(
            "interrupt: stopping the running experiments (again to abort at once); "
            "the finished ones are kept, --resume runs the rest"
        )

    if threading.current_thread() is threading.main_thread():
        old = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield
    finally:
        if old is not None:
            signal.signal(signal.SIGINT, old)


def _write_study_outputs(
    study: Study, opts: StudyOptions, design: dict[str, Any], results: Any, wall_s: float, kind: str
) -> int:
    """study.csv always; when every experiment finished, results.tar.gz, summary.json and the figures.

    Returns :func:`run_study`'s exit status.
    """
    ema, _ = workbench()
    out = Path(opts.out)
    total = len(design["experiments"])
    rows = study_report.collect_rows(out, design)
    study_report.write_csv(rows, design, out / "study.csv")
    n_ok = sum(r["status"] == "ok" for r in rows)
    n_failed = sum(r["status"] == "failed" for r in rows)
    n_missing = total - n_ok - n_failed
    if n_missing:
        (out / STOP_FILE).unlink(missing_ok=True)
        opts.progress(
            f"interrupted: {n_ok + n_failed} of {total} experiments finished ({n_failed} failed) in "
            f"{wall_s:.0f} s; study.csv written; `grid study ... --out {out} --resume` runs the "
            f"other {n_missing}"
        )
        return 130
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "still to be tested" of TimeSeriesOutcome.to_disk
        ema.save_results(results, str(out / "results.tar.gz"))
    summary = study_report.summarize(rows, design, study, wall_s=wall_s, evaluator=kind, jobs=opts.jobs)
    _write_json_atomic(out / "summary.json", summary)
    study_report.plot_fig5(out, design, rows, results, out / "fig5.png")
    study_report.plot_tradeoff(rows, design, out / "tradeoff.png")
    for line in study_report.summary_lines(summary):
        opts.progress(line)
    opts.progress(
        f"study {study.name}: {total} experiments ({n_ok} ok, {n_failed} failed) in {wall_s:.0f} s; "
        f"outputs: {out}/results.tar.gz, study.csv, summary.json, fig5.png, tradeoff.png"
    )
    return 0 if n_failed == 0 else 1
