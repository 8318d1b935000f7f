"""The agent's cache of MPC models (agents.building_models.MODEL_CACHE_SIZE): a model dropped from the
cache and built again plans exactly as the one that was kept would have, so the cache's
size changes memory and CPU, never a plan; a kept model set to another measured dT
(MpcController.retarget) plans as a model built at that dT."""

from __future__ import annotations

import numpy as np
import pytest

from agents.ates_model import get_preset
from agents.building_models import MODEL_CACHE_SIZE, select_model
from agents.building_state import active_doublets
from agents.mpc import CouplingTerms, MpcController, VolumeCap
from agents.plant import Doublet
from agents.process import BuildingAgent
from grid.errors import ConfigError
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


PLAN_FIELDS = ("u_m3_per_h", "q_s_gj", "s_h", "s_n", "q_th_gj", "backup_gj", "energy_in_gj", "electricity_gj")


def _assert_same_plan(got, want, mip_gap, binary_steps):
    """The same plan to the solver's tolerance (flows in m³/h and energies in GJ to 1e-3, the
    binary modes exactly, the cost within the MIP gap)."""
    for name in PLAN_FIELDS:
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=1e-5, atol=1e-3, err_msg=name)
    for name in ("s_h", "s_n"):
        np.testing.assert_array_equal(getattr(got, name)[:binary_steps], getattr(want, name)[:binary_steps], name)
    assert got.cost == pytest.approx(want.cost, rel=mip_gap)
    assert got.local_cost == pytest.approx(want.local_cost, rel=mip_gap)


@pytest.mark.parametrize("preset", ["physical", "paper2016"])
def test_a_model_set_to_another_dt_plans_as_one_built_at_that_dt(preset):
    """The measured dT is a parameter of the compiled MPC: solved, set to another dT and solved again,
    the kept model (its SCIP model changed in place, not rebuilt) gives the plan, the fixed-mode
    plan and the exported standard form of a model built at the new dT."""
    sc = load_scenario("city-100")
    base = get_preset(preset)
    N = 12
    if preset == "physical":  # demand in the pump's range, a coupling term and a binding volume cap
        demand = 150.0 * np.sin(np.linspace(0.0, 6.0, N))
        coupling = CouplingTerms(target_gj=np.full(N, -20.0), dual_gj=np.linspace(-5.0, 5.0, N), rho=0.05)
        cap = VolumeCap(first_year_steps=6, warm_left_m3=60_000.0, cold_left_m3=40_000.0, year_m3=200_000.0)
    else:
        demand = 3.0 * np.sin(np.linspace(0.0, 6.0, N))
        coupling = CouplingTerms(target_gj=np.full(N, 0.5), dual_gj=np.zeros(N), rho=0.5)
        cap = None
    q0, mip_gap = 40.0, sc.mpc.mip_gap
    at = {dt: base.replace(delta_t_aq_k=dt) for dt in (8.0, 3.5)}
    kept = MpcController(at[8.0], horizon=N, mip_gap=mip_gap)
    before = kept.solve(q0, demand, coupling, volume_cap=cap)
    a_before = kept._miqp.scip._state.A.copy()
    kept.retarget(at[3.5])
    assert kept.params == at[3.5] and kept._miqp.problem.is_dpp()
    again = kept.solve(q0, demand, coupling, volume_cap=cap)
    fresh_ctrl = MpcController(at[3.5], horizon=N, mip_gap=mip_gap)
    fresh = fresh_ctrl.solve(q0, demand, coupling, volume_cap=cap)
    assert kept._miqp.scip.builds == 1, "the kept SCIP model was changed in place"
    changed = kept._miqp.scip._state.A != a_before
    assert changed.nnz > 0, "the matrix coefficients of B were changed, not only sides and objective"
    assert not np.allclose(before.q_s_gj, again.q_s_gj), "the new dT changes the plan"
    nb = kept.binary_steps
    _assert_same_plan(again, fresh, mip_gap, nb)
    # exactly the plan of a fresh SCIP model of the same compiled problem (the fresh controller
    # above differs from it in the objective's scale, of its own first dT, only)
    unsolved = MpcController(at[8.0], horizon=N, mip_gap=mip_gap)
    unsolved.retarget(at[3.5])
    same = unsolved.solve(q0, demand, coupling, volume_cap=cap)
    for name in PLAN_FIELDS:
        np.testing.assert_array_equal(getattr(again, name), getattr(same, name), err_msg=name)
    # the fixed-mode QP (built on first use) and the standard form follow the dT as well
    modes = (again.s_h.round(), again.s_n.round())
    fixed = kept.solve(q0, demand, fixed_modes=modes)
    _assert_same_plan(fixed, fresh_ctrl.solve(q0, demand, fixed_modes=modes), 1e-6, N)
    kept.solve(q0, demand, volume_cap=cap)
    fresh_ctrl.solve(q0, demand, volume_cap=cap)
    got, want = kept.local_problem(), fresh_ctrl.local_problem()
    assert got.energy_per_flow_gj == want.energy_per_flow_gj == at[3.5].b_gj_h_per_m3
    for name in ("a_indptr", "a_indices", "n_eq", "n_leq", "soc_dims", "bool_cols", "bool_values", "flow_cols"):
        assert getattr(got, name) == getattr(want, name), name
    np.testing.assert_allclose(got.a_data, want.a_data, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got.b, want.b, rtol=1e-12, atol=1e-12)
    # the objective in the agent's cost units (each model keeps the scale of its first dT)
    np.testing.assert_allclose(
        np.asarray(got.c) * got.objective_scale, np.asarray(want.c) * want.objective_scale, rtol=1e-12, atol=1e-12
    )
    assert got.offset * got.objective_scale == pytest.approx(want.offset * want.objective_scale, rel=1e-12, abs=1e-12)
    # and back: the kept model set to its first dT again plans as it did
    kept.retarget(at[8.0])
    _assert_same_plan(kept.solve(q0, demand, coupling, volume_cap=cap), before, mip_gap, nb)
    assert kept._miqp.scip.builds == 1


