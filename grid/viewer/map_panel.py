"""The map of the views: the buildings' plots, the built wells, their spacing rings and the ΔT field.

Entities ``aquifer/map/...`` and the ``aquifer/delta_t_*`` series
(:data:`grid.viewer.catalogue.ENTITY_PATHS`). The map's y axis is flipped
once (Rerun's 2-D views draw +y down, the map has north up).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from grid.protocol import messages as m
from grid.viewer.arrow_columns import time_columns
from grid.viewer.buffers import PERIOD, WALL, RecordingBuffer
from grid.viewer.colours import (
    COLD_RGBA,
    LABEL_RGB,
    LUT_SIZE,
    PLOT_LINE_PT,
    PLOT_RGBA,
    RING_ALPHA,
    RING_LINE_PT,
    SAME_RING_ALPHA,
    SAME_RING_LINE_PT,
    WARM_RGBA,
    diverging_rgb,
)
from grid.viewer.layout import RunLayout, well_label

#: What one buffered field image counts for against ``max_buffered_rows``.
IMAGE_ROWS = 100


def spacing_policy_text(lay: RunLayout) -> str | None:
    """The ``log/run`` line of the run's spacing policy (None: the layout has none)."""
    if lay.spacing_factor is None:
        return None
    r = lay.design_radius_m
    text = f"spacing policy: d = {lay.spacing_factor:g}, d_same = {lay.same_kind_factor or 0:g}"
    if r is not None:
        text += f"; design R_th {r:.0f} m: rings at {lay.spacing_factor * r:.0f} m (opposite kind)" + (
            f", {lay.same_kind_factor * r:.0f} m (same kind)" if lay.same_kind_factor else ""
        )
    return text


