"""Write ``city-block.geojson``: an illustrative city block (not a real place) for ``buildings.area``.

25 buildings on irregular plots (a jittered 5 x 5 grid, some plots with a
bent edge), two of them with an existing doublet, and the aquifer around
them, in EPSG:28992 (the Dutch RD New, metres). Everything is drawn from one
seed, so the file is the same on every machine::

    python examples/areas/make_city_block.py   # rewrites examples/areas/city-block.geojson
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from shapely.geometry import MultiPolygon, Polygon, mapping
from shapely.ops import unary_union

SEED = 25
#: the block's south-west corner in EPSG:28992 [m] (a round number, not a real site)
X0, Y0 = 120_000.0, 486_000.0
COLS = ROWS = 5
PLOT_M = 270.0
JITTER_M = 40.0
TYPES = ("office", "retail", "hotel", "apartments", "services")
#: the two buildings with an existing doublet: (index, warm offset, cold offset from the plot's centre [m], volume m³)
EXISTING = {6: ((-70.0, -45.0), (75.0, 50.0), 120_000.0), 18: ((-60.0, 70.0), (65.0, -70.0), 90_000.0)}
NAMES = {6: "Hospital (existing ATES)", 18: "Town hall (existing ATES)", 12: "Shopping centre", 0: "Sports hall"}


def _round(geom: dict) -> dict:
    def r(c):
        return [r(x) for x in c] if isinstance(c[0], list | tuple) else [round(c[0], 1), round(c[1], 1)]

    return {"type": geom["type"], "coordinates": r(geom["coordinates"])}


def build() -> dict:
    rng = np.random.default_rng(SEED)
    vx = np.zeros((ROWS + 1, COLS + 1))
    vy = np.zeros((ROWS + 1, COLS + 1))
    for r in range(ROWS + 1):
        for c in range(COLS + 1):
            edge = r in (0, ROWS) or c in (0, COLS)
            j = JITTER_M * (0.4 if edge else 1.0)
            vx[r, c] = X0 + c * PLOT_M + rng.uniform(-j, j)
            vy[r, c] = Y0 + r * PLOT_M + rng.uniform(-j, j)
    features: list[dict] = []
    plots: list[Polygon] = []
    for i in range(ROWS * COLS):
        r, c = divmod(i, COLS)
        corners = [(r, c), (r, c + 1), (r + 1, c + 1), (r + 1, c)]
        ring = [(vx[a, b], vy[a, b]) for a, b in corners]
        if rng.uniform() < 0.5:  # a bent edge: the midpoint of one side pushed in or out
            k = int(rng.integers(4))
            (ax, ay), (bx, by) = ring[k], ring[(k + 1) % 4]
            mx, my = (ax + bx) / 2, (ay + by) / 2
            nx, ny = -(by - ay), bx - ax
            n = math.hypot(nx, ny)
            push = rng.uniform(-30.0, 30.0)
            ring.insert(k + 1, (mx + push * nx / n, my + push * ny / n))
        plot = Polygon(ring)
        assert plot.is_valid, i
        plots.append(plot)
        bid = f"B{i + 1:02d}"
        cx, cy = plot.centroid.x, plot.centroid.y
        w, h = rng.uniform(30.0, 70.0), rng.uniform(20.0, 50.0)
        ang = rng.uniform(0.0, math.pi)
        ca, sa = math.cos(ang), math.sin(ang)
        foot = Polygon(
            [(cx + ca * dx - sa * dy, cy + sa * dx + ca * dy) for dx, dy in ((-w, -h), (w, -h), (w, h), (-w, h))]
        )
        props: dict = {"role": "building", "id": bid, "type": TYPES[int(rng.integers(len(TYPES)))]}
        props["annual_heat_gj"] = float(round(rng.uniform(5_000.0, 20_000.0), -2))
        props["annual_cool_gj"] = float(round(props["annual_heat_gj"] * rng.uniform(0.5, 1.1), -2))
        if i in NAMES:
            props["name"] = NAMES[i]
        geom = mapping(foot) if i % 7 != 3 else mapping(plot.representative_point())  # a few buildings as points
        features.append({"type": "Feature", "properties": props, "geometry": _round(geom)})
        features.append(
            {
                "type": "Feature",
                "properties": {"role": "plot", "building_id": bid},
                "geometry": _round(mapping(plot)),
            }
        )
        if i in EXISTING:
            warm, cold, vol = EXISTING[i]
            for kind, (dx, dy) in (("warm", warm), ("cold", cold)):
                features.append(
                    {
                        "type": "Feature",
                        "properties": {
                            "role": "well",
                            "id": f"{bid}-{kind[0].upper()}1",
                            "building_id": bid,
                            "kind": kind,
                            "volume_m3": vol,
                        },
                        "geometry": {"type": "Point", "coordinates": [round(cx + dx, 1), round(cy + dy, 1)]},
                    }
                )
    block = unary_union(plots)
    hull = block.convex_hull.buffer(90.0, quad_segs=2).simplify(20.0)
    assert not isinstance(hull, MultiPolygon) and hull.covers(block)
    features.insert(
        0,
        {
            "type": "Feature",
            "properties": {
                "role": "aquifer",
                "name": "Illustrative sand aquifer",
                "thickness_m": 20.0,
                "porosity": 0.3,
                "conductivity_m_per_d": 35.0,
                "regional_gradient": 0.0,
            },
            "geometry": _round(mapping(hull)),
        },
    )
    return {
        "type": "FeatureCollection",
        "name": "city-block (illustrative)",
        "description": "An illustrative city block, not a real place: 25 buildings on irregular plots, "
        f"two with an existing ATES doublet, drawn from seed {SEED} by make_city_block.py.",
        "crs": {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::28992"}},
        "features": features,
    }


if __name__ == "__main__":
    out = Path(__file__).with_name("city-block.geojson")
    doc = build()
    text = json.dumps(doc, indent=None, separators=(",", ":"))
    # one feature per line: readable diffs
    text = text.replace(',{"type":"Feature"', ',\n{"type":"Feature"').replace('"features":[', '"features":[\n')
    out.write_text(text + "\n")
    print(f"{out}: {len(doc['features'])} features")
