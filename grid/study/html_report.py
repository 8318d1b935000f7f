"""``grid report``: one self-contained HTML page of a run or a study, for a planner to read, print and forward.

Everything the page shows is read from the folder's own files; figures are
inline (PNG as ``data:`` URIs, the map as inline SVG), so the page asks no
other host for anything and reads the same offline. The page is rendered
from the Jinja2 template ``templates/report.html.j2``.

* A **run** folder (``scenario.json`` and ``summary.json`` of ``grid run``):
  a map of the aquifer with the plots, buildings, wells, their design and
  realised thermal radii, the policy's spacing rings and the last recorded
  disturbance field (a GeoJSON area in its own coordinates); the KPI table,
  the buildings and wells by id, and the KPI figure (its top row the
  paper's Fig. 5 panels).
* A **study** folder (``study.csv`` and ``summary.json`` of ``grid study``):
  the policy table (median and range over the seeds), the paired comparisons,
  the study's checks in words, its figures and the experiments.
"""

from __future__ import annotations

import base64
import csv
import datetime as dt
import io
import json
import math
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import grid
from grid.errors import ConfigError
from grid.protocol import messages as m
from grid.protocol.scenario import load_scenario
from grid.record import mcap_reader
from grid.study.design import EXPERIMENTS_DIR, STUDY_JSON, shipped_studies
from grid.study.report import summary_lines

TEMPLATE = "report.html.j2"
#: the map's width in the page [px]
MAP_PX = 760.0
#: outcomes of a study's policy table: (column, label, format)
POLICY_OUTCOMES = (
    ("active_wells", "active wells", ".0f"),
    ("ghg_reduction_pct", "GHG reduction [%]", ".1f"),
    ("mean_efficiency", "mean efficiency", ".3f"),
    ("max_simulated_disturbance_k", "max disturbance [K]", ".2f"),
    ("specific_ghg_saved_t_per_m3_allocated", "GHG saved per m³ allocated [t/m³]", ".3g"),
)
MODE_NAMES = {"admm": "ADMM", "centralized": "central coordination", "accept": "no coordination", "off": "none"}


# --------------------------------------------------------------------------- small readers


def _json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError("report folder", str(path.parent), f"a readable {path.name} ({exc})") from None
    if not isinstance(data, dict):
        raise ConfigError("report folder", str(path), "a JSON object")
    return data


def _png(path: Path) -> str | None:
    """A PNG file as a ``data:`` URI (None when missing)."""
    try:
        return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")
    except OSError:
        return None


