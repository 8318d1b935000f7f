"""What the launcher decides while a run goes on, as pure functions of what it observed.

Restarts: a failed router, recorder or aquifer is started again
(:func:`restart_due`), at most :data:`MAX_RESTARTS` times within
:data:`RESTART_WINDOW_S`; a second aquifer failure within
:data:`AQUIFER_FAIL_WINDOW_S` of its restart ends the run instead
(:func:`aquifer_failed_again_after_s`). Each restart is one entry of the
summary's ``restarts`` (:func:`restart_entry`); it is pending until the
service's liveliness token is seen again (:func:`recovered`).

The end of the run: :func:`watch_step` says, on every pass of the launcher's
wait loop, whether the run is over and which processes to end.

Time comes in as arguments (monotonic seconds); nothing here reads a clock,
sleeps or touches a process.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass, replace
from typing import Any

#: a service that fails this many times within RESTART_WINDOW_S is not restarted again
MAX_RESTARTS = 5
RESTART_WINDOW_S = 30.0
#: a second aquifer failure within this time ends the run [s]
AQUIFER_FAIL_WINDOW_S = 60.0
#: the services the launcher restarts, in the order it checks them
SUPERVISED = ("router", "recorder", "aquifer")


def may_restart(
    restarts: list[dict[str, Any]],
    kind: str,
    now_s: float,
    max_restarts: int = MAX_RESTARTS,
    window_s: float = RESTART_WINDOW_S,
) -> bool:
    """Fewer than ``max_restarts`` restarts of ``kind`` within the last ``window_s``?"""
    recent = [r for r in restarts if r["service"] == kind and now_s - r["t_monotonic"] < window_s]
    return len(recent) < max_restarts


def restart_due(
    kind: str,
    alive: bool,
    returncode: int | None,
    restarts: list[dict[str, Any]],
    now_s: float,
    fatal: str | None,
) -> bool:
    """Is the newest ``kind`` (one of :data:`SUPERVISED`) to be restarted now?

    The router whenever it is gone; the recorder when it failed (status not 0);
    the aquifer when it failed and the run has not been given up (``fatal``).
    The router and the recorder are restarted at most :data:`MAX_RESTARTS` times
    within :data:`RESTART_WINDOW_S`.
    """
    if alive:
        return False
    if kind == "router":
        return may_restart(restarts, kind, now_s)
    if kind == "recorder":
        return returncode != 0 and may_restart(restarts, kind, now_s)
    if kind == "aquifer":
        return returncode != 0 and fatal is None
    return False


def aquifer_failed_again_after_s(restarts: list[dict[str, Any]], t_detected_s: float) -> float | None:
    """Seconds since the aquifer's last restart when it failed again within :data:`AQUIFER_FAIL_WINDOW_S`
    (the run ends without physics), else None (it is restarted)."""
    earlier = [r for r in restarts if r["service"] == "aquifer"]
    if earlier and t_detected_s - earlier[-1]["t_monotonic"] < AQUIFER_FAIL_WINDOW_S:
        return float(t_detected_s - earlier[-1]["t_monotonic"])
    return None


def restart_entry(
    kind: str,
    dead: str,
    new: str,
    exit_status: int | None,
    after_period: int,
    wall_time_ns: int,
    t_detected_s: float,
    now_s: float,
) -> dict[str, Any]:
    """One restart as the summary lists it (``t_monotonic`` is left out there); ``recovery_s`` is filled
    in once the service is back."""
    return {
        "service": kind,
        "process": new,
        "replaces": dead,
        "exit_status": exit_status,
        "after_period": after_period,
        "wall_time_ns": wall_time_ns,
        "t_monotonic": t_detected_s,
        "spawned_after_s": round(now_s - t_detected_s, 3),
        "recovery_s": None,
    }


def restart_line(entry: Mapping[str, Any]) -> str:
    """The progress line of a restart."""
    return (
        f"  launcher: {entry['service']} {entry['replaces']} ended (status {entry['exit_status']}) "
        f"after period {entry['after_period']}; restarted as {entry['process']}"
    )


def recovered(pending: Mapping[str, dict[str, Any]], live: Collection[str], token: Mapping[str, str]) -> list[str]:
    """The services of ``pending`` restarts whose liveliness token (``token[kind]``) is in ``live`` now."""
    return [kind for kind in pending if token[kind] in live]


@dataclass(frozen=True)
class WatchState:
    """When the launcher first saw the coordinator done (status 0) and everything that drives
    the aquifer gone [monotonic s]; None: not yet."""

    t_coord_done: float | None = None
    t_agents_done: float | None = None


@dataclass(frozen=True)
class WatchStep:
    """What one pass of the wait loop does: end the hung workers and stop waiting, end the aquifer
    (nothing drives it any more), or stop waiting because no worker is left."""

    state: WatchState
    done: bool = False
    end_hung: bool = False
    end_aquifer: bool = False


def watch_step(
    state: WatchState,
    now_s: float,
    *,
    workers_alive: bool,
    coord_alive: bool,
    coord_returncode: int | None,
    agents_alive: bool,
    grace_s: float,
) -> WatchStep:
    """One pass of the launcher's wait loop.

    The run is over when no worker (agents, coordinator, aquifer) is alive. Once the
    coordinator ended with status 0 the agents and the aquifer end by themselves at
    ``RunEnd``; those still there ``grace_s`` later are hung and ended. Once neither
    an agent nor the coordinator is alive, the aquifer gets ``grace_s`` to finish
    its last step, then it is ended.
    """
    if not workers_alive:
        return WatchStep(state, done=True)
    if not coord_alive and coord_returncode == 0:
        t_coord_done = state.t_coord_done or now_s
        state = replace(state, t_coord_done=t_coord_done)
        if now_s - t_coord_done > grace_s:
            return WatchStep(state, done=True, end_hung=True)
    end_aquifer = False
    if not agents_alive and not coord_alive:
        t_agents_done = state.t_agents_done or now_s
        state = replace(state, t_agents_done=t_agents_done)
        end_aquifer = now_s - t_agents_done > grace_s
    return WatchStep(state, end_aquifer=end_aquifer)
