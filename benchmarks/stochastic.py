"""The scenario MPC against the deterministic one: solve times, and a closed loop on forecasts (issue 24).

Two parts, without processes (the single-building closed loop of
:mod:`agents.closed_loop`, the agents' own demand, climatology and forecast):

1. **Speed** at N = 45, S = 10 (physical preset, the first building of the city
   on its ``mpc.forecast``): per period, on the same state and forecast, the
   deterministic MIQP and the scenario MIQP (first stage binary, later modes
   relaxed: the default) and, for reference, the scenario MIQP with binary
   recourse on the preset's 4 binary steps. Each is timed end to end
   (``solve_ms``) and inside SCIP (``solver_ms``); the difference is the
   modelling overhead (cvxpy's DPP parameter update, the SCIP model update,
   reading the plan back). The scenario draws come from the error model fitted
   to the building's own forecast residuals so far, as the agent does.
2. **Closed loop** on the city (default ``city-smoke``, its horizon, 52 periods)
   over several seeds: every building with one doublet from period 0 (the
   agent's model of one doublet at ``buildings.design_volume_m3``), once with
   each mode on the same demand, forecast and seed. Per building-period:

   * a **violation**: the applied first move broke a demand-dependent bound of
     the first stage for the *actual* demand -- it moved more energy than the
     building could take (|Q_th| > delivered + 0.1 GJ: over-delivery, or a mode
     the demand's sign did not allow). Its rate over all building-periods is
     the empirical violation rate, to be read against epsilon;
   * **backup beyond plan**: backup that met demand the forecast did not foresee
     (``unplanned_backup_gj`` > 0.1 GJ, :func:`agents.forecast.unforeseen_gj`);
   * **(4d) violations**: periods whose stored energy left [Q_min, Q_max] by more than 1 MJ;
   * the **cost**: the applied periods' stage costs (the MPC objective on what
     the plant did, as the agents report it), and its premium of the scenario
     MPC in % of the deterministic one; the **GHG reduction** against the
     conventional reference (:func:`grid.ghg.ghg_t`); the stored energy at the
     end (the stage costs do not price it).

    python benchmarks/stochastic.py [--scenario city-smoke] [--seeds 5] [--periods 52]
                                    [--speed-periods 10] [--scenarios 10] [--epsilon E] [--beta B]
                                    [--skip-speed] [--skip-closed-loop]

The last line printed is one JSON object. Ratios are of medians measured in
the same run (the machine may be shared: compare within a run only).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import time
import tomllib
from typing import Any

import numpy as np

from agents.ates_model import AtesParams, get_preset
from agents.building_demand import building_climatology, building_demand
from agents.building_state import SCENARIO_STREAM
from agents.closed_loop import ClosedLoopResult, run_closed_loop
from agents.forecast import ForecastSpec, forecast_window
from agents.mpc import MpcController, stage_cost
from agents.scenario_mpc import ForecastErrorModel, ScenarioMpcController, ScenarioSpec, forecast_residuals
from grid.ghg import ghg_t
from grid.protocol.scenario import Scenario, parse_scenario, scenario_path

TOL_GJ = 0.1
#: a stored energy this far beyond (4d) is the solver's feasibility tolerance (10^-6 of a 3344 GJ bound), not a violation
Q_TOL_GJ = 1e-3
LOOKBACK = 52


def median(xs) -> float:
    return float(statistics.median(xs)) if len(xs) else float("nan")


def load(name: str, seed: int | None = None, periods: int | None = None) -> Scenario:
    raw = tomllib.loads(scenario_path(name).read_text())
    if seed is not None:
        raw["seed"] = seed
    if periods is not None:
        raw["periods"] = periods
    return parse_scenario(raw)


def one_doublet(sc: Scenario) -> AtesParams:
    """The agent's storage model of one doublet at the design volume (agents.building_state.model_params, n = 1, nominal dT)."""
    p = get_preset(sc.mpc.preset)
    volume = sc.buildings.design_volume_m3
    scale = volume / p.well_volume_m3 if p.well_volume_m3 else 1.0
    return p.replace(q_min_gj=p.q_min_gj * scale, q_max_gj=p.q_max_gj * scale, well_volume_m3=volume)


class OnlineErrors:
    """A scenario controller whose draws each period come from the error model fitted to the
    building's forecast residuals so far (what agents.building_models.draw_scenarios does), for run_closed_loop."""

    def __init__(self, inner: ScenarioMpcController, forecast, actual: np.ndarray) -> None:
        self.inner, self.forecast, self.actual = inner, forecast, actual
        self.params, self.horizon, self.weights = inner.params, inner.horizon, inner.weights
        self.sigma_lead1: list[float] = []

    def new_period(self, t: int) -> None:
        model = ForecastErrorModel.fit(forecast_residuals(self.forecast, self.actual, t, LOOKBACK), self.horizon)
        self.sigma_lead1.append(float(model.sigma_gj[0]))
        self.inner.new_period(t, model)

    def solve(self, *args: Any, **kwargs: Any):
        return self.inner.solve(*args, **kwargs)


