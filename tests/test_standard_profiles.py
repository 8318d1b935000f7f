"""The standard-profile demand model: BDEW heat, the cooling model, periods and their peak hours."""

from __future__ import annotations

import numpy as np
import pytest

from agents import demand as dm
from agents.ates_model import PHYSICAL
from agents.plant import Doublet, peak_capacity_gj_per_h, plant_step
from grid import physics
from grid import weather as wx
from grid.errors import ConfigError
from grid.protocol import scenario as scn

HOURS = wx.HOURS_PER_YEAR
KW = dict(warm_inj_c=16.0, cold_inj_c=8.0, ambient_c=12.0)


@pytest.fixture(scope="module")
def weather() -> wx.HourlyWeather:
    return wx.extend_years(wx.read_try2010(1), 3, seed=7)


@pytest.mark.parametrize("name", list(dm.BUILDING_TYPES))
def test_bdew_profile_sums_to_the_annual_demand(weather, name):
    kind = dm.building_type(name)
    heat = dm.bdew_heat_hourly_gj(weather, kind, 12_345.0)
    assert heat.shape == (3 * HOURS,) and np.all(np.isfinite(heat)) and np.all(heat >= 0)
    assert heat[:HOURS].sum() == pytest.approx(12_345.0, rel=1e-12)
    # later years follow their own weather, by the BDEW's daily factors (a few per cent either way)
    for y in (1, 2):
        assert heat[y * HOURS : (y + 1) * HOURS].sum() == pytest.approx(12_345.0, rel=0.15)
    # space heating only (no hot water): July needs little (the BDEW sigmoid's tail), January most
    jan, jul = heat[: 31 * 24].sum(), heat[181 * 24 : 212 * 24].sum()
    assert jan > 0.12 * 12_345.0 and jul < 0.03 * 12_345.0 and jan > 8 * jul


def test_bdew_profile_is_demandlibs():
    """Our call of demandlib's HeatBuilding against a direct one: GKO on the TRY, no hot water."""
    import pandas as pd
    from demandlib import bdew

    w = wx.read_try2010(1)
    index = pd.date_range("2010-01-01", periods=HOURS, freq="h")
    direct = bdew.HeatBuilding(
        index,
        temperature=pd.Series(w.temp_c, index=index),
        shlp_type="GKO",
        building_class=0,
        wind_class=0,
        annual_heat_demand=1000.0,
        ww_incl=False,
    ).get_bdew_profile()
    ours = dm.bdew_heat_hourly_gj(w, dm.building_type("office"), 1000.0)
    np.testing.assert_allclose(ours, np.asarray(direct, dtype=float), rtol=1e-9)


@pytest.mark.parametrize("name", list(dm.BUILDING_TYPES))
def test_cooling_is_the_types_ratio_of_heat_in_the_reference_year(weather, name):
    kind = dm.building_type(name)
    cool = dm.cooling_hourly_gj(weather, kind, 10_000.0)
    assert cool[:HOURS].sum() == pytest.approx(kind.cooling_ratio * 10_000.0, rel=1e-12)
    assert np.all(cool >= 0)
    # summer cools more than winter
    assert cool[181 * 24 : 212 * 24].sum() > 5 * cool[: 31 * 24].sum()


def test_office_cools_only_when_warm_sunny_or_occupied():
    kind = dm.building_type("office")
    t = np.full(HOURS, 15.0)
    w = wx.HourlyWeather(t, np.zeros(HOURS), "flat")
    drive = dm.cooling_driver_k(w, kind)
    occ = dm.occupancy(kind, 1)
    # 15 C without sun: the unoccupied office (balance 22 C) needs nothing, the occupied one 15 - 14 = 1 K
    np.testing.assert_allclose(drive, occ * 1.0)
    # 1 Jan 2010 is a Friday: occupied 7-19 h; Saturday not
    assert occ[7] == 1 and occ[6] == 0 and occ[19] == 0 and occ[24 + 12] == 0
    sunny = wx.HourlyWeather(t, np.full(HOURS, 500.0), "sun")
    np.testing.assert_allclose(dm.cooling_driver_k(sunny, kind), np.maximum(0, 15 + 5.0 - 22 + 8 * occ))


