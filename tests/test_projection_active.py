"""The projection by constraint generation (coordinator.projection.ActiveSetProjection)
against the projection of the whole QP, on a city-like synthetic case.

30 buildings (60 wells) on a 6 x 6 lattice of plots, G coupling each well to
the opposite wells of the neighbours within two plots, seasonal energy
vectors over a 45-week horizon; the interaction limit and the yearly
balance both bind, and the projection moves the plans by up to about
1 000 GJ. Both answers must agree to 0.05 GJ: the interior-point solver
stops at a relative gap of 1e-9 in the objective, and in a strongly convex
QP the point is only as accurate as the square root of that (the two
answers differ by about 0.02 GJ on this case).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from coordinator.constraints import CouplingSet, CouplingSettings, WellSet
from coordinator.period_coupling import CouplingCache
from coordinator.projection import ACTIVE_SET_MIN_WELLS, ActiveSetProjection, Projection
from grid.errors import GridError

HORIZON = 45
#: the stated tolerance of the active-set projection against the whole one [GJ]
TOL_GJ = 0.05


def _lattice(n: int) -> tuple[list[str], list[str], list[str], np.ndarray]:
    side = math.ceil(math.sqrt(n))
    ids: list[str] = []
    owners: list[str] = []
    kinds: list[str] = []
    for i in range(n):
        b = f"b{i + 1:03d}"
        ids += [f"{b}-warm", f"{b}-cold"]
        owners += [b, b]
        kinds += ["warm", "cold"]
    g = np.zeros((2 * n, 2 * n))
    pos = [(i % side, i // side) for i in range(n)]
    for i in range(n):
        for j in range(n):
            d = max(abs(pos[i][0] - pos[j][0]), abs(pos[i][1] - pos[j][1]))
            if i == j or d > 2:
                continue
            v = 4e-5 if d == 1 else 1e-5
            g[2 * i, 2 * j + 1] = -v
            g[2 * i + 1, 2 * j] = v
    return ids, owners, kinds, g


def _city(
    n: int = 30, seed: int = 0, offset_k: float = 0.0, period: int = 0, limit_k: float = 0.5
) -> tuple[CouplingSet, dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    agents = [f"b{i + 1:03d}" for i in range(n)]
    ids, owners, kinds, g = _lattice(n)
    wells = WellSet.from_interaction(ids, owners, kinds, g, agents, offset_k=np.full(2 * n, offset_k))
    t = np.arange(HORIZON)
    v = {a: (900 + 200 * rng.random()) * np.sin(2 * np.pi * (t + 8) / 52) + 150 * rng.random() for a in agents}
    net = abs(sum(float(x.sum()) for x in v.values()))
    settings = CouplingSettings(
        interaction_limit_k=limit_k, balance_window_periods=HORIZON, balance_tolerance_gj=0.02 * net
    )
    cs = CouplingSet(agents, wells, HORIZON, settings)
    history = {a: list(rng.uniform(0, 300, period)) for a in agents}
    cs.set_period(period, {a: 0.99 for a in agents}, history)
    return cs, v


def _max_diff_gj(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> float:
    return max(float(np.max(np.abs(a[k] - b[k]))) for k in a)


def test_active_set_equals_the_whole_projection_on_a_city() -> None:
    cs, v = _city()
    whole = Projection(cs)
    exact = whole.project(v)
    active = ActiveSetProjection(cs)
    z = active.project(v)
    assert active.fallbacks == 0 and active.last_feasible
    # the constraints bind and the projection moves the plans far: agreement is not trivial
    assert cs.evaluate(v).interaction_violation_k > 0.1
    assert _max_diff_gj(exact, v) > 100.0
    # fewer rows than the whole set were solved
    assert 0 < active.last_rows < cs.n_wells * HORIZON
    assert _max_diff_gj(z, exact) <= TOL_GJ
    assert cs.evaluate(z).feasible(1e-7, 1e-6)
    # the next round (the agents moved half-way), started from this round's rows
    v2 = {a: 0.5 * (v[a] + z[a]) + 20.0 for a in v}
    assert _max_diff_gj(active.project(v2), whole.project(v2)) <= TOL_GJ


def test_the_comparison_would_catch_a_wrong_answer() -> None:
    """The tolerance is sharp: the projection onto a set whose limit is 2 % lower is
    further from the exact answer than 20 times the tolerance."""
    cs, v = _city(seed=1)
    exact = Projection(cs).project(v)
    other = CouplingSet(cs.agents, cs.wells, HORIZON, dataclasses.replace(cs.settings, interaction_limit_k=0.49))
    other.set_period(0, {a: 0.99 for a in cs.agents}, {})
    assert _max_diff_gj(ActiveSetProjection(other).project(v), exact) > 20 * TOL_GJ


def test_history_and_offsets() -> None:
    """Held energy at the start (applied history) and a simulated offset enter the rows."""
    cs, v = _city(n=30, seed=2, offset_k=0.05, period=5)
    assert _max_diff_gj(ActiveSetProjection(cs).project(v), Projection(cs).project(v)) <= TOL_GJ


def test_empty_coupling_set_gives_the_least_violating_point_as_before() -> None:
    """Offsets above the limit: no point meets every row; the same least-violating point,
    found on the kept rows with a slack each (no fall-back to the whole problem)."""
    cs, v = _city(n=16, seed=3, offset_k=0.6)
    active = ActiveSetProjection(cs)
    z = active.project(v)
    ref = Projection(cs)
    zr = ref.project(v)
    assert active.fallbacks == 0 and not active.last_feasible and not ref.last_feasible
    assert _max_diff_gj(z, zr) <= TOL_GJ
    assert all(np.all(np.isfinite(x)) for x in z.values())


def _least_violation_objective(cs: CouplingSet, z: dict[str, np.ndarray]) -> float:
    """The first stage's objective: every row's violation over its limit, summed."""
    rep = cs.evaluate(z)
    limit, tol = cs.settings.interaction_limit_k, cs.settings.balance_tolerance_gj
    inter = float(np.clip(rep.disturbance_k - limit, 0.0, None).sum()) / limit
    return inter + sum(max(0.0, abs(x) - tol) for _, x in rep.balance_values_gj) / max(tol, 1.0)


def _distance(z: dict[str, np.ndarray], v: dict[str, np.ndarray]) -> float:
    return float(sum(np.sum((z[a] - v[a]) ** 2) for a in v))


@pytest.mark.parametrize("limit_k", [0.5, 5.0])
def test_a_balance_beyond_repair_gives_a_least_violating_point_as_good_as_the_whole_problem(limit_k) -> None:
    """The yearly balance's history far beyond its tolerance (the city-100 case: the first
    pass is infeasible with the balance rows alone). The least-violating point is defined up
    to the solver's tolerance on a flat optimal face (the two answers can lie hundreds of GJ
    apart with the same violation), so the test compares the two stages' objectives: the
    violation within 1e-3 of the whole problem's, the distance no larger than 1e-3 above.
    16 buildings: the case does not depend on the city's size, and the whole problem is solved
    more than once (the reference, the least-violating stages)."""
    cs, v = _city(n=16, seed=4, limit_k=limit_k)
    cs.set_period(5, {a: 0.99 for a in cs.agents}, {a: [20000.0] * 5 for a in cs.agents})
    ref = Projection(cs)
    zr = ref.project(v)
    active = ActiveSetProjection(cs)
    z = active.project(v)
    assert not ref.last_feasible and not active.last_feasible
    best = _least_violation_objective(cs, zr)
    assert best > 1.0  # really beyond repair
    assert _least_violation_objective(cs, z) <= best * (1 + 1e-3)
    assert _distance(z, v) <= _distance(zr, v) * (1 + 1e-3)
    assert all(np.all(np.isfinite(x)) for x in z.values())


def test_nan_is_refused_before_any_solver() -> None:
    cs, v = _city(n=16)
    v["b001"] = v["b001"].copy()
    v["b001"][3] = np.nan
    with pytest.raises(GridError):
        ActiveSetProjection(cs).project(v)


def test_cache_switches_by_number_of_wells() -> None:
    """Below ACTIVE_SET_MIN_WELLS the whole QP as before (the shipped scenarios)."""
    small, _ = _city(n=16)
    cache = CouplingCache()
    cache.coupling = small
    assert isinstance(cache.projection, Projection)
    big, _ = _city(n=ACTIVE_SET_MIN_WELLS // 2)
    cache = CouplingCache()
    cache.coupling = big
    assert isinstance(cache.projection, ActiveSetProjection)
