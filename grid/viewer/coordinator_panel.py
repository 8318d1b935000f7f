"""The coordinator's panel of the views: the agents, the rounds' residuals, each period's decision.

Entities ``coordinator/...`` and the text logs ``log/coordinator`` and the
run's start line in ``log/run`` (:data:`grid.viewer.catalogue.ENTITY_PATHS`).
"""

from __future__ import annotations

from grid.protocol import messages as m
from grid.viewer.buffers import RecordingBuffer

#: How many of the tightest coupling constraints are shown.
TIGHTEST = 5


def ordinal(n: int) -> str:
    return {1: "tightest", 2: "2nd", 3: "3rd"}.get(n, f"{n}th")


def utilisation(c: m.ConstraintReport) -> float:
    """|value| / limit (1 = at the limit); the energy balance is two-sided, its value signed."""
    return abs(c.value) / c.limit if c.limit > 0.0 else abs(c.value)


def tightest(msg: m.Decision) -> list[m.ConstraintReport]:
    """The decision's :data:`TIGHTEST` most used coupling constraints, tightest first."""
    return sorted(msg.binding, key=utilisation, reverse=True)[:TIGHTEST]


def decision_text(msg: m.Decision, tight: list[m.ConstraintReport]) -> tuple[str, str]:
    """The ``log/coordinator`` line of a decision and its level (WARN: fallback, infeasible or agents missing)."""
    parts = [
        f"period {msg.period}: {msg.rounds_used} rounds, primal {msg.primal_residual:.3g}, dual {msg.dual_residual:.3g}"
    ]
    if tight:
        parts.append("tightest: " + "; ".join(f"{c.name} {c.value:.3g}/{c.limit:.3g} {c.unit}" for c in tight))
    if msg.missing_agents:
        parts.append("missing: " + ", ".join(msg.missing_agents))
    if msg.note:
        parts.append(msg.note)
    level = "WARN" if (msg.fallback or not msg.coupling_feasible or msg.missing_agents) else "INFO"
    return " | ".join(parts), level


def decision_status(msg: m.Decision) -> str:
    """The ``coordinator/status`` lane's state of a decision."""
    return "fallback" if msg.fallback else ("coupled" if msg.coupling_feasible else "coupling infeasible")


class CoordinatorPanel:
    """Clock, Round and Decision messages into the buffer; the rounds are counted over the run."""

    def __init__(self, buf: RecordingBuffer) -> None:
        self.buf = buf
        # coordination rounds over the run
        self._round_base = 0
        self._rounds_total = 0

    def on_clock(self, msg: m.Clock) -> None:
        buf = self.buf
        for bid in msg.agents:
            buf.building(bid)
        self._round_base = self._rounds_total
        buf.kscalar("coordinator/agents", "agents", msg, len(msg.agents))
        if msg.period <= 0:
            buf.text(
                "log/run",
                msg,
                f"run {msg.run_id}: {msg.periods_total} periods of {msg.period_h:g} h, "
                f"horizon {msg.horizon}, agents {', '.join(msg.agents)}",
            )

    def on_round(self, msg: m.Round) -> None:
        # Round messages count from 1 in each period (round 0 is the first plans):
        # the run-wide index is the number of rounds so far.
        index = self._round_base + msg.round
        self._rounds_total = max(self._rounds_total, index)
        kscalar = self.buf.kscalar
        kscalar("coordinator/rounds/primal_residual", "primal (round)", msg, msg.primal_residual, round_index=index)
        kscalar("coordinator/rounds/dual_residual", "dual (round)", msg, msg.dual_residual, round_index=index)
        kscalar("coordinator/rounds/rho", "rho", msg, msg.rho, round_index=index)

    def on_decision(self, msg: m.Decision) -> None:
        buf = self.buf
        rr = buf.rr
        buf.kscalar("coordinator/rounds_used", "rounds", msg, msg.rounds_used)
        buf.kscalar("coordinator/primal_residual", "primal", msg, msg.primal_residual)
        buf.kscalar("coordinator/dual_residual", "dual", msg, msg.dual_residual)
        buf.kscalar("coordinator/max_disturbance_k", "max planned ΔT [K]", msg, msg.max_planned_disturbance_k)
        buf.kscalar("coordinator/net_energy_gj", "cumulative net energy [GJ]", msg, msg.cumulative_net_energy_gj)
        # the accepted plans' violations of the coupling constraints (fields of newer contracts)
        for attr, path, name in (
            ("interaction_violation_k", "coordinator/interaction_violation_k", "interaction violation [K]"),
            ("balance_violation_gj", "coordinator/balance_violation_gj", "balance violation [GJ]"),
        ):
            value = getattr(msg, attr, None)
            if value is not None:
                buf.kscalar(path, name, msg, value)
        buf.kscalar("coordinator/missing_agents", "missing agents", msg, len(msg.missing_agents))
        buf.state("coordinator/status", msg, decision_status(msg))
        tight = tightest(msg)
        if tight:
            buf.row(
                "coordinator/tightest",
                msg,
                rr.Scalars,
                lambda: rr.SeriesLines(names=[ordinal(i + 1) for i in range(TIGHTEST)]),
                scalars=[utilisation(c) for c in tight],
            )
        text, level = decision_text(msg, tight)
        buf.text("log/coordinator", msg, text, level)
