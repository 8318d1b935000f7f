"""The field's forecast on the MODFLOW 6 backend: MODFLOW 6's field split by a shadow attribution
(aquifer.shadow) and carried forward by the embedded operator (aquifer.forecast).

* :func:`aquifer.shadow.split_field` splits a field by its parts: sums to the field, keeps
  every part's sign, shares where the parts have the field's sign, the rest unattributed.
* Through the aquifer service on MODFLOW 6 (two doublets, 40 weeks; tests marked ``mf6``
  are skipped with the reason when MODFLOW 6 is missing): every period's ``Forecast`` is a
  valid message, made with the plans that are then applied, and scored against the
  field-attributed disturbance MODFLOW 6 then shows, with the coordinated city's targets
  (p95 <= 0.03 K one period ahead, <= 0.1 K at the horizon); the split of MODFLOW 6's field
  agrees with an independent embedded model's own attribution; the forecast's total ΔT at
  the wells, with the model's own numerics, follows MODFLOW 6's.
"""

from __future__ import annotations

import numpy as np
import pytest

from aquifer.shadow import split_field

# --------------------------------------------------------------------------- without MODFLOW 6


def test_split_field_sums_to_the_field_keeps_signs_and_shares():
    parts = np.array(
        [
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # "" (the rest)
            [1.0, 2.0, 1.0, 0.5, 1e-9, 0.0],  # a warm group
            [3.0, -1.0, -1.0, 0.0, 0.0, 0.0],  # a group of the other sign in cells 1, 2
        ]
    )
    field = np.array([8.0, 1.5, -3.0, -0.2, 0.4, 0.0])
    out = split_field(parts, field, rest=0)
    assert out.sum(axis=0) == pytest.approx(field, abs=1e-12)
    assert np.all(out[1:] * parts[1:] >= 0.0)  # no part changes sign
    assert out[1:, 0] == pytest.approx(parts[1:, 0] * 8.0 / 4.0)  # one sign: shares of the field
    # mixed signs, |d| < P + N: each part moves by |part| d / (P + N) = 0.5 / 3
    assert out[1:, 1] == pytest.approx([2.0 + 2.0 / 6.0, -1.0 + 1.0 / 6.0])
    # a field colder than the positive parts can hold: the positive part drops to 0, the cold one takes it
    assert out[:, 2] == pytest.approx([0.0, 0.0, -3.0])
    # a field of a sign no part has, and a cell below the floor: unattributed
    assert out[:, 3] == pytest.approx([-0.2, 0.0, 0.0]) and out[:, 4] == pytest.approx([0.4, 1e-9, 0.0])
    assert np.array_equal(parts[1], [1.0, 2.0, 1.0, 0.5, 1e-9, 0.0])  # pure


def test_the_shadow_carries_another_models_field_split_by_source_also_with_a_well_added():
    """A field from other numerics (one implicit step a period instead of 4: up to 0.5 K apart at
    the wells after a period) stands in for MODFLOW 6: the shadow's parts add up to it in every
    cell after every period, a group's part is of the other sign no more than in the embedded
    model's own attribution, a doublet added after 4
    weeks gets its own groups, and the split disturbance at a's warm well (-1.611 K) is within
    10 % of the one the field's own model attributes (-1.606 K)."""
    from aquifer.embedded import EmbeddedAquifer
    from aquifer.model import Well, box_aquifer
    from aquifer.scenario_model import source_group
    from aquifer.shadow import ShadowAttribution

    first = (Well("a-warm", "a", 210.0, 300.0, kind="warm"), Well("a-cold", "a", 90.0, 300.0, kind="cold"))
    late = (Well("b-warm", "b", 410.0, 300.0, kind="warm"), Well("b-cold", "b", 270.0, 300.0, kind="cold"))
    spec = box_aquifer(500.0, 20.0, wells=first)
    groups = {w.well_id: source_group(w.building_id, w.kind) for w in first}
    other = EmbeddedAquifer(spec, substeps=1, attribution=groups)
    shadow = ShadowAttribution(spec, groups, substeps=4)
    wrong = wrong_own = 0.0
    for k in range(26):
        if k == 4:
            for w in late:
                other.add_well(w, source_group(w.building_id, w.kind))
                shadow.add_well(w, source_group(w.building_id, w.kind))
        ids = [w.well_id for w in other.wells]
        # a stores heat for 13 weeks, then draws it back; b stores cold 60 m east of a's warm well
        inject = {"a-warm": 16.0, "b-cold": 8.0} if k < 13 else {"a-cold": 8.0, "b-cold": 8.0}
        flows = {w: (50.0 if w in inject else -50.0) for w in ids}
        temps = {w: t for w, t in inject.items() if w in ids}
        other.step(flows, temps, 168.0)
        shadow.step(flows, temps, 168.0, other.theta)
        parts = shadow.model._attr
        assert parts is not None and np.abs(parts.sum(axis=0) - other.theta).max() < 1e-9
        labels = shadow.model._attr_groups
        wrong = max(wrong, _wrong_sign_k(shadow.model))
        wrong_own = max(wrong_own, _wrong_sign_k(other))
    assert set(labels) == {"", "a:warm", "a:cold", "b:warm", "b:cold"}
    own = other.attributed_delta_t_k("a-warm")["b:cold"]
    split = shadow.attributed_delta_t_k("a-warm")["b:cold"]
    assert own < -0.1 and abs(split - own) < 0.1 * abs(own), (own, split)
    assert 0.1 < shadow.max_correction_k < 1.0 and shadow.max_unattributed_k < 0.01
    # a warm group's part is below ambient only where the TVD limiter, taken at the summed field,
    # undershoots in it: as much as in the embedded model's own attribution (measured 0.129 / 0.101 K)
    assert wrong_own > 0.01 and wrong < 1.5 * wrong_own, (wrong, wrong_own)


