"""The dense-city study without processes: the permit-policy lever and the checks' arithmetic."""

from __future__ import annotations

import json

import pytest

from grid.errors import ConfigError
from grid.study.dense_checks import dense_checks
from grid.study.design import build_design, load_study_spec, parse_study_spec, resolve_study
from grid.study.fig5_checks import fig5_checks
from grid.study.outcomes import read_outcomes
from grid.study.report import summary_lines

LEVERS = ["permit_policy", "coordination"]


def _err(fn) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        fn()
    return info.value


def test_the_permit_policy_lever_sets_spacing_factor_and_permit_rule_together():
    spec, path = load_study_spec("dense")
    study = resolve_study(spec, spec_path=path)
    assert study.base_name == "city-dense" and study.buildings == 25 and study.seeds >= 5
    design = build_design(study)
    assert len(design["policies"]) == 8 and len(design["experiments"]) == 8 * study.seeds
    mapped = {
        (e["levers"]["permit_policy"], e["levers"]["coordination"]): (
            e["scenario_values"]["buildings.spacing_factor"],
            e["scenario_values"]["buildings.permit_rule"],
            e["scenario_values"]["coordination.algorithm"],
        )
        for e in design["experiments"]
    }
    assert mapped[("d3", "off")] == (3.0, "spacing", "accept")
    assert mapped[("d2.25", "admm")] == (2.25, "spacing", "admm")
    assert mapped[("d1.75", "off")] == (1.75, "spacing", "accept")
    assert mapped[("predicted", "admm")] == (3.0, "predicted", "admm")
    quick = resolve_study(spec, spec_path=path, quick=True)
    assert quick.seeds == 2 and quick.buildings < 25 and quick.periods < study.periods


def _study(levers):
    return parse_study_spec({"name": "t", "base": "smoke", "seeds": 1, "levers": levers})


def test_a_map_table_must_name_exactly_the_levers_keys():
    keys = ["buildings.spacing_factor", "buildings.permit_rule"]
    bad = {"x": {"key": keys, "values": ["a"], "map": {"a": {"buildings.spacing_factor": 2.0}}}}
    err = _err(lambda: resolve_study(_study(bad)))
    assert err.field == "levers.x.map.a" and err.value == ["buildings.spacing_factor"]
    # each key's value is checked against the scenario field (permit_rule is spacing or predicted)
    wrong = {"x": {"key": keys, "values": ["a"], "map": {"a": {keys[0]: 2.0, keys[1]: "guessed"}}}}
    err = _err(lambda: resolve_study(_study(wrong)))
    assert err.field == "levers.x.values[0]" and err.value == "guessed" and "buildings.permit_rule" in str(err)
    # the permit_policy lever cannot be combined with a spacing_factor lever (both set the key)
    both = {"permit_policy": {"values": ["d3"]}, "spacing_factor": {"values": [2.0]}}
    assert _err(lambda: resolve_study(_study(both))).field == "levers.spacing_factor.key"


def test_unknown_permit_policy_and_reserved_lever_names_are_errors():
    err = _err(lambda: resolve_study(_study({"permit_policy": {"values": ["d3", "d2"]}})))
    assert err.field == "levers.permit_policy.values" and err.value == "d2"
    err = _err(lambda: resolve_study(_study({"policy": {"key": "buildings.spacing_factor", "values": [2.0]}})))
    assert err.field == "levers.policy" and "workbench" in str(err)


def test_the_reader_takes_the_field_limit_figures(tmp_path):
    summary = {"outcome": {"well_weeks_over_limit": 3, "interaction_limit_k": 0.5, "max_simulated_disturbance_k": 0.6}}
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    out, src = read_outcomes(tmp_path, 2)
    assert out["well_weeks_over_limit"] == 3 and out["interaction_limit_k"] == 0.5
    assert src["well_weeks_over_limit"] == "summary.json:outcome.well_weeks_over_limit"


# --------------------------------------------------------------------------- the checks


def _row(scn, pol, mode, *, eff=0.8, alloc=1.0, dist=1.0, sim=0.4, over=0, status="ok", systems=10, wells=20):
    return {
        "experiment": f"{pol}-{mode}_{scn}",
        "scenario": scn,
        "policy": f"p-{pol}-{mode}",
        "permit_policy": pol,
        "coordination": mode,
        "status": status,
        "adopted_buildings": systems,
        "active_wells": wells,
        "ghg_reduction_pct": 20.0,
        "mean_efficiency": eff,
        "max_simulated_disturbance_k": sim,
        "interaction_limit_k": 0.5,
        "well_weeks_over_limit": over,
        "specific_ghg_saved_t_per_m3_allocated": alloc,
        "specific_ghg_saved_t_per_m3_disturbed": dist,
    }


def _rows():
    rows = []
    for scn, ref_alloc in (("A", 1.0), ("B", 2.0)):
        rows.append(_row(scn, "d3", "off", eff=0.80, alloc=ref_alloc, dist=4.0, sim=0.9, over=5))
        rows.append(_row(scn, "d3", "admm", eff=0.80, alloc=ref_alloc, dist=4.0))
        # 2.25: +50 % per m³ allocated in both seeds, efficiency 0.79 (within 0.02)
        rows.append(_row(scn, "d2.25", "off", eff=0.70, alloc=1.2 * ref_alloc))
        rows.append(_row(scn, "d2.25", "admm", eff=0.79, alloc=1.5 * ref_alloc, dist=5.0, sim=0.51))
        # 1.75: +20 % and +30 %, efficiency 0.75 (below 0.80 - 0.02)
        gain = 1.2 if scn == "A" else 1.3
        rows.append(_row(scn, "d1.75", "off", eff=0.70))
        rows.append(_row(scn, "d1.75", "admm", eff=0.75, alloc=gain * ref_alloc, sim=0.53 if scn == "B" else 0.3))
        rows.append(_row(scn, "predicted", "off"))
    # predicted, coordinated: seed A has wells over the limit for 2 weeks, seed B failed
    rows.append(_row("A", "predicted", "admm", eff=0.81, alloc=1.0, dist=2.0, sim=0.45, over=2))
    rows.append(_row("B", "predicted", "admm", status="failed"))
    return rows