# -- 1. speed ----------------------------------------------------------------------------------------


def speed(sc: Scenario, periods: int, S: int, horizon: int = 45) -> dict[str, Any]:
    site = sc.sites[0]
    start = 20  # some residuals to fit the error model to
    weeks = start + periods + horizon + 1
    actual = building_demand(sc, site, weeks)[0]
    spec = ForecastSpec.of(sc.mpc)
    clim = None if spec.perfect else building_climatology(sc, site, weeks)
    fc = lambda k: forecast_window(spec, k, horizon, actual_gj=actual, climatology_gj=clim)  # noqa: E731
    p = one_doublet(sc)
    det = MpcController(p, horizon, mip_gap=sc.mpc.mip_gap, time_limit_s=sc.mpc.time_limit_s)
    kw = dict(scenarios=S, seed=sc.seed, mip_gap=sc.mpc.mip_gap, time_limit_s=sc.mpc.time_limit_s)
    scen = ScenarioMpcController(p, horizon, **kw)
    binrec = ScenarioMpcController(p, horizon, recourse_binary_steps=p.binary_steps, **kw)
    rows: dict[str, list[tuple[float, float]]] = {"det": [], "scen": [], "binrec": []}
    u0_gap: list[float] = []  # |first move, relaxed recourse - binary recourse| [m3/h]
    q = 0.0
    # the state: a deterministic closed loop from the start up to the measured periods
    for t in range(start):
        q = float(det.solve(q, fc(t)).q_s_gj[1])
    first = True
    for t in range(start, start + periods):
        f = fc(t)
        model = ForecastErrorModel.fit(forecast_residuals(fc, actual, t, LOOKBACK), horizon)
        for ctrl in (scen, binrec):
            ctrl.new_period(t, model)
        a = det.solve(q, f)
        b = scen.solve(q, f)
        c = binrec.solve(q, f)
        if not first:  # the first solve builds the SCIP models (cvxpy's compile): not a re-solve
            rows["det"].append((a.solve_ms, a.solver_ms))
            rows["scen"].append((b.solve_ms, b.solver_ms))
            rows["binrec"].append((c.solve_ms, c.solver_ms))
        first = False
        u0_gap.append(abs(b.u_m3_per_h[0] - c.u_m3_per_h[0]))
        print(
            f"  period {t}: deterministic {a.solve_ms:.0f} ms (SCIP {a.solver_ms:.0f}), scenario {b.solve_ms:.0f} ms "
            f"(SCIP {b.solver_ms:.0f}), binary recourse {c.solve_ms:.0f} ms (SCIP {c.solver_ms:.0f}); "
            f"u0 {a.u_m3_per_h[0]:.1f} / {b.u_m3_per_h[0]:.1f} / {c.u_m3_per_h[0]:.1f} m3/h, "
            f"lead-1 sigma {model.sigma_gj[0]:.0f} GJ",
            flush=True,
        )
        q = float(a.q_s_gj[1])
    out: dict[str, Any] = {}
    for key, name in (("det", "deterministic"), ("scen", "scenario"), ("binrec", "binary_recourse")):
        tot = [x for x, _ in rows[key]]
        sol = [y for _, y in rows[key]]
        out[f"{name}_ms_median"] = median(tot)
        out[f"{name}_solver_ms_median"] = median(sol)
        out[f"{name}_overhead_ms_median"] = median([x - y for x, y in rows[key]])
    out["scenario_over_deterministic"] = out["scenario_ms_median"] / out["deterministic_ms_median"]
    out["binary_recourse_over_deterministic"] = out["binary_recourse_ms_median"] / out["deterministic_ms_median"]
    out["binary_recourse_u0_gap_max_m3_per_h"] = max(u0_gap)
    out["scenario_build_ms"] = scen.build_ms
    out["speed_periods"] = len(rows["det"])
    return out


# -- 2. closed loop ----------------------------------------------------------------------------------


