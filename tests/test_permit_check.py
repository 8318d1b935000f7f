"""Permits under the predicted rule: the aquifer's 5-year check (pure, on small models), the
authority's decision on it (stubbed, and on the aquifer service's own check), and the query
between the coordinator and the aquifer over the in-process bus (no processes)."""

from __future__ import annotations

import copy
import dataclasses
import tomllib

import numpy as np
import pytest

from aquifer.embedded import EmbeddedAquifer
from aquifer.model import Well, box_aquifer
from aquifer.permit_check import DesignWell, FieldSnapshot, design_schedule, predict_disturbance
from aquifer.service import AquiferService
from coordinator.cycle import Coordinator
from coordinator.permits import (
    PREDICTED_ADDED_TOL_K,
    PREDICTED_MAX_CHECKS,
    PermitAuthority,
    first_doublet_grants,
)
from grid.errors import ConfigError
from grid.protocol import messages as m
from grid.protocol.scenario import load_scenario, parse_scenario, scenario_path
from grid.runtime.bus import InProcessHub
from grid.siting import PlacedWell
from tests.test_permits import request as permit_request

ENV = dict(sender="coordinator", run_id="t", period=3, sim_time_h=504.0)
V = 100_000.0


def request(agent: str, no: int, warm=None, cold=None) -> m.PermitRequest:
    return permit_request(agent, no, V, warm, cold)


def predicted_city(**buildings):
    """city-smoke (1000 m, 20 m cells, no thermal reach) under the predicted rule."""
    doc = tomllib.loads(scenario_path("city-smoke").read_text())
    doc["buildings"].update(permit_rule="predicted", **buildings)
    return parse_scenario(doc)


# --------------------------------------------------------------------------- the aquifer's check


def neighbour_model():
    """Building a's doublet in a 1000 m box with 20 m cells, its field split by source."""
    wells = (Well("a-warm", "a", 300.0, 500.0, kind="warm"), Well("a-cold", "a", 500.0, 500.0, kind="cold"))
    spec = box_aquifer(1000.0, 20.0, wells=wells, name="x")
    model = EmbeddedAquifer(spec, attribution={"a-warm": "a:warm", "a-cold": "a:cold"})
    for _ in range(3):  # a little history: the check starts from the field as it stands
        model.step({"a-warm": 20.0, "a-cold": -20.0}, {"a-warm": 16.0})
    design = [DesignWell("a-warm", "a", "warm", 300.0, 500.0, V), DesignWell("a-cold", "a", "cold", 500.0, 500.0, V)]
    return model, design


def candidate(cold_xy, warm_xy, building="b"):
    return [
        DesignWell(f"{building}-cold", building, "cold", *cold_xy, V, active_from_period=5, candidate=True),
        DesignWell(f"{building}-warm", building, "warm", *warm_xy, V, active_from_period=5, candidate=True),
    ]


def check(model, wells, periods_per_step=4, **kw):
    return predict_disturbance(
        FieldSnapshot.of(model),
        wells,
        design_schedule(model.period, 260, periods_per_step=periods_per_step),
        period_h=168.0,
        warm_inj_temp_c=16.0,
        cold_inj_temp_c=8.0,
        **kw,
    )


def test_design_schedule_cuts_each_season_into_steps():
    steps = design_schedule(10, 260, periods_per_year=52, start_week=0, periods_per_step=4)
    assert sum(s.periods for s in steps) == 260 and steps[0].first_period == 10
    assert all(1 <= s.periods <= 4 for s in steps)
    assert all(b.first_period == a.first_period + a.periods for a, b in zip(steps, steps[1:]))
    # weeks 0..25 of the storage year store (sign +1), 26..51 recover; 16 storage weeks are left at period 10
    assert steps[0].sign == 1 and sum(s.periods for s in steps if s.first_period < 26) == 16
    assert {s.season_periods for s in steps} == {26}
    assert [s.sign for s in steps if s.first_period == 26] == [-1]
    # a full season of 26 periods takes 7 steps; with start_week the year is shifted
    assert sum(1 for s in steps if 26 <= s.first_period < 52) == 7
    assert design_schedule(0, 4, start_week=26)[0].sign == -1
    with pytest.raises(ConfigError, match="periods_per_step"):
        design_schedule(0, 10, periods_per_step=0)