class MapPanel:
    """The map's static layers, the wells drawn from the aquifer's states, and the field images."""

    def __init__(self, buf: RecordingBuffer, layout: RunLayout, field_scale_k: float) -> None:
        self.buf = buf
        self.layout = layout
        self.field_scale_k = field_scale_k
        self.field_extent_m: tuple[float, float, float, float] | None = None
        self._field_geometry: tuple[Any, ...] | None = None
        self._images: list[tuple[int, int, bytes, int, int]] = []
        self._legend_done = False
        self._map_flipped = False
        self._well_set_key: tuple[Any, ...] | None = None
        #: design thermal radius of each permitted well [m], from the grants
        self.design_radius_m: dict[str, float] = {}
        self._policy_logged = False

    def on_clock(self, msg: m.Clock) -> None:
        """On the first clock: the plots on the map and the spacing policy in ``log/run``."""
        if self._policy_logged:
            return
        self._policy_logged = True
        if self.layout.plots_m:
            self.map()
        text = spacing_policy_text(self.layout)
        if text is not None:
            self.buf.text("log/run", msg, text)

    def grant(self, msg: m.PermitReply) -> None:
        """A granted permit's design thermal radius: its wells' spacing rings are stated in it."""
        if msg.granted and msg.thermal_radius_m > 0:
            for wid in (msg.warm_well_id, msg.cold_well_id):
                if wid:
                    self.design_radius_m[wid] = msg.thermal_radius_m

    def map(self) -> None:
        """Flip the map's y axis once: Rerun's 2-D views draw +y down, the map has north (+y) up."""
        if not self._map_flipped:
            self._map_flipped = True
            self.buf.rec.log("aquifer/map", self.buf.rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
            self.buf.entities.add("aquifer/map")
            if self.layout.plots_m:
                self._log_plots()

    def _log_plots(self) -> None:
        """The buildings' plots as light rectangles (static: plots do not change during a run)."""
        rr = self.buf.rr
        strips, labels = [], []
        rings = dict(self.layout.plot_rings_m)  # a GeoJSON area's polygons instead of their boxes
        for bid, (x0, x1, y0, y1) in self.layout.plots_m:
            ring = rings.get(bid)
            strips.append([*ring, ring[0]] if ring else [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)])
            labels.append(bid)
        self.buf.rec.log(
            "aquifer/map/plots",
            rr.LineStrips2D(
                strips,
                radii=rr.components.Radius.ui_points([PLOT_LINE_PT] * len(strips)),
                # labelled for hover only: at the plot's centre a label would sit on the wells' labels
                colors=[PLOT_RGBA] * len(strips),
                labels=labels,
                show_labels=False,
                draw_order=5.0,
            ),
            static=True,
        )
        self.buf.entities.add("aquifer/map/plots")

    def map_wells(self, x: m.AquiferState, wells: list[Any]) -> None:
        """The built wells on the map at ``x``'s period: a well is drawn from the state that first lists it.

        Points (R_th from stored volume) go in every period; labels and spacing
        rings only when the set of wells changes (wells do not move). A period
        before any well is built draws nothing.
        """
        rr = self.buf.rr
        if not wells and self._well_set_key is None:
            return
        self.map()
        xy = [(w.x_m, w.y_m) for w in wells]
        colors = [WARM_RGBA if w.kind == "warm" else COLD_RGBA for w in wells]
        labels = [well_label(w.building_id, w.well_id) for w in wells]
        self.buf.row(
            "aquifer/map/wells",
            x,
            rr.Points2D,
            lambda: rr.Points2D.from_fields(show_labels=False, draw_order=30.0),
            positions=xy,
            radii=[max(w.thermal_radius_m, 1.0) for w in wells],
            colors=colors,
            labels=labels,
        )
        reach = [max(w.thermal_radius_field_m, 0.0) for w in wells]
        self.buf.row(
            "aquifer/map/reach",
            x,
            rr.Ellipses2D,
            lambda: rr.Ellipses2D.from_fields(draw_order=31.0),
            centers=xy,
            half_sizes=[(r, r) for r in reach],
            colors=[c[:3] for c in colors],
        )
        key = tuple((w.well_id, w.x_m, w.y_m) for w in wells)
        if key == self._well_set_key:
            return
        self._well_set_key = key
        self.buf.row(
            "aquifer/map/well_labels",
            x,
            rr.Points2D,
            lambda: rr.Points2D.from_fields(show_labels=True, draw_order=40.0),
            positions=xy,
            radii=[0.5] * len(xy),
            colors=[LABEL_RGB] * len(xy),
            labels=labels,
        )
        self._map_rings(x, wells)

    def _ring_base_m(self, well_id: str) -> float | None:
        """The R_th a well's spacing rings are stated in: its granted design radius, else the scenario's."""
        return self.design_radius_m.get(well_id, self.layout.design_radius_m)

    def _map_rings(self, x: m.AquiferState, wells: list[Any]) -> None:
        """Spacing rings of the policy around each built well (none when d or R_th is unknown)."""
        rr = self.buf.rr
        lay = self.layout
        for path, factor, same, alpha, line_pt in (
            ("aquifer/map/spacing_opposite", lay.spacing_factor, False, RING_ALPHA, RING_LINE_PT),
            ("aquifer/map/spacing_same", lay.same_kind_factor, True, SAME_RING_ALPHA, SAME_RING_LINE_PT),
        ):
            if factor is None:
                continue
            centers, sizes, colors = [], [], []
            for w in wells:
                base = self._ring_base_m(w.well_id)
                if base is None or not base > 0:
                    continue
                warm_ring = (w.kind == "warm") == same  # opposite rule: the other kind's colour
                centers.append((w.x_m, w.y_m))
                sizes.append((factor * base, factor * base))
                colors.append((*(WARM_RGBA if warm_ring else COLD_RGBA)[:3], alpha))
            if not centers and path not in self.buf.rows:
                continue
            self.buf.row(
                path,
                x,
                rr.Ellipses2D,
                lambda line_pt=line_pt: rr.Ellipses2D.from_fields(
                    line_radii=rr.components.Radius.ui_points(line_pt), draw_order=20.0
                ),
                centers=centers,
                half_sizes=sizes,
                colors=colors,
            )

    def on_fields(self, batch: list[m.AquiferField]) -> None:
        """The ΔT fields: their images (placed once per grid), the legend, and the max / min series."""
        buf = self.buf
        rr = buf.rr
        self.map()
        maxima, minima = [], []
        for msg in batch:
            arr = msg.to_array()
            x0, x1, y0, y1 = msg.extent_m
            geometry = (tuple(msg.extent_m), msg.nx, msg.ny)
            if geometry != self._field_geometry:  # the placement holds until the grid changes
                # Row 0 of the array is at y_min; image pixel (c, r) spans [c, c+1] x [r, r+1],
                # so translation + scale put cell centres at their world coordinates.
                dx, dy = (x1 - x0) / msg.nx, (y1 - y0) / msg.ny
                buf.log_now("aquifer/map/field", msg, rr.Transform3D(translation=[x0, y0, 0.0], scale=[dx, dy, 1.0]))
                self._field_geometry = geometry
            self._images.append(
                (msg.period, msg.wall_time_ns, diverging_rgb(arr, self.field_scale_k).tobytes(), msg.nx, msg.ny)
            )
            buf.n_buffered += IMAGE_ROWS
            maxima.append(float(arr.max()))
            minima.append(float(arr.min()))
            if not self._legend_done or self.field_extent_m != msg.extent_m:
                self._log_legend(msg.extent_m)
            x0, x1, y0, y1 = msg.extent_m
            self.field_extent_m = (x0, x1, y0, y1)
        weeks, walls = list(map(PERIOD, batch)), list(map(WALL, batch))
        buf.extend(buf.series("aquifer/delta_t_max_k", "max ΔT [K]"), weeks, walls, maxima)
        buf.extend(buf.series("aquifer/delta_t_min_k", "min ΔT [K]"), weeks, walls, minima)

    def send_images(self) -> None:
        """The buffered field images, in one column per image size."""
        if not self._images:
            return
        buf = self.buf
        rr = buf.rr
        if "aquifer/map/field" not in buf.entities:
            buf.entities.add("aquifer/map/field")
            buf.rec.log("aquifer/map/field", rr.Image.from_fields(draw_order=0.0), static=True)
        by_size: dict[tuple[int, int], list[tuple[int, int, bytes]]] = {}
        for week, wall, rgb, nx, ny in self._images:
            by_size.setdefault((nx, ny), []).append((week, wall, rgb))
        self._images = []
        for (nx, ny), rows in by_size.items():
            weeks, walls, buffers = zip(*rows)
            fmt = rr.components.ImageFormat(width=nx, height=ny, color_model="RGB", channel_datatype="U8")
            buf.rec.send_columns(
                "aquifer/map/field",
                indexes=time_columns(weeks, walls),
                columns=rr.Image.columns(buffer=list(buffers), format=[fmt] * len(buffers)),
            )

    def _log_legend(self, extent_m: tuple[float, float, float, float]) -> None:
        rr = self.buf.rr
        rec = self.buf.rec
        x0, x1, y0, y1 = extent_m
        width, height = x1 - x0, y1 - y0
        bar_x0 = x1 + 0.04 * width
        bar_w = 0.04 * width
        # World y points north (the map is flipped, see map()): row 0 of the bar, at y0, is −scale.
        values = np.linspace(-self.field_scale_k, self.field_scale_k, LUT_SIZE, dtype=np.float32)
        bar = diverging_rgb(values.reshape(-1, 1), self.field_scale_k)
        rec.log(
            "aquifer/map/legend",
            rr.Image(bar, draw_order=1.0),
            rr.Transform3D(translation=[bar_x0, y0, 0.0], scale=[bar_w, height / LUT_SIZE, 1.0]),
            static=True,
        )
        ticks = np.linspace(self.field_scale_k, -self.field_scale_k, 5)
        ys = y0 + (ticks + self.field_scale_k) / (2 * self.field_scale_k) * height
        rec.log(
            "aquifer/map/legend_labels",
            rr.Points2D(
                [(bar_x0 + bar_w * 2.2, y) for y in ys],
                radii=[0.002 * width] * len(ys),
                colors=[LABEL_RGB] * len(ys),
                labels=[f"{t:+.1f} K" for t in ticks],
                show_labels=True,
                draw_order=2.0,
            ),
            static=True,
        )
        self.buf.entities.update(("aquifer/map/legend", "aquifer/map/legend_labels"))
        self._legend_done = True
