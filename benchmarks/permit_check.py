"""What the predicted permit rule's check costs, and how far its coarse steps are from finer ones.

    python benchmarks/permit_check.py [--cell 10] [--skip-model]

1. Error: one neighbour doublet (warm and cold wells 200 m apart) and a candidate doublet whose
   cold well is d R_th from the neighbour's warm well (d = 1, 1.5, 1.75, 1.9, 2, 2.5; 10 m cells, the
   city's), both on the design schedule for 5 years from an empty field. The largest
   disturbance at the two wells that face each other with 4-period steps (the default), with
   2-period and with 1-period steps, and in the model itself (``EmbeddedAquifer`` stepped week
   by week, 4 substeps, TVD: what ``WellState.disturbance_k`` would measure).
2. Cost: the city-dense layout (25 plots of 176 m, one doublet each in its plot, the windowed
   attribution of a 6 R_th reach) after one year of the design schedule; one check of a 26th
   doublet, with 4-period and 1-period steps.

The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from aquifer.embedded import EmbeddedAquifer
from aquifer.model import Well, box_aquifer
from aquifer.permit_check import DesignWell, FieldSnapshot, design_schedule, predict_disturbance
from aquifer.scenario_model import field_disturbance_k, make_model
from grid.protocol.scenario import load_scenario

V = 100_000.0
R = 50.9
WARM, COLD = 16.0, 8.0


def season_flow(p: int) -> int:
    return 1 if p % 52 < 26 else -1


def check(model, wells, pps: int, reach=None):
    return predict_disturbance(
        FieldSnapshot.of(model),
        wells,
        design_schedule(model.period, 260, periods_per_step=pps),
        period_h=168.0,
        warm_inj_temp_c=WARM,
        cold_inj_temp_c=COLD,
        reach_m=reach,
    )


def error_case(d: float, cell: float, with_model: bool) -> dict:
    a = (Well("a-warm", "a", 400.0, 400.0, kind="warm"), Well("a-cold", "a", 600.0, 400.0, kind="cold"))
    cy = 400.0 + d * R
    b = (Well("b-cold", "b", 400.0, cy, kind="cold"), Well("b-warm", "b", 400.0, cy + 200.0, kind="warm"))
    spec = box_aquifer(1000.0, cell, wells=a, name="x")
    model = EmbeddedAquifer(spec, attribution={"a-warm": "a:warm", "a-cold": "a:cold"})
    wells = [DesignWell(w.well_id, w.building_id, w.kind, w.x_m, w.y_m, V) for w in a] + [
        DesignWell(w.well_id, w.building_id, w.kind, w.x_m, w.y_m, V, candidate=True) for w in b
    ]
    out: dict = dict(d_rth=d)
    for pps in (4, 2, 1):
        t0 = time.perf_counter()
        p = check(model, wells, pps)
        got = dict(zip(p.well_ids, p.max_disturbance_k))
        out[f"pps{pps}"] = dict(
            a_warm_k=round(got["a-warm"], 4), b_cold_k=round(got["b-cold"], 4), s=round(time.perf_counter() - t0, 2)
        )
    if with_model:
        truth = EmbeddedAquifer(
            spec.with_wells(a + b), attribution={w.well_id: f"{w.building_id}:{w.kind}" for w in a + b}
        )
        q = V / (26 * 168.0)
        best = {"a-warm": 0.0, "b-cold": 0.0}
        t0 = time.perf_counter()
        for p in range(260):
            s = season_flow(p)
            flows = {w.well_id: s * q * w.sign for w in a + b}
            temps = {w.well_id: WARM if w.kind == "warm" else COLD for w in a + b}
            truth.step(flows, temps)
            fd = field_disturbance_k(truth) or {}
            for k in best:
                best[k] = max(best[k], fd.get(k, 0.0))
        out["model"] = dict(
            a_warm_k=round(best["a-warm"], 4), b_cold_k=round(best["b-cold"], 4), s=round(time.perf_counter() - t0, 1)
        )
    return out


def cost_case() -> dict:
    sc = load_scenario("city-dense")
    # one doublet per plot: warm and cold wells along the plot's diagonal, 0.3 of the plot from its corners
    sites = []
    for s in sc.sites:
        x0, x1, y0, y1 = s.plot_m
        w = (x0 + 0.3 * (x1 - x0), y0 + 0.3 * (y1 - y0))
        c = (x0 + 0.7 * (x1 - x0), y0 + 0.7 * (y1 - y0))
        sites.append((s.building_id, w, c))
    model = make_model(sc)
    for b, w, c in sites[:-1]:
        for kind, xy in (("warm", w), ("cold", c)):
            model.add_well(Well(f"{b}-{kind}", b, xy[0], xy[1], kind=kind), group=f"{b}:{kind}")
    q = V / (26 * 168.0)
    t0 = time.perf_counter()
    for p in range(52):
        s = season_flow(p)
        flows = {w.well_id: s * q * w.sign for w in model.wells}
        model.step(flows, {w.well_id: WARM if w.kind == "warm" else COLD for w in model.wells})
    year_s = time.perf_counter() - t0
    wells = [DesignWell(w.well_id, w.building_id, w.kind, w.x_m, w.y_m, V) for w in model.wells]
    b, w, c = sites[-1]
    wells += [
        DesignWell(f"{b}-warm", b, "warm", w[0], w[1], V, 56, True),
        DesignWell(f"{b}-cold", b, "cold", c[0], c[1], V, 56, True),
    ]
    reach = sc.aquifer.interaction_reach_factor * sc.design_radius_m
    out: dict = dict(wells=len(wells), model_year_s=round(year_s, 1))
    for pps in (4, 1):
        t0 = time.perf_counter()
        p = check(model, wells, pps, reach)
        out[f"pps{pps}"] = dict(
            s=round(time.perf_counter() - t0, 2),
            steps=p.steps,
            reported=len(p.well_ids),
            max_k=round(float(p.max_disturbance_k.max()), 4),
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cell", type=float, default=10.0)
    ap.add_argument("--skip-model", action="store_true", help="no reference run of the model itself")
    args = ap.parse_args()
    errors = [error_case(d, args.cell, not args.skip_model) for d in (1.0, 1.5, 1.75, 1.9, 2.0, 2.5)]
    for e in errors:
        print(e, flush=True)
    cost = cost_case()
    print(cost, flush=True)
    diffs = [abs(e["pps4"][k] - e["pps1"][k]) for e in errors for k in ("a_warm_k", "b_cold_k")]
    print(json.dumps(dict(errors=errors, cost=cost, max_abs_pps4_vs_pps1_k=round(float(np.max(diffs)), 4))))


if __name__ == "__main__":
    main()