def test_a_site_next_to_a_neighbours_opposite_well_is_over_the_limit_a_far_one_is_not():
    model, design = neighbour_model()
    before = (model.theta.copy(), model._attr.copy(), model.period, [w.well_id for w in model.wells])
    # b's cold well 60 m from a's warm well: both predicted far above 0.5 K, the rise all b's
    close = check(model, design + candidate((300.0, 560.0), (300.0, 760.0)))
    got = dict(zip(close.well_ids, close.max_disturbance_k))
    added = dict(zip(close.well_ids, close.added_k))
    assert got["a-warm"] > 1.0 and got["b-cold"] > 1.0
    assert added["a-warm"] == pytest.approx(got["a-warm"], abs=0.05)  # a alone: no disturbance of its own
    assert got["a-cold"] < 0.05 and got["b-warm"] < 0.05
    assert close.steps == 70
    # 300 m away: every well well under the limit
    far = check(model, design + candidate((300.0, 800.0), (600.0, 800.0)))
    assert max(far.max_disturbance_k) < 0.05
    # the running model is untouched
    assert np.array_equal(model.theta, before[0]) and np.array_equal(model._attr, before[1])
    assert (model.period, [w.well_id for w in model.wells]) == before[2:]


def test_a_heat_dominated_neighbour_is_predicted_to_harm_more_than_its_design_schedule_says():
    """b takes back in summer a seventh of what it gives its cold well in winter (an apartment
    block's year: 15 000 against 110 000 m³): its cold plume grows year on year, and a's warm well
    130 m away sees more than on the symmetric design schedule (measured 0.76 against 0.20 K)."""
    model, design = neighbour_model()

    def b(storage=None, recovery=None):
        return [
            dataclasses.replace(w, storage_volume_m3=storage, recovery_volume_m3=recovery)
            for w in candidate((300.0, 630.0), (300.0, 830.0))
        ]

    symmetric = check(model, design + b())
    heat_dominated = check(model, design + b(15_000.0, 110_000.0))
    at = lambda rep: dict(zip(rep.well_ids, rep.max_disturbance_k))["a-warm"]  # noqa: E731
    assert at(heat_dominated) > at(symmetric) + 0.1
    assert at(symmetric) < 0.5 < at(heat_dominated)  # a site the design schedule grants is over the limit
    # the same volumes in both seasons give the symmetric schedule's answer
    same = check(model, design + b(V, V))
    assert at(same) == pytest.approx(at(symmetric), abs=1e-9)
    with pytest.raises(ConfigError, match="recovery_volume_m3"):
        check(model, design + b(V, float("nan")))


def test_coarse_steps_stay_close_to_weekly_steps():
    """4-week steps against 1-week steps, candidate cold well 100 m from the neighbour's warm well
    (near the limit): measured 0.48 against 0.42 K (docs/city.md); the test allows 0.1 K."""
    model, design = neighbour_model()
    wells = design + candidate((300.0, 600.0), (300.0, 800.0))
    weekly, coarse = check(model, wells, periods_per_step=1), check(model, wells, periods_per_step=4)
    assert weekly.steps == 260 and coarse.steps == 70
    np.testing.assert_allclose(coarse.max_disturbance_k, weekly.max_disturbance_k, atol=0.1)
    assert 0.2 < weekly.max_disturbance_k[list(weekly.well_ids).index("a-warm")] < 1.0


