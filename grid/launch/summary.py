"""A run read back into ``summary.json``: pure functions of the processes' statistics and the log's scan.

The launcher collects :class:`RunFacts` (what it knows itself: the processes,
signals, restarts, memory) and reads every process's statistics file
(``DIR/proc/*.json``) and the recorded log (:func:`grid.launch.log_scan.scan_log`);
:func:`build_summary` makes the summary of them. :func:`add_kpis` adds the
KPI tables and figures computed from the log (``kpis.csv``, the plot).
"""

from __future__ import annotations

import logging
import signal
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from grid.errors import GridError
from grid.launch.log_scan import LogScan
from grid.launch.losses import exit_status, run_losses
from grid.protocol.scenario import Scenario
from grid.record.city import city_figures, well_volume_figures
from grid.record.kpis import forecast_figures, write_kpis
from grid.record.rules import rules_figures
from grid.record.trace import read_trace

log = logging.getLogger("grid.launch.summary")

#: one process's statistics file (``DIR/proc/<name>.json``) as read; {} when it is missing
Stats = dict[str, Any]


@dataclass(frozen=True)
class ProcessFacts:
    """One process of the run as the summary lists it."""

    name: str
    kind: str
    pid: int
    returncode: int | None


@dataclass(frozen=True)
class RunFacts:
    """What the launcher knows of a run by itself, at its end."""

    run_id: str
    scenario: Scenario
    algorithm: str
    endpoint: str
    #: the summary's ``security`` section (:func:`security_section`)
    security: dict[str, Any]
    #: every process, in start order (restarted services included)
    processes: list[ProcessFacts]
    #: the services as chains of process names (:func:`grid.launch.processes.service_chains`)
    chains: list[list[str]]
    #: the stop signal that ended the run, and when it came (wall clock) [ns]
    stop_signal: int | None = None
    stop_wall_ns: int | None = None
    #: why the launcher ended the run itself
    fatal: str | None = None
    restarts: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0
    peak_rss_mb: float = 0.0


def published_counts(chains: list[list[dict[str, Any]]]) -> dict[str, int]:
    """Messages published per key by every process of the run: ``chains`` holds, per service, the
    statistics of its incarnations in start order (one for a process that was never restarted).

    Each incarnation's ``published`` counts everything since the service's start; a restarted one
    that resumed a checkpoint took over the counts saved with it (``published_inherited``). Up to
    that checkpoint those are the dead incarnation's exact counts, and its own statistics (written
    every second) may be older, so each incarnation contributes the larger of its statistics and
    what its successor took over, less what it took over itself.
    """
    out: dict[str, int] = {}
    for chain in chains:
        for i, st in enumerate(chain):
            own = st.get("published") or {}
            took = st.get("published_inherited") or {}
            nxt = (chain[i + 1].get("published_inherited") or {}) if i + 1 < len(chain) else {}
            for key in set(own) | set(nxt):
                n = max(int(own.get(key, 0)), int(nxt.get(key, 0))) - int(took.get(key, 0))
                if n:
                    out[key] = out.get(key, 0) + n
    return out


