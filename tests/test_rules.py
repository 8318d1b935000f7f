"""The Dutch ATES rules in the model: the 25 °C injection limit, the permits' yearly volume and each
system's energy balance over 5 years from its first injection (docs/city.md), and summary.json's
``rules`` block that counts their violations."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from agents.ates_model import PHYSICAL
from agents.plant import Doublet, check_injection_temps, injection_temp_violations, plant_step
from grid import physics
from grid.errors import ConfigError
from grid.protocol import messages as m
from grid.protocol.scenario import parse_scenario
from grid.record.kpis import COLUMNS, kpi_rows, write_kpis
from grid.record.rules import rules_figures, system_balance
from grid.record.trace import Trace

D1 = Doublet("b-warm", "b-cold")


# --------------------------------------------------------------------------- the 25 °C injection limit


def test_the_limit_is_25_c_by_default():
    sc = parse_scenario({})
    assert sc.aquifer.max_injection_temp_c == physics.MAX_INJECTION_TEMP_C == 25.0


def test_a_scenario_that_would_inject_above_the_limit_is_refused_naming_key_value_and_range():
    with pytest.raises(ConfigError) as err:
        parse_scenario({"aquifer": {"warm_injection_temp_c": 26.0}})
    text = str(err.value)
    assert "aquifer.warm_injection_temp_c" in text and "26" in text and "(12, 25]" in text
    # at the limit it loads; a stricter limit refuses the default 16 °C
    assert parse_scenario({"aquifer": {"warm_injection_temp_c": 25.0}}).aquifer.warm_injection_temp_c == 25.0
    with pytest.raises(ConfigError, match=r"aquifer.warm_injection_temp_c = 16.0: allowed range \(12, 15\]"):
        parse_scenario({"aquifer": {"max_injection_temp_c": 15.0}})


def test_the_agents_check_refuses_injection_temperatures_above_the_limit():
    check_injection_temps(16.0, 8.0, 25.0)
    with pytest.raises(ConfigError, match=r"aquifer.warm_injection_temp_c = 30.0: allowed range \[0, 25\]"):
        check_injection_temps(30.0, 8.0, 25.0)


def test_the_plant_counts_every_well_injecting_above_the_limit():
    kw = dict(cold_inj_c=8.0, ambient_c=12.0)
    # cooling: the warm well injects at warm_inj_c
    hot = plant_step(PHYSICAL, [D1], 0.0, 60.0, -300.0, {"b-cold": 9.0}, warm_inj_c=30.0, **kw)
    assert hot.u_m3_per_h > 0 and hot.injection_temp_violations == 1
    ok = plant_step(PHYSICAL, [D1], 0.0, 60.0, -300.0, {"b-cold": 9.0}, warm_inj_c=16.0, **kw)
    assert ok.u_m3_per_h > 0 and ok.injection_temp_violations == 0
    # a stricter limit counts the 16 °C injection; heating injects cold water, below any limit
    strict = plant_step(
        PHYSICAL, [D1], 0.0, 60.0, -300.0, {"b-cold": 9.0}, warm_inj_c=16.0, max_injection_temp_c=15.0, **kw
    )
    assert strict.injection_temp_violations == 1
    heat = plant_step(PHYSICAL, [D1], 0.0, -60.0, 500.0, {"b-warm": 16.0}, warm_inj_c=30.0, **kw)
    assert heat.u_m3_per_h < 0 and heat.injection_temp_violations == 0
    # an extracting well's inj_temp_c is not an injection
    wells = [m.WellFlow(well_id="w", kind="warm", flow_m3_per_h=-10.0, inj_temp_c=40.0)]
    assert injection_temp_violations(wells, 25.0) == 0


# --------------------------------------------------------------------------- the energy balance per system


def test_system_balance_by_hand_on_a_small_history():
    # first injection in period 2; window 4 periods: 2..5; period 6 is outside
    energies = {0: 0.0, 1: 0.0, 2: 100.0, 3: 50.0, 4: -80.0, 5: -60.0, 6: 500.0}
    b = system_balance("b01", energies, 2, last_period=6, window_periods=4, tolerance_frac=0.1)
    assert (b.heat_stored_gj, b.heat_extracted_gj) == (150.0, 140.0)
    assert b.net_energy_gj == pytest.approx(10.0)
    assert b.tolerance_gj == pytest.approx(15.0)  # 10 % of the larger of 150 and 140
    assert b.within_tolerance is True and not b.partial and b.periods_covered == 4
    # 5 % is 7.5 GJ: out of tolerance
    assert system_balance("b01", energies, 2, 6, 4, 0.05).within_tolerance is False
    # a run that ends in period 3 has half the window: partial, 150 stored and nothing extracted
    short = system_balance("b01", energies, 2, last_period=3, window_periods=4, tolerance_frac=0.1)
    assert short.partial and short.periods_covered == 2
    assert short.net_energy_gj == pytest.approx(150.0) and short.within_tolerance is False
    never = system_balance("b02", {0: 0.0}, None, 6, 4, 0.1)
    assert never.within_tolerance is None and never.first_injection_period is None


def _applied(bid: str, k: int, energy_gj: float, inj_temp_c: float = 16.0, **kw) -> m.Applied:
    u = 50.0 if energy_gj > 0 else (-50.0 if energy_gj < 0 else 0.0)
    wells = [
        m.WellFlow(well_id=f"{bid}-warm", kind="warm", flow_m3_per_h=u, inj_temp_c=inj_temp_c if u > 0 else 12.0),
        m.WellFlow(well_id=f"{bid}-cold", kind="cold", flow_m3_per_h=-u, inj_temp_c=8.0 if u < 0 else 12.0),
    ]
    base = dict(
        run_id="r",
        sender=bid,
        period=k,
        sim_time_h=168.0 * k,
        agent_id=bid,
        u_m3_per_h=u,
        wells=wells,
        demand_gj=-abs(energy_gj) if u > 0 else abs(energy_gj),
        delivered_heat_gj=0.0,
        delivered_cold_gj=0.0,
        backup_gj=abs(energy_gj),
        electricity_gj=0.0,
        q_s_gj=0.0,
        energy_in_gj=energy_gj,
        s_h=int(u < 0),
        s_n=int(u > 0),
        status="optimal",
        solve_ms=1.0,
    )
    base.update(kw)
    return m.Applied(**base)


def _trace(applied: list[m.Applied]) -> Trace:
    t = Trace()
    for a in applied:
        t.applied[a.period].append(a)
    return t


def test_the_rules_block_counts_each_violation():
    sc = parse_scenario({"periods": 300})
    window = 5 * 52
    hist = []
    # b01 balanced: stores 100 GJ in the even periods, extracts 100 in the odd ones, from period 0
    hist += [_applied("b01", k, 100.0 if k % 2 == 0 else -100.0) for k in range(window + 10)]
    # b02 starts in period 3, stores 100 and extracts 50: 50 % net, over 10 %; and injects at 26 °C twice
    hist += [
        _applied("b02", k, 100.0 if k % 2 else -50.0, inj_temp_c=26.0 if k in (3, 5) else 16.0)
        for k in range(3, window + 10)
    ]
    # b03 never pumps
    hist += [_applied("b03", k, 0.0) for k in range(window + 10)]
    rules = rules_figures(_trace(hist), sc, volume_violations=2)
    assert rules["max_injection_temp_c"] == 25.0
    assert rules["injection_temp_violations"] == 2
    assert rules["volume_violations"] == 2
    assert rules["balance_window_periods"] == window
    by_id = {s["building_id"]: s for s in rules["systems"]}
    assert by_id["b01"]["within_tolerance"] is True and by_id["b01"]["net_energy_gj"] == pytest.approx(0.0)
    assert by_id["b02"]["first_injection_period"] == 3 and not by_id["b02"]["partial"]
    # b02's window 3..262: 130 periods storing 100 and 130 extracting 50
    assert by_id["b02"]["net_energy_gj"] == pytest.approx(130 * 100.0 - 130 * 50.0)
    assert by_id["b02"]["within_tolerance"] is False
    assert by_id["b03"]["within_tolerance"] is None
    assert rules["balance_violations"] == 1 and rules["balance_violations_partial"] == 0
    # the area's yearly balance beside it: year 0 is periods 0..51
    year0 = sum(a.energy_in_gj for a in hist if a.period < 52)
    assert rules["area_yearly_balance_gj"]["0"] == pytest.approx(year0)


def test_a_run_shorter_than_five_years_reports_a_partial_balance():
    sc = parse_scenario({"periods": 20})
    hist = [_applied("b01", k, 100.0) for k in range(20)]
    rules = rules_figures(_trace(hist), sc, volume_violations=0)
    (b01,) = rules["systems"]
    assert b01["partial"] and b01["periods_covered"] == 20 and b01["net_energy_gj"] == pytest.approx(2000.0)
    assert rules["balance_violations"] == 0 and rules["balance_violations_partial"] == 1
    assert rules["balance_partial_systems"] == 1


# --------------------------------------------------------------------------- the views in kpis.png / kpis.csv


def test_kpis_carry_outdoor_temperature_forecast_and_peaks_and_the_png_has_their_row(tmp_path):
    sc = parse_scenario({"periods": 4})
    hist = [
        _applied(
            b,
            k,
            50.0,
            forecast_gj=-40.0,
            outdoor_temp_c=10.0 + k,
            heat_peak_gj_per_h=1.0 + i,
            cool_peak_gj_per_h=2.0,
        )
        for k in range(4)
        for i, b in enumerate(("b01", "b02"))
    ]
    rows = kpi_rows(_trace(hist), sc)
    assert {"forecast_gj", "outdoor_temp_c", "heat_peak_gj_per_h", "cool_peak_gj_per_h"} <= set(COLUMNS)
    assert [r["outdoor_temp_c"] for r in rows] == [10.0, 11.0, 12.0, 13.0]
    assert rows[0]["forecast_gj"] == pytest.approx(80.0)
    assert rows[0]["heat_peak_gj_per_h"] == pytest.approx(3.0) and rows[0]["cool_peak_gj_per_h"] == 4.0
    write_kpis(_trace(hist), sc, tmp_path)
    with open(tmp_path / "kpis.csv") as f:
        got = list(csv.DictReader(f))
    assert float(got[2]["outdoor_temp_c"]) == 12.0
    import matplotlib.image

    img = matplotlib.image.imread(tmp_path / "kpis.png")
    assert img.shape[0] >= 4 * 270  # four rows of panels (the fourth: weather, forecast, peaks)
    # an older log without the fields: NaN, and the png is still written
    old = [_applied("b01", k, 50.0) for k in range(3)]
    rows = kpi_rows(_trace(old), sc)
    assert np.isnan(rows[0]["outdoor_temp_c"]) and np.isnan(rows[0]["heat_peak_gj_per_h"])
    write_kpis(_trace(old), sc, tmp_path / ".." / tmp_path.name)
    assert (tmp_path / "kpis.png").stat().st_size > 0


# --------------------------------------------------------------------------- the outdoor temperature on the wire


def test_the_outdoor_temperature_is_the_demand_models_weather():
    from agents import demand as dm
    from agents.building_demand import building_demand, building_demand_detail

    sc = parse_scenario({"periods": 10})
    site = sc.sites[0]
    det = building_demand_detail(sc, site, 12)
    d = sc.demand
    temp = dm.synthetic_outdoor_temperature_c(
        12 + d.start_week,
        mean_c=d.weather_mean_c,
        amplitude_k=d.weather_amplitude_k,
        noise_k=d.weather_noise_k,
        seed=sc.seed,
    )[d.start_week :]
    assert det.outdoor_temp_c is not None and np.array_equal(det.outdoor_temp_c, temp)
    assert det.heat_peak_gj_per_h is None  # no hours in the degree-day model
    assert np.array_equal(building_demand(sc, site, 12)[0], det.net_gj)
    # the paper's profile has no weather
    assert building_demand_detail(parse_scenario({"demand": {"model": "paper"}}), site, 12).outdoor_temp_c is None


def test_period_outdoor_temperature_of_hourly_weather_by_hand():
    from agents.demand import PERIOD0_DAY_OF_YEAR, period_outdoor_temp_c
    from grid.weather import HourlyWeather

    hours = np.arange(8760, dtype=float)
    w = HourlyWeather(temp_c=(hours % 24) - 11.5 + (hours // 168), radiation_w_per_m2=np.zeros(8760), source="test")
    got = period_outdoor_temp_c(w, periods=3, period_h=168)
    start = 24 * PERIOD0_DAY_OF_YEAR
    want = [float(np.mean(w.temp_c[start + 168 * p : start + 168 * (p + 1)])) for p in range(3)]
    assert got.tolist() == pytest.approx(want)
    with pytest.raises(ConfigError):
        period_outdoor_temp_c(w, periods=60, period_h=168)


def test_standard_profile_demand_carries_its_weathers_period_means_and_peak_hours():
    from agents.building_demand import building_demand_detail, scenario_weather
    from grid.protocol.scenario import load_scenario

    sc = load_scenario("default")
    det = building_demand_detail(sc, sc.sites[0], 4)
    assert det.heat_peak_gj_per_h is not None and det.cool_peak_gj_per_h is not None and det.hourly_net_gj is not None
    # the peak hour is the largest hour of the period: at least the period's mean hour
    assert (det.heat_peak_gj_per_h >= np.maximum(det.hourly_net_gj, 0.0).max(axis=1) - 1e-12).all()
    weather = scenario_weather(sc, 4)
    from agents.demand import period_outdoor_temp_c

    want = period_outdoor_temp_c(weather, periods=4, period_h=168, start_week=sc.demand.start_week)
    assert det.outdoor_temp_c is not None and np.allclose(det.outdoor_temp_c, want)
    assert ((det.outdoor_temp_c > -20) & (det.outdoor_temp_c < 30)).all()