def test_only_the_candidate_and_wells_within_reach_are_reported_and_bad_wells_are_refused():
    model, design = neighbour_model()
    rep = check(model, design + candidate((300.0, 850.0), (700.0, 700.0)), reach_m=300.0)
    assert set(rep.well_ids) == {"b-cold", "b-warm", "a-cold"}  # a-cold 283 m from b-warm, a-warm 350 m away
    with pytest.raises(ConfigError, match="b-cold"):
        check(model, design + candidate((5.0, 500.0), (300.0, 800.0)))
    with pytest.raises(ConfigError, match="candidate"):
        check(model, design)


# --------------------------------------------------------------------------- the authority


def reply_for(req: m.PermitCheck, values: dict[str, tuple[float, float]]) -> m.PermitCheckReply:
    """A stub answer: well -> (max disturbance, added)."""
    ids = [w for w in values]
    return m.PermitCheckReply(
        sender="aquifer",
        run_id="t",
        period=3,
        sim_time_h=504.0,
        agent_id=req.agent_id,
        request_no=req.request_no,
        well_ids=ids,
        max_disturbance_k=[values[w][0] for w in ids],
        added_k=[values[w][1] for w in ids],
        at_period=[100] * len(ids),
        steps=70,
    )


def test_the_authority_grants_under_the_limit_and_denies_naming_the_harmed_well():
    sc = predicted_city()
    sent: list[m.PermitCheck] = []
    limit = sc.coordination.interaction_limit_k

    def stub(req: m.PermitCheck) -> m.PermitCheckReply:
        sent.append(req)
        cold = next(w for w in req.candidates if w.kind == "cold")
        # the neighbour's warm well suffers when b01's cold well comes within 150 m of it
        near = abs(cold.x_m - 500.0) + abs(cold.y_m - 500.0) < 150.0
        return reply_for(req, {"b02-warm": (0.9 if near else 0.2, 0.7 if near else 0.0), cold.well_id: (0.1, 0.1)})

    pa = PermitAuthority(sc, check=stub)
    pa.wells.append(PlacedWell("b02-warm", "b02", "warm", 500.0, 500.0, radius_m=50.9, volume_m3=V))
    pa.wells.append(PlacedWell("b02-cold", "b02", "cold", 500.0, 300.0, radius_m=50.9, volume_m3=V))
    denied = pa.decide(request("b01", 0, warm=(500.0, 800.0), cold=(500.0, 580.0)), ENV)
    assert not denied.granted and "b02-warm" in denied.reason and "0.90 K" in denied.reason
    assert f"{limit:g} K" in denied.reason
    assert pa.denied_by_reason == {"predicted": 1} and pa.harmed == {"b02-warm": 1}
    assert pa.counts()["harmed_max_k"] == {"b02-warm": 0.9}
    # the check carried the neighbour's wells with their volumes and the candidate from the build period
    req = sent[-1]
    assert {w.well_id for w in req.wells} == {"b02-warm", "b02-cold"} and req.years == 5
    assert {w.active_from_period for w in req.candidates} == {3 + 1 + sc.adoption.construction_delay_periods}
    granted = pa.decide(request("b01", 1, warm=(500.0, 900.0), cold=(800.0, 800.0)), ENV)
    assert granted.granted and granted.warm_well_id == "b01-warm" and pa.granted == 1
    assert {w.well_id for w in pa.wells} >= {"b01-warm", "b01-cold"}


