"""`grid study` without processes: study files, validation, the design, the run-output reader, the checks."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from grid.errors import ConfigError
from grid.study.design import (
    build_design,
    load_study_spec,
    parse_study_spec,
    resolve_study,
    shipped_studies,
)
from grid.study.fig5_checks import fig5_checks
from grid.study.outcomes import SCALAR_OUTCOMES, SERIES_OUTCOMES, read_outcomes
from grid.study.runner import default_jobs, prepare_folder

GRID = [sys.executable, "-m", "grid"]


def _spec(**extra):
    data = {
        "name": "t",
        "base": "smoke",
        "seeds": 2,
        "levers": {"spacing_factor": {"values": [2.25, 3.0]}, "coordination": {"values": ["off", "admm"]}},
        "uncertainties": {"seed": {}},
    }
    data.update(extra)
    return parse_study_spec(data)


def _err(fn) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        fn()
    return info.value


# --------------------------------------------------------------------------- study files


def test_shipped_studies_load_and_resolve_normal_and_quick():
    assert {"fig5", "fig5_uncertain"} <= set(shipped_studies())
    for name in shipped_studies():
        spec, path = load_study_spec(name)
        full = resolve_study(spec, spec_path=path)
        quick = resolve_study(spec, spec_path=path, quick=True)
        assert quick.periods < full.periods and quick.buildings < full.buildings
        assert quick.seeds < full.seeds
    fig5 = resolve_study(load_study_spec("fig5")[0])
    assert [p.name for p in fig5.levers] == ["spacing_factor", "coordination"]
    assert fig5.levers[0].values == (2.25, 2.75, 3.0) and fig5.levers[1].values == ("off", "admm")


def test_design_is_policies_times_seeds_with_the_scenario_keys_mapped():
    study = resolve_study(_spec(), seeds=3)
    design = build_design(study)
    assert len(design["policies"]) == 4 and len(design["scenarios"]) == 3
    assert len(design["experiments"]) == 12
    assert len({e["folder"] for e in design["experiments"]}) == 12
    seeds = sorted({e["uncertainties"]["seed"] for e in design["experiments"]})
    assert seeds == [1, 2, 3]  # study seed 1 (default), then +1
    off = [e for e in design["experiments"] if e["levers"]["coordination"] == "off"]
    assert {e["scenario_values"]["coordination.algorithm"] for e in off} == {"accept"}
    assert {e["scenario_values"]["buildings.spacing_factor"] for e in design["experiments"]} == {2.25, 3.0}
    # every policy runs on every seed (the pairing of the comparisons)
    per_policy = {}
    for e in design["experiments"]:
        per_policy.setdefault(e["policy"], set()).add(e["scenario"])
    assert all(s == set(design["scenarios"][i]["name"] for i in range(3)) for s in per_policy.values())


def test_latin_hypercube_uncertainties_are_deterministic_in_the_study_seed_and_scale_the_base():
    extra = {"uncertainties": {"seed": {}, "demand_scale": {"low": 0.5, "high": 1.5}}, "seed": 11}
    a = build_design(resolve_study(_spec(**extra), seeds=5))
    b = build_design(resolve_study(_spec(**extra), seeds=5))
    c = build_design(resolve_study(_spec(**{**extra, "seed": 12}), seeds=5))
    scales = [s["uncertainties"]["demand_scale"] for s in a["scenarios"]]
    assert scales == [s["uncertainties"]["demand_scale"] for s in b["scenarios"]]
    assert scales != [s["uncertainties"]["demand_scale"] for s in c["scenarios"]]
    # a Latin hypercube: one sample in each fifth of the range
    assert sorted(int((x - 0.5) / 0.2) for x in scales) == [0, 1, 2, 3, 4]
    exp = a["experiments"][0]
    base_heat = a["base_raw"]["demand"]["heat_gj_per_kd"]
    x = exp["uncertainties"]["demand_scale"]
    assert exp["scenario_values"]["demand.heat_gj_per_kd"] == pytest.approx(base_heat * x)


def test_the_demand_scale_moves_the_base_scenarios_own_demand_model_and_an_inert_key_is_refused():
    """On a standard-profile city (default) the demand scale multiplies demand.annual_heat_gj; the
    degree-day model's synthetic weather is not that city's, so an uncertainty on it is an error."""
    extra = {"base": "default", "uncertainties": {"seed": {}, "demand_scale": {"low": 0.8, "high": 1.2}}}
    d = build_design(resolve_study(_spec(**extra), seeds=2))
    assert d["base_raw"]["demand"]["model"] == "standard_profiles"
    exp = d["experiments"][0]
    x = exp["uncertainties"]["demand_scale"]
    assert exp["scenario_values"]["demand.annual_heat_gj"] == pytest.approx(
        d["base_raw"]["demand"]["annual_heat_gj"] * x
    )
    inert = {"base": "default", "uncertainties": {"seed": {}, "weather_noise_k": {"low": 0.5, "high": 2.0}}}
    err = _err(lambda: resolve_study(_spec(**inert), seeds=2))
    assert err.field == "uncertainties.weather_noise_k.key" and "standard_profiles" in str(err)
    # on a degree-day base the same uncertainty is taken
    resolve_study(_spec(uncertainties={"seed": {}, "weather_noise_k": {"low": 0.5, "high": 2.0}}), seeds=2)


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "extra, field",
    [
        ({"levers": {"spacing": {"values": [2.0]}}}, "levers.spacing"),
        ({"levers": {"x": {"key": "buildings.spacingg", "values": [2.0]}}}, "levers.x.key"),
        ({"uncertainties": {"seed": {}, "rain": {"low": 0, "high": 1}}}, "uncertainties.rain"),
        ({"levers": {"spacing_factor": {"values": []}}}, "levers.spacing_factor.values"),
        ({"uncertainties": {"seed": {}, "demand_scale": {"low": 1.2, "high": 1.2}}}, "uncertainties.demand_scale.high"),
        ({"levers": {"spacing_factor": {"values": [2.25, 99.0]}}}, "levers.spacing_factor.values[1]"),
        ({"levers": {"coordination": {"values": ["off", "magic"]}}}, "levers.coordination.values"),
        ({"overrides": {"buildings.cnt": 3}}, "overrides.buildings.cnt"),
        ({"uncertainties": {"demand_scale": {"low": 0.8, "high": 1.2}}}, "uncertainties"),
    ],
)
def test_bad_levers_and_uncertainties_name_the_key(extra, field):
    data = {
        "name": "t",
        "base": "smoke",
        "levers": {"spacing_factor": {"values": [3.0]}},
        "uncertainties": {"seed": {}},
    }
    data.update(extra)
    err = _err(lambda: resolve_study(parse_study_spec(data)))
    assert err.field == field, str(err)


def test_unknown_study_keys_are_rejected_by_the_schema():
    err = _err(lambda: parse_study_spec({"name": "t", "levers": {}, "sedes": 3}))
    assert err.field == "sedes" and "unknown key" in str(err)
    err = _err(lambda: parse_study_spec({"name": "t", "levers": {"spacing_factor": {"valeus": [3.0]}}}))
    assert err.field == "levers.spacing_factor.valeus"
    err = _err(lambda: parse_study_spec({"name": "t", "levers": {}, "seeds": 0}))
    assert err.field == "seeds"


def test_seed_count_below_one_is_an_error():
    assert _err(lambda: resolve_study(_spec(), seeds=0)).field == "--seeds"


def test_output_folder_of_another_study_or_other_files_is_refused(tmp_path):
    a = resolve_study(_spec(), seeds=2)
    b = resolve_study(_spec(), seeds=3)
    out = tmp_path / "s"
    design, done = prepare_folder(a, out, resume=False)
    assert done == 0 and (out / "study.json").is_file()
    err = _err(lambda: prepare_folder(b, out, resume=True))
    assert err.field == "--out" and "another study" in str(err)
    assert _err(lambda: prepare_folder(a, out, resume=False)).field == "--resume"
    again, _ = prepare_folder(a, out, resume=True)
    assert again == design
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("x")
    assert _err(lambda: prepare_folder(a, other, resume=False)).field == "--out"


def test_cli_prints_the_key_and_exits_2_before_any_run(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(
        'name = "bad"\nbase = "smoke"\n[levers.spacing_factor]\nvalues = [3.0]\n'
        "[levers.wellz]\nvalues = [1]\n[uncertainties.seed]\n"
    )
    out = tmp_path / "out"
    p = subprocess.run([*GRID, "study", str(bad), "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert "levers.wellz" in p.stderr and "unknown lever name" in p.stderr
    assert not out.exists()
    p = subprocess.run(
        [*GRID, "study", "fig5", "--seeds", "0", "--out", str(out)], capture_output=True, text=True, timeout=60
    )
    assert p.returncode == 2 and "--seeds = 0" in p.stderr
    assert not out.exists()


def test_default_jobs_follows_cores_and_memory():
    assert default_jobs(10, cores=2, available_mb=20_000) == 2
    assert default_jobs(10, cores=8, available_mb=5_000) == 1  # 2.1 GB per 10-building run
    assert default_jobs(3, cores=1, available_mb=100) == 1


# --------------------------------------------------------------------------- reading run outputs


def _write_run(folder: Path, *, city: bool, periods: int = 4, city_keys: dict | None = None) -> None:
    folder.mkdir(parents=True)
    cols = ["period", "ghg_emitted_t", "ghg_reference_t"]
    if city:
        cols += ["active_wells", "ghg_reduction_pct", "mean_efficiency", "simulated_disturbance_k"]
    with open(folder / "kpis.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for k in range(periods):
            row = [k, 1.0, 4.0]
            if city:
                row += [2 * (k + 1), 10.0 * k, "" if k < 2 else 0.5 + 0.1 * k, 0.01 * k]
            w.writerow(row)
    summary = {
        "periods_completed": periods,
        "wall_s": 3.5,
        "outcome": {
            "total_cost": 12.5,
            "max_interaction_violation_k": 0.0,
            "max_balance_violation_gj": 1.5,
            "max_simulated_disturbance_k": 0.25,
        },
    }
    if city:
        summary["city"] = {
            "active_wells": 8,
            "permits_denied": 1,
            "mean_efficiency": 0.8,
            "allocated_subsurface_m3": 2e6,
            "specific_ghg_saved_t_per_m3": 5e-6,
            "total_cost": 99.0,
            "ghg_reduction_t": 10.0,
            **(city_keys or {}),
        }
    (folder / "summary.json").write_text(json.dumps(summary))
    (folder / "kpis_totals.json").write_text(json.dumps({"ghg_saved_t": 12.0, "ghg_reference_t": 16.0}))
    (folder / "scenario.json").write_text(
        json.dumps({"buildings": {"count": 3, "design_volume_m3": 100000.0, "spacing_factor": 3.0}})
    )


def test_reader_takes_the_city_contract_when_present(tmp_path):
    _write_run(tmp_path / "r", city=True)
    out, src = read_outcomes(tmp_path / "r", 5)  # one period more than the run: NaN at the end
    assert out["active_wells"] == 8 and src["active_wells"] == "summary.json:city.active_wells"
    assert out["total_cost"] == 99.0  # city wins over outcome
    assert out["max_simulated_disturbance_k"] == 0.25 and src["max_simulated_disturbance_k"].endswith(
        "outcome.max_simulated_disturbance_k"
    )
    # an older run's only volume and specific figure were per m³ of design thermal volume; the allocated
    # volume of the spacing rule is (d / 2)² times it (d = 3 in scenario.json)
    assert out["design_thermal_subsurface_m3"] == 2e6 and src["design_thermal_subsurface_m3"].startswith("derived")
    assert out["specific_ghg_saved_t_per_m3_design_thermal"] == 5e-6
    assert out["allocated_subsurface_m3"] == pytest.approx(2.25 * 2e6)
    assert out["specific_ghg_saved_t_per_m3_allocated"] == pytest.approx(10.0 / (2.25 * 2e6))
    assert math.isnan(out["disturbed_subsurface_m3"]) and math.isnan(out["specific_ghg_saved_t_per_m3_disturbed"])
    assert list(out["series_active_wells"][:4]) == [2, 4, 6, 8] and math.isnan(out["series_active_wells"][4])
    eff = out["series_mean_efficiency"]
    assert math.isnan(eff[0]) and math.isnan(eff[1]) and eff[2] == pytest.approx(0.7)
    assert math.isnan(out["permits_requested"]) and src["permits_requested"] == "missing"


def test_reader_takes_the_three_subsurface_volumes_of_todays_city(tmp_path):
    keys = {
        "allocated_subsurface_m3": 4e6,
        "design_thermal_subsurface_m3": 2e6,
        "disturbed_subsurface_m3": 1e6,
        "specific_ghg_saved_t_per_m3_allocated": 2.5e-6,
        "specific_ghg_saved_t_per_m3_design_thermal": 5e-6,
    }
    _write_run(tmp_path / "r", city=True, city_keys=keys)
    out, src = read_outcomes(tmp_path / "r", 4)
    for name, value in keys.items():
        assert out[name] == value and src[name] == f"summary.json:city.{name}"
    # a specific figure the run did not write is derived from the volume it did
    assert out["specific_ghg_saved_t_per_m3_disturbed"] == pytest.approx(10.0 / 1e6)
    assert src["specific_ghg_saved_t_per_m3_disturbed"] == "derived: ghg_reduction_t / disturbed_subsurface_m3"


def test_reader_tolerates_todays_outputs_and_derives_what_it_can(tmp_path):
    _write_run(tmp_path / "r", city=False)
    out, src = read_outcomes(tmp_path / "r", 4)
    assert set(SCALAR_OUTCOMES) | set(SERIES_OUTCOMES) <= set(out)
    assert math.isnan(out["active_wells"]) and src["active_wells"] == "missing"
    assert np.isnan(out["series_active_wells"]).all()
    # cumulative: 100 * (4k - 1k) / 4k = 75 % in every period
    assert out["series_ghg_reduction_pct"] == pytest.approx(np.full(4, 75.0))
    assert src["series_ghg_reduction_pct"].startswith("derived")
    assert out["ghg_reduction_t"] == 12.0 and out["total_cost"] == 12.5
    # no permits: 3 buildings x 2 wells x pi R_th^2 H = 6 x (c_w / c_aq) x 100000 m3, and the spacing
    # rule (d = 3) allocates pi (d R_th / 2)^2 H to each well
    c_ratio = 4.18e6 / (0.3 * 4.18e6 + 0.7 * 2640.0 * 710.0)
    assert out["design_thermal_subsurface_m3"] == pytest.approx(6 * c_ratio * 100_000.0)
    assert out["allocated_subsurface_m3"] == pytest.approx(2.25 * 6 * c_ratio * 100_000.0)
    assert out["specific_ghg_saved_t_per_m3_design_thermal"] == pytest.approx(12.0 / (6 * c_ratio * 100_000.0))
    assert out["specific_ghg_saved_t_per_m3_allocated"] == pytest.approx(12.0 / (2.25 * 6 * c_ratio * 100_000.0))


def test_reader_of_an_empty_folder_is_all_nan(tmp_path):
    out, src = read_outcomes(tmp_path, 3)
    assert all(math.isnan(out[n]) for n in SCALAR_OUTCOMES)
    assert set(src.values()) == {"missing"}


# --------------------------------------------------------------------------- the Fig. 5 checks


def _row(scn, d, mode, wells, ghg, eff, spec=1.0, status="ok"):
    return {
        "scenario": scn,
        "policy": f"{d}-{mode}",
        "spacing_factor": d,
        "coordination": mode,
        "status": status,
        "active_wells": wells,
        "ghg_reduction_pct": ghg,
        "mean_efficiency": eff,
        "max_simulated_disturbance_k": 0.1,
        "total_cost": 10.0,
        "specific_ghg_saved_t_per_m3_allocated": spec,
    }


def test_checks_count_the_seeds_where_the_paper_ordering_holds_and_pair_the_modes():
    levers = ["spacing_factor", "coordination"]
    rows = []
    # seed A: ordering holds everywhere; seed B: wells and efficiency break it; seed C: failed at 3.0
    for scn, w, g, e in (
        ("A", (10, 8, 6), (30, 25, 20), (0.5, 0.6, 0.7)),
        ("B", (6, 8, 6), (30, 25, 20), (0.8, 0.6, 0.7)),
    ):
        for d, wi, gi, ei in zip((2.25, 2.75, 3.0), w, g, e):
            rows.append(_row(scn, d, "off", wi, gi, ei, spec=1.0))
            rows.append(_row(scn, d, "admm", wi, gi + 1.0, ei + 0.05, spec=1.5 if d == 2.25 else 1.0))
    rows.append(_row("C", 2.25, "off", 10, 30, 0.5))
    rows.append(_row("C", 3.0, "off", 1, 1, 1.0, status="failed"))
    c = fig5_checks(rows, levers)
    order = c["paper_ordering_uncoordinated"]
    assert (order["active_wells"]["holds"], order["active_wells"]["n"]) == (1, 2)
    assert (order["ghg_reduction_pct"]["holds"], order["ghg_reduction_pct"]["n"]) == (2, 2)
    assert order["mean_efficiency"]["fraction"] == 0.5
    eff = c["coordination_effect"]["admm"]["2.25"]["mean_efficiency"]
    assert eff["n"] == 2 and eff["median"] == pytest.approx(0.05) and eff["fraction_positive"] == 1.0
    spec = c["specific_ghg_savings"]["admm"]
    assert spec["coordinated_d"] == 2.25 and spec["uncoordinated_d"] == 3.0
    assert spec["gain_pct"]["median"] == pytest.approx(50.0) and spec["gain_pct"]["n"] == 2


def test_checks_are_skipped_without_the_fig5_levers():
    assert "skipped" in fig5_checks([], ["interaction_limit_k"])


def test_grid_study_is_registered_and_keeps_the_dependency_rule():
    from grid.cli.main import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert "study" in sub.choices
    # (grid.cli.main.build_parser loads the other packages' registered sub-commands by design; the study does not)
    code = (
        "import sys, grid.study.design, grid.study.report, grid.study.runner, grid.study.outcomes, grid.cli.study; "
        "grid.study.design.workbench(); "
        "print([m for m in sys.modules if m.split('.')[0] in ('agents', 'coordinator', 'aquifer')])"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "[]"


def test_the_workbench_import_reads_no_source_and_restores_inspect():
    """workbench() takes the frames without source lines only while it imports (grid/study/design.py)."""
    import inspect

    from grid.study.design import _outer_frames_without_source, workbench

    original = inspect.getouterframes
    with _outer_frames_without_source():
        frames = inspect.getouterframes(inspect.currentframe())
        assert frames[0][3] == "test_the_workbench_import_reads_no_source_and_restores_inspect"
        assert frames[0].code_context is None  # no source read
    assert inspect.getouterframes is original
    ema, samplers = workbench()
    assert inspect.getouterframes is original
    assert hasattr(ema, "Policy") and hasattr(samplers, "LHSSampler")