def _commit() -> str:
    """The commit of the code that writes the report (a git checkout), else the package version."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "-C", str(here), "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
        rev = out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.TimeoutExpired):
        rev = ""
    return f"{rev} (grid {grid.__version__})" if rev else f"grid {grid.__version__} (not a git checkout)"


def _date(path: Path) -> str:
    return dt.datetime.fromtimestamp(path.stat().st_mtime, dt.UTC).strftime("%Y-%m-%d %H:%M UTC")


def _num(v: Any) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _fmt(v: Any, spec: str = ".3g", unit: str = "") -> str:
    x = _num(v)
    if x is None:
        return "n/a"
    if abs(x) < 1e-9:  # rounding noise of a difference of equal outcomes
        x = 0.0
    return format(x, spec) + (f" {unit}" if unit else "")


# --------------------------------------------------------------------------- the run's map


def last_field(run_dir: Path) -> tuple[Any, tuple[float, float, float, float], int] | None:
    """The last recorded disturbance field (array [K], extent, period), or None when the log holds none."""
    last = None
    try:
        for raw in mcap_reader.read_run(run_dir, warn=False):
            if raw.schema_name == "AquiferField":
                last = raw
    except Exception:  # noqa: BLE001 - a damaged or missing log: the map goes without the field
        return None
    if last is None:
        return None
    msg = mcap_reader.decode_raw(last)
    assert isinstance(msg, m.AquiferField)
    return msg.to_array(), msg.extent_m, int(msg.period)


def _field_png(arr: Any, scale_k: float) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    plt.imsave(buf, arr, cmap="RdBu_r", vmin=-scale_k, vmax=scale_k, origin="lower", format="png")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _colourbar_png() -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    plt.imsave(buf, np.linspace(-1, 1, 256)[None, :].repeat(8, axis=0), cmap="RdBu_r", vmin=-1, vmax=1, format="png")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


@dataclass(frozen=True)
class MapFrame:
    """The map's page pixels: the area's metres ``x, y`` (y up) to page pixels (y down)."""

    size_m: float
    #: page pixels per metre
    scale: float

    def px(self, x: float, y: float) -> tuple[float, float]:
        return (round(x * self.scale, 2), round((self.size_m - y) * self.scale, 2))

    def points(self, ring: list[list[float]]) -> str:
        """An SVG ``points`` attribute of a ring of (x, y) [m]."""
        return " ".join("{},{}".format(*self.px(p[0], p[1])) for p in ring)


def run_map(sc: dict[str, Any], summary: dict[str, Any], field: Any) -> dict[str, Any]:
    """The map's shapes in page pixels (y up in the area, down on the page), in the area's coordinates."""
    size = float(sc["aquifer"]["size_m"])
    area = sc.get("area")
    ox, oy = area["origin"] if area else (0.0, 0.0)
    frame = MapFrame(size, MAP_PX / size)
    pts = frame.points
    b = sc["buildings"]
    d = float(b["spacing_factor"])
    out: dict[str, Any] = {"px": MAP_PX, "unit_m": round(frame.scale, 5), "d": d, "same": float(b["same_kind_factor"])}
    out["aquifer"] = pts(area["aquifer_m"]) if area else pts([[0, 0], [size, 0], [size, size], [0, size]])
    margin = float(b["margin_m"])
    out["usable"] = pts(
        [[margin, margin], [size - margin, margin], [size - margin, size - margin], [margin, size - margin]]
    )
    out["plots"], out["buildings"] = map_plots_and_buildings(sc["sites"], area, frame)
    out["wells"] = map_wells(summary, d, frame)
    out["ticks_x"], out["ticks_y"] = map_ticks(ox, oy, frame)
    out["crs"] = f"EPSG:{area['epsg']}" if area else "model coordinates"
    if field is not None:
        out["field"] = map_field(field, frame)
    return out


def map_plots_and_buildings(
    sites: list[dict[str, Any]], area: dict[str, Any] | None, frame: MapFrame
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The sites' plots (ring or box) and buildings (the area's footprint, else the plot's or the
    doublet's centre); a site with neither has no building on the map."""
    pts = frame.points
    plots, buildings = [], []
    area_b = {x["id"]: x for x in area["buildings"]} if area else {}
    for site in sites:
        bid = site["building_id"]
        ring = site.get("plot_ring_m")
        box = site.get("plot_m")
        if ring:
            plots.append({"id": bid, "points": pts(ring)})
        elif box:
            x0, x1, y0, y1 = box
            plots.append({"id": bid, "points": pts([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])})
        ab = area_b.get(bid)
        if ab:
            cx, cy = ab["xy_m"]
            foot = pts(ab["footprint_m"]) if ab["footprint_m"] else ""
        elif box:
            cx, cy, foot = (box[0] + box[1]) / 2, (box[2] + box[3]) / 2, ""
        elif site.get("warm_xy_m") and site.get("cold_xy_m"):
            (wx, wy), (kx, ky) = site["warm_xy_m"], site["cold_xy_m"]
            cx, cy, foot = (wx + kx) / 2, (wy + ky) / 2, ""
        else:
            continue
        x, y = frame.px(cx, cy)
        buildings.append({"id": bid, "x": x, "y": y, "footprint": foot, "name": ab["name"] if ab else ""})
    return plots, buildings


def map_wells(summary: dict[str, Any], d: float, frame: MapFrame) -> list[dict[str, Any]]:
    """The permitted wells with their design and realised thermal radii and spacing rings [px]."""
    s = frame.scale
    realised = {w["well_id"]: _num(w.get("realised_radius_m")) for w in summary.get("well_volumes", [])}
    wells = []
    for w in summary.get("wells", []):
        x, y = frame.px(float(w["x_m"]), float(w["y_m"]))
        r = float(w.get("radius_m") or 0.0)
        rr = realised.get(w["well_id"]) or 0.0
        wells.append(
            {
                "id": w["well_id"],
                "building_id": w["building_id"],
                "kind": w["kind"],
                "x": x,
                "y": y,
                "r_px": round(r * s, 2),
                "realised_px": round(rr * s, 2),
                "ring_px": round(d * r * s, 2),
                "title": f"{w['well_id']} ({w['kind']}, building {w['building_id']}): design R_th {r:.0f} m, "
                f"realised {rr:.0f} m, from period {w.get('active_from', 0)}",
            }
        )
    return wells