def test_the_requests_expected_volumes_reach_the_check_clipped_and_for_all_the_buildings_doublets():
    sc = predicted_city()
    sent: list[m.PermitCheck] = []

    def stub(req: m.PermitCheck) -> m.PermitCheckReply:
        sent.append(req)
        return reply_for(req, {w.well_id: (0.1, 0.1) for w in req.candidates})

    pa = PermitAuthority(sc, check=stub)
    pa.wells.append(PlacedWell("b02-warm", "b02", "warm", 500.0, 500.0, radius_m=50.9, volume_m3=V))
    limit = V * (1.0 + sc.buildings.design_volume_tolerance)
    first = request("b01", 0, warm=(200.0, 800.0), cold=(200.0, 600.0)).model_copy(
        update=dict(storage_volume_m3=20_000.0, recovery_volume_m3=5 * V)
    )
    assert pa.decide(first, ENV).granted
    assert {(w.storage_volume_m3, w.recovery_volume_m3) for w in sent[-1].candidates} == {(20_000.0, limit)}
    assert [w.storage_volume_m3 for w in sent[-1].wells] == [None]  # b02 gave no expectation
    # a second doublet's request sets the expectation of both of b01's doublets (they share its flow)
    second = request("b01", 1, warm=(800.0, 800.0), cold=(800.0, 600.0)).model_copy(
        update=dict(storage_volume_m3=10_000.0, recovery_volume_m3=50_000.0)
    )
    assert pa.decide(second, ENV).granted
    checked = {w.well_id: (w.storage_volume_m3, w.recovery_volume_m3) for w in sent[-1].wells}
    assert checked["b01-warm"] == checked["b01-cold"] == (10_000.0, 50_000.0)
    assert {(w.storage_volume_m3, w.recovery_volume_m3) for w in pa.wells if w.building_id == "b01"} == {
        (10_000.0, 50_000.0)
    }
    bad = request("b01", 2).model_copy(update=dict(recovery_volume_m3=float("nan")))
    rep = pa.decide(bad, ENV)
    assert not rep.granted and "recovery_volume_m3" in rep.reason and pa.denied_by_reason["invalid"] == 1


def test_a_well_over_the_limit_that_the_site_does_not_raise_does_not_block_it():
    sc = predicted_city()
    pa = PermitAuthority(
        sc, check=lambda req: reply_for(req, {"b03-cold": (0.8, PREDICTED_ADDED_TOL_K / 2), "b01-warm": (0.1, 0.1)})
    )
    assert pa.decide(request("b01", 0), ENV).granted


def test_no_answer_or_an_error_is_a_denial_and_at_most_three_sites_are_checked():
    sc = predicted_city()
    silent = PermitAuthority(sc, check=lambda req: None)
    rep = silent.decide(request("b01", 0), ENV)
    assert not rep.granted and "did not answer" in rep.reason and silent.denied_by_reason == {"unchecked": 1}
    assert silent.checks_sent == 1 and not silent.wells
    no_aquifer = PermitAuthority(sc)  # no check function at all: never a grant unchecked
    assert not no_aquifer.decide(request("b01", 0), ENV).granted
    err = PermitAuthority(
        sc,
        check=lambda req: m.PermitCheckReply(
            **{**ENV, "sender": "aquifer"}, agent_id="b01", request_no=0, error="no attribution"
        ),
    )
    rep = err.decide(request("b01", 0), ENV)
    assert not rep.granted and "no attribution" in rep.reason
    sent: list[m.PermitCheck] = []

    def always_bad(req):
        sent.append(req)
        return reply_for(req, {req.candidates[0].well_id: (0.6 + 0.1 * len(sent), 0.6)})

    pa = PermitAuthority(sc, check=always_bad)
    rep = pa.decide(request("b01", 0), ENV)
    assert not rep.granted and len(sent) == PREDICTED_MAX_CHECKS == pa.checks_sent
    assert "0.70 K" in rep.reason  # the site that came closest


def test_sites_are_ranked_by_clearance_and_wells_never_sit_on_top_of_each_other():
    sc = predicted_city()
    sent: list[m.PermitCheck] = []
    pa = PermitAuthority(sc, check=lambda req: sent.append(req) or reply_for(req, {"x": (0.9, 0.9)}))  # type: ignore[func-returns-value]
    pa.wells.append(PlacedWell("b02-warm", "b02", "warm", 400.0, 400.0, radius_m=50.9, volume_m3=V))
    pa.decide(request("b01", 0), ENV)
    clear = [
        pa.clearance(
            "b01", (c.candidates[0].x_m, c.candidates[0].y_m), (c.candidates[1].x_m, c.candidates[1].y_m), 50.9
        )
        for c in sent
    ]
    assert clear == sorted(clear, reverse=True) and min(clear) >= 1.0
    on_top = pa.decide(request("b01", 1, warm=(800.0, 800.0), cold=(420.0, 400.0)), ENV)
    assert not on_top.granted and pa.denied_by_reason["min_distance"] == 1
    assert "1 closer than 1 R_th" in on_top.reason and "b02-warm" in on_top.reason


