"""Median wall time per weekly period of the embedded aquifer backend.

Ten doublets (20 wells) of different buildings on the paper's 1000 m x 1000 m
x 20 m aquifer, seasonal flows that change every week (sine over the year,
peak 80 m³/h per doublet), on 100 x 100 cells (10 m) and 200 x 200 cells
(5 m). The first periods are warm-up and not counted.

    python benchmarks/aquifer_step.py [--weeks N] [--substeps S] [--solver direct|krylov]
                                      [--city-sizes 10,30,100] [--city-weeks N] [--city-full-weeks N]

It also times the interaction matrix of the 20 wells (stderr) and, when
MODFLOW 6 is installed (:mod:`grid.runtime.mf6_locate`), the live MODFLOW 6 backend
(:class:`aquifer.mf6_live.Mf6Aquifer`) on the 100 x 100 model in the same
run (``--mf6-weeks`` timed periods; skipped with a message otherwise).

**The city.** Then the service's model of the ``city-100`` layout at 10, 30
and 100 buildings (``--city-sizes``; the aquifer's side grows with the square
root of the buildings as in ``benchmarks/scale.py``: 1000 m, 1680 m, 3000 m of
20 m cells), one doublet per building in its plot (warm and cold 3 R_th
apart), every well pumping a seasonal sine (peak 36 m³/h, about the design
volume per season), with the source-attributed field of the service
(:func:`aquifer.scenario_model.make_model`: one group per building and kind) carried
on the whole grid (*full*, the path of a scenario without a thermal reach) and
on the windows within 6 R_th (*windowed*, ``city-100``'s
``interaction_reach_factor``). Each size and path runs in a process of its
own, so that its peak RSS (``ru_maxrss``) and peak PSS (``/proc/self/smaps_rollup``
sampled every 0.1 s) are its own. Per period it times the step, the metrics
and disturbances the service publishes, and the checkpoint pickle.

The last line printed is one JSON object:
{"ms_per_period_100": ..., "ms_per_period_200": ..., "mf6_ms_per_period_100": ..., "mf6_over_embedded_100": ...,
 "city": {"100": {"full": {"step_ms": ..., "peak_rss_mb": ..., ...}, "windowed": {...}}, ...},
 "city_full_step_ms_100": ..., "city_windowed_step_ms_100": ..., "city_windowed_peak_rss_mb_100": ..., ...,
 "load_average_end": ...}
Targets (issue #3, 2-core machine): <= 50 ms and <= 300 ms (embedded); the
city's windowed step at 100 buildings <= 500 ms.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from aquifer.embedded import DEFAULT_SUBSTEPS, EmbeddedAquifer
from aquifer.interaction import interaction_matrix
from aquifer.model import Well, paper_aquifer
from grid.runtime.mf6_locate import INSTALL_HINT, locate_mf6


def doublets(n: int = 10, spacing_m: float = 150.0) -> list[Well]:
    """n doublets in two rows, warm and cold wells `spacing_m` apart."""
    wells = []
    for b in range(n):
        row, col = divmod(b, 5)
        x = 130.0 + col * 185.0
        y = 250.0 + row * 450.0
        bid = f"b{b + 1:02d}"
        wells.append(Well(f"{bid}_w", bid, x, y, kind="warm"))
        wells.append(Well(f"{bid}_c", bid, x, y + spacing_m, kind="cold"))
    return wells


def seasonal_flows(wells: list[Well], week: int, peak_m3_per_h: float = 80.0) -> tuple[dict, dict]:
    s = math.sin(2.0 * math.pi * (week + 0.5) / 52.0)
    flows, temps = {}, {}
    for k, w in enumerate(wells):
        # each doublet a little different so that no two weeks share a flow field
        q = peak_m3_per_h * s * (1.0 + 0.05 * (k // 2)) * w.sign
        flows[w.well_id] = q
        temps[w.well_id] = 16.0 if w.kind == "warm" else 8.0
    return flows, temps


def ms_per_period(
    cell_size_m: float, weeks: int, warmup: int, substeps: int, solver: str, backend: str = "embedded"
) -> tuple[float, float]:
    wells = doublets()
    spec = paper_aquifer(cell_size_m, wells=tuple(wells))
    if backend == "mf6":
        from aquifer.mf6_live import Mf6Aquifer

        aq = Mf6Aquifer(spec, warmup + weeks, substeps=substeps)
    else:
        aq = EmbeddedAquifer(spec, substeps=substeps, solver=solver)
    times = []
    worst = 0.0
    for week in range(warmup + weeks):
        flows, temps = seasonal_flows(wells, week)
        t0 = time.perf_counter()
        res = aq.step(flows, temps, period_h=168.0)
        dt = time.perf_counter() - t0
        worst = max(worst, res.energy_balance_error)
        if week >= warmup:
            times.append(dt)
    if hasattr(aq, "close"):
        aq.close()
    return 1e3 * statistics.median(times), worst


def city_model(n: int, windowed: bool):
    """The service's model of the city-100 layout at ``n`` buildings with a doublet in every plot."""
    from dataclasses import replace

    from scale import city_toml  # benchmarks/scale.py: the city at n buildings

    from aquifer.model import Well
    from aquifer.scenario_model import make_model, source_group
    from grid.protocol.scenario import load_scenario

    with tempfile.TemporaryDirectory() as tmp:
        sc = load_scenario(city_toml(n, 52, 50, Path(tmp)))
    r_th = sc.design_radius_m
    wells = []
    for s in sc.sites:
        x0, x1, y0, y1 = s.plot_m
        xc, yc = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        wells.append(Well(f"{s.building_id}-warm", s.building_id, xc - 1.5 * r_th, yc, kind="warm"))
        wells.append(Well(f"{s.building_id}-cold", s.building_id, xc + 1.5 * r_th, yc, kind="cold"))
    if not windowed:
        sc = replace(sc, aquifer=sc.aquifer.model_copy(update={"interaction_reach_factor": 0.0}))
    model = make_model(sc)
    for w in wells:
        model.add_well(w, group=source_group(w.building_id, w.kind))
    return sc, model, wells


