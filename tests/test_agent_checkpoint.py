"""A restarted agent resumes its building's state from the checkpoint of its last applied period."""

from __future__ import annotations

import json
import tomllib

import pytest

from agents.building_checkpoint import checkpoint_path
from agents.process import BuildingAgent
from grid.errors import ConfigError
from grid.protocol import messages as m
from grid.protocol.scenario import parse_scenario, scenario_path
from grid.runtime.bus import InProcessHub
from grid.runtime.proc import StopFlag

pytestmark = pytest.mark.usefixtures("instant_tokens")  # agents on an in-process hub (conftest)

RUN = "ckpt"


def _scenario(periods: int):
    raw = tomllib.loads(scenario_path("smoke").read_text())
    raw["periods"] = periods
    return parse_scenario(raw)


class _KilledAfterPeriod2(BuildingAgent):
    """The same agent, its process ending (as if killed) once period 2 is applied."""

    def local_step(self) -> bool:
        return self.state.applied_through < 2 and super().local_step()


def _run_local(sc, stats_file, cls=BuildingAgent):
    """One agent under local control (its coordinator gone) on an in-process hub; its Applied messages."""
    hub = InProcessHub()
    coord = hub.session("coordinator")
    coord.declare_token(f"ates/{RUN}/coord/alive")
    agent = cls(hub.session("b01"), sc, "b01", RUN, stats_file=str(stats_file))
    agent.attach()
    coord.close()
    agent.run(StopFlag(), startup_timeout_s=5.0)
    return agent, [m.decode(p) for k, p in hub.trace if k.endswith("/applied")]


def test_a_restarted_agent_continues_where_it_stopped(tmp_path):
    stats = tmp_path / "proc" / "agent-b01.json"
    whole, applied_whole = _run_local(_scenario(6), tmp_path / "whole" / "agent-b01.json")
    first, applied_first = _run_local(_scenario(6), stats, _KilledAfterPeriod2)
    assert checkpoint_path(stats).is_file() and json.loads(checkpoint_path(stats).read_text())["applied_through"] == 2
    again, applied_again = _run_local(_scenario(6), stats)  # `python -m agents --id b01 ...` again
    assert again.resumed_from == 2
    assert [a.period for a in applied_again] == [3, 4, 5]  # never a period it applied before
    resumed = applied_first + applied_again
    assert [a.q_s_gj for a in resumed] == pytest.approx([a.q_s_gj for a in applied_whole], rel=1e-9, abs=1e-9)
    assert [a.u_m3_per_h for a in resumed] == pytest.approx([a.u_m3_per_h for a in applied_whole], abs=1e-9)
    # the run is finished: the same id and folder again is a new run, from the start
    fresh = BuildingAgent(InProcessHub().session("b01"), _scenario(6), "b01", RUN, stats_file=str(stats))
    assert fresh.resumed_from is None and fresh.state.applied_through == -1


def test_a_checkpoint_of_another_run_is_ignored_and_a_damaged_one_is_an_error(tmp_path):
    stats = tmp_path / "agent-b01.json"
    ckpt = checkpoint_path(stats)
    ckpt.write_text(json.dumps({"format": 1, "run_id": "other", "agent_id": "b01", "applied_through": 4}))
    agent = BuildingAgent(InProcessHub().session("b01"), _scenario(4), "b01", RUN, stats_file=str(stats))
    assert agent.resumed_from is None and agent.state.applied_through == -1
    ckpt.write_text(json.dumps({"format": 1, "run_id": RUN, "agent_id": "b01", "applied_through": "x"}))
    with pytest.raises(ConfigError, match="checkpoint"):
        BuildingAgent(InProcessHub().session("b01"), _scenario(4), "b01", RUN, stats_file=str(stats))