def test_periods_sum_the_hours_and_keep_the_peak(weather):
    out = dm.standard_profile_demand(weather, "retail", 9_000.0, periods=100, period_h=168, start_week=2)
    start = 24 * dm.PERIOD0_DAY_OF_YEAR + 2 * 168
    heat = dm.bdew_heat_hourly_gj(weather, dm.building_type("retail"), 9_000.0)[start : start + 100 * 168]
    cool = dm.cooling_hourly_gj(weather, dm.building_type("retail"), 9_000.0)[start : start + 100 * 168]
    np.testing.assert_allclose(out.heat_gj, heat.reshape(100, 168).sum(axis=1))
    np.testing.assert_allclose(out.cool_peak_gj_per_h, cool.reshape(100, 168).max(axis=1))
    np.testing.assert_allclose(out.net_gj, out.hourly_net_gj.sum(axis=1))
    np.testing.assert_allclose(out.net_gj, out.heat_gj - out.cool_gj)
    assert out.hourly_net_gj.shape == (100, 168)
    # period 0 is in April: summer weeks (periods 10-20) are cooling weeks, winter (35-45) heating
    assert np.all(out.net_gj[10:20] < 0) and np.all(out.net_gj[35:45] > 0)
    assert np.all(out.heat_peak_gj_per_h >= out.heat_gj / 168)
    with pytest.raises(ConfigError, match="weather years = 3: at least 4"):
        dm.standard_profile_demand(weather, "retail", 9_000.0, periods=160)


def test_noise_is_seeded_per_building(weather):
    a = dm.standard_profile_demand(weather, "office", 5_000.0, periods=50, noise_rel=0.05, seed=1)
    b = dm.standard_profile_demand(weather, "office", 5_000.0, periods=50, noise_rel=0.05, seed=1)
    c = dm.standard_profile_demand(weather, "office", 5_000.0, periods=50, noise_rel=0.05, seed=2)
    np.testing.assert_array_equal(a.net_gj, b.net_gj)
    assert not np.allclose(a.net_gj, c.net_gj)


def test_peak_excess_by_hand():
    hours = [0.0, 1.0, 3.0, 5.0, -2.0]
    assert dm.peak_excess_gj(hours, 2.0, heating=True) == pytest.approx(1.0 + 3.0)
    assert dm.peak_excess_gj(hours, 1.0, heating=False) == pytest.approx(1.0)
    assert dm.peak_excess_gj(hours, 10.0, heating=True) == 0.0


def test_plant_sends_the_share_above_the_doublets_peak_to_the_backup():
    """One doublet, warm well at 16 C: its largest flow (100 m3/h) gives c_w 100 (16 - 8) = 3.344 GJ/h of
    ground heat, x COP/(COP-1) = 4/3 delivered: 4.459 GJ/h. A week of 600 GJ in 100 hours of 6 GJ/h gets
    4.459 x 100 = 445.9 GJ from the doublet at most; the rest is the backup's."""
    db = Doublet("b-warm", "b-cold")
    temps = {"b-warm": 16.0, "b-cold": 8.0}
    hourly = np.zeros(168)
    hourly[:100] = 6.0
    cap = physics.WATER_HEAT_CAPACITY_J_PER_M3_K / 1e9 * 100.0 * 8.0 * 4.0 / 3.0
    assert peak_capacity_gj_per_h(PHYSICAL, True, [1.0], [8.0], [4.0 / 3.0]) == pytest.approx(cap)
    flat = plant_step(PHYSICAL, [db], 0.0, -100.0, 600.0, temps, **KW)
    peaky = plant_step(PHYSICAL, [db], 0.0, -100.0, 600.0, temps, **KW, hourly_demand_gj=hourly)
    assert flat.delivered_heat_gj == pytest.approx(600.0) and flat.backup_gj == pytest.approx(0.0, abs=1e-9)
    assert peaky.delivered_heat_gj == pytest.approx(100 * cap)
    assert peaky.backup_gj == pytest.approx(600.0 - 100 * cap)
    assert peaky.u_m3_per_h == pytest.approx(flat.u_m3_per_h * 100 * cap / 600.0)
    # the same energy spread over the week fits under the cap: nothing changes
    even = plant_step(PHYSICAL, [db], 0.0, -100.0, 600.0, temps, **KW, hourly_demand_gj=np.full(168, 600 / 168))
    assert even.delivered_heat_gj == pytest.approx(flat.delivered_heat_gj)
    assert even.u_m3_per_h == pytest.approx(flat.u_m3_per_h)


def test_scenario_building_types_are_the_agents():
    assert tuple(dm.BUILDING_TYPES) == scn.BUILDING_TYPES


