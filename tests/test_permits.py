"""The permit authority's spacing rule (paper Section 3) on hand-placed wells, and bad requests."""

from __future__ import annotations

import copy
import math
import tomllib

import pytest

from coordinator.inbox import receive
from coordinator.permit_requests import decide_permit_requests, unarrived_permit_requests
from coordinator.permits import PermitAuthority, doublet_well_ids, first_doublet_grants
from coordinator.registry import make_algorithm
from coordinator.state import PeriodInProgress, new_state
from grid import physics
from grid.protocol import messages as m
from grid.protocol.scenario import load_scenario, parse_scenario, scenario_path
from grid.siting import PlacedWell, check_site

ENV = dict(sender="coordinator", run_id="t", period=3, sim_time_h=504.0)


def request(agent: str, no: int, volume: float = 100_000.0, warm=None, cold=None) -> m.PermitRequest:
    return m.PermitRequest(
        sender=agent,
        run_id="t",
        period=3,
        sim_time_h=504.0,
        agent_id=agent,
        request_no=no,
        design_volume_m3=volume,
        warm_xy_m=warm,
        cold_xy_m=cold,
    )


@pytest.fixture()
def city():
    return load_scenario("city-smoke")


def test_a_site_one_metre_inside_the_policy_is_denied_one_metre_outside_granted(city):
    """d * R̄ - 1 m from another building's well of the opposite kind: denied; + 1 m: granted."""
    pa = PermitAuthority(city)
    d = city.buildings.spacing_factor
    r_new = physics.thermal_radius_m(100_000.0, city.aquifer.thickness_m, city.aquifer.heat_capacity_j_per_m3_k)
    r_old = physics.thermal_radius_m(
        250_000.0, city.aquifer.thickness_m, city.aquifer.heat_capacity_j_per_m3_k
    )  # a bigger neighbour: R̄ is the mean of the two radii
    pa.wells.append(PlacedWell("b02-warm", "b02", "warm", 500.0, 500.0, radius_m=r_old))
    need = d * 0.5 * (r_new + r_old)
    own = d * r_new + 5.0
    for offset, granted in ((-1.0, False), (1.0, True)):
        cold = (500.0 + need + offset, 500.0)
        warm = (cold[0] + own, 500.0)
        rep = pa.decide(request("b01", int(granted), warm=warm, cold=cold), ENV)
        assert rep.granted is granted, rep.reason
        if not granted:
            assert "b02-warm" in rep.reason and f"{need:.0f} m" in rep.reason
    assert rep.warm_well_id == "b01-warm" and rep.active_from_period == 3 + 1 + city.adoption.construction_delay_periods


def test_same_kind_rule_and_own_pair():
    wells = [PlacedWell("x-warm", "x", "warm", 0.0, 0.0, radius_m=50.0)]
    # same kind closer than d_same * R̄
    ok, why = check_site(wells, (60.0, 0.0), (60.0, 400.0), 50.0, 3.0, 1.5)
    assert not ok and "warm well 60 m from warm well x-warm" in why
    assert check_site(wells, (76.0, 0.0), (76.0, 400.0), 50.0, 3.0, 1.5)[0]
    # the doublet's own wells are opposite wells too
    ok, why = check_site([], (0.0, 0.0), (149.0, 0.0), 50.0, 3.0, 1.0)
    assert not ok and "own warm and cold" in why


