"""Forecasts instead of foresight (mpc.forecast): the MPC plans on a forecast, the plant serves the actual demand.

* the blend's weighting, by hand; no kind but "perfect" reads the demand from period t on;
* the climatology is the demand model's expectation (Monte Carlo over the seeds);
* a forecast below the actual demand is met by the backup, not by magic: delivered + backup =
  actual, and the unforeseen part is counted (closed loop and the coupled plant);
* "perfect" is today's behaviour; NaN never reaches a solver; the scenario key and its defaults.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents import demand as dm
from agents.ates_model import get_preset
from agents.closed_loop import run_closed_loop
from agents.forecast import (
    FORECAST_KINDS,
    PERFECT,
    ForecastSpec,
    blend_weights,
    forecast_window,
    persistence_anomaly_gj,
    unforeseen_gj,
)
from agents.plant import Doublet, apply_flow
from grid.errors import ConfigError
from grid.protocol import scenario as scn
from grid.protocol.scenario import load_scenario

pytestmark = pytest.mark.usefixtures("instant_tokens")  # agents on an in-process hub (conftest)


def test_blend_weighting_by_hand():
    clim = np.array([10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0])
    actual = np.array([12.0, 26.0, 27.0, 99.0, 99.0, 99.0, 99.0])
    tau = 2.0
    # t = 3, memory 2: anomaly = mean(26 - 20, 27 - 30) = 1.5; leads 1, 2, 3
    f = forecast_window(ForecastSpec("blend", tau, 2), 3, 3, actual_gj=actual, climatology_gj=clim)
    want = [40.0 + math.exp(-1 / tau) * 1.5, 50.0 + math.exp(-2 / tau) * 1.5, 60.0 + math.exp(-3 / tau) * 1.5]
    np.testing.assert_allclose(f, want, rtol=0, atol=1e-12)
    # memory 1: the last period's anomaly only (27 - 30 = -3)
    f1 = forecast_window(ForecastSpec("blend", tau, 1), 3, 2, actual_gj=actual, climatology_gj=clim)
    np.testing.assert_allclose(f1, [40.0 - 3.0 * math.exp(-0.5), 50.0 - 3.0 * math.exp(-1.0)])
    # no history at period 0: climatology; memory longer than the history: what there is
    np.testing.assert_array_equal(
        forecast_window(ForecastSpec("blend"), 0, 3, actual_gj=actual, climatology_gj=clim), clim[:3]
    )
    assert persistence_anomaly_gj(actual[:1], clim, 5) == pytest.approx(2.0)
    np.testing.assert_allclose(blend_weights(3, 1.0), np.exp([-1.0, -2.0, -3.0]))


@pytest.mark.parametrize("kind", ["climatology", "blend"])
def test_no_kind_but_perfect_reads_the_demand_from_period_t_on(kind):
    rng = np.random.default_rng(0)
    clim = rng.normal(0, 100, 40)
    actual = clim + rng.normal(0, 30, 40)
    spec = ForecastSpec(kind, 3.0, 2)
    f = forecast_window(spec, 10, 12, actual_gj=actual, climatology_gj=clim)
    changed = actual.copy()
    changed[10:] += 1e4
    np.testing.assert_array_equal(forecast_window(spec, 10, 12, actual_gj=changed, climatology_gj=clim), f)
    assert not np.allclose(forecast_window(PERFECT, 10, 12, actual_gj=changed), actual[10:22])


def test_perfect_is_the_actual_demand_window():
    actual = np.arange(20.0) - 7.0
    np.testing.assert_array_equal(forecast_window(PERFECT, 4, 6, actual_gj=actual), actual[4:10])


def test_degree_day_climatology_is_the_models_expectation():
    weeks, start = 52, 10
    kw = dict(heat_gj_per_kd=8.0, cool_gj_per_kd=110.0, heating_base_c=14.0, cooling_base_c=16.0)
    clim = dm.expected_degree_day_demand(weeks, start_week=start, noise_k=1.5, **kw)
    draws = []
    for seed in range(400):
        temp = dm.synthetic_outdoor_temperature_c(weeks + start, noise_k=1.5, seed=seed)[start:]
        draws.append(dm.degree_day_demand(temp, noise_rel=0.05, seed=1000 + seed, **kw))
    mean = np.mean(draws, axis=0)
    # within 4 standard errors of the Monte Carlo mean, week by week
    se = np.std(draws, axis=0) / math.sqrt(len(draws))
    assert np.all(np.abs(mean - clim) <= 4 * se + 1e-9)
    # the degree days of the mean temperature miss the noise's crossings of the cooling base
    hdd, cdd = dm.degree_days(dm.seasonal_mean_temperature_c(weeks + start)[start:])
    naive = 8.0 * hdd - 110.0 * cdd
    assert np.abs(mean - naive).mean() > 3 * np.abs(mean - clim).mean()


def test_a_forecast_below_the_demand_is_met_by_the_backup_in_closed_loop():
    params = get_preset("physical")
    weeks, n = 8, 4
    actual = np.concatenate([np.full(6, 300.0), np.full(6, -400.0)])  # heat, then surplus to store
    clim = 0.5 * actual  # the forecast sees half the demand
    res = run_closed_loop(
        params, actual, weeks, horizon=n, forecast=ForecastSpec("climatology"), climatology_gj=clim, q_s0_gj=2000.0
    )
    backup = np.abs(res.backup_gj)
    np.testing.assert_allclose(res.delivered_gj + backup, np.abs(actual[:weeks]), rtol=0, atol=1e-6)
    np.testing.assert_allclose(res.forecast_gj, clim[:weeks])
    unforeseen = np.abs(actual[:weeks]) - np.abs(clim[:weeks])
    np.testing.assert_allclose(res.unplanned_backup_gj, np.minimum(backup, unforeseen), atol=1e-9)
    assert res.unplanned_backup_gj.sum() > 0.25 * unforeseen.sum()  # the ATES ran on the forecast
    s = res.summary()
    assert s["forecast"] == "climatology"
    assert s["forecast_error_gj"] == pytest.approx(float(np.sum(np.abs(actual[:weeks] - clim[:weeks]))))
    assert s["unplanned_backup_gj"] == pytest.approx(float(res.unplanned_backup_gj.sum()))
    # with perfect foresight the same loop leaves nothing unforeseen
    perfect = run_closed_loop(params, actual, weeks, horizon=n, q_s0_gj=2000.0)
    assert perfect.unplanned_backup_gj.sum() == 0.0
    assert np.abs(perfect.backup_gj).sum() < backup.sum()


def test_the_coupled_plant_serves_the_actual_demand_with_the_planned_flow():
    params = get_preset("physical")
    db = [Doublet("b01-warm", "b01-cold")]
    kw = dict(doublets=db, well_temps_c={"b01-warm": 16.0, "b01-cold": 8.0}, warm_inj_c=16.0, cold_inj_c=8.0)
    kw["ambient_c"] = 12.0
    # a flow that serves about 60 % of the actual heat demand (what a low forecast planned)
    actual = 300.0
    probe = apply_flow(params, 1000.0, -50.0, 1e6, **kw)
    u = -50.0 * 0.6 * actual / probe.delivered_heat_gj
    out = apply_flow(params, 1000.0, u, actual, **kw)
    assert out.delivered_heat_gj == pytest.approx(0.6 * actual)
    assert out.delivered_heat_gj + out.backup_gj + out.unmet_gj == pytest.approx(actual)
    assert out.u_m3_per_h == pytest.approx(u)  # never more flow than accepted
    assert unforeseen_gj(actual, 0.6 * actual) == pytest.approx(out.backup_gj)


def test_unforeseen_demand():
    assert unforeseen_gj(100.0, 60.0) == pytest.approx(40.0)
    assert unforeseen_gj(100.0, 160.0) == 0.0
    assert unforeseen_gj(-50.0, 20.0) == 50.0  # forecast the wrong way: all of it unforeseen
    assert unforeseen_gj(-50.0, 0.0) == 50.0
    assert unforeseen_gj(0.0, 30.0) == 0.0


def test_nan_never_reaches_a_solver():
    clim = np.array([1.0, math.nan, 3.0])
    with pytest.raises(ConfigError, match="forecast_gj"):
        forecast_window(ForecastSpec("climatology"), 0, 3, actual_gj=np.zeros(3), climatology_gj=clim)
    with pytest.raises(ConfigError, match="forecast history_gj"):
        forecast_window(ForecastSpec("blend"), 2, 1, actual_gj=[1.0, math.nan, 0.0], climatology_gj=np.zeros(3))
    with pytest.raises(ConfigError, match="forecast length"):
        forecast_window(ForecastSpec("climatology"), 1, 3, actual_gj=np.zeros(3), climatology_gj=np.zeros(3))
    with pytest.raises(ConfigError, match="climatology_gj"):
        forecast_window(ForecastSpec("blend"), 0, 1, actual_gj=np.zeros(3))


def test_spec_errors_name_key_value_and_range():
    with pytest.raises(ConfigError, match="mpc.forecast = 'magic': one of perfect, climatology, blend"):
        ForecastSpec("magic")
    with pytest.raises(ConfigError, match=r"mpc.forecast_tau_periods = 0.0: allowed range \(0, inf"):
        ForecastSpec("blend", 0.0)
    with pytest.raises(ConfigError, match="mpc.forecast_memory_periods = 0"):
        ForecastSpec("blend", 2.0, 0)


def test_scenario_key_and_defaults(tmp_path):
    assert scn.FORECAST_KINDS == FORECAST_KINDS
    bad = tmp_path / "bad.toml"
    bad.write_text('[mpc]\nforecast = "magic"\n')
    with pytest.raises(ConfigError, match="mpc.forecast = 'magic': one of perfect, climatology, blend"):
        load_scenario(str(bad))
    bad.write_text("[mpc]\nforecast_tau_periods = -1.0\n")
    with pytest.raises(ConfigError, match=r"mpc.forecast_tau_periods = -1.0: allowed range \(0, 520\]"):
        load_scenario(str(bad))
    # the schema's default keeps today's behaviour; the city scenarios choose the blend explicitly
    for name in ("smoke", "binding", "secure"):
        assert load_scenario(name).mpc.forecast == "perfect"
    for name in ("default", "city-smoke", "city-d2.25", "city-d2.75", "city-d3", "city-100", "city-degree-day"):
        sc = load_scenario(name)
        assert (sc.mpc.forecast, sc.mpc.forecast_tau_periods, sc.mpc.forecast_memory_periods) == ("blend", 2.0, 1)
    for name in ("city-dense", "city-dense-predicted"):
        assert load_scenario(name).mpc.forecast == "blend"


def test_the_agents_climatology_and_forecast():
    from agents.building_demand import building_climatology, building_demand

    sc = load_scenario("city-smoke")
    site = sc.sites[0]
    actual = building_demand(sc, site)[0]
    clim = building_climatology(sc, site)
    assert clim.shape == actual.shape and np.all(np.isfinite(clim))
    # the same seasons, not the same weeks
    assert np.corrcoef(actual, clim)[0, 1] > 0.8
    assert not np.allclose(actual, clim)


def _agent_run(tmp_path, forecast: str, periods: int = 4):
    """One smoke-scenario agent under local control (in-process hub) with ``mpc.forecast``; its plans and applieds."""
    import tomllib

    from agents.process import BuildingAgent
    from grid.protocol import messages as m
    from grid.protocol.scenario import parse_scenario, scenario_path
    from grid.runtime.bus import InProcessHub
    from grid.runtime.proc import StopFlag

    raw = tomllib.loads(scenario_path("smoke").read_text())
    raw["periods"] = periods
    raw["mpc"]["forecast"] = forecast
    sc = parse_scenario(raw)
    run = "fc"
    hub = InProcessHub()
    coord = hub.session("coordinator")
    coord.declare_token(f"ates/{run}/coord/alive")
    agent = BuildingAgent(hub.session("b01"), sc, "b01", run, stats_file=str(tmp_path / forecast / "agent-b01.json"))
    agent.attach()
    coord.close()
    agent.run(StopFlag(), startup_timeout_s=5.0)
    msgs = [m.decode(p) for k, p in hub.trace if k.endswith("/plan") or k.endswith("/applied")]
    return sc, agent, [x for x in msgs if isinstance(x, m.Plan)], [x for x in msgs if isinstance(x, m.Applied)]


def test_the_agent_plans_on_the_forecast_and_its_plant_serves_the_actual_demand(tmp_path):
    from agents.building_demand import building_climatology, building_demand

    sc, agent, plans, applied = _agent_run(tmp_path, "climatology")
    actual = building_demand(sc, sc.site("b01"))[0]
    clim = building_climatology(sc, sc.site("b01"))
    assert plans and len(applied) == 4
    for p in plans:  # the MPC saw the climatology only
        np.testing.assert_allclose(p.forecast_gj, clim[p.period : p.period + sc.horizon])
        assert p.demand_gj == p.forecast_gj
    for a in applied:  # the plant served the actual demand, the backup what the flow did not
        assert a.demand_gj == pytest.approx(actual[a.period])
        assert a.forecast_gj == pytest.approx(clim[a.period])
        served = a.delivered_heat_gj + a.delivered_cold_gj
        assert served + a.backup_gj + a.unmet_gj == pytest.approx(abs(a.demand_gj))
        assert a.unplanned_backup_gj == pytest.approx(min(a.backup_gj, unforeseen_gj(a.demand_gj, a.forecast_gj)))
    assert agent.state.totals["forecast_error_gj"] == pytest.approx(
        sum(abs(a.demand_gj - a.forecast_gj) for a in applied)
    )
    assert agent.state.totals["forecast_error_gj"] > 0


def test_perfect_foresight_is_todays_agent(tmp_path):
    from agents.building_demand import building_demand

    sc, agent, plans, applied = _agent_run(tmp_path, "perfect")
    assert agent.setup.climatology_gj is None
    actual = building_demand(sc, sc.site("b01"))[0]
    for p in plans:  # exactly the actual demand of the horizon, as before forecasts
        assert p.forecast_gj == p.demand_gj == [float(x) for x in actual[p.period : p.period + sc.horizon]]
    assert all(a.forecast_gj == a.demand_gj and a.unplanned_backup_gj == 0.0 for a in applied)
