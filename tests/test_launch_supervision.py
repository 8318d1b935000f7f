"""The launcher's decisions as pure functions: restarts, the end of the run, losses, the summary's reasons."""

from __future__ import annotations

from grid.launch import supervision as sv
from grid.launch.log_scan import LogScan
from grid.launch.losses import EXIT_STATUS, exit_status, run_losses
from grid.launch.summary import end_reason, lost_agents


def _restart(kind: str, t: float) -> dict:
    return sv.restart_entry(kind, kind, f"{kind}.1", 1, 3, 0, t, t)


def test_a_failed_recorder_is_restarted_until_it_failed_too_often_within_the_window():
    assert sv.restart_due("recorder", False, 1, [], 0.0, None)
    assert not sv.restart_due("recorder", False, 0, [], 0.0, None)  # it ended by itself
    assert not sv.restart_due("recorder", True, None, [], 0.0, None)
    recent = [_restart("recorder", 10.0 + k) for k in range(sv.MAX_RESTARTS)]
    assert not sv.restart_due("recorder", False, 1, recent, 20.0, None)
    assert sv.restart_due("recorder", False, 1, recent, 10.0 + sv.RESTART_WINDOW_S + 5, None)


def test_the_router_is_restarted_whatever_its_status_and_the_aquifer_not_once_the_run_is_given_up():
    assert sv.restart_due("router", False, 0, [], 0.0, None)
    assert sv.restart_due("aquifer", False, -9, [], 0.0, None)
    assert not sv.restart_due("aquifer", False, -9, [], 0.0, "router failed")


def test_a_second_aquifer_failure_soon_after_its_restart_ends_the_run():
    restarts = [_restart("aquifer", 100.0)]
    assert sv.aquifer_failed_again_after_s(restarts, 130.0) == 30.0
    assert sv.aquifer_failed_again_after_s(restarts, 100.0 + sv.AQUIFER_FAIL_WINDOW_S + 1) is None
    assert sv.aquifer_failed_again_after_s([], 130.0) is None


def test_a_restarted_service_is_back_once_its_token_is_seen():
    pending = {"recorder": _restart("recorder", 1.0), "aquifer": _restart("aquifer", 1.0)}
    tokens = {"recorder": "ates/r/recorder/alive", "aquifer": "ates/r/aquifer/alive"}
    assert sv.recovered(pending, {"ates/r/aquifer/alive"}, tokens) == ["aquifer"]


def test_the_watch_ends_hung_workers_after_the_grace_and_the_aquifer_once_nothing_drives_it():
    args = dict(workers_alive=True, coord_alive=False, coord_returncode=0, agents_alive=True, grace_s=10.0)
    step = sv.watch_step(sv.WatchState(), 100.0, **args)
    assert step.state.t_coord_done == 100.0 and not (step.done or step.end_hung)
    step = sv.watch_step(step.state, 111.0, **args)
    assert step.done and step.end_hung
    args = dict(workers_alive=True, coord_alive=False, coord_returncode=1, agents_alive=False, grace_s=10.0)
    step = sv.watch_step(sv.WatchState(), 100.0, **args)
    assert not step.end_aquifer and step.state.t_agents_done == 100.0
    assert sv.watch_step(step.state, 111.0, **args).end_aquifer
    assert sv.watch_step(sv.WatchState(), 0.0, **{**args, "workers_alive": False}).done


def test_losses_and_exit_status():
    scan = LogScan(recorded={"k": 2, "x": 1}, stepped={0}, applied={"b01": {0: False, 1: True}})
    coord = {"periods_completed": 2, "periods": [{"period": 0, "missing": ["b02"]}, {"period": 1}]}
    losses = run_losses(3, coord, scan, {"k": 3}, [])
    assert losses["ended_early"] == {"periods_completed": 2, "periods": 3}
    assert losses["periods_without_physics"]["periods"] == [1]
    assert losses["messages_lost"]["by_key"] == {"k": 1}
    assert losses["messages_unaccounted"]["by_key"] == {"x": 1}
    assert losses["periods_uncoordinated"]["by_agent"] == {"b01": [1], "b02": [0]}
    assert exit_status(losses, None) == EXIT_STATUS["ended_early"]
    assert exit_status(losses, 15) == 128 + 15
    assert exit_status({}, None) == 0


def test_end_reason_and_agents_lost_before_a_stop():
    assert end_reason({"end_reason": "stopped"}, 0, None, 2) == "interrupted by SIGINT"
    assert end_reason({}, -9, None, None) == "coordinator lost (exit status -9) after period 0"
    assert end_reason({"end_reason": "done"}, 0, "aquifer failed", None) == "aquifer failed"
    coord = {"lost_agents": [{"agent": "b01", "wall_time_ns": 5}, {"agent": "b02", "wall_time_ns": 50}]}
    assert [x["agent"] for x in lost_agents(coord, 10)] == ["b01"]
