"""What a run lost, by kind, and the exit status of ``grid run`` that says so (docs/runtime.md).

Pure functions of what the launcher read back: the coordinator's statistics,
the log's scan (:class:`grid.launch.log_scan.LogScan`), the messages published
per key and the agents the coordinator lost.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from grid.launch.log_scan import LogScan

#: exit status of ``grid run`` per kind of loss (docs/runtime.md); after a signal N it is 128 + N.
#: When several kinds happened, the first in this order wins (all are listed in ``losses``).
EXIT_STATUS = {
    "complete": 0,
    "ended_early": 1,
    "invalid_input": 2,
    "periods_without_physics": 3,
    "messages_lost": 4,
    "periods_uncoordinated": 5,
    "messages_unaccounted": 6,
}
LOSS_ORDER = (
    "ended_early",
    "periods_without_physics",
    "messages_lost",
    "messages_unaccounted",
    "periods_uncoordinated",
)


def _count_differences(more: Mapping[str, int], fewer: Mapping[str, int]) -> dict[str, int]:
    """Per key, how many more ``more`` counts than ``fewer`` (only the keys where it is more)."""
    return {k: n - fewer.get(k, 0) for k, n in more.items() if n > fewer.get(k, 0)}


def _uncoordinated(
    coord: Mapping[str, Any], done: int, scan: LogScan, lost: list[dict[str, Any]]
) -> dict[str, set[int]]:
    """Per agent, the periods it was missing (substituted), lost, or applied locally."""
    unco: dict[str, set[int]] = {}
    for r in coord.get("periods", []):
        if int(r["period"]) >= done:  # a period cut short by the end: counted in ended_early
            continue
        for a in set(r.get("missing", [])) | set(r.get("lost", [])):
            unco.setdefault(a, set()).add(int(r["period"]))
    for x in lost:
        unco.setdefault(str(x["agent"]), set()).add(int(x["period"]))
    for a, per in scan.applied.items():
        for k, local in per.items():
            if local:
                unco.setdefault(a, set()).add(k)
    return unco


def run_losses(
    periods: int,
    coord: Mapping[str, Any],
    scan: LogScan,
    published: Mapping[str, int],
    lost: list[dict[str, Any]],
) -> dict[str, Any]:
    """What the run of ``periods`` periods lost, by kind (the keys of :data:`EXIT_STATUS`), each with where and when."""
    done = int(coord.get("periods_completed", 0))
    recorded = scan.recorded
    out: dict[str, Any] = {}
    if done < periods:
        out["ended_early"] = {"periods_completed": done, "periods": periods}
    # physics: every period that was run (coordinated, or applied by an agent) must have an aquifer state
    applied_periods = {k for per in scan.applied.values() for k in per}
    ran = max(done, max(applied_periods, default=-1) + 1)
    aq_ok = {int(r["period"]) for r in coord.get("periods", []) if r.get("aquifer_state")}
    no_physics = sorted(k for k in range(ran) if k not in scan.stepped and k not in aq_ok)
    if no_physics:
        out["periods_without_physics"] = {"count": len(no_physics), "periods": no_physics}
    lost_keys = _count_differences(published, recorded)
    if lost_keys:
        out["messages_lost"] = {
            "count": sum(lost_keys.values()),
            "by_key": lost_keys,
            "published_recorded": {k: [published[k], recorded.get(k, 0)] for k in lost_keys},
        }
    # more recorded than published: a message nobody of the run says it sent (a forgery that got
    # through, or a restarted service whose counts did not carry on)
    extra = _count_differences(recorded, published)
    if extra:
        out["messages_unaccounted"] = {
            "count": sum(extra.values()),
            "by_key": extra,
            "published_recorded": {k: [published.get(k, 0), recorded[k]] for k in extra},
        }
    unco = _uncoordinated(coord, done, scan, lost)
    if unco:
        out["periods_uncoordinated"] = {
            "count": sum(len(v) for v in unco.values()),
            "by_agent": {a: sorted(v) for a, v in sorted(unco.items())},
        }
    return out


def exit_status(losses: Mapping[str, Any], stop_signal: int | None) -> int:
    """128 + N after signal N; else the status of the first kind of loss in :data:`LOSS_ORDER`; else 0."""
    if stop_signal is not None:
        return 128 + int(stop_signal)
    for kind in LOSS_ORDER:
        if kind in losses:
            return EXIT_STATUS[kind]
    return 0