def merge_counts(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """The recorders' counters of every segment, summed per key."""
    out: dict[str, Any] = {"dropped_invalid": {}, "dropped_oversize": {}, "duplicates_skipped": 0}
    for st in parts:
        for name in ("dropped_invalid", "dropped_oversize"):
            for k, v in (st.get(name) or {}).items():
                out[name][k] = out[name].get(k, 0) + int(v)
        out["duplicates_skipped"] += int(st.get("duplicates_skipped", 0))
    return out


def median(xs: list[float]) -> float | None:
    """The median of ``xs`` (None: empty)."""
    if not xs:
        return None
    s = sorted(xs)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


def security_section(secure: bool, tls: bool, auth: bool, access_control: bool, configs: Path) -> dict[str, Any]:
    """The summary's ``security``: off, or the switches and where the Zenoh configurations are."""
    if not secure:
        return {"enabled": False}
    return {"enabled": True, "tls": tls, "auth": auth, "access_control": access_control, "configs": str(configs)}


def end_reason(coord: Mapping[str, Any], coord_rc: int | None, fatal: str | None, stop_signal: int | None) -> str:
    """Why the run ended: the launcher's own reason, a stop signal, the coordinator's reason, or its loss."""
    reason = str(coord.get("end_reason") or "")
    if fatal is not None:
        return fatal
    if stop_signal is not None and reason in ("", "stopped"):
        return f"interrupted by {signal.Signals(stop_signal).name}"
    if not reason:
        return (
            f"coordinator lost (exit status {coord_rc}) after period {int(coord.get('periods_completed', 0))}"
            if coord_rc not in (0, None)
            else "coordinator ended without a reason"
        )
    return reason


def lost_agents(coord: Mapping[str, Any], stop_wall_ns: int | None) -> list[dict[str, Any]]:
    """The agents the coordinator lost; those ended by a stop signal are not lost."""
    lost = list(coord.get("lost_agents", []))
    if stop_wall_ns is not None:
        lost = [x for x in lost if int(x.get("wall_time_ns", 0)) < stop_wall_ns]
    return lost


def _counts(facts: RunFacts, stats: Mapping[str, Stats], scan: LogScan) -> tuple[dict[str, int], dict[str, Any]]:
    """``published`` per key, and the summary's counting fields (recorded, mismatches, drops)."""
    published = published_counts([[stats.get(n, {}) for n in chain] for chain in facts.chains])
    recorded = scan.recorded
    rec = merge_counts([stats.get(p.name, {}) for p in facts.processes if p.kind == "recorder"])
    all_keys = sorted(set(published) | set(recorded))
    mismatch = {
        k: [published.get(k, 0), recorded.get(k, 0)] for k in all_keys if published.get(k, 0) != recorded.get(k, 0)
    }
    return published, {
        "published": published,
        "recorded": recorded,
        "published_equals_recorded": not mismatch,
        "count_mismatch": mismatch,
        "dropped_invalid": int(sum((rec.get("dropped_invalid") or {}).values())),
        "dropped_invalid_by_key": rec.get("dropped_invalid", {}),
        "dropped_invalid_by_process": {n: sum((st.get("dropped_invalid") or {}).values()) for n, st in stats.items()},
        "dropped_oversize": rec.get("dropped_oversize", {}),
        "dropped_by_reason": {n: st["dropped_by_reason"] for n, st in stats.items() if st.get("dropped_by_reason")},
    }


def _scenario_section(sc: Scenario) -> dict[str, Any]:
    return {
        "name": sc.name,
        "source": sc.source,
        "sha256": sc.sha256,
        "buildings": len(sc.sites),
        "periods": sc.periods,
    }


def _aquifer_name(processes: Sequence[ProcessFacts]) -> str:
    """The newest aquifer's process name (a restarted one resumed the state of the one before)."""
    aquifers = [p.name for p in processes if p.kind == "aquifer"]
    return aquifers[-1] if aquifers else "aquifer"


def build_summary(facts: RunFacts, stats: Mapping[str, Stats], scan: LogScan) -> dict[str, Any]:
    """``summary.json`` of a run: ``stats`` per process name (``{}`` when its file is missing)."""
    coord = stats.get("coordinator", {})
    published, counts = _counts(facts, stats, scan)
    lost = lost_agents(coord, facts.stop_wall_ns)
    coord_rc = next(p.returncode for p in facts.processes if p.name == "coordinator")
    losses = run_losses(facts.scenario.periods, coord, scan, published, lost)
    periods = coord.get("periods", [])
    overhead = [
        r["overhead_ms"] for p in periods for r in p.get("round_figures", []) if r.get("overhead_ms") is not None
    ]
    stop = facts.stop_signal
    return {
        "run_id": facts.run_id,
        "scenario": _scenario_section(facts.scenario),
        "algorithm": facts.algorithm,
        "periods_completed": int(coord.get("periods_completed", 0)),
        "end_reason": end_reason(coord, coord_rc, facts.fatal, stop),
        "interrupted": stop is not None,
        "signal": signal.Signals(stop).name if stop is not None else None,
        "exit_status": exit_status(losses, stop),
        "losses": losses,
        "endpoint": facts.endpoint,
        "security": facts.security,
        "processes": {p.name: p.pid for p in facts.processes},
        "exit_codes": {p.name: p.returncode for p in facts.processes},
        **counts,
        "lost_agents": lost,
        "restarts": [{k: v for k, v in r.items() if k != "t_monotonic"} for r in facts.restarts],
        "segments": [p.name for p in facts.processes if p.kind == "recorder"],
        "local_control": {n: st.get("local_reason", "") for n, st in stats.items() if st.get("local_mode")},
        "coordinator_lost": coord_rc not in (0, None) or not coord,
        "wall_s": round(facts.wall_s, 3),
        "peak_rss_mb": round(facts.peak_rss_mb, 1),
        "round_overhead_ms_median": median(overhead),
        "coordination": periods,
        "outcome": coord.get("outcome", {}),
        "permits": coord.get("permits", {}),
        "wells": coord.get("wells", []),
        "model_correction": coord.get("model_correction", {}),
        # the newest aquifer's figures (a restarted one resumed the state of the one before)
        "aquifer": {k: v for k, v in stats.get(_aquifer_name(facts.processes), {}).items() if k not in ("published",)},
    }


def add_kpis(summ: dict[str, Any], out: Path, scenario: Scenario, run_id: str) -> None:
    """The KPIs of the run's log in ``out`` into ``summ`` (and ``kpis.csv`` and the plot into ``out``).

    Without ``traffic.mcap`` nothing is added; a KPI that fails is logged and the rest is kept.
    """
    if not (out / "traffic.mcap").exists():
        return
    try:
        trace = read_trace(out)
        summ["kpi_totals"], rows = write_kpis(
            trace, scenario, out, summ["coordination"], title=f"{scenario.name} — {run_id}"
        )
        summ["city"] = city_figures(rows, scenario, summ.get("wells", []), summ["outcome"])
        volumes = well_volume_figures(trace, scenario, summ.get("wells", []))
        summ["city"].update(volumes["city"])
        summ["well_volumes"] = volumes["wells"]
        summ["forecast"] = forecast_figures(trace, scenario)
        summ["rules"] = rules_figures(trace, scenario, int(volumes["city"]["well_years_over_volume"]))
    except GridError as exc:
        log.error("KPIs failed: %s", exc)
