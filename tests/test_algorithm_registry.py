"""The coordination algorithm names: one list in grid, one class per name in the coordinator."""

from __future__ import annotations

import pytest

from coordinator.algorithm import CouplingLimits
from coordinator.constraints import CouplingSettings
from coordinator.registry import ALGORITHMS, make_algorithm
from grid.errors import ConfigError
from grid.protocol.algorithms import ALGORITHM_NAMES


def test_every_name_has_one_algorithm_and_no_more():
    assert sorted(ALGORITHMS) == sorted(ALGORITHM_NAMES)
    assert len(set(ALGORITHM_NAMES)) == len(ALGORITHM_NAMES)


@pytest.mark.parametrize("name", ALGORITHM_NAMES)
def test_the_algorithm_of_a_name_is_called_so(name):
    assert make_algorithm(name).name == name


def test_an_unknown_name_lists_the_known_ones():
    with pytest.raises(ConfigError, match="accept, admm, centralized"):
        make_algorithm("gossip")


def test_coupling_limits_is_the_coupling_settings():
    assert CouplingLimits is CouplingSettings


@pytest.mark.parametrize("name", ALGORITHM_NAMES)
def test_a_scenario_may_name_every_algorithm(name):
    from grid.protocol.scenario import parse_scenario

    assert parse_scenario({"coordination": {"algorithm": name}}).coordination.algorithm == name
