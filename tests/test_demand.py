"""Demand profiles: the artificial weekly profile and the degree-day generator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents import demand as dm
from grid.errors import ConfigError


def test_paper_profile_seasons_and_peaks():
    d = dm.paper_profile(104, heat_peak_gj=60.0, surplus_peak_gj=45.0)
    assert d.shape == (104,)
    np.testing.assert_allclose(d[:52], d[52:])  # periodic, one year = 52 weeks
    year = d[:52]
    assert year.max() == pytest.approx(60.0, rel=0.01)
    assert year.min() == pytest.approx(-45.0, rel=0.01)
    # storing weeks (exactly zero) separate the seasons, as in Table 1
    zeros = np.flatnonzero(year == 0)
    assert zeros.size == 4
    warm = np.flatnonzero(year < 0)
    cold = np.flatnonzero(year > 0)
    assert warm.size == 22 and cold.size == 26
    # each season is one contiguous block
    assert np.all(np.diff(warm) == 1) and np.all(np.diff(cold) == 1)
    assert warm.max() < cold.min()


def test_paper_profile_start_week_shifts():
    a = dm.paper_profile(60)
    b = dm.paper_profile(50, start_week=10)
    np.testing.assert_allclose(a[10:60], b)


def test_paper_profile_rejects_bad_shapes():
    with pytest.raises(ConfigError):
        dm.paper_profile(0)
    with pytest.raises(ConfigError):
        dm.paper_year_gj(warm_weeks=60)
    with pytest.raises(ConfigError):
        dm.paper_year_gj(heat_peak_gj=-1.0)


def test_temperature_series_is_seeded_and_seasonal():
    a = dm.synthetic_outdoor_temperature_c(52 * 20, seed=3)
    b = dm.synthetic_outdoor_temperature_c(52 * 20, seed=3)
    c = dm.synthetic_outdoor_temperature_c(52 * 20, seed=4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert a.mean() == pytest.approx(10.5, abs=0.5)
    by_week = a.reshape(20, 52).mean(axis=0)
    assert abs(int(np.argmin(by_week)) - 43) <= 4  # late January is coldest
    assert by_week.max() - by_week.min() > 10


def test_degree_days_and_signs():
    t = np.array([0.0, 10.0, 14.0, 15.0, 16.0, 20.0])
    hdd, cdd = dm.degree_days(t, heating_base_c=14.0, cooling_base_c=16.0)
    np.testing.assert_allclose(hdd, [98, 28, 0, 0, 0, 0])
    np.testing.assert_allclose(cdd, [0, 0, 0, 0, 0, 28])
    d = dm.degree_day_demand(t, noise_rel=0.0)
    assert np.all(d[:2] > 0) and np.all(d[2:5] == 0) and d[5] < 0
    np.testing.assert_allclose(d, 0.8 * hdd - 2.0 * cdd)


def test_degree_day_demand_noise_is_seeded_and_keeps_signs():
    t = dm.synthetic_outdoor_temperature_c(200, seed=1)
    a = dm.degree_day_demand(t, seed=7)
    b = dm.degree_day_demand(t, seed=7)
    c = dm.degree_day_demand(t, seed=8)
    clean = dm.degree_day_demand(t, noise_rel=0.0)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    np.testing.assert_array_equal(np.sign(a), np.sign(clean))
    assert np.any(a == 0)  # weeks between the two bases are storing weeks
    ratio = a[clean != 0] / clean[clean != 0]
    assert 0.8 < ratio.min() and ratio.max() < 1.25


def test_degree_day_rejects_non_finite_temperature():
    with pytest.raises(ConfigError) as info:
        dm.degree_day_demand([5.0, math.nan])
    assert info.value.field == "temp_c[1]"
    with pytest.raises(ConfigError):
        dm.degree_days([5.0], heating_base_c=16.0, cooling_base_c=14.0)