def test_the_limit_check_counts_every_coordinated_experiment_and_the_failed_ones():
    c = dense_checks(_rows(), LEVERS)["limit_held_coordinated"]
    # coordinated ok: d3 x2, d2.25 x2 (0.51 <= 0.52), d1.75 x2 (B at 0.53 > 0.52), predicted A (2 weeks over)
    assert c["n"] == 7 and c["holds"] == 5 and c["passed"] is False
    assert c["failed_experiments"] == ["predicted-admm_B"]
    broke = {(e["permit_policy"], e["experiment"]) for e in c["experiments"] if not e["holds"]}
    assert broke == {("d1.75", "d1.75-admm_B"), ("predicted", "predicted-admm_A")}
    # the uncoordinated reference over the limit does not count
    assert all(e["coordination"] == "admm" for e in c["experiments"])
    ok_only = [r for r in _rows() if r["permit_policy"] in ("d3", "d2.25")]
    assert dense_checks(ok_only, LEVERS)["limit_held_coordinated"]["passed"] is True


def test_the_efficiency_check_compares_each_coordinated_dense_policy_with_uncoordinated_d3():
    c = dense_checks(_rows(), LEVERS)["efficiency_vs_uncoordinated_d3"]
    assert set(k for k in c if isinstance(c[k], dict)) == {"d2.25-admm", "d1.75-admm", "predicted-admm"}
    assert c["d2.25-admm"]["reference_median"] == pytest.approx(0.80)
    assert c["d2.25-admm"]["goal"] == pytest.approx(0.78)
    assert c["d2.25-admm"]["passed"] is True and c["d2.25-admm"]["seeds_within_tolerance"] == 2
    assert c["d1.75-admm"]["passed"] is False
    assert c["d1.75-admm"]["paired_difference"]["median"] == pytest.approx(-0.05)
    # predicted: one ok seed (0.81), paired with seed A only
    assert c["predicted-admm"]["passed"] is True and c["predicted-admm"]["paired_difference"]["n"] == 1


def test_the_specific_savings_are_paired_per_seed_on_both_volumes():
    c = dense_checks(_rows(), LEVERS)["specific_savings_vs_uncoordinated_d3"]
    alloc = c["specific_ghg_saved_t_per_m3_allocated"]
    assert alloc["goal_gain_pct"] == 40.0
    assert alloc["d2.25-admm"]["gain_pct"]["median"] == pytest.approx(50.0)
    assert alloc["d2.25-admm"]["passed"] is True and alloc["d2.25-admm"]["seeds_at_goal"] == 2
    # paired: +20 % and +30 % (the medians' ratio, 1.95 / 1.5 = 1.3, is not the paired figure)
    d175 = alloc["d1.75-admm"]
    assert d175["gain_pct"]["median"] == pytest.approx(25.0) and d175["passed"] is False
    assert d175["ratio_of_medians"] == pytest.approx((1.2 * 1.0 + 1.3 * 2.0) / 2 / 1.5)
    assert alloc["d3-admm"]["gain_pct"]["median"] == pytest.approx(0.0)
    assert alloc["d3-admm"]["passed"] is None and alloc["d3-admm"]["goal_gain_pct"] is None  # no goal at d = 3
    assert alloc["predicted-admm"]["gain_pct"]["n"] == 1  # seed B failed
    dist = c["specific_ghg_saved_t_per_m3_disturbed"]
    assert dist["goal_gain_pct"] is None and dist["d2.25-admm"]["passed"] is None
    assert dist["d2.25-admm"]["gain_pct"]["median"] == pytest.approx(25.0)  # 5 against 4
    assert dist["predicted-admm"]["gain_pct"]["median"] == pytest.approx(-50.0)


def test_the_table_holds_every_policy_and_mode_with_median_and_range():
    rows = _rows()
    by_name = {r["experiment"]: r for r in rows}
    by_name["d3-off_A"]["adopted_buildings"], by_name["d3-off_B"]["adopted_buildings"] = 8, 12
    table = dense_checks(rows, LEVERS)["table"]
    assert len(table) == 8
    d3_off = next(t for t in table if t["permit_policy"] == "d3" and t["coordination"] == "off")
    assert d3_off["adopted_buildings"]["median"] == pytest.approx(10.0)
    assert d3_off["adopted_buildings"]["p10"] == pytest.approx(8.4) and d3_off["adopted_buildings"]["p90"] == 11.6
    assert set(d3_off) >= {
        "active_wells",
        "ghg_reduction_pct",
        "mean_efficiency",
        "max_simulated_disturbance_k",
        "specific_ghg_saved_t_per_m3_allocated",
        "specific_ghg_saved_t_per_m3_disturbed",
    }
    pred = next(t for t in table if t["permit_policy"] == "predicted" and t["coordination"] == "admm")
    assert pred["ok"] == 1


def test_the_dense_checks_need_their_levers_and_print_their_verdicts():
    assert "skipped" in dense_checks([], ["spacing_factor", "coordination"])
    assert "skipped" in fig5_checks(_rows(), LEVERS)
    lines = summary_lines({"checks": dense_checks(_rows(), LEVERS)})
    assert any(x.startswith("limit held in the field (coordinated): 5 of 7") and "1 failed" in x for x in lines)
    assert any("d1.75-admm" in x and "goal NOT met" in x for x in lines)
