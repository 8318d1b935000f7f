"""The scenario MPC (agents.scenario_mpc, mpc.mode = "scenario"; issue 24)."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from agents import ates_model as am
from agents.ates_model import get_preset
from agents.closed_loop import run_closed_loop
from agents.demand import paper_profile
from agents.mpc import MpcController
from agents.scenario_mpc import (
    MPC_MODES,
    ForecastErrorModel,
    ScenarioMpcController,
    ScenarioSpec,
    confidence,
    forecast_residuals,
    sample_size,
)
from grid.errors import ConfigError
from grid.protocol import scenario as schema
from grid.protocol.scenario import parse_scenario, scenario_path

pytestmark = pytest.mark.usefixtures("instant_tokens")  # agents on an in-process hub (conftest)

PHYSICAL = get_preset("physical")


def _demand(weeks: int) -> np.ndarray:
    return paper_profile(weeks, heat_peak_gj=480.0, surplus_peak_gj=360.0)


def test_the_modes_are_the_schemas():
    assert MPC_MODES == schema.MPC_MODES


def test_the_sample_size_bound_and_its_numbers():
    # Campi & Garatti with one support constraint: beta = (1 - eps)^S
    assert confidence(10, 0.25) == pytest.approx(0.75**10)
    assert confidence(10, 0.25) == pytest.approx(0.0563, abs=1e-4)
    assert sample_size(0.25, 0.1) == 9  # ln 0.1 / ln 0.75 = 8.004
    assert sample_size(0.2, 0.1) == 11  # ln 0.1 / ln 0.8 = 10.3
    assert sample_size(0.05, 1e-3) == 135
    # two support constraints: beta = (1 - eps)^S + S eps (1 - eps)^(S - 1)
    assert confidence(10, 0.25, 2) == pytest.approx(0.75**10 + 10 * 0.25 * 0.75**9)
    assert ScenarioSpec(10, 0.25, 0.1).required == 9


def test_s1_with_a_zero_error_model_is_the_deterministic_mpc():
    N = 8
    det = MpcController(PHYSICAL, N)
    sc = ScenarioMpcController(PHYSICAL, N, scenarios=1, error_model=ForecastErrorModel.zero(N), seed=5)
    assert sc.recourse_binary_steps == det.binary_steps
    d = _demand(40)
    q = 0.0
    for t in range(0, 30, 3):
        sc.new_period(t)
        a, b = det.solve(q, d[t : t + N]), sc.solve(q, d[t : t + N])
        for name in ("u_m3_per_h", "q_s_gj", "s_h", "s_n", "backup_gj", "energy_in_gj"):
            np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-9, atol=1e-9, err_msg=name)
        assert b.cost == pytest.approx(a.cost, rel=1e-9)
        assert b.local_cost == pytest.approx(a.local_cost, rel=1e-9)
        q = float(a.q_s_gj[1]) + 300.0 * np.sin(t)  # visit other states too


def test_identical_scenarios_with_binary_recourse_are_the_deterministic_mpc():
    """S = 3 copies of the forecast (zero errors): the shared first stage and the average change nothing."""
    N = 8
    det = MpcController(PHYSICAL, N, mip_gap=1e-9)
    sc = ScenarioMpcController(PHYSICAL, N, scenarios=3, recourse_binary_steps=det.binary_steps, mip_gap=1e-9)
    d = _demand(20)
    for t, q in ((0, 0.0), (5, 800.0), (12, -400.0)):
        a, b = det.solve(q, d[t : t + N]), sc.solve(q, d[t : t + N])
        assert b.cost == pytest.approx(a.cost, rel=1e-6)
        assert b.u_m3_per_h[0] == pytest.approx(a.u_m3_per_h[0], abs=1e-4)
        assert (b.s_h[0], b.s_n[0]) == (a.s_h[0], a.s_n[0])


def _delivered(params, u):
    """Heat (u < 0, through the heat pump) or cold (u > 0) the flow delivers [GJ, >= 0]."""
    e = am.aquifer_energy_gj(u, params)
    return np.where(e < 0, -params.alpha * e, e)


def test_the_shared_first_stage_holds_in_both_scenarios_where_the_plan_on_the_mean_does_not():
    """Heat demand 300 or 100 GJ this week (300 after): the plan on the mean (200) delivers more heat
    than scenario B can take; the scenario plan's shared first move fits both."""
    N = 4
    q0 = 1000.0  # warm energy in store
    a_dem = np.array([300.0, 300.0, 300.0, 300.0])
    b_dem = np.array([100.0, 300.0, 300.0, 300.0])
    mean = (a_dem + b_dem) / 2
    det = MpcController(PHYSICAL, N).solve(q0, mean)
    assert _delivered(PHYSICAL, det.u_m3_per_h[:1])[0] > b_dem[0] + 50.0  # B's no-over-delivery bound broken

    sc = ScenarioMpcController(PHYSICAL, N, scenarios=2)
    sc.set_errors(np.stack([a_dem - mean, b_dem - mean]))
    plan = sc.solve(q0, mean)
    assert sc.last is not None
    p = PHYSICAL
    for dem, sp in zip((a_dem, b_dem), sc.last.plans):
        np.testing.assert_allclose(sp.demand_gj, dem)
        assert sp.u_m3_per_h[0] == pytest.approx(plan.u_m3_per_h[0], abs=1e-6)  # shared
        # (4e) and the demand's bound in every step of every scenario, (4d) on its trajectory
        assert np.all(sp.u_m3_per_h >= p.u_min_m3_per_h - 1e-6) and np.all(sp.u_m3_per_h <= p.u_max_m3_per_h + 1e-6)
        assert np.all(_delivered(p, sp.u_m3_per_h) <= np.abs(dem) + 1e-4)
        assert np.all(sp.q_s_gj >= p.q_min_gj - 1e-6) and np.all(sp.q_s_gj <= p.q_max_gj + 1e-6)
    first = _delivered(p, plan.u_m3_per_h[:1])[0]
    assert first <= b_dem[0] + 1e-4
    assert first > 0.5 * b_dem[0]  # it still serves what both scenarios take
    # the expected plan: shared first stage, then the scenarios' mean
    np.testing.assert_allclose(
        plan.u_m3_per_h[1:], np.mean([x.u_m3_per_h[1:] for x in sc.last.plans], axis=0), atol=1e-9
    )
    np.testing.assert_allclose(plan.q_s_gj, am.simulate(q0, plan.u_m3_per_h, p))