def test_random_sites_are_seeded_inside_the_plot_and_keep_the_policy(city):
    pa, pb = PermitAuthority(city), PermitAuthority(city)
    for no in range(2):
        a, b = pa.decide(request("b01", no), ENV), pb.decide(request("b01", no), ENV)
        assert a.model_dump(exclude={"wall_time_ns"}) == b.model_dump(exclude={"wall_time_ns"})  # same seed, same sites
    plot = city.site("b01").plot_m
    granted = [w for w in pa.wells if w.building_id == "b01"]
    assert granted and all(plot[0] <= w.x_m <= plot[1] and plot[2] <= w.y_m <= plot[3] for w in granted)
    for i, w in enumerate(granted):
        for v in granted[i + 1 :]:
            factor = city.buildings.spacing_factor if v.kind != w.kind else city.buildings.same_kind_factor
            assert math.dist((w.x_m, w.y_m), (v.x_m, v.y_m)) >= factor * 0.5 * (w.radius_m + v.radius_m) - 1e-6
    assert doublet_well_ids("b01", 2) == ("b01-2-warm", "b01-2-cold")


@pytest.mark.parametrize(
    "req, category",
    [
        (request("b01", 0, volume=-5.0), "invalid"),
        (request("b01", 0, volume=float("nan")), "invalid"),
        (request("b01", 0, volume=float("inf")), "invalid"),
        (request("b77", 0), "unknown"),
        (request("b01", 0, warm=(2000.0, 500.0), cold=(2000.0, 800.0)), "outside"),
    ],
)
def test_bad_requests_get_a_denial_with_the_reason_and_are_counted(city, req, category):
    pa = PermitAuthority(city)
    rep = pa.decide(req, ENV)
    assert not rep.granted and rep.reason
    assert pa.denied_by_reason[category] == 1 and pa.requested == 1 and not pa.wells


def test_duplicates_and_the_doublet_limit(city):
    pa = PermitAuthority(city)
    assert pa.decide(request("b01", 0), ENV).granted
    dup = pa.decide(request("b01", 0), ENV)
    assert not dup.granted and "duplicate" in dup.reason
    assert pa.decide(request("b01", 1), ENV).granted  # city-smoke allows 2 doublets per building
    lim = pa.decide(request("b01", 2), ENV)
    assert not lim.granted and "max_doublets" in lim.reason
    assert pa.counts()["denied_by_reason"] == {"duplicate": 1, "limit": 1}


def test_tighter_spacing_grants_more_wells():
    """The policy lever itself: the same requests under d = 2.25 get more sites than under d = 3."""

    def wells_granted(d: float) -> int:
        sc = parse_scenario(
            {
                "seed": 2016,
                "buildings": {"count": 10, "layout": "plots", "plot_columns": 5, "spacing_factor": d},
                "adoption": {"enabled": True, "max_doublets": 4, "site_tries": 40},
            }
        )
        pa = PermitAuthority(sc)
        for no in range(4):
            for s in sc.sites:
                pa.decide(request(s.building_id, no), ENV)
        return len(pa.wells)

    assert wells_granted(2.25) >= 1.2 * wells_granted(3.0)


def test_in_the_dense_city_a_wider_spacing_rule_keeps_buildings_out():
    """city-dense: 25 buildings on the Section 3 aquifer. At d = 3 the permit authority finds no
    site for some buildings' first doublet; at d = 2.25 more buildings get a system. In the
    ten-building city space keeps no building out under any of the paper's rules."""
    doc = tomllib.loads(scenario_path("city-dense").read_text())
    with_systems = {}
    for d in (3.0, 2.75, 2.25, 1.75):
        dd = copy.deepcopy(doc)
        dd["buildings"]["spacing_factor"] = d
        sc = parse_scenario(dd)
        granted = first_doublet_grants(sc)
        assert len(set(granted)) == len(granted) and set(granted) <= set(sc.building_ids)
        with_systems[d] = len(granted)
    assert with_systems[3.0] < len(parse_scenario(doc).sites)  # demand exceeds space at d = 3
    assert with_systems[3.0] < with_systems[2.25]
    assert with_systems[3.0] <= with_systems[2.75] <= with_systems[2.25] <= with_systems[1.75]
    for name in ("city-d3", "city-d2.25"):
        sc = load_scenario(name)
        assert len(first_doublet_grants(sc)) == len(sc.sites)