class _PssSampler(threading.Thread):
    """Peak PSS and RSS of this process [MB], from /proc/self/smaps_rollup every ``every_s``."""

    def __init__(self, every_s: float = 0.1) -> None:
        super().__init__(name="pss-sampler", daemon=True)
        self.every_s = every_s
        self.peak_pss_mb = 0.0
        self.peak_rss_mb = 0.0
        self._halt = threading.Event()

    def sample(self) -> None:
        try:
            text = Path("/proc/self/smaps_rollup").read_text()
        except OSError:
            return
        for line in text.splitlines():
            key, _, rest = line.partition(":")
            if key in ("Pss", "Rss"):
                mb = int(rest.split()[0]) / 1024.0
                if key == "Pss":
                    self.peak_pss_mb = max(self.peak_pss_mb, mb)
                else:
                    self.peak_rss_mb = max(self.peak_rss_mb, mb)

    def run(self) -> None:
        while not self._halt.wait(self.every_s):
            self.sample()

    def stop(self) -> None:
        self._halt.set()
        self.join(timeout=5)
        self.sample()


def one_city(n: int, path: str, weeks: int, warmup: int) -> dict:
    """Time the city's model at n buildings on one path, in this process (see the module doc)."""
    from aquifer.checkpoint import ModelPickler
    from aquifer.scenario_model import field_disturbance_k

    sampler = _PssSampler()
    sampler.start()
    t0 = time.perf_counter()
    sc, model, wells = city_model(n, windowed=path == "windowed")
    build_s = time.perf_counter() - t0
    peak = 36.0
    step_ms, service_ms, ckpt_ms = [], [], []
    ckpt_mb = 0.0
    worst = 0.0
    for week in range(warmup + weeks):
        s = math.sin(2.0 * math.pi * (week + 0.5) / 52.0)
        flows = {w.well_id: peak * s * w.sign * (0.8 + 0.4 * (k // 2) / max(n - 1, 1)) for k, w in enumerate(wells)}
        temps = {w.well_id: 16.0 if w.kind == "warm" else 8.0 for w in wells}
        t0 = time.perf_counter()
        res = model.step(flows, temps, period_h=sc.period_h)
        t1 = time.perf_counter()
        model.metrics()
        field_disturbance_k(model)
        t2 = time.perf_counter()
        buf = io.BytesIO()
        ModelPickler(buf, protocol=-1).dump(model)
        t3 = time.perf_counter()
        worst = max(worst, res.energy_balance_error)
        if week >= warmup:
            step_ms.append(1e3 * (t1 - t0))
            service_ms.append(1e3 * (t2 - t0))
            ckpt_ms.append(1e3 * (t3 - t2))
            ckpt_mb = buf.getbuffer().nbytes / 2**20
        del buf
    sampler.stop()
    win = getattr(model, "_win", None)
    return dict(
        buildings=n,
        path=path,
        cells=model.geom.n,
        groups=len(getattr(model, "_attr_groups", ())),
        attributed_cells=win.cells if win is not None else len(model._attr_groups) * model.geom.n,
        build_s=round(build_s, 2),
        step_ms=round(statistics.median(step_ms), 1),
        step_and_metrics_ms=round(statistics.median(service_ms), 1),
        checkpoint_ms=round(statistics.median(ckpt_ms), 1),
        checkpoint_mb=round(ckpt_mb, 1),
        timed_weeks=len(step_ms),
        peak_rss_mb=round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
        peak_pss_mb=round(sampler.peak_pss_mb, 1),
        max_balance_error=worst,
        max_attribution_error_k=float(model.max_attribution_error_k),
    )


def city_runs(sizes: list[int], weeks: int, full_weeks: int, warmup: int) -> dict:
    """Every size and path in a child process of its own (its own peak memory)."""
    out: dict = {}
    for n in sizes:
        for path in ("full", "windowed"):
            w = weeks if path == "windowed" else full_weeks
            if w <= 0:
                continue
            cmd = [sys.executable, __file__, "--one-city", f"{n}:{path}", "--city-weeks", str(w)]
            cmd += ["--warmup", str(warmup)]
            env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
            proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
            if proc.returncode != 0:
                print(f"city {n} {path}: failed: {proc.stderr.strip()[-2000:]}", file=sys.stderr)
                continue
            row = json.loads(proc.stdout.strip().splitlines()[-1])
            out.setdefault(str(n), {})[path] = row
            print(
                f"city {n} buildings ({row['cells']} cells, {row['groups']} groups, {path}: "
                f"{row['attributed_cells']} attributed cells): step {row['step_ms']:.0f} ms, "
                f"with metrics {row['step_and_metrics_ms']:.0f} ms, checkpoint {row['checkpoint_ms']:.0f} ms "
                f"({row['checkpoint_mb']:.1f} MB), peak RSS {row['peak_rss_mb']:.0f} MB, "
                f"peak PSS {row['peak_pss_mb']:.0f} MB (median of {row['timed_weeks']} periods)",
                file=sys.stderr,
            )
        both = out.get(str(n), {})
        if "full" in both and "windowed" in both:
            both["full_over_windowed"] = round(both["full"]["step_ms"] / both["windowed"]["step_ms"], 1)
    return out


def city_summary(city: dict) -> dict:
    """The city runs' headline figures as flat keys: city_<path>_step_ms_<n>, city_<path>_peak_rss_mb_<n>."""
    out = {}
    for n, paths in city.items():
        for path in ("full", "windowed"):
            if path in paths:
                out[f"city_{path}_step_ms_{n}"] = paths[path]["step_ms"]
                out[f"city_{path}_peak_rss_mb_{n}"] = paths[path]["peak_rss_mb"]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weeks", type=int, default=26, help="timed periods per grid (default 26)")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--substeps", type=int, default=DEFAULT_SUBSTEPS)
    ap.add_argument("--solver", default="krylov", choices=("krylov", "direct"))
    ap.add_argument("--mf6-weeks", type=int, default=10, help="timed periods of the MODFLOW 6 backend (0: skip it)")
    ap.add_argument("--city-sizes", default="10,30,100", help="buildings of the city runs ('' to skip them)")
    ap.add_argument("--city-weeks", type=int, default=8, help="timed periods of the windowed city runs")
    ap.add_argument("--city-full-weeks", type=int, default=4, help="timed periods of the full city runs (0: skip)")
    ap.add_argument("--skip-grids", action="store_true", help="only the city runs")
    ap.add_argument("--one-city", default=None, help=argparse.SUPPRESS)  # N:PATH, the child process
    args = ap.parse_args(argv)
    if args.one_city:
        n, path = args.one_city.split(":")
        print(json.dumps(one_city(int(n), path, args.city_weeks, max(args.warmup, 1))))
        return 0
    print(f"load average {os.getloadavg()[0]:.1f} at the start", file=sys.stderr)
    out: dict = {}
    if not args.skip_grids:
        grids(args, out)
    sizes = [int(x) for x in args.city_sizes.split(",") if x.strip()]
    if sizes:
        out["city"] = city_runs(sizes, args.city_weeks, args.city_full_weeks, max(args.warmup, 1))
        out.update(city_summary(out["city"]))
    out["load_average_end"] = round(os.getloadavg()[0], 1)
    print(json.dumps(out))
    return 0


def grids(args: argparse.Namespace, out: dict) -> None:
    """The 100 x 100 and 200 x 200 grids and MODFLOW 6 (the figures of issue #3)."""
    for n, cell in ((100, 10.0), (200, 5.0)):
        ms, err = ms_per_period(cell, args.weeks, args.warmup, args.substeps, args.solver)
        print(
            f"{n} x {n} cells ({cell:g} m), 20 wells, {args.substeps} substeps, solver {args.solver}: "
            f"median {ms:.1f} ms per weekly period, largest balance error {err:.1e}",
            file=sys.stderr,
        )
        out[f"ms_per_period_{n}"] = round(ms, 1)
        t0 = time.perf_counter()
        interaction_matrix(paper_aquifer(cell, wells=tuple(doublets())))
        print(f"{n} x {n} cells: interaction matrix of 20 wells in {time.perf_counter() - t0:.2f} s", file=sys.stderr)
    paths = locate_mf6()
    if args.mf6_weeks <= 0:
        print("MODFLOW 6 backend: skipped (--mf6-weeks 0)", file=sys.stderr)
    elif paths.exe_problem or paths.lib_problem:
        print(f"MODFLOW 6 backend: skipped ({paths.lib_problem or paths.exe_problem}; {INSTALL_HINT})", file=sys.stderr)
    else:
        ms, err = ms_per_period(10.0, args.mf6_weeks, 1, args.substeps, args.solver, backend="mf6")
        print(
            f"100 x 100 cells (10 m), 20 wells, {args.substeps} time steps, MODFLOW 6 live (libmf6): "
            f"median {ms:.1f} ms per weekly period, largest balance error {err:.1e}",
            file=sys.stderr,
        )
        out["mf6_ms_per_period_100"] = round(ms, 1)
        out["mf6_over_embedded_100"] = round(ms / out["ms_per_period_100"], 1)


if __name__ == "__main__":
    sys.exit(main())