def test_a_scenario_model_set_to_another_dt_plans_as_one_built_at_that_dt():
    """retarget sets the deterministic model and every scenario copy to the new dT (B a parameter):
    the kept scenario MIQP, its SCIP model changed in place, plans as one built at that dT."""
    N = 6
    at = {dt: PHYSICAL.replace(delta_t_aq_k=dt) for dt in (8.0, 4.0)}
    d = 150.0 * np.sin(np.linspace(0.0, 4.0, N))
    errors = np.stack([np.full(N, 20.0), np.full(N, -20.0)])
    kept = ScenarioMpcController(at[8.0], N, scenarios=2)
    kept.set_errors(errors)
    before = kept.solve(300.0, d)
    kept.retarget(at[4.0])
    assert kept.params == kept.nominal.params == at[4.0]
    assert all(part.params == at[4.0] for part in kept.parts)
    again = kept.solve(300.0, d)
    fresh = ScenarioMpcController(at[4.0], N, scenarios=2)
    fresh.set_errors(errors)
    want = fresh.solve(300.0, d)
    assert kept._joint.scip.builds == 1
    assert not np.allclose(before.q_s_gj, again.q_s_gj)
    for name in ("u_m3_per_h", "q_s_gj", "energy_in_gj", "backup_gj"):
        np.testing.assert_allclose(getattr(again, name), getattr(want, name), rtol=1e-5, atol=1e-3, err_msg=name)
    assert again.cost == pytest.approx(want.cost, rel=kept.mip_gap)
    assert kept.local_problem().energy_per_flow_gj == at[4.0].b_gj_h_per_m3