def figures(r: ClosedLoopResult, p: AtesParams, sc: Scenario) -> dict[str, float]:
    over = np.abs(r.q_th_gj) - r.delivered_gj
    backup = np.abs(r.demand_gj) - r.delivered_gj
    cost = sum(
        stage_cost(r.weights, p, float(backup[t]), float(r.q_s_gj[t]), float(r.u_m3_per_h[t]), float(r.s_h[t]))
        for t in range(r.weeks)
    )
    emitted = ref = 0.0
    for t in range(r.weeks):
        e, f = ghg_t(float(r.demand_gj[t]), float(backup[t]), float(r.electricity_gj[t]), sc.ghg)
        emitted, ref = emitted + e, ref + f
    q = np.append(r.q_s_gj, r.q_s_final_gj)
    return dict(
        periods=r.weeks,
        violations=int(np.sum(over > TOL_GJ)),
        over_delivered_gj=float(np.sum(np.maximum(over, 0.0))),
        beyond_plan=int(np.sum(r.unplanned_backup_gj > TOL_GJ)),
        q_bound_violations=int(np.sum((q < p.q_min_gj - Q_TOL_GJ) | (q > p.q_max_gj + Q_TOL_GJ))),
        cost=float(cost),
        ghg_t=emitted,
        ghg_reference_t=ref,
        backup_gj=float(np.sum(backup)),
        stored_end_gj=float(r.q_s_final_gj),
        fallbacks=sum(s.startswith("fallback") for s in r.status),
    )


def _window(spec: ForecastSpec, horizon: int, actual: np.ndarray, clim: np.ndarray | None, k: int) -> np.ndarray:
    return forecast_window(spec, k, horizon, actual_gj=actual, climatology_gj=clim)