def map_ticks(ox: float, oy: float, frame: MapFrame) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The axes' ticks in the area's own coordinates (origin ``ox, oy``), every round step."""
    size, s = frame.size_m, frame.scale
    step = 10 ** math.floor(math.log10(size / 3))
    step *= 2 if size / step > 8 else 1
    ticks_x = []
    first = math.ceil(ox / step) * step
    v = first
    while v <= ox + size:
        ticks_x.append({"pos": round((v - ox) * s, 1), "label": f"{v:,.0f}".replace(",", " ")})
        v += step
    ticks_y = []
    v = math.ceil(oy / step) * step
    while v <= oy + size:
        ticks_y.append({"pos": round((size - (v - oy)) * s, 1), "label": f"{v:,.0f}".replace(",", " ")})
        v += step
    return ticks_x, ticks_y


def map_field(field: tuple[Any, tuple[float, float, float, float], int], frame: MapFrame) -> dict[str, Any]:
    """The disturbance field (:func:`last_field`) as an image placed on the map, with its colour scale."""
    arr, (x0, x1, y0, y1), period = field
    peak = float(np.max(np.abs(arr))) if arr.size else 0.0
    scale = max(0.5, math.ceil(peak * 2) / 2)
    tl = frame.px(x0, y1)
    return {
        "png": _field_png(arr, scale),
        "x": tl[0],
        "y": tl[1],
        "w": round((x1 - x0) * frame.scale, 2),
        "h": round((y1 - y0) * frame.scale, 2),
        "scale_k": scale,
        "peak_k": peak,
        "period": period,
        "colourbar": _colourbar_png(),
    }


# --------------------------------------------------------------------------- a run


def _per_building(sc: dict[str, Any], summary: dict[str, Any]) -> list[dict[str, Any]]:
    area = sc.get("area")
    area_b = {x["id"]: x for x in area["buildings"]} if area else {}
    systems = {x["building_id"]: x for x in summary.get("rules", {}).get("systems", [])}
    wells: dict[str, list[dict[str, Any]]] = {}
    for w in summary.get("wells", []):
        wells.setdefault(w["building_id"], []).append(w)
    rows = []
    types = sc["demand"]["building_types"]
    for site in sc["sites"]:
        bid = site["building_id"]
        ab = area_b.get(bid, {})
        own = wells.get(bid, [])
        sysrow = systems.get(bid, {})
        starts = [int(w.get("active_from", 0)) for w in own]
        rows.append(
            {
                "id": bid,
                "name": ab.get("name", ""),
                "type": site.get("building_type") or types[int(site["index"]) % len(types)],
                "scale": _fmt(site.get("demand_scale"), ".2f"),
                "heat": _fmt(ab.get("annual_heat_gj"), ".0f"),
                "cool": _fmt(ab.get("annual_cool_gj"), ".0f"),
                "doublets": sum(1 for w in own if w["kind"] == "warm"),
                "existing": "yes" if site.get("warm_xy_m") else "",
                "first": min(starts) if starts else "",
                "stored": _fmt(sysrow.get("heat_stored_gj"), ".0f"),
                "extracted": _fmt(sysrow.get("heat_extracted_gj"), ".0f"),
            }
        )
    return rows


def _kpi_table(summary: dict[str, Any], sc: dict[str, Any]) -> list[tuple[str, str]]:
    t = summary.get("kpi_totals", {})
    c = summary.get("city", {})
    o = summary.get("outcome", {})
    p = summary.get("permits", {})
    limit = sc["coordination"].get("interaction_limit_k")
    return [
        (
            "periods simulated",
            f"{summary.get('periods_completed', 'n/a')} of {sc['periods']} ({sc['period_h']:g} h each)",
        ),
        ("buildings", str(len(sc["sites"]))),
        ("buildings with ATES", _fmt(c.get("adopted_buildings"), ".0f")),
        ("active wells at the end", _fmt(c.get("active_wells"), ".0f")),
        ("permitted wells", _fmt(c.get("permitted_wells"), ".0f")),
        ("permits granted / denied", f"{p.get('granted', 'n/a')} / {p.get('denied', 'n/a')}"),
        ("heat and cold demand", _fmt(t.get("demand_gj"), ",.0f", "GJ")),
        ("delivered by ATES", _fmt(t.get("ates_delivered_gj"), ",.0f", "GJ")),
        ("ATES share", _fmt(100 * (_num(t.get("ates_share")) or 0.0), ".1f", "%")),
        ("unmet demand", _fmt(t.get("unmet_gj"), ",.1f", "GJ")),
        (
            "GHG emitted / reference",
            f"{_fmt(t.get('ghg_emitted_t'), ',.0f')} / {_fmt(t.get('ghg_reference_t'), ',.0f')} t",
        ),
        ("GHG reduction", f"{_fmt(c.get('ghg_reduction_t'), ',.1f')} t ({_fmt(c.get('ghg_reduction_pct'), '.1f')} %)"),
        ("mean storage efficiency", _fmt(c.get("mean_efficiency"), ".3f")),
        (
            "largest simulated disturbance at a well",
            f"{_fmt(o.get('max_simulated_disturbance_k'), '.2f')} K (limit {_fmt(limit, 'g')} K)",
        ),
        ("subsurface used", _fmt(100 * (_num(c.get("subsurface_use_fraction")) or 0.0), ".2f", "%")),
        ("net energy into the aquifer", _fmt(o.get("cumulative_net_energy_gj"), ",.0f", "GJ")),
    ]


def _run_answer(summary: dict[str, Any], sc: dict[str, Any]) -> str:
    c, o, p = summary.get("city", {}), summary.get("outcome", {}), summary.get("permits", {})
    d = sc["buildings"]["spacing_factor"]
    limit = _num(sc["coordination"].get("interaction_limit_k"))
    dist = _num(o.get("max_simulated_disturbance_k"))
    held = (
        "the interaction limit held"
        if dist is not None and limit is not None and dist <= limit + 0.02
        else "the interaction limit was exceeded"
        if dist is not None
        else "the disturbance was not recorded"
    )
    return (
        f"With wells at least d = {d:g} thermal radii from the opposite kind, "
        f"{_fmt(c.get('adopted_buildings'), '.0f')} of {len(sc['sites'])} buildings had ATES by the end "
        f"({_fmt(c.get('active_wells'), '.0f')} active wells; {p.get('granted', 0)} permits granted, "
        f"{p.get('denied', 0)} denied), saving {_fmt(c.get('ghg_reduction_pct'), '.1f')} % of the reference "
        f"GHG emissions; {held} ({_fmt(dist, '.2f')} K from other buildings' wells at the worst well, "
        f"limit {_fmt(limit, 'g')} K)."
    )


def run_context(run_dir: Path, out: Path) -> dict[str, Any]:
    sc = _json(run_dir / "scenario.json")
    summary = _json(run_dir / "summary.json")
    field = last_field(run_dir)
    wells = []
    area = sc.get("area")
    ox, oy = area["origin"] if area else (0.0, 0.0)
    realised = {w["well_id"]: w for w in summary.get("well_volumes", [])}
    for w in summary.get("wells", []):
        rv = realised.get(w["well_id"], {})
        wells.append(
            {
                "id": w["well_id"],
                "building_id": w["building_id"],
                "kind": w["kind"],
                "x": f"{float(w['x_m']) + ox:,.1f}".replace(",", " "),
                "y": f"{float(w['y_m']) + oy:,.1f}".replace(",", " "),
                "volume": _fmt(w.get("volume_m3"), ",.0f"),
                "design": _fmt(w.get("radius_m"), ".1f"),
                "realised": _fmt(rv.get("realised_radius_m"), ".1f"),
                "from": w.get("active_from", 0),
            }
        )
    src = sc.get("source") or sc["name"]
    return {
        "kind": "run",
        "title": f"Run of scenario {sc['name']}",
        "scenario": sc["name"],
        "description": sc.get("description", ""),
        "run_id": summary.get("run_id", run_dir.name),
        "date": _date(run_dir / "summary.json"),
        "commit": _commit(),
        "commands": [f"grid run {src} --out {run_dir.name}", f"grid report {run_dir.name} --out {out.name}"],
        "area": {"path": Path(area["path"]).name, "epsg": area["epsg"]} if area else None,
        "answer": _run_answer(summary, sc),
        "map": run_map(sc, summary, field),
        "kpis": _kpi_table(summary, sc),
        "buildings": _per_building(sc, summary),
        "wells": wells,
        "figures": [
            {"src": src_, "caption": cap}
            for src_, cap in (
                (
                    _png(run_dir / "kpis.png"),
                    "KPIs over the run; the top row is the paper's Fig. 5 (active wells, GHG reduction, "
                    "individual storage efficiency)",
                ),
            )
            if src_
        ],
    }


# --------------------------------------------------------------------------- a study


def _rows(path: Path) -> list[dict[str, str]]:
    try:
        with open(path, newline="") as f:
            return list(csv.DictReader(f))
    except OSError as exc:
        raise ConfigError("report folder", str(path.parent), f"a readable study.csv ({exc})") from None


def _policy_table(rows: list[dict[str, str]], levers: list[str]) -> list[dict[str, Any]]:
    out = []
    policies: dict[str, list[dict[str, str]]] = {}
    for r in rows:
        policies.setdefault(r["policy"], []).append(r)
    for pol, rs in policies.items():
        ok = [r for r in rs if r.get("status") == "ok"]
        cells = []
        for col, _label, spec in POLICY_OUTCOMES:
            vals = [v for v in (_num(r.get(col)) for r in ok) if v is not None]
            if vals:
                med = float(np.median(vals))
                cells.append(f"{med:{spec}} ({min(vals):{spec}}–{max(vals):{spec}})")
            else:
                cells.append("n/a")
        out.append(
            {
                "policy": pol,
                "levers": ", ".join(f"{n} = {rs[0].get(n, '')}" for n in levers),
                "seeds": f"{len(ok)} of {len(rs)}",
                "cells": cells,
            }
        )
    return out


def _mode(m: str) -> str:
    return MODE_NAMES.get(m, m)


def _study_sentences(rows: list[dict[str, str]], levers: list[str], limit_k: float | None) -> list[str]:
    """The paired comparisons in words: each coordinated mode at the smallest d against the largest d."""
    if "spacing_factor" not in levers:
        return []
    ok = [r for r in rows if r.get("status") == "ok"]
    ds = sorted({float(r["spacing_factor"]) for r in rows})
    modes = sorted({r.get("coordination", "off") for r in rows})
    if len(ds) < 2:
        return []
    dmin, dmax = ds[0], ds[-1]

    def cell(mode: str, d: float) -> dict[str, dict[str, str]]:
        return {
            r["scenario"]: r for r in ok if r.get("coordination", "off") == mode and float(r["spacing_factor"]) == d
        }

    out = []
    ref_mode = "off" if "off" in modes else modes[0]
    ref = cell(ref_mode, dmax)
    for mode in modes:
        if mode == ref_mode and len(modes) > 1:
            continue
        here = cell(mode, dmin)
        pairs = [(here[k], ref[k]) for k in here if k in ref]
        gains = [
            100.0 * (a / b - 1.0)
            for a, b in ((_num(x.get("active_wells")), _num(y.get("active_wells"))) for x, y in pairs)
            if a is not None and b
        ]
        if not gains:
            continue
        g = float(np.median(gains))
        held = [
            (_num(r.get("max_simulated_disturbance_k")) or 0.0) <= (limit_k or math.inf) + 0.02 for r in here.values()
        ]
        ref_txt = f"d = {dmax:g}" + ("" if ref_mode == mode else " without coordination")
        amount = "as many wells as" if round(g) == 0 else f"{abs(g):.0f} % {'more' if g > 0 else 'fewer'} wells than"
        out.append(
            f"With {_mode(mode)} at d = {dmin:g}, {amount} {ref_txt} (median over {len(gains)} paired "
            f"seed{'s' if len(gains) != 1 else ''})"
            + (f" and the limit of {limit_k:g} K held in {sum(held)} of {len(held)} seeds." if limit_k else ".")
        )
    return out


def _effects(summary: dict[str, Any]) -> list[dict[str, Any]]:
    eff = summary.get("checks", {}).get("coordination_effect", {})
    out = []
    for mode, per_d in eff.items():
        if not isinstance(per_d, dict):
            continue
        for d, per in per_d.items():
            for name, s in per.items():
                if isinstance(s, dict) and s.get("n"):
                    out.append(
                        {
                            "mode": _mode(mode),
                            "d": d,
                            "outcome": name,
                            "median": _fmt(s.get("median"), "+.3g"),
                            "range": f"{_fmt(s.get('p10'), '+.3g')} .. {_fmt(s.get('p90'), '+.3g')}",
                            "positive": _fmt(100 * (_num(s.get("fraction_positive")) or 0.0), ".0f", "%"),
                            "n": s["n"],
                        }
                    )
    return out


def _study_command(study_dir: Path) -> str:
    """The ``grid study`` command of the folder (its study.json: name, --quick, seeds)."""
    try:
        st = json.loads((study_dir / STUDY_JSON).read_text())
    except (OSError, ValueError):
        st = {}
    name = str(st.get("name", study_dir.name))
    quick = bool(st.get("quick"))
    stem = name.removesuffix("-quick") if quick else name
    spec = stem if stem in shipped_studies() else f"STUDY.toml (the file of study {stem!r})"
    seeds = f" --seeds {st['seeds']}" if "seeds" in st else ""
    return f"grid study {spec}{' --quick' if quick else ''}{seeds} --out {study_dir.name}"


def _study_limit(study_dir: Path, rows: list[dict[str, str]], base: str) -> float | None:
    """The interaction limit of the study's runs: an experiment's scenario.json, else the base scenario's."""
    for r in rows:
        try:
            sc = json.loads((study_dir / EXPERIMENTS_DIR / r["experiment"] / "scenario.json").read_text())
            return float(sc["coordination"]["interaction_limit_k"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
    try:
        return load_scenario(base).coordination.interaction_limit_k
    except Exception:  # noqa: BLE001 - a base that no longer loads: the sentence goes without the limit
        return None


def study_context(study_dir: Path, out: Path) -> dict[str, Any]:
    summary = _json(study_dir / "summary.json")
    rows = _rows(study_dir / "study.csv")
    levers = list(summary.get("levers", []))
    limit = _study_limit(study_dir, rows, str(summary.get("base", "default")))
    name = summary.get("study", study_dir.name)
    return {
        "kind": "study",
        "title": f"Study {name}",
        "scenario": summary.get("base", ""),
        "description": summary.get("description", ""),
        "run_id": name,
        "date": _date(study_dir / "summary.json"),
        "commit": _commit(),
        "commands": [_study_command(study_dir), f"grid report {study_dir.name} --out {out.name}"],
        "area": None,
        "answer": " ".join(_study_sentences(rows, levers, limit)) or "",
        "seeds": summary.get("seeds"),
        "experiment_count": summary.get("experiments", len(rows)),
        "policy_columns": [label for _c, label, _s in POLICY_OUTCOMES],
        "policies": _policy_table(rows, levers),
        "effects": _effects(summary),
        "checks": _study_sentences(rows, levers, limit) + summary_lines(summary),
        "experiments": [
            {k: r.get(k, "") for k in ("experiment", "policy", "scenario", "status", "reason")} for r in rows
        ],
        "figures": [
            {"src": s, "caption": c}
            for s, c in (
                (_png(study_dir / "fig5.png"), "The paper's Fig. 5 over the policies (median and range over seeds)"),
                (_png(study_dir / "tradeoff.png"), "Trade-off between the outcomes"),
            )
            if s
        ],
    }


# --------------------------------------------------------------------------- the page


def render(context: dict[str, Any]) -> str:
    import jinja2

    env = jinja2.Environment(
        loader=jinja2.PackageLoader("grid.study", "templates"),
        autoescape=jinja2.select_autoescape(["html", "j2"]),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    return env.get_template(TEMPLATE).render(**context)


def folder_kind(folder: Path) -> str:
    """``run`` or ``study``: what the folder holds (a ConfigError naming what is missing otherwise)."""
    if (folder / "study.csv").is_file() and (folder / "summary.json").is_file():
        return "study"
    if (folder / "scenario.json").is_file() and (folder / "summary.json").is_file():
        return "run"
    raise ConfigError(
        "RUN_DIR|STUDY_DIR",
        str(folder),
        "a run folder (scenario.json and summary.json of grid run) or a study folder (study.csv and summary.json)",
    )


def write_report(folder: Path, out: Path) -> Path:
    """Render the report of the run or study ``folder`` into ``out`` (one HTML file); returns ``out``."""
    folder = Path(folder)
    kind = folder_kind(folder)
    ctx = run_context(folder, Path(out)) if kind == "run" else study_context(folder, Path(out))
    html = render(ctx)
    Path(out).write_text(html, encoding="utf-8")
    return Path(out)