@pytest.mark.parametrize(
    "kwargs, key, text",
    [
        (dict(scenarios=0), "mpc.scenarios", "allowed range [1, 100]"),
        (dict(scenarios=101), "mpc.scenarios", "allowed range [1, 100]"),
        (dict(scenarios=2.0), "mpc.scenarios", "allowed range [1, 100]"),
        (dict(epsilon=0.0), "mpc.epsilon", "allowed range (0, 0.5]"),
        (dict(epsilon=0.6), "mpc.epsilon", "allowed range (0, 0.5]"),
        (dict(epsilon=float("nan")), "mpc.epsilon", "finite"),
        (dict(beta=0.0), "mpc.beta", "allowed range (0, 0.5]"),
    ],
)
def test_scenario_keys_out_of_range_are_named(kwargs, key, text):
    with pytest.raises(ConfigError) as err:
        ScenarioMpcController(PHYSICAL, 4, **kwargs)
    assert err.value.field == key
    assert str(err.value).startswith(f"{key} = {kwargs[next(iter(kwargs))]!r}")
    assert text in str(err.value)


@pytest.mark.parametrize(
    "mpc, message",
    [
        (dict(mode="scenario", scenarios=5), "mpc.scenarios = 5: allowed range [9, 100]"),
        (dict(mode="scenario", scenarios=8, epsilon=0.25, beta=0.1), "mpc.scenarios = 8: allowed range [9, 100]"),
        (dict(scenarios=0), "mpc.scenarios = 0: allowed range [1, 100]"),
        (dict(scenarios=101), "mpc.scenarios = 101: allowed range [1, 100]"),
        (dict(epsilon=0.7), "mpc.epsilon = 0.7: allowed range (0, 0.5]"),
        (dict(epsilon=0), "mpc.epsilon = 0: allowed range (0, 0.5]"),
        (dict(beta=0.9), "mpc.beta = 0.9: allowed range (0, 0.5]"),
        (dict(mode="stochastic"), "mpc.mode = 'stochastic': one of deterministic, scenario"),
    ],
)
def test_a_scenario_file_with_scenario_keys_out_of_range_is_a_config_error(mpc, message):
    raw = tomllib.loads(scenario_path("smoke").read_text())
    raw["mpc"] = dict(raw["mpc"], **mpc)
    with pytest.raises(ConfigError) as err:
        parse_scenario(raw)
    assert str(err.value).startswith(message)


def test_a_scenario_file_at_the_bound_is_accepted():
    raw = tomllib.loads(scenario_path("smoke").read_text())
    raw["mpc"] = dict(raw["mpc"], mode="scenario", scenarios=9)
    sc = parse_scenario(raw)
    assert sc.mpc.mode == "scenario" and sc.mpc.scenarios == 9


def test_the_paper_preset_refuses_the_scenario_mode():
    with pytest.raises(ConfigError) as err:
        ScenarioMpcController(get_preset("paper2016"), 4)
    assert err.value.field == "mpc.mode"


def test_no_nan_reaches_the_solver():
    N = 4
    sc = ScenarioMpcController(PHYSICAL, N, scenarios=2)
    with pytest.raises(ConfigError):
        sc.set_errors(np.array([[0.0, np.nan, 0.0, 0.0], [0.0] * 4]))
    with pytest.raises(ConfigError):
        sc.set_errors(np.zeros((3, N)))  # not S x N
    with pytest.raises(ConfigError):
        sc.solve(0.0, [1.0, np.inf, 1.0, 1.0])
    with pytest.raises(ConfigError):
        ForecastErrorModel(np.array([1.0, np.nan, 1.0, 1.0]))
    with pytest.raises(ConfigError):
        ForecastErrorModel.fit([np.array([1.0, np.nan])], N)