def closed_loop(name: str, seeds: list[int], periods: int, S: int) -> dict[str, Any]:
    per_seed: list[dict[str, Any]] = []
    for seed in seeds:
        sc = load(name, seed, periods)
        spec = ForecastSpec.of(sc.mpc)
        N = sc.horizon
        p = one_doublet(sc)
        tot: dict[str, dict[str, float]] = {}
        t0 = time.perf_counter()
        sigma = []
        for site in sc.sites:
            actual = building_demand(sc, site, periods + N)[0]
            clim = None if spec.perfect else building_climatology(sc, site, periods + N)
            fc = functools.partial(_window, spec, N, actual, clim)
            kw = dict(mip_gap=sc.mpc.mip_gap, time_limit_s=sc.mpc.time_limit_s)
            det = MpcController(p, N, **kw)
            # the agent's seed of its scenario draws (agents.building_state.BuildingSetup)
            draws = int(np.random.SeedSequence([seed, SCENARIO_STREAM, site.index]).generate_state(1)[0])
            inner = ScenarioMpcController(p, N, scenarios=S, seed=draws, **kw)
            scen = OnlineErrors(inner, fc, actual)
            for mode, ctrl in (("deterministic", det), ("scenario", scen)):
                r = run_closed_loop(p, actual, periods, controller=ctrl, forecast=spec, climatology_gj=clim)
                fig = figures(r, p, sc)
                acc = tot.setdefault(mode, {})
                for k, v in fig.items():
                    acc[k] = acc.get(k, 0.0) + v
            sigma.append(median(scen.sigma_lead1[8:]))
        row: dict[str, Any] = {"seed": seed, "wall_s": time.perf_counter() - t0, "sigma_lead1_gj": median(sigma)}
        for mode, acc in tot.items():
            row[mode] = acc
        d, s = tot["deterministic"], tot["scenario"]
        row["cost_premium_pct"] = 100.0 * (s["cost"] - d["cost"]) / d["cost"]
        for acc in tot.values():
            acc["ghg_reduction_pct"] = 100.0 * (acc["ghg_reference_t"] - acc["ghg_t"]) / acc["ghg_reference_t"]
            acc["violation_rate"] = acc["violations"] / acc["periods"]
            acc["beyond_plan_rate"] = acc["beyond_plan"] / acc["periods"]
        per_seed.append(row)
        print(
            f"  seed {seed}: violation rate {d['violation_rate']:.3f} / {s['violation_rate']:.3f}, "
            f"backup beyond plan {d['beyond_plan_rate']:.3f} / {s['beyond_plan_rate']:.3f}, "
            f"(4d) {d['q_bound_violations']:.0f} / {s['q_bound_violations']:.0f}, cost {d['cost']:.0f} / {s['cost']:.0f} "
            f"({row['cost_premium_pct']:+.2f} %), GHG reduction {d['ghg_reduction_pct']:.2f} / {s['ghg_reduction_pct']:.2f} %, "
            f"over-delivered {d['over_delivered_gj']:.0f} / {s['over_delivered_gj']:.0f} GJ, stored at the end "
            f"{d['stored_end_gj']:.0f} / {s['stored_end_gj']:.0f} GJ, fallbacks {d['fallbacks']:.0f} / {s['fallbacks']:.0f} "
            f"(deterministic / scenario; lead-1 sigma {row['sigma_lead1_gj']:.0f} GJ; {row['wall_s']:.0f} s)",
            flush=True,
        )
    pooled: dict[str, dict[str, float]] = {}
    for mode in ("deterministic", "scenario"):
        acc = pooled.setdefault(mode, {})
        for row in per_seed:
            for k in ("periods", "violations", "beyond_plan", "q_bound_violations", "cost", "ghg_t", "ghg_reference_t"):
                acc[k] = acc.get(k, 0.0) + row[mode][k]
    d, s = pooled["deterministic"], pooled["scenario"]
    return dict(
        violation_rate_deterministic=d["violations"] / d["periods"],
        violation_rate_scenario=s["violations"] / s["periods"],
        backup_beyond_plan_rate_deterministic=d["beyond_plan"] / d["periods"],
        backup_beyond_plan_rate_scenario=s["beyond_plan"] / s["periods"],
        q_bound_violations_deterministic=int(d["q_bound_violations"]),
        q_bound_violations_scenario=int(s["q_bound_violations"]),
        cost_premium_pct=100.0 * (s["cost"] - d["cost"]) / d["cost"],
        cost_premium_pct_median_over_seeds=median([r["cost_premium_pct"] for r in per_seed]),
        ghg_reduction_pct_deterministic=100.0 * (d["ghg_reference_t"] - d["ghg_t"]) / d["ghg_reference_t"],
        ghg_reduction_pct_scenario=100.0 * (s["ghg_reference_t"] - s["ghg_t"]) / s["ghg_reference_t"],
        building_periods=int(d["periods"]),
        per_seed=[
            {
                "seed": r["seed"],
                "violation_rate": [r["deterministic"]["violation_rate"], r["scenario"]["violation_rate"]],
                "beyond_plan_rate": [r["deterministic"]["beyond_plan_rate"], r["scenario"]["beyond_plan_rate"]],
                "cost_premium_pct": r["cost_premium_pct"],
                "ghg_reduction_pct": [r["deterministic"]["ghg_reduction_pct"], r["scenario"]["ghg_reduction_pct"]],
            }
            for r in per_seed
        ],
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="city-smoke", help="a shipped city scenario or a path")
    ap.add_argument("--seeds", type=int, default=5, help="closed-loop seeds: the scenario's seed and the next ones")
    ap.add_argument("--periods", type=int, default=52, help="closed-loop periods per seed (default 52)")
    ap.add_argument("--speed-periods", type=int, default=10, help="periods timed at N = 45 (default 10)")
    ap.add_argument("--scenarios", type=int, default=10, help="S (default 10)")
    ap.add_argument("--epsilon", type=float, default=None, help="epsilon (default: the scenario's mpc.epsilon)")
    ap.add_argument("--beta", type=float, default=None, help="beta (default: the scenario's mpc.beta)")
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--skip-closed-loop", action="store_true")
    args = ap.parse_args(argv)
    base = load(args.scenario)
    eps = base.mpc.epsilon if args.epsilon is None else args.epsilon
    spec = ScenarioSpec(args.scenarios, eps, base.mpc.beta if args.beta is None else args.beta)
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    res: dict[str, Any] = {"scenarios": spec.scenarios}
    if not args.skip_speed:
        print(f"speed: N = 45, S = {spec.scenarios}, {args.speed_periods} periods of {args.scenario}'s first building")
        res["horizon_speed"] = 45
        res.update(speed(base, args.speed_periods + 1, spec.scenarios))
        print(
            f"  deterministic {res['deterministic_ms_median']:.0f} ms (SCIP {res['deterministic_solver_ms_median']:.0f}, "
            f"overhead {res['deterministic_overhead_ms_median']:.0f}); scenario {res['scenario_ms_median']:.0f} ms "
            f"(SCIP {res['scenario_solver_ms_median']:.0f}, overhead {res['scenario_overhead_ms_median']:.0f}), "
            f"{res['scenario_over_deterministic']:.1f}x; binary recourse {res['binary_recourse_ms_median']:.0f} ms, "
            f"{res['binary_recourse_over_deterministic']:.1f}x (medians)",
            flush=True,
        )
    res["epsilon"], res["beta"] = spec.epsilon, spec.beta
    # Campi & Garatti: with one support constraint the expected violation probability is at most 1 / (S + 1)
    res["expected_violation_bound"] = 1.0 / (spec.scenarios + 1)
    res["beta_of_s"] = spec.achieved_beta
    res["required_scenarios"] = spec.required
    if not args.skip_closed_loop:
        seeds = [base.seed + i for i in range(args.seeds)]
        print(f"closed loop: {args.scenario}, {args.periods} periods, horizon {base.horizon}, seeds {seeds}")
        res.update(closed_loop(args.scenario, seeds, args.periods, spec.scenarios))
        res["closed_loop_periods"], res["seeds"], res["horizon_closed_loop"] = args.periods, seeds, base.horizon
    res["wall_s"] = time.perf_counter() - t0
    res["load_before"], res["load_after"] = load_before, os.getloadavg()[0]
    print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in res.items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
