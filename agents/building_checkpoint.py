"""A building's state across a restart: the checkpoint of its last applied period.

A restarted agent (``python -m agents --id ...`` again, same run and
statistics file) resumes from ``proc/agent-<id>.ckpt.json``, written beside
its statistics file after every applied period. Here: where the file is, and
the state to and from its JSON (the driver reads and writes the file).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import numpy as np

from agents.building_state import BuildingSetup, BuildingState
from agents.plant import Doublet
from grid.errors import ConfigError
from grid.runtime.proc import read_stats

log = logging.getLogger("agents.process")

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_FORMATS_READ",
    "checkpoint_path",
    "checkpoint_of",
    "checkpoint_refusal",
    "restored_state",
    "FINISHED_RUN",
    "resumed_state",
]

#: Version of the agent checkpoint file (``proc/agent-<id>.ckpt.json``); 2 added the doublets'
#: yearly volumes and the volume injected into each well this storage year (a version 1 file is
#: still read: its doublets get the scenario's design volume, its storage year counts start at 0).
CHECKPOINT_FORMAT = 2
CHECKPOINT_FORMATS_READ = (1, 2)
#: :func:`checkpoint_refusal` of a checkpoint whose run finished (a new run under the same id: no warning)
FINISHED_RUN = "is of a finished run"


def checkpoint_path(stats_file: str | os.PathLike[str] | None) -> Path | None:
    """The checkpoint beside an agent's statistics file (``agent-b03.json`` -> ``agent-b03.ckpt.json``)."""
    if not stats_file:
        return None
    p = Path(stats_file)
    return p.with_name(p.stem + ".ckpt.json")


def checkpoint_of(setup: BuildingSetup, state: BuildingState) -> dict[str, Any]:
    """What the building carries from period to period (all JSON)."""
    return dict(
        format=CHECKPOINT_FORMAT,
        run_id=setup.run_id,
        agent_id=setup.building_id,
        applied_through=state.applied_through,
        q_s_gj=state.q_s_gj,
        doublets=[[d.warm_well_id, d.cold_well_id, d.active_from, d.volume_m3] for d in state.doublets],
        volume_year=state.volume_year,
        injected_m3=dict(state.injected_m3),
        well_temps_c=dict(state.well_temps_c),
        rng=dict(state.rng_state),
        begun=state.begun,
        request_no=state.request_no,
        pending_request=list(state.pending_request) if state.pending_request else None,
        denials=state.denials,
        next_request_period=state.next_request_period,
        gave_up=state.gave_up,
        permit_log=list(state.permit_log),
        backup_history=[list(x) for x in state.backup_history],
        totals=dict(state.totals),
    )


def checkpoint_refusal(setup: BuildingSetup, st: dict[str, Any]) -> str | None:
    """Why a checkpoint is not this run's to resume (None: it is)."""
    if (
        st.get("format") not in CHECKPOINT_FORMATS_READ
        or st.get("run_id") != setup.run_id
        or st.get("agent_id") != setup.building_id
    ):
        return "is of another run or building"
    if st.get("applied_through") == setup.scenario.periods - 1:  # that run finished: a new run under the same id
        return FINISHED_RUN
    return None


def _rng_state(saved: Any) -> dict[str, Any]:
    """The adoption generator's state as numpy reads it back (refuses a state it cannot take)."""
    bitgen = np.random.PCG64(0)
    bitgen.state = saved
    return dict(bitgen.state)


def restored_state(setup: BuildingSetup, state: BuildingState, st: dict[str, Any], path: object) -> BuildingState:
    """``state`` with the checkpoint ``st`` (of ``path``, for the message) read in; a damaged one is
    a :class:`ConfigError`. The totals the file lacks keep their values."""
    try:
        design = setup.scenario.buildings.design_volume_m3
        doublets = []
        for w, c, k, *v in st["doublets"]:
            volume = (None if v[0] is None else float(v[0])) if v else design
            doublets.append(Doublet(str(w), str(c), int(k), volume))
        pending = st["pending_request"]
        totals = dict(state.totals)
        totals.update({k: float(v) for k, v in st["totals"].items()})
        applied_through = int(st["applied_through"])
        out = state.replace(
            applied_through=applied_through,
            period=applied_through,
            q_s_gj=float(st["q_s_gj"]),
            doublets=tuple(doublets),
            volume_year=int(st.get("volume_year", 0)),
            injected_m3={str(k): float(v) for k, v in st.get("injected_m3", {}).items()},
            well_temps_c={str(k): float(v) for k, v in st["well_temps_c"].items()},
            rng_state=_rng_state(st["rng"]),
            begun=int(st["begun"]),
            request_no=int(st["request_no"]),
            pending_request=(int(pending[0]), int(pending[1])) if pending else None,
            denials=int(st["denials"]),
            next_request_period=int(st["next_request_period"]),
            gave_up=bool(st["gave_up"]),
            permit_log=tuple(st["permit_log"]),
            backup_history=tuple((float(a), float(b)) for a, b in st["backup_history"]),
            totals=totals,
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError("checkpoint", str(path), f"a readable agent checkpoint ({exc})") from None
    if not np.isfinite(out.q_s_gj):
        raise ConfigError("checkpoint q_s_gj", out.q_s_gj, "a finite number")
    return out


def resumed_state(setup: BuildingSetup, state: BuildingState, path: Path | None) -> BuildingState | None:
    """``state`` resumed from the checkpoint file at ``path``; None when there is none to resume
    (no file, or one of another run or building, or of a finished run: a new run under the same id)."""
    st = read_stats(path) if path is not None and path.exists() else None
    if not st:
        return None
    why = checkpoint_refusal(setup, st)
    if why is not None:
        level = logging.INFO if why == FINISHED_RUN else logging.WARNING
        log.log(level, "%s: checkpoint %s %s; starting fresh", setup.building_id, path, why)
        return None
    out = restored_state(setup, state, st, path)
    log.info("%s: resumes after period %d from %s", setup.building_id, out.applied_through, path)
    return out