def test_the_error_model_fits_residuals_and_draws_from_the_seed():
    rng = np.random.default_rng(1)
    N = 6
    true = ForecastErrorModel(np.linspace(20.0, 60.0, N), 0.6)
    res = list(true.sample(rng, 4000))
    fit = ForecastErrorModel.fit(res, N)
    np.testing.assert_allclose(fit.sigma_gj, true.sigma_gj, rtol=0.05)
    assert fit.phi == pytest.approx(0.6, abs=0.05)
    # short residual rows (forecasts whose later weeks lie ahead) and leads without enough of them
    short = ForecastErrorModel.fit([np.array([3.0, 4.0]), np.array([-3.0])], N)
    np.testing.assert_allclose(short.sigma_gj, [3.0] * N)
    np.testing.assert_array_equal(ForecastErrorModel.fit([], N).sigma_gj, np.zeros(N))

    sc = ScenarioMpcController(PHYSICAL, N, scenarios=4, error_model=true, seed=9)
    e5 = sc.new_period(5).copy()
    assert e5.shape == (4, N) and np.all(np.isfinite(e5)) and np.any(e5 != 0)
    np.testing.assert_array_equal(sc.new_period(5), e5)  # every round of a period draws the same
    assert not np.allclose(sc.new_period(6), e5)
    other = ScenarioMpcController(PHYSICAL, N, scenarios=4, error_model=true, seed=10)
    assert not np.allclose(other.new_period(5), e5)
    zero = ScenarioMpcController(PHYSICAL, N, scenarios=4, seed=9)
    np.testing.assert_array_equal(zero.new_period(5), np.zeros((4, N)))


def test_forecast_residuals_read_only_the_past():
    actual = np.arange(20.0)
    forecast = lambda k: np.full(5, 100.0)  # noqa: E731
    res = forecast_residuals(forecast, actual, 3, lookback=52)
    assert [r.size for r in res] == [3, 2, 1]
    np.testing.assert_array_equal(res[0], actual[0:3] - 100.0)
    assert forecast_residuals(forecast, actual, 0) == []
    assert len(forecast_residuals(forecast, actual, 10, lookback=4)) == 4


def test_the_scenario_mpc_in_closed_loop_never_over_delivers_more_than_the_mpc_on_the_forecast():
    N, weeks = 6, 12
    d = _demand(weeks + N)
    clim = d * 0.85  # a forecast that overestimates nothing and underestimates heat and surplus
    from agents.forecast import ForecastSpec

    spec = ForecastSpec("climatology")
    em = ForecastErrorModel(np.full(N, 40.0), 0.5)
    sc = ScenarioMpcController(PHYSICAL, N, scenarios=3, error_model=em, seed=2)
    r = run_closed_loop(PHYSICAL, d, weeks, horizon=N, controller=sc, forecast=spec, climatology_gj=clim)
    assert not any(s.startswith("fallback") for s in r.status)
    det = run_closed_loop(PHYSICAL, d, weeks, horizon=N, forecast=spec, climatology_gj=clim)
    over_s = np.abs(r.q_th_gj) - r.delivered_gj
    over_d = np.abs(det.q_th_gj) - det.delivered_gj
    assert over_s.sum() <= over_d.sum() + 1e-6


def test_the_agent_plans_on_scenarios_fitted_to_its_own_residuals(tmp_path):
    from agents.building_models import draw_scenarios
    from agents.process import BuildingAgent
    from grid.runtime.bus import InProcessHub
    from grid.runtime.proc import StopFlag

    raw = tomllib.loads(scenario_path("smoke").read_text())
    raw["periods"] = 4
    raw["mpc"] = dict(raw["mpc"], forecast="climatology", mode="scenario", scenarios=3, epsilon=0.5, beta=0.5)
    sc = parse_scenario(raw)
    hub = InProcessHub()
    coord = hub.session("coordinator")
    coord.declare_token("ates/sc/coord/alive")
    agent = BuildingAgent(hub.session("b01"), sc, "b01", "sc", stats_file=str(tmp_path / "agent-b01.json"))
    assert isinstance(agent.ctrl, ScenarioMpcController)
    agent.attach()
    coord.close()
    agent.run(StopFlag(), startup_timeout_s=5.0)
    assert agent.state.applied_through == 3 and agent.state.solve_failures == 0
    # at period 3 three forecasts' residuals are known: the draws are not zero, and the same again
    draw_scenarios(agent.setup, agent.ctrl, agent.models, 3)
    e3 = agent.ctrl.errors.copy()
    assert np.any(e3 != 0)
    agent.models.error_model_of = None
    draw_scenarios(agent.setup, agent.ctrl, agent.models, 3)
    np.testing.assert_array_equal(agent.ctrl.errors, e3)
    draw_scenarios(agent.setup, agent.ctrl, agent.models, 0)
    np.testing.assert_array_equal(agent.ctrl.errors, 0.0)  # nothing measured yet: the forecast alone


