"""One pass over a run's recorded log (every MCAP segment): what the summary needs of it."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

from grid.errors import GridError
from grid.record.mcap_reader import read_run

log = logging.getLogger("grid.launch.log_scan")


@dataclass
class LogScan:
    """Messages recorded per key, the periods the aquifer stepped, and per agent the periods it
    applied (True: applied locally, without coordination)."""

    recorded: dict[str, int] = field(default_factory=dict)
    stepped: set[int] = field(default_factory=set)
    applied: dict[str, dict[int, bool]] = field(default_factory=dict)


def scan_log(out: Path, aquifer_state_key: str) -> LogScan:
    """Read every segment of the run in ``out`` once (a log that cannot be read: what was read so far)."""
    scan = LogScan()
    applied_suffix = "/applied"
    try:
        for raw in read_run(out):
            scan.recorded[raw.topic] = scan.recorded.get(raw.topic, 0) + 1
            if raw.topic == aquifer_state_key or raw.topic.endswith(applied_suffix):
                try:
                    d = json.loads(raw.data)
                    if raw.topic == aquifer_state_key:
                        scan.stepped.add(int(d["period"]))
                    else:
                        scan.applied.setdefault(str(d["agent_id"]), {})[int(d["period"])] = bool(d.get("local_only"))
                except (ValueError, KeyError, TypeError):
                    continue
    except GridError as exc:
        log.error("cannot read the run's log in %s: %s", out, exc)
    return scan
