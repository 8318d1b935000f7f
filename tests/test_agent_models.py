"""The agent's cache of MPC models (agents.building_models.MODEL_CACHE_SIZE): a model dropped from the
cache and built again plans exactly as the one that was kept would have, so the cache's
size changes memory and CPU, never a plan."""

from __future__ import annotations

import numpy as np

from agents.ates_model import get_preset
from agents.building_models import MODEL_CACHE_SIZE, select_model
from agents.building_state import active_doublets
from agents.mpc import MpcController
from agents.process import BuildingAgent
from grid.protocol.scenario import load_scenario
from grid.runtime.bus import InProcessHub


def test_a_rebuilt_model_plans_exactly_as_the_kept_one():
    sc = load_scenario("city-100")
    params = get_preset(sc.mpc.preset)
    demand = 3.0 * np.sin(np.linspace(0.0, 6.0, sc.horizon))
    kept = MpcController(params, horizon=sc.horizon, mip_gap=sc.mpc.mip_gap)
    kept.solve(120.0, demand)  # used before: its SCIP model was solved and changed in place
    other = 0.5 * demand[::-1]
    again = kept.solve(80.0, other)
    fresh = MpcController(params, horizon=sc.horizon, mip_gap=sc.mpc.mip_gap).solve(80.0, other)
    for name in ("u_m3_per_h", "q_s_gj", "s_h", "s_n", "backup_gj"):
        np.testing.assert_array_equal(getattr(again, name), getattr(fresh, name), err_msg=name)


def test_the_agent_keeps_the_most_recently_used_models(monkeypatch):
    sc = load_scenario("smoke")
    agent = BuildingAgent(InProcessHub().session("b01"), sc, sc.building_ids[0], "run")
    built: list[float] = []

    class Fake:
        def __init__(self, params, **kwargs) -> None:
            self.params = params
            built.append(params.delta_t_aq_k)

    monkeypatch.setattr("agents.building_models.MpcController", Fake)
    assert active_doublets(agent.state, 0)  # smoke's buildings start with a doublet: dT is measured
    for dt in [1.5, 2.0, 1.5, 3.0, 1.5, 2.0]:  # the measured dT of each period
        monkeypatch.setattr("agents.building_models.measured_delta_t_k", lambda *a, dt=dt: dt)
        agent.state = select_model(agent.setup, agent.state, agent.models, 0)
        assert agent.state.model_params.delta_t_aq_k == dt and len(agent.models.controllers) <= MODEL_CACHE_SIZE
    # 1.5 and 2 built; 1.5 kept; 3 built (2, the least recently used, dropped); 1.5 kept; 2 built again
    assert built == [1.5, 2.0, 3.0, 2.0]
