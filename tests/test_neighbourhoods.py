"""The ADMM projection split by neighbourhood (coordinator.neighbourhoods): the partition,
the sets (their intersection is the coupling set), the consensus reaching the projection,
and the split ADMM through a whole period with real MPC agents."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pytest

from coordinator.admm import AdmmCoordination, AdmmSettings
from coordinator.algorithm import DecisionDraft
from coordinator.arrays import interaction_from_pairs
from coordinator.constraints import CouplingSet, CouplingSettings, WellSet
from coordinator.neighbourhoods import DENSE_EIGEN_MAX, NeighbourhoodSplit, building_graph, neighbourhoods
from coordinator.projection import Projection
from grid.errors import ConfigError
from grid.launch.inprocess import coordinated_period
from tests.test_admm import BINDING, G_PAIRS, IDS, summer_agents

N = 12
LOSS = 0.97


def lattice(n: int, near: float = 4e-3, far: float = 1e-3) -> tuple[list[str], WellSet]:
    """n buildings on a square lattice, each well coupled to the opposite wells within two plots."""
    side = math.ceil(math.sqrt(n))
    agents = [f"b{i:03d}" for i in range(n)]
    ids, owners, kinds = [], [], []
    for a in agents:
        ids += [f"{a}-warm", f"{a}-cold"]
        owners += [a, a]
        kinds += ["warm", "cold"]
    g = np.zeros((2 * n, 2 * n))
    for i in range(n):
        for j in range(n):
            d = max(abs(i % side - j % side), abs(i // side - j // side))
            if i != j and d <= 2:
                g[2 * i, 2 * j + 1] = g[2 * i + 1, 2 * j] = near if d == 1 else far
    return agents, WellSet.from_interaction(ids, owners, kinds, g, agents)


def history_of(agents: Sequence[str]) -> dict[str, list[float]]:
    rng = np.random.default_rng(3)
    return {a: rng.normal(10.0, 5.0, 4).tolist() for a in agents}


def coupling_of(n: int, limit_k: float = 0.5, tolerance_gj: float = 200.0) -> CouplingSet:
    agents, wells = lattice(n)
    settings = CouplingSettings(
        interaction_limit_k=limit_k, balance_window_periods=6, balance_tolerance_gj=tolerance_gj
    )
    c = CouplingSet(agents, wells, N, settings)
    c.set_period(4, {a: LOSS for a in agents}, history_of(agents))
    c.set_offset(np.random.default_rng(4).uniform(0.0, 0.05, c.n_wells))
    return c


def summer_energy(agents: list[str], seed: int = 1) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {a: rng.uniform(20.0, 90.0) * np.linspace(1.0, 0.3, N) for a in agents}


def split_of(c: CouplingSet, size: int) -> NeighbourhoodSplit:
    sp = NeighbourhoodSplit(c, size)
    sp.set_period(4, {a: LOSS for a in c.agents}, history_of(c.agents))
    return sp


def test_the_partition_covers_every_building_once_in_parts_of_the_size():
    c = coupling_of(100)
    parts = neighbourhoods(building_graph(c), 25)
    assert sorted(len(p) for p in parts) == [25, 25, 25, 25]
    assert sorted(np.concatenate(parts).tolist()) == list(range(100))
    # the same wells give the same parts
    again = neighbourhoods(building_graph(c), 25)
    assert [p.tolist() for p in parts] == [p.tolist() for p in again]
    # connected parts: a cut along the lattice, not scattered buildings
    adj = building_graph(c)
    for p in parts:
        from scipy.sparse.csgraph import connected_components

        assert connected_components(adj[np.ix_(p, p)], directed=False)[0] == 1
    odd = neighbourhoods(building_graph(coupling_of(30)), 8)
    assert max(len(p) for p in odd) <= 8 and sum(len(p) for p in odd) == 30
    with pytest.raises(ConfigError, match="neighbourhood_buildings"):
        neighbourhoods(adj, 0)


@pytest.mark.parametrize("n", [60, DENSE_EIGEN_MAX + 40])
def test_a_path_of_buildings_is_cut_along_the_path(n: int):
    """Buildings in a row, numbered at random: each part is a stretch of the row (the sparse
    eigensolver above DENSE_EIGEN_MAX as well as the dense one below)."""
    order = np.random.default_rng(7).permutation(n)
    adj = np.zeros((n, n), dtype=bool)
    adj[order[:-1], order[1:]] = adj[order[1:], order[:-1]] = True
    position = np.empty(n, dtype=int)
    position[order] = np.arange(n)
    parts = neighbourhoods(adj, math.ceil(n / 4))
    assert len(parts) == 4 and sum(len(p) for p in parts) == n
    for p in parts:
        stretch = np.sort(position[p])
        assert stretch[-1] - stretch[0] == len(p) - 1, "a part is not one stretch of the row"


def test_the_sets_intersect_to_the_coupling_set():
    """Every interaction row is carried by exactly one neighbourhood, with the same value; the
    balance by its own set: a point meets the coupling set iff it meets every set."""
    c = coupling_of(36)
    sp = split_of(c, 9)
    e = summer_energy(list(c.agents))
    whole = c.evaluate(e)
    carried = np.zeros(c.n_wells, dtype=int)
    for b in sp.blocks:
        rep = b.coupling.evaluate({a: e[a] for a in b.agents})
        if b.well_index is None:  # the balance
            assert rep.balance_values_gj == whole.balance_values_gj
            assert b.coupling.n_wells == 0 and len(b.agents) == 36
            continue
        assert b.coupling.n_balance_rows == 0
        own = b.well_index[b.owned_wells]
        carried[own] += 1
        np.testing.assert_allclose(rep.disturbance_k[b.owned_wells], whole.disturbance_k[own], rtol=0, atol=1e-12)
        # a halo well's row is not this set's: zero coefficients, zero offset
        assert np.all(rep.disturbance_k[~b.owned_wells] == 0.0)
    assert np.all(carried == 1)
    # each building's weights sum to one over the sets that read it
    total = dict.fromkeys(c.agents, 0.0)
    for b in sp.blocks:
        assert b.weights is not None
        for a, om in zip(b.agents, b.weights):
            total[a] += float(om)
    assert all(v == pytest.approx(1.0) for v in total.values())


def test_the_consensus_reaches_the_projection():
    """min sum_a 1/2 ||e_a - v_a||^2 over the coupling set by the split's consensus ADMM: it
    goes to the whole QP's projection (the limit binding at many wells). (Where the set is
    empty, each neighbourhood's least-violating point is its own, and the consensus does not
    reach the whole set's least-violating point: the finish solves that one.)"""
    c = coupling_of(16, limit_k=1.0)
    v = summer_energy(list(c.agents), seed=5)
    exact = Projection(c).project(v)
    assert c.evaluate(exact).feasible(1e-6, 1e-6)  # a set that is not empty
    assert c.evaluate(v).interaction_violation_k > 5.0  # the projection moves the plans
    sp = split_of(c, 4)
    rho = 1.0
    w = [{a: np.zeros(N) for a in b.agents} for b in sp.blocks]
    x = dict(v)
    gaps = []
    for _ in range(40):
        target = {a: np.zeros(N) for a in c.agents}
        for b, wm in zip(sp.blocks, w):
            zm = b.projection.project({a: x[a] + wm[a] for a in b.agents})
            assert b.weights is not None
            for a, om in zip(b.agents, b.weights):
                wm[a] = wm[a] + x[a] - zm[a]
                target[a] += om * (zm[a] - wm[a])
        x = {a: (v[a] + rho * target[a]) / (1.0 + rho) for a in c.agents}
        gaps.append(max(float(np.max(np.abs(x[a] - exact[a]))) for a in c.agents))
    start = max(float(np.max(np.abs(v[a] - exact[a]))) for a in c.agents)
    assert gaps[-1] < 0.1 * start, (start, gaps[::8])
    assert gaps[-1] < gaps[9] < gaps[0]
    assert c.evaluate(x).interaction_violation_k < 0.1 * c.evaluate(v).interaction_violation_k