def _wrong_sign_k(model) -> float:
    """The largest value of a warm group's part below 0, or of a cold group's above 0 [K]."""
    out = 0.0
    for g, label in enumerate(model._attr_groups):
        sign = {"warm": -1.0, "cold": 1.0}.get(label.rpartition(":")[2], 0.0)
        out = max(out, float((sign * model._attr[g]).max()))
    return out


# --------------------------------------------------------------------------- with MODFLOW 6

PERIODS, H = 40, 13
SITES = {"a": ((290.0, 400.0), (150.0, 400.0)), "b": ((510.0, 400.0), (370.0, 400.0))}  # warm, cold [m]
SCALE = {"a": 1.0, "b": 0.8}
WELL_SIGNS = (("warm", 1.0), ("cold", -1.0))


def _u(b: str, k: int) -> float:
    """A seasonal doublet flow into the warm well [m³/h]: charging for 26 weeks, then discharging."""
    return 60.0 * SCALE[b] * float(np.cos(2 * np.pi * (k + 0.5) / 52))


def _scenario():
    from grid.protocol.scenario import parse_scenario

    return parse_scenario(
        dict(
            name="two_doublets_mf6",
            periods=PERIODS,
            period_h=168.0,
            horizon=H,
            buildings=dict(
                count=2,
                layout="explicit",
                margin_m=60.0,
                site=[dict(id=b, warm_xy_m=list(w), cold_xy_m=list(c)) for b, (w, c) in SITES.items()],
            ),
            aquifer=dict(backend="mf6", size_m=800.0, cell_size_m=20.0),
            coordination=dict(forecast_periods=H),
        )
    )


def _applied(b: str, k: int, sc):
    from grid.protocol import messages as m

    u = _u(b, k)
    a = sc.aquifer
    wells = [
        m.WellFlow(well_id=f"{b}-warm", kind="warm", flow_m3_per_h=u, inj_temp_c=a.warm_injection_temp_c),
        m.WellFlow(well_id=f"{b}-cold", kind="cold", flow_m3_per_h=-u, inj_temp_c=a.cold_injection_temp_c),
    ]
    return m.Applied(
        sender=b,
        run_id="t",
        period=k,
        sim_time_h=168.0 * k,
        agent_id=b,
        u_m3_per_h=u,
        wells=wells,
        demand_gj=0.0,
        delivered_heat_gj=0.0,
        delivered_cold_gj=0.0,
        backup_gj=0.0,
        electricity_gj=0.0,
        q_s_gj=0.0,
        s_h=0,
        s_n=1,
        status="optimal",
        solve_ms=0.0,
    )


