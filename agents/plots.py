"""Fig. 3 of the paper from a closed-loop run (matplotlib, Agg backend).

matplotlib is imported inside the function, so importing this module (or
the agent) costs nothing until a figure is drawn.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from agents.closed_loop import ClosedLoopResult

log = logging.getLogger(__name__)


def plot_fig3(result: ClosedLoopResult, path: str | Path, *, title: str | None = None) -> Path:
    """Write the four panels of the paper's Fig. 3 (a)-(d) to ``path`` (PNG).

    (a) stored energy Q_s and the period's charge/discharge energy L_s = B u;
    (b) demand Q_b versus -Q_s; (c) demand versus -Q_th; (d) pump flow u.
    ``result`` is a :class:`agents.closed_loop.ClosedLoopResult`.
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    weeks = np.arange(result.weeks)
    unit = "GJ/week"
    fig, axes = plt.subplots(4, 1, figsize=(9, 11), sharex=True)
    ax = axes[0]
    ax.plot(weeks, result.q_s_gj, color="tab:blue", label="$Q_s$ (stored energy)")
    ax.plot(weeks, result.energy_in_gj, color="tab:red", label="$L_s = B u$")
    ax.set_ylabel(f"energy [{unit}]")
    ax.set_title("(a) stored thermal energy and charge/discharge energy")
    ax = axes[1]
    ax.plot(weeks, result.demand_gj, color="tab:blue", label="$Q_b$ (demand)")
    ax.plot(weeks, -result.q_s_gj, color="tab:red", label="$-Q_s$")
    ax.set_ylabel(f"energy [{unit}]")
    ax.set_title("(b) demand versus stored energy (negated)")
    ax = axes[2]
    ax.plot(weeks, result.demand_gj, color="tab:blue", label="$Q_b$ (demand)")
    ax.plot(weeks, -result.q_th_gj, color="tab:red", label="$-Q_{th}$ (supplied)")
    ax.set_ylabel(f"energy [{unit}]")
    ax.set_title("(c) demand versus supplied thermal energy (negated)")
    ax = axes[3]
    ax.step(weeks, result.u_m3_per_h, where="post", color="tab:green", label="$u$")
    p = result.params
    for bound in (p.u_min_m3_per_h, p.u_max_m3_per_h):
        ax.axhline(bound, color="grey", lw=0.8, ls="--")
    ax.set_ylabel("pump flow [m$^3$/h]")
    ax.set_xlabel("week")
    ax.set_title("(d) applied pump flow")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.axhline(0.0, color="black", lw=0.5)
        ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(title or f"MPC closed loop, preset {p.name}, N = {result.horizon}")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    log.info("wrote %s", path)
    return path


__all__ = ["plot_fig3"]