def test_one_set_is_the_admm_of_before():
    """neighbourhood_buildings at least the agents: no split, one set with weights 1."""
    inter = interaction_from_pairs(IDS, G_PAIRS)
    plain = AdmmCoordination(AdmmSettings(rho=0.005))
    wide = AdmmCoordination(AdmmSettings(rho=0.005, neighbourhood_buildings=3))
    run = coordinated_period(plain, 0, summer_agents(), BINDING, inter, apply=False)
    out_plain, rounds_plain = run.decision, run.rounds
    run = coordinated_period(wide, 0, summer_agents(), BINDING, inter, apply=False)
    out_wide, rounds_wide = run.decision, run.rounds
    assert not wide.cache.split and len(wide.cache.blocks) == 1
    assert rounds_wide == rounds_plain
    assert out_wide.accepted_energy_gj == out_plain.accepted_energy_gj
    untimed = [
        [{k: v for k, v in h.items() if k != "projection_ms"} for h in alg.outcomes[-1].history]
        for alg in (wide, plain)
    ]
    assert untimed[0] == untimed[1]


def test_the_split_admm_finishes_a_period_within_the_coupling():
    """Three buildings in a chain (tests/test_admm.py), one building per neighbourhood: every
    round projects three neighbourhoods and the balance; the period ends within both limits,
    at a cost close to the ADMM without the split."""
    inter = interaction_from_pairs(IDS, G_PAIRS)
    split = AdmmCoordination(AdmmSettings(rho=0.005, neighbourhood_buildings=1))
    run = coordinated_period(split, 0, summer_agents(), BINDING, inter, apply=False)
    out, rounds = run.decision, run.rounds
    blocks = split.cache.blocks
    assert split.cache.split and [b.agents for b in blocks] == [("A", "B"), ("A", "B", "C"), ("B", "C"), tuple(IDS)]
    assert isinstance(out, DecisionDraft) and rounds >= 2 and out.coupling_feasible
    rep = split.coupling.evaluate(out.accepted_energy_gj)
    assert rep.interaction_violation_k <= 1e-6 and rep.balance_violation_gj <= 1e-6
    plain = AdmmCoordination(AdmmSettings(rho=0.005))
    coordinated_period(plain, 0, summer_agents(), BINDING, inter, apply=False)
    cost_split, cost_plain = split.outcomes[-1].planned_cost, plain.outcomes[-1].planned_cost
    assert abs(cost_split - cost_plain) <= 0.01 * abs(cost_plain), (cost_split, cost_plain)


def test_bad_split_settings_name_the_key():
    with pytest.raises(ConfigError, match="neighbourhood_buildings"):
        AdmmSettings(neighbourhood_buildings=-1)
    with pytest.raises(ConfigError, match="neighbourhood_buildings"):
        AdmmSettings(neighbourhood_buildings=True)