@pytest.mark.mf6
def test_the_mf6_backends_forecast_against_the_field_mf6_then_shows():
    from aquifer.embedded import EmbeddedAquifer
    from aquifer.forecast import forecast_field
    from aquifer.mf6_live import Mf6Aquifer
    from aquifer.scenario_model import field_disturbance_k, scenario_spec, source_group
    from aquifer.service import AquiferService
    from coordinator.forecast import prediction_errors
    from grid.protocol import messages as m
    from grid.runtime.bus import InProcessHub

    sc = _scenario()
    hub = InProcessHub()
    svc = AquiferService(hub.session("aquifer"), sc, "t")
    model = svc.model
    assert isinstance(model, Mf6Aquifer) and model.attributed_model() is not None
    spec = scenario_spec(sc)
    # an independent embedded model with its own attribution, stepped with the same flows
    emb = EmbeddedAquifer(spec, attribution={w.well_id: source_group(w.building_id, w.kind) for w in spec.wells})
    amb = sc.aquifer.ambient_temp_c
    a = sc.aquifer
    temps = {w.well_id: a.warm_injection_temp_c if w.kind == "warm" else a.cold_injection_temp_c for w in spec.wells}
    own_numerics: dict[int, np.ndarray] = {}  # k -> (wells, H) total ΔT forecast with 4 substeps
    own_ids: tuple[str, ...] = ()
    simulated: dict[int, dict[str, float]] = {}
    totals: dict[int, dict[str, float]] = {}
    split_gap = 0.0
    for k in range(PERIODS):
        plans = {b: [_u(b, k + h) for h in range(H + 1)] for b in SITES}
        svc.state.decisions[k] = (
            m.Decision(
                sender="coordinator",
                run_id="t",
                period=k,
                sim_time_h=168.0 * k,
                rounds_used=1,
                accepted_u_m3_per_h={b: u[0] for b, u in plans.items()},
                planned_flow_m3_per_h=plans,
            ),
            0.0,
        )
        applied = {b: _applied(b, k, sc) for b in SITES}
        svc.state.applied[k] = dict(applied)
        if k in (8, 20):
            # the state after period k - 1 carried H periods forward with the model's own numerics
            fc = forecast_field(
                model.attributed_model(),
                [{f"{b}-{kind}": sign * _u(b, k + h) for b in SITES for kind, sign in WELL_SIGNS} for h in range(H)],
                temps,
                168.0,
                substeps=model.substeps,
            )
            own_numerics[k] = fc.parts_k.sum(axis=0)
            own_ids = fc.well_ids
        state = svc.step(k)
        flows = {w.well_id: w.flow_m3_per_h for ap in applied.values() for w in ap.wells}
        emb.step(flows, {w: temps[w] for w, q in flows.items() if q > 0}, 168.0)
        assert state.disturbance_from_field
        simulated[k] = {w.well_id: w.disturbance_k for w in state.wells}
        totals[k] = {w.well_id: w.temp_c - amb for w in state.wells}
        own = field_disturbance_k(emb) or {}
        split_gap = max(split_gap, max(abs(simulated[k][w] - own[w]) for w in own))
        parts = {w.well_id: model.attributed_delta_t_k(w.well_id) for w in model.wells}
        assert max(abs(sum(p.values()) - totals[k][w]) for w, p in parts.items()) < 1e-9  # the split is MF6's field

    forecasts = [m.decode(p, m.Forecast) for key, p in hub.trace if key == svc.state.keys.aquifer_forecast]
    assert len(forecasts) == PERIODS - 1  # one before every period but the first
    for fc_msg in forecasts:
        assert isinstance(fc_msg, m.Forecast)
        # the whole forecast horizon, past the run's end too (the coupling set keeps one shape)
        assert fc_msg.steps == H and fc_msg.baseline_period == fc_msg.period - 1
        assert fc_msg.well_ids == ["a-warm", "a-cold", "b-warm", "b-cold"]
        assert fc_msg.compute_ms > 0.0
        for src in fc_msg.sources:  # other buildings' opposite-kind parts only
            wid = fc_msg.well_ids[src.well]
            assert src.building_id != wid.split("-")[0] and src.kind != wid.split("-")[1]
    predictions = {
        f.period: {w: f.disturbance_k[i] for i, w in enumerate(f.well_ids)} for f in forecasts if f.steps == H
    }
    err = prediction_errors(predictions, simulated, [1, H])
    peak = max(max(v.values()) for v in simulated.values())
    print(f"\nforecast vs MF6's attributed disturbance: {err} (peak {peak:.3f} K)")
    assert peak > 0.3, peak  # the doublets do disturb each other
    assert err["h1"]["count"] >= 80 and err[f"h{H}"]["count"] >= 80
    assert err["h1"]["p95"] <= 0.03, err
    assert err[f"h{H}"]["p95"] <= 0.1, err
    # the split of MODFLOW 6's field against an embedded model's own attribution (the backends'
    # tolerance for the disturbance of interacting doublets, docs/aquifer.md)
    print(f"MF6's split vs the embedded attribution: {split_gap:.4f} K")
    assert split_gap < 0.1, split_gap
    # with the model's own numerics the forecast's total ΔT at the wells follows MODFLOW 6's
    worst = max(
        abs(own_numerics[k][i, h] - totals[k + h][w])
        for k in own_numerics
        for i, w in enumerate(own_ids)
        for h in range(H)
    )
    print(f"total ΔT at the wells, forecast (4 substeps) vs MF6: {worst:.4f} K")
    assert worst < 0.1, worst
    stats = svc.stats()
    print(
        f"forecast {stats['forecast_ms_median']:.0f} ms, step {stats['step_ms_median']:.0f} ms (median), "
        f"shadow {np.median(model._shadow.step_ms):.0f} ms, correction {stats['max_shadow_correction_k']:.4f} K, "
        f"unattributed {stats['max_unattributed_k']:.2e} K"
    )
    assert stats["forecasts"] == PERIODS - 1 and stats["backend"] == "mf6"
    assert 0.0 < stats["max_shadow_correction_k"] < 0.2
    assert stats["max_unattributed_k"] < 0.01
