"""The adoption rule's pure parts: the yearly saving and what a new doublet is expected to move."""

from __future__ import annotations

import numpy as np
import pytest

from agents.adoption import expected_season_volumes_m3
from agents.ates_model import PHYSICAL
from grid import physics

DT_K = 8.0
GJ_PER_M3 = physics.WATER_HEAT_CAPACITY_J_PER_M3_K * DT_K / physics.J_PER_GJ


def test_a_heat_dominated_year_moves_more_in_recovery_than_in_storage_and_the_limit_caps_it():
    p = PHYSICAL
    # 26 winter weeks of 150 GJ heat, 26 summer weeks of 20 GJ cold (below each week's peak flow)
    year = np.r_[np.full(26, 150.0), np.full(26, -20.0)]
    storage, recovery = expected_season_volumes_m3(year, 1, p, 1e9, DT_K)
    assert storage == pytest.approx(26 * 20.0 / GJ_PER_M3)
    assert recovery == pytest.approx(26 * 150.0 / p.alpha / GJ_PER_M3)
    assert recovery > 5 * storage
    # two doublets share it; a yearly limit caps each season
    two = expected_season_volumes_m3(year, 2, p, 1e9, DT_K)
    assert two == pytest.approx((storage / 2, recovery / 2))
    capped = expected_season_volumes_m3(year, 1, p, 50_000.0, DT_K)
    assert capped == pytest.approx((storage, 50_000.0))
    assert expected_season_volumes_m3(year, 0, p, 1e9, DT_K) == (0.0, 0.0)