def test_scenario_agents_coordinate_with_admm_to_a_binding_limit():
    """Three summer buildings plan on scenarios; ADMM (coupling terms on every scenario, the fixed-mode
    finish, the shipped local problems) meets a binding interaction limit as with deterministic agents."""
    from agents.period_building import PeriodBuilding
    from coordinator.admm import AdmmCoordination, AdmmSettings
    from coordinator.arrays import interaction_from_pairs
    from grid.launch.inprocess import coordinated_period
    from tests.test_admm import BINDING, G_PAIRS, IDS, N

    agents = []
    for i, a in enumerate(IDS):
        ctrl = ScenarioMpcController(
            PHYSICAL, N, scenarios=3, error_model=ForecastErrorModel(np.full(N, 40.0), 0.5), seed=i
        )
        ctrl.new_period(0)
        agents.append(PeriodBuilding(a, -np.linspace(500.0, 200.0, 30) * (1 + 0.2 * i), horizon=N, ctrl=ctrl))
    run = coordinated_period(
        AdmmCoordination(AdmmSettings(rho=0.005)), 0, agents, BINDING, interaction_from_pairs(IDS, G_PAIRS)
    )
    out, rounds, plans = run.decision, run.rounds, run.last_plans
    assert out.coupling_feasible
    assert rounds >= 1
    assert not any(p.status.startswith("fallback") for p in plans.values())
    for a in agents:  # each plan: the shared first stage and the scenarios' mean after it
        assert a.ctrl.last is not None
        assert len(a.ctrl.last.plans) == 3


def test_the_scenario_files_sample_size_is_the_controllers():
    raw = tomllib.loads(scenario_path("smoke").read_text())
    for eps in (0.01, 0.05, 0.1, 0.2, 0.25, 0.3, 0.5):
        for beta in (1e-3, 0.01, 0.05, 0.1, 0.5):
            need = sample_size(eps, beta)
            if need > 100:
                continue
            raw["mpc"] = dict(raw["mpc"], mode="scenario", scenarios=need, epsilon=eps, beta=beta)
            assert parse_scenario(raw).mpc.scenarios == need
            if need > 1:
                raw["mpc"]["scenarios"] = need - 1
                with pytest.raises(ConfigError, match=f"allowed range \\[{need}, 100\\]"):
                    parse_scenario(raw)


def test_a_scenario_file_refuses_the_scenario_mode_with_the_paper_preset():
    raw = tomllib.loads(scenario_path("smoke").read_text())
    raw["mpc"] = dict(raw["mpc"], mode="scenario", preset="paper2016")
    with pytest.raises(ConfigError) as err:
        parse_scenario(raw)
    assert str(err.value).startswith("mpc.mode = 'scenario': 'deterministic' with mpc.preset = 'paper2016'")


def test_a_model_compiled_in_the_background_plans_deterministically_in_its_first_period_only():
    N = 6
    d = _demand(20)
    em = ForecastErrorModel(np.full(N, 60.0), 0.5)
    det = MpcController(PHYSICAL, N)
    sc = ScenarioMpcController(PHYSICAL, N, scenarios=3, error_model=em, seed=4, background_compile=True)
    ref = ScenarioMpcController(PHYSICAL, N, scenarios=3, error_model=em, seed=4)
    sc.new_period(7)
    assert sc.compiling_period
    for _rnd in range(2):  # every round of the first period: the deterministic MPC's plan
        a, b = det.solve(100.0, d[7 : 7 + N]), sc.solve(100.0, d[7 : 7 + N])
        np.testing.assert_array_equal(b.u_m3_per_h, a.u_m3_per_h)
        assert sc.last is None
    sc.new_period(8)
    ref.new_period(8)
    assert not sc.compiling_period
    b, c = sc.solve(100.0, d[8 : 8 + N]), ref.solve(100.0, d[8 : 8 + N])
    assert sc.last is not None and sc._compiler is not None and not sc._compiler.is_alive()
    np.testing.assert_allclose(b.u_m3_per_h, c.u_m3_per_h, atol=1e-6)
    assert b.cost == pytest.approx(c.cost, rel=1e-9)