def test_scenario_keys_and_errors(tmp_path):
    sc = scn.parse_scenario(
        {"demand": {"model": "standard_profiles", "building_types": ["office", "hotel"]}, "weather": {"region": 4}}
    )
    assert [sc.building_type(s) for s in sc.sites[:3]] == ["office", "hotel", "office"]
    assert sc.weather.region == 4 and sc.to_dict()["weather"]["source"] == "try2010"
    cases = [
        ({"demand": {"model": "standard_profiles", "building_types": ["office", "bank"]}}, r"demand.building_types\[1\] = 'bank': one of office"),
        ({"demand": {"model": "standard_profiles"}, "weather": {"region": 16}}, r"weather.region = 16: allowed range \[1, 15\]"),
        ({"weather": {"region": 2}}, 'weather.region = 2: only with demand.model = "standard_profiles"'),
        ({"demand": {"model": "standard_profiles"}, "weather": {"source": "csv"}}, "weather.csv_file = '': a CSV file"),
        ({"demand": {"model": "standard_profiles"}, "period_h": 1.5}, "period_h = 1.5: a whole number of hours"),
        ({"demand": {"model": "standard_profiles", "annual_heat_gj": -1.0}}, r"demand.annual_heat_gj = -1.0: allowed range \[0, 1e\+07\]"),
    ]  # fmt: skip
    for data, text in cases:
        with pytest.raises(ConfigError, match=text):
            scn.parse_scenario(data)


def test_scenario_csv_is_relative_to_the_file_and_checked_at_load(tmp_path):
    w = wx.read_try2010(1)
    (tmp_path / "data").mkdir()
    rows = "\n".join(f"{t},{r}" for t, r in zip(w.temp_c, w.radiation_w_per_m2))
    (tmp_path / "data" / "station.csv").write_text("temp_c,radiation_w_per_m2\n" + rows + "\n")
    toml = '[demand]\nmodel = "standard_profiles"\n[weather]\nsource = "csv"\ncsv_file = "data/station.csv"\n'
    (tmp_path / "s.toml").write_text(toml)
    sc = scn.load_scenario(tmp_path / "s.toml")
    assert sc.weather.csv_file == str((tmp_path / "data" / "station.csv").resolve())
    (tmp_path / "data" / "station.csv").write_text("temp_c,radiation_w_per_m2\n1,2\n1,x\n")
    with pytest.raises(ConfigError, match="station.csv, line 3, column radiation_w_per_m2 = 'x': a number"):
        scn.load_scenario(tmp_path / "s.toml")


def test_agent_demand_on_the_try():
    from agents.building_demand import building_demand

    sc = scn.parse_scenario(
        {
            "seed": 5,
            "periods": 120,
            "horizon": 10,
            "demand": {"model": "standard_profiles", "building_types": ["office", "apartments"], "noise_rel": 0.0},
            "buildings": {"count": 2},
        }
    )
    net0, hourly0 = building_demand(sc, sc.sites[0])
    net1, hourly1 = building_demand(sc, sc.sites[1])
    assert net0.shape == (131,) and hourly0 is not None and hourly0.shape == (131, 168)
    assert np.all(np.isfinite(net0)) and np.all(np.isfinite(hourly1))
    # the office's first storage year: heat = annual heat x scale (the year from April straddles two weather
    # years, so within 10 %); the apartments cool far less than the office
    heat0 = np.clip(hourly0[:52], 0, None).sum()
    assert heat0 == pytest.approx(13_000.0 * sc.sites[0].demand_scale, rel=0.10)
    cool = [-np.clip(h[:52], None, 0).sum() / s.demand_scale for h, s in zip((hourly0, hourly1), sc.sites)]
    assert cool[1] < 0.4 * cool[0]


def test_the_shipped_cities_run_on_measured_weather_and_city_degree_day_keeps_the_synthetic_demand():
    import tomllib
    from pathlib import Path

    folder = Path(scn.__file__).parent / "scenarios"
    cities = ["default", "city-d2.25", "city-d2.75", "city-d3", "city-dense", "city-dense-predicted", "city-100"]
    for name in [*cities, "city-smoke"]:
        doc = tomllib.loads((folder / f"{name}.toml").read_text())
        assert doc["demand"]["model"] == "standard_profiles", name
        assert doc["weather"] == {"source": "try2010", "region": 1}, name
        assert sorted(set(doc["demand"]["building_types"])) == sorted(dm.BUILDING_TYPES), name
    # the test scenarios keep the synthetic model (and perfect foresight)
    for name in ("smoke", "binding", "secure"):
        assert tomllib.loads((folder / f"{name}.toml").read_text())["demand"]["model"] == "degree_day", name
    # city-degree-day is the default city on the synthetic demand, nothing else changed
    default = tomllib.loads((folder / "default.toml").read_text())
    synthetic = tomllib.loads((folder / "city-degree-day.toml").read_text())
    assert synthetic["demand"]["model"] == "degree_day" and "weather" not in synthetic
    for key in ("name", "description", "demand", "weather"):
        default.pop(key, None)
        synthetic.pop(key, None)
    assert default == synthetic
    sc = scn.load_scenario("default")
    assert [sc.building_type(s) for s in sc.sites][:5] == ["office", "retail", "hotel", "apartments", "services"]
