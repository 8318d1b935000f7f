"""Two-way coupling in the aquifer model: interference lowers what a building gets; wells
added during a run keep the model's energy balance and its source attribution."""

from __future__ import annotations

import pytest

from agents.ates_model import PHYSICAL
from agents.plant import Doublet, plant_step
from aquifer.embedded import EmbeddedAquifer
from aquifer.model import Well, box_aquifer
from aquifer.scenario_model import source_group
from aquifer.service import AquiferService
from aquifer.service_inputs import add_doublet
from grid.protocol import messages as m
from grid.protocol.scenario import load_scenario
from grid.runtime.bus import InProcessHub

KW = dict(warm_inj_c=16.0, cold_inj_c=8.0, ambient_c=12.0)


def heat_season_ground_gj(gap_m: float) -> float:
    """Building A's doublet stores heat for 20 weeks while building B, whose cold well sits
    ``gap_m`` east of A's warm well, stores cold; then A heats for 6 weeks through the plant
    step at the temperatures its warm well draws. Returns A's ground energy of those 6 weeks."""
    a_warm, a_cold = Well("a-warm", "a", 200.0, 300.0, kind="warm"), Well("a-cold", "a", 200.0, 100.0, kind="cold")
    b_cold, b_warm = (
        Well("b-cold", "b", 200.0 + gap_m, 300.0, kind="cold"),
        Well("b-warm", "b", 200.0 + gap_m, 100.0, kind="warm"),
    )
    spec = box_aquifer(400.0 + gap_m, 20.0, wells=(a_warm, a_cold, b_cold, b_warm))
    aq = EmbeddedAquifer(spec, solver="direct")
    q = 60.0
    for _ in range(20):  # A charges its warm well, B charges its cold well (B heats in summer, say)
        aq.step({"a-warm": q, "a-cold": -q, "b-cold": q, "b-warm": -q}, {"a-warm": 16.0, "b-cold": 8.0}, period_h=168.0)
    ground = 0.0
    doublet = [Doublet("a-warm", "a-cold")]
    for _ in range(6):
        temps = aq.well_temperatures_c()
        out = plant_step(PHYSICAL, doublet, 0.0, -q, 2000.0, temps, **KW)
        flows = {w.well_id: w.flow_m3_per_h for w in out.wells}
        aq.step(flows, {w.well_id: w.inj_temp_c for w in out.wells if w.flow_m3_per_h > 0}, period_h=168.0)
        ground += out.ground_energy_gj
    return ground


def test_a_neighbours_cold_well_close_to_my_warm_well_lowers_my_ground_energy():
    near, far = heat_season_ground_gj(40.0), heat_season_ground_gj(400.0)
    # measured: about 12 % less ground heat with B's cold well 40 m away (R_th of A's warm well ~ 72 m)
    assert near < 0.95 * far, (near, far)
    assert far > 0


def test_wells_added_through_permits_keep_the_balance_and_the_attribution():
    sc = load_scenario("city-smoke")
    hub = InProcessHub()
    svc = AquiferService(hub.session("aquifer"), sc, "t")
    assert svc.model.wells == ()
    env = dict(sender="coordinator", run_id="t", period=0, sim_time_h=0.0)
    plot = sc.site("b01").plot_m
    x = 0.5 * (plot[0] + plot[1])
    rep = m.PermitReply(
        **env,
        agent_id="b01",
        request_no=0,
        granted=True,
        warm_well_id="b01-warm",
        cold_well_id="b01-cold",
        warm_xy_m=(x, 200.0),
        cold_xy_m=(x, 400.0),
        thermal_radius_m=50.9,
        active_from_period=2,
    )
    flows = lambda q: {"b01-warm": q, "b01-cold": -q}  # noqa: E731
    for k in range(6):
        if k == 1:
            add_doublet(svc.state, rep)
            add_doublet(svc.state, rep)  # a repeated reply adds nothing
        f = flows(50.0) if k >= 2 else {}
        res = svc.model.step(f, {"b01-warm": 16.0} if f else {}, period_h=168.0)
        assert res.energy_balance_error < 1e-8
    assert {w.well_id for w in svc.model.wells} == {"b01-warm", "b01-cold"}
    parts = svc.model.attributed_delta_t_k("b01-warm")
    assert parts[source_group("b01", "warm")] > 1.0
    assert sum(parts.values()) == pytest.approx(svc.model.well_temperatures_c()["b01-warm"] - 12.0, abs=1e-6)
    assert svc.state.active_from["b01-warm"] == 2 and svc.state.wells_of["b01"] == {"b01-warm", "b01-cold"}
    # an Applied that pumps the wells before they are built is dropped
    early = m.Applied(
        sender="b01",
        run_id="t",
        period=1,
        sim_time_h=168.0,
        agent_id="b01",
        u_m3_per_h=50.0,
        wells=[m.WellFlow(well_id="b01-warm", kind="warm", flow_m3_per_h=50.0, inj_temp_c=16.0)],
        demand_gj=-100.0,
        delivered_heat_gj=0.0,
        delivered_cold_gj=100.0,
        backup_gj=0.0,
        electricity_gj=1.0,
        q_s_gj=0.0,
        s_h=0,
        s_n=1,
        status="optimal",
        solve_ms=1.0,
    )
    key = m.Keys("t").applied("b01")
    svc.handle(("msg", key, early.to_bytes(), 0.0))
    assert svc.state.dropped_invalid[key] == 1 and not svc.state.applied
