"""Colours of the Rerun views: the diverging ΔT colour map, well and plot colours, series palette.

Pure numpy; no Rerun import.
"""

from __future__ import annotations

import numpy as np

from grid.errors import ConfigError

#: Default half-width of the ΔT colour scale [K]: warm wells near +5 K, cold
#: wells near −5 K over a 12 °C ambient (typical Dutch ATES).
DEFAULT_FIELD_SCALE_K = 6.0

WARM_RGBA = (214, 39, 40, 90)
COLD_RGBA = (31, 119, 180, 90)
#: Spacing rings: the opposite-kind ring (d·R_th) is drawn in the other kind's colour, the
#: same-kind ring (d_same·R_th) fainter in the well's own; line widths in UI points.
RING_ALPHA, SAME_RING_ALPHA = 200, 110
RING_LINE_PT, SAME_RING_LINE_PT = 1.0, 0.75
#: Building plots: light grey outlines.
PLOT_RGBA = (210, 210, 210, 120)
PLOT_LINE_PT = 0.75
#: Colour of map labels (well ids, colour-bar ticks): light, readable on the viewer's dark label boxes.
LABEL_RGB = (235, 235, 235)

#: ColorBrewer RdBu (11 classes), from −scale (blue) to +scale (red).
_RDBU_R = np.array(
    [
        (0x05, 0x30, 0x61),
        (0x21, 0x66, 0xAC),
        (0x43, 0x93, 0xC3),
        (0x92, 0xC5, 0xDE),
        (0xD1, 0xE5, 0xF0),
        (0xF7, 0xF7, 0xF7),
        (0xFD, 0xDB, 0xC7),
        (0xF4, 0xA5, 0x82),
        (0xD6, 0x60, 0x4D),
        (0xB2, 0x18, 0x2B),
        (0x67, 0x00, 0x1F),
    ],
    dtype=np.float64,
)
LUT_SIZE = 256
_LUT = (
    np.stack(
        [
            np.interp(np.linspace(0.0, 1.0, LUT_SIZE), np.linspace(0.0, 1.0, len(_RDBU_R)), _RDBU_R[:, c])
            for c in range(3)
        ],
        axis=1,
    )
    .round()
    .astype(np.uint8)
)

#: Colours of the building series (Tableau 10).
PALETTE = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
)

MODE_STATES = ("heating", "cooling", "storing")
MODE_COLORS = ((214, 39, 40), (31, 119, 180), (160, 160, 160))
NOTICE_LEVELS = {"debug": "DEBUG", "info": "INFO", "warning": "WARN", "error": "ERROR"}


def diverging_rgb(delta_t_k: np.ndarray, scale_k: float) -> np.ndarray:
    """Map ΔT [K] to RGB (blue −scale … white 0 … red +scale), clipped at ±scale; shape (..., 3) uint8."""
    if not scale_k > 0:
        raise ConfigError("scale_k", scale_k, "a number > 0")
    half = (LUT_SIZE - 1) / 2.0
    t = np.array(delta_t_k, dtype=np.float32)  # a copy, also for 0-d input
    t *= np.float32(half / scale_k)
    t += np.float32(half + 0.5)
    np.clip(t, 0, LUT_SIZE - 1, out=t)
    return np.take(_LUT, t.astype(np.uint8), axis=0)