def test_first_doublet_grants_follow_the_order_asked_and_the_authoritys_rule():
    """The first to ask gets a site; a building asks at most max_denials times."""
    sc = load_scenario("city-dense")
    order = list(reversed(sc.building_ids))
    granted = first_doublet_grants(sc, order)
    assert granted[0] == order[0]
    assert granted == [b for b in order if b in granted]
    # the same requests through a fresh authority: granted exactly for those buildings, wells kept apart
    pa = PermitAuthority(sc)
    for b in order:
        for no in range(sc.adoption.max_denials):
            if pa.decide(request(b, no), ENV).granted:
                break
    assert sorted({w.building_id for w in pa.wells}) == sorted(granted)
    for w, v in ((w, v) for w in pa.wells for v in pa.wells if w.kind != v.kind):
        assert math.dist((w.x_m, w.y_m), (v.x_m, v.y_m)) >= sc.buildings.spacing_factor * w.radius_m - 1e-6


def test_the_requests_of_a_period_are_decided_in_building_order_whatever_their_arrival():
    """At d = 3 the dense city has space for some buildings only: served as they came, the order
    of arrival would decide who gets a site. Queued and decided at the decision, it does not."""
    sc = load_scenario("city-dense")
    ids = list(sc.building_ids)
    assert first_doublet_grants(sc, ids) != first_doublet_grants(sc, ids[::-1])  # the order matters

    def decided(order: list[str]):
        st = new_state(sc, "t", make_algorithm("accept"))
        for b in order:
            receive(st, request(b, 0), 0.0)
        assert st.permit_requests and not st.permits.wells  # nothing decided on arrival
        step = decide_permit_requests(st, lambda query: None)
        replies = [o.message for o in step.send if isinstance(o.message, m.PermitReply)]
        wells = [w.well_id for w in st.permits.wells]
        return [(r.agent_id, r.granted, r.warm_xy_m, r.cold_xy_m) for r in replies], wells

    forward, backward = decided(ids), decided(ids[::-1])
    assert forward == backward
    assert [a for a, *_ in forward[0]] == sorted(ids)  # every request answered, in building order
    assert any(granted for _, granted, *_ in forward[0]) and not all(granted for _, granted, *_ in forward[0])


def _plan(agent: str, n: int, requests_sent: int) -> m.Plan:
    zeros = [0.0] * n
    env = {**ENV, "sender": agent}
    return m.Plan(
        **env,
        agent_id=agent,
        round=0,
        u_m3_per_h=zeros,
        energy_in_gj=zeros,
        q_s_gj=[0.0] * (n + 1),
        demand_gj=zeros,
        s_h=[0] * n,
        s_n=[0] * n,
        cost=0.0,
        status="optimal",
        solve_ms=0.0,
        permit_requests_sent=requests_sent,
    )


def test_the_decision_waits_for_the_requests_that_the_first_plans_announce():
    """A plan that says its building has sent a request names it until the request is in; once
    decided, or given up after the driver's wait, it is not waited for again."""
    sc = load_scenario("city-smoke")
    st = new_state(sc, "t", make_algorithm("accept"))
    st.current_period = 3
    st.period = PeriodInProgress(3, ["b01", "b02", "b03"])
    for agent, sent in (("b01", 1), ("b02", 0), ("b03", 2)):
        receive(st, _plan(agent, sc.horizon, sent), 0.0)
    receive(st, request("b03", 0), 0.0)  # decided earlier in a real run; here only its successor is asked
    assert unarrived_permit_requests(st) == [("b01", 0), ("b03", 1)]
    receive(st, request("b01", 0), 0.0)
    assert unarrived_permit_requests(st) == [("b03", 1)]  # b01's is waiting to be decided
    decide_permit_requests(st, lambda query: None)
    assert ("b01", 0) in st.permits.decided and unarrived_permit_requests(st) == [("b03", 1)]
    st.permit_requests_missed.add(("b03", 1))  # the driver's wait ran out
    assert unarrived_permit_requests(st) == []
