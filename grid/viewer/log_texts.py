"""The lines of the views' text logs (``log/notices``, ``log/permits``, ``log/run``), as pure functions of a message.

Each returns the line and its level (``INFO``, ``WARN``, ...).
"""

from __future__ import annotations

import numpy as np

from grid.protocol import messages as m
from grid.viewer.colours import NOTICE_LEVELS


def _xy(xy: tuple[float, float]) -> str:
    return f"({xy[0]:.0f}, {xy[1]:.0f}) m"


def notice_text(msg: m.Notice) -> tuple[str, str]:
    return f"[{msg.sender}] {msg.text}", NOTICE_LEVELS.get(msg.level, "INFO")


def permit_request_text(msg: m.PermitRequest) -> tuple[str, str]:
    text = f"{msg.agent_id} request {msg.request_no}: a doublet of {msg.design_volume_m3:.0f} m³ per well and season"
    sites = [f"{kind} {_xy(xy)}" for kind, xy in (("warm", msg.warm_xy_m), ("cold", msg.cold_xy_m)) if xy]
    text += f" at {', '.join(sites)}" if sites else " on its plot"
    return text, "INFO"


def permit_reply_text(msg: m.PermitReply) -> tuple[str, str]:
    no = f"request {msg.request_no}" if msg.request_no >= 0 else "request"
    if msg.granted:
        wells = [
            f"{wid or kind} at {_xy(xy)}" if xy else (wid or kind)
            for kind, wid, xy in (
                ("warm", msg.warm_well_id, msg.warm_xy_m),
                ("cold", msg.cold_well_id, msg.cold_xy_m),
            )
        ]
        text = f"{msg.agent_id} {no} granted: {', '.join(wells)}"
        if msg.thermal_radius_m > 0:
            text += f", R_th {msg.thermal_radius_m:.0f} m"
        text += f", pumps from period {msg.active_from_period}"
        level = "INFO"
    else:
        text = f"{msg.agent_id} {no} denied: {msg.reason or 'no reason given'}"
        level = "WARN"
    if msg.sites_tried:
        text += f" ({msg.sites_tried} site{'s' if msg.sites_tried != 1 else ''} tried)"
    return text, level


def interaction_text(msg: m.InteractionReply) -> tuple[str, str]:
    g = np.asarray(msg.g_k_per_gj, dtype=np.float64)  # the nonzero coefficients (the rest are exactly 0)
    peak = float(np.abs(g).max()) if g.size else 0.0
    return (
        f"interaction coefficients for {len(msg.well_ids)} wells ({g.size} nonzero), max |G| {peak:.3g} K/GJ",
        "INFO",
    )


def run_end_text(msg: m.RunEnd) -> tuple[str, str]:
    return f"run ended after {msg.periods_completed} periods: {msg.reason}", "INFO"