def test_first_doublet_grants_stay_under_the_spacing_rule():
    doc = tomllib.loads(scenario_path("city-dense").read_text())
    pred = copy.deepcopy(doc)
    pred["buildings"]["permit_rule"] = "predicted"
    assert first_doublet_grants(parse_scenario(pred)) == first_doublet_grants(parse_scenario(doc))


def test_the_shipped_predicted_city_is_city_dense_with_the_predicted_rule():
    dense = tomllib.loads(scenario_path("city-dense").read_text())
    pred = tomllib.loads(scenario_path("city-dense-predicted").read_text())
    assert pred["buildings"].pop("permit_rule") == "predicted"
    assert "permit_rule" not in dense["buildings"]
    for doc in (dense, pred):
        doc.pop("name"), doc.pop("description")
    assert pred == dense
    assert load_scenario("city-dense-predicted").buildings.permit_rule == "predicted"
    assert load_scenario("city-dense").buildings.permit_rule == "spacing"


# --------------------------------------------------------------------------- service and bus


def test_the_aquifer_service_check_decides_hand_placed_sites():
    """The authority on the aquifer service's own check (city-smoke's model): a cold well 60 m from
    the neighbour's warm well is denied naming it with a value above the limit; a site 300 m away
    is granted."""
    sc = predicted_city()
    svc = AquiferService(InProcessHub().session("aquifer"), sc, "t")
    pa = PermitAuthority(sc, check=svc.permit_check)
    limit = sc.coordination.interaction_limit_k
    pa.wells.append(PlacedWell("b02-warm", "b02", "warm", 500.0, 500.0, radius_m=50.9, volume_m3=V))
    pa.wells.append(PlacedWell("b02-cold", "b02", "cold", 700.0, 500.0, radius_m=50.9, volume_m3=V))
    denied = pa.decide(request("b01", 0, warm=(500.0, 760.0), cold=(500.0, 560.0)), ENV)
    assert not denied.granted, denied.reason
    assert "b02-warm" in denied.reason or "b01-cold" in denied.reason
    assert max(pa.harmed_max_k.values()) > limit
    granted = pa.decide(request("b01", 1, warm=(200.0, 850.0), cold=(200.0, 650.0)), ENV)
    assert granted.granted, granted.reason
    assert svc.state.permit_checks == 2 and svc.stats()["permit_check_ms_median"] > 0


def test_the_coordinator_asks_the_aquifer_over_the_bus_and_bad_queries_are_dropped():
    sc = predicted_city()
    hub = InProcessHub()
    svc = AquiferService(hub.session("aquifer"), sc, "t")
    svc.attach()
    coord = Coordinator(hub.session("coord"), sc, "t")
    coord.state.members.services.add("aquifer")
    rep = coord.state.permits.decide(request("b01", 0), ENV)
    assert rep.granted, rep.reason  # an empty aquifer: the first ranked site passes
    assert svc.state.permit_checks == 1 and coord.state.permits.checks_sent == 1
    key = m.Keys("t").aquifer_permit_check
    bus = hub.session("x")
    assert bus.query(key, payload=b"{not json") == []
    forged = coord.state.permits.check_request(
        request("b02", 0), {**ENV, "sender": "b02"}, 3, (500.0, 500.0), (700.0, 500.0)
    )
    assert bus.query(key, payload=forged.to_bytes()) == []  # a building may not ask: sender checked
    assert svc.state.dropped_invalid[key] == 2 and svc.state.permit_checks == 1
    coord.state.members.services.discard("aquifer")  # gone: denied at once, not after the deadline
    gone = coord.state.permits.decide(request("b02", 0), ENV)
    assert not gone.granted and coord.state.permits.denied_by_reason["unchecked"] == 1