def test_a_model_is_set_to_another_dt_only():
    p = get_preset("physical")
    ctrl = MpcController(p, horizon=4)
    for other in (p.replace(u_max_m3_per_h=2 * p.u_max_m3_per_h), p.replace(q_max_gj=1.0), get_preset("paper2016")):
        with pytest.raises(ConfigError):
            ctrl.retarget(other)
    assert ctrl.params == p


def test_the_agent_keeps_the_most_recently_used_models(monkeypatch):
    """A new measured dT sets the kept model of the building's doublets to it; a model is built only
    for a number of doublets none of the kept models has."""
    sc = load_scenario("smoke")
    built: list[tuple[int, float]] = []
    retargeted: list[float] = []

    class Fake:
        def __init__(self, params, **kwargs) -> None:
            self.params = params
            built.append((round(params.u_max_m3_per_h / 100.0), params.delta_t_aq_k))

        def retarget(self, params) -> None:
            self.params = params
            retargeted.append(params.delta_t_aq_k)

    monkeypatch.setattr("agents.building_models.MpcController", Fake)
    monkeypatch.setattr("agents.building_models.measured_delta_t_k", lambda *a: 1.5)
    agent = BuildingAgent(InProcessHub().session("b01"), sc, sc.building_ids[0], "run")
    assert active_doublets(agent.state, 0)  # smoke's buildings start with a doublet: dT is measured
    first = agent.state.doublets[0]
    assert agent.state.model_key == (1, 1.5) and agent.state.totals["model_rebuilds"] == 1
    for n, dt in [(1, 1.5), (1, 2.0), (1, 1.5), (2, 3.0), (1, 1.5), (3, 2.0), (2, 2.0), (2, 2.0)]:
        doublets = tuple(Doublet(f"{first.warm_well_id}_{i}", f"{first.cold_well_id}_{i}") for i in range(n - 1))
        agent.state = agent.state.replace(doublets=(first, *doublets))
        monkeypatch.setattr("agents.building_models.measured_delta_t_k", lambda *a, dt=dt: dt)
        agent.state = select_model(agent.setup, agent.state, agent.models, 0)
        assert agent.state.model_key == (n, dt) and agent.state.model_params.delta_t_aq_k == dt
        assert agent.models.controller(agent.state.model_key).params == agent.state.model_params
        assert len(agent.models.controllers) <= MODEL_CACHE_SIZE
    # 1 doublet built at the start, set to 2 K and back; 2 doublets built; 1 kept (still at 1.5 K);
    # 3 built (2, the least recently used, dropped); 2 built again (1 dropped); then nothing to do
    assert built == [(1, 1.5), (2, 3.0), (3, 2.0), (2, 2.0)]
    assert retargeted == [2.0, 1.5]
    assert agent.state.totals["model_rebuilds"] == 4
