"""Correcting the linear interaction model from the simulated field; doublets share a building's energy."""

from __future__ import annotations

import numpy as np
import pytest

from coordinator.algorithm import Interaction
from coordinator.constraints import WellSet
from coordinator.correction import InteractionCorrection, model_disturbance_k

IDS = ("a-warm", "a-cold", "b-warm", "b-cold")
BLD = ("a", "a", "b", "b")
KINDS = ("warm", "cold", "warm", "cold")
G = np.array([[0.0, -0.1, 0.2, -0.3], [0.1, 0.0, 0.05, -0.2], [0.2, -0.3, 0.0, -0.1], [0.05, -0.02, 0.1, 0.0]])


def test_the_correction_only_grows_needs_a_real_signal_and_scales_rows():
    c = InteractionCorrection(min_model_k=0.05, margin=1.05, max_factor=3.0)
    c.update({"a-warm": 0.4, "b-cold": 0.01}, {"a-warm": 0.44, "b-cold": 0.3})
    assert c.factors == {"a-warm": pytest.approx(1.1 * 1.05)}  # b-cold's model value is too small for a ratio
    # ... but what the field shows beyond the model is an offset
    assert c.offsets["b-cold"] == pytest.approx(0.3 * 1.05 - 0.01)
    assert c.offsets["a-warm"] == pytest.approx(0.0, abs=1e-12)
    c.update({"a-warm": 0.4}, {"a-warm": 0.3})  # a smaller ratio later does not lower it
    assert c.factors["a-warm"] == pytest.approx(1.155)
    c.update({"a-warm": 0.1}, {"a-warm": 1.0})
    assert c.factors["a-warm"] == 3.0  # capped
    it = c.apply(Interaction(IDS, BLD, KINDS, G))
    np.testing.assert_allclose(it.g_k_per_gj[0], 3.0 * G[0])
    np.testing.assert_allclose(it.g_k_per_gj[1:], G[1:])
    assert it.offset_k[3] == pytest.approx(c.offsets["b-cold"])


def test_the_offset_tightens_the_coupling_set_without_a_rebuild():
    """Planned disturbance = model + offset: an offset at the limit leaves no room for more."""
    from coordinator.constraints import CouplingSet, CouplingSettings

    ws = WellSet.from_interaction(IDS, BLD, KINDS, G, ["a", "b"], offset_k=[0.0, 0.45, 0.0, 0.0])
    cs = CouplingSet(["a", "b"], ws, 4, CouplingSettings(balance=False))
    cs.set_period(1, {"a": 0.99, "b": 0.99}, {"a": [0.0], "b": [0.0]})
    e = {"a": np.zeros(4), "b": np.full(4, 2.0)}  # b stores a little heat: a-cold sees it
    rep = cs.evaluate(e)
    assert rep.max_disturbance_well == "a-cold" and rep.max_disturbance_k > 0.45
    assert rep.interaction_violation_k > 0  # 0.45 K from the field + what b adds > 0.5 K
    cs.set_offset(None)
    assert cs.evaluate(e).interaction_violation_k == 0.0
    # and the projection respects it
    from coordinator.projection import Projection

    cs.set_offset([0.0, 0.45, 0.0, 0.0])
    z = Projection(cs).project(e)
    assert cs.evaluate(z).interaction_violation_k <= 1e-6


def test_model_disturbance_from_applied_energy():
    ws = WellSet.from_interaction(IDS, BLD, KINDS, G, ["a", "b"])
    # b charged 100 GJ once (warm share 0.5): b-warm holds 50 GJ, b-cold 0
    d = model_disturbance_k(ws, {"a": [0.0], "b": [100.0]}, {"a": 0.99, "b": 0.99}, 0.5, 0.5)
    # a-cold sees b's warm well: |G[1, 2]| * 50
    assert d["a-cold"] == pytest.approx(0.05 * 50.0)
    assert d["a-warm"] == pytest.approx(0.0)


def test_a_building_with_two_doublets_splits_its_held_energy_over_them():
    ids = IDS + ("b-2-warm", "b-2-cold")
    bld = BLD + ("b", "b")
    kinds = KINDS + ("warm", "cold")
    g = np.zeros((6, 6))
    g[1, 2] = g[1, 4] = 0.1  # a's cold well sees both of b's warm wells
    ws = WellSet.from_interaction(ids, bld, kinds, g, ["a", "b"])
    np.testing.assert_allclose(ws.g_opposite_k_per_gj[1, [2, 4]], [0.05, 0.05])
