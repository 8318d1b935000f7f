"""What a message may say: the semantic checks every receiver runs before acting on a message.

The schema (:func:`grid.protocol.messages.decode_on_key`) says a message is well formed;
these checks say it is plausible for *this* run (docs/security.md):

* the sender matches the key's role (``clock`` and ``coord/*`` come from the
  coordinator, ``aquifer/*`` from the aquifer (a ``PermitCheck`` query on
  ``aquifer/permit_check`` from the coordinator), ``agents/<id>/*`` and
  ``permits/<id>/request`` from building ``<id>``, ``permits/<id>/reply`` from
  the coordinator to ``<id>``, ``notice/<s>`` from ``<s>``) and names a
  building of the scenario;
* the run id is this run's (envelope and key);
* the period lies inside the run (``0 <= k < periods``; ``-1`` only where the
  protocol uses it), and a ``Clock`` matches the scenario's horizon, period
  length and period count;
* flows are within the sender's physical bounds (the preset's pump limit per
  doublet times the building's doublets);
* arrays have the horizon's length (plans, round targets and duals, accepted
  energies) and an interaction reply is square.

Security on or off, a message that fails is dropped, counted per reason
(:attr:`MessageChecks.dropped`) and logged, never applied and never a crash.
The checks cannot tell a forged message that says only plausible things from
a real one: that is what TLS, authentication and the router's access-control
policy are for (docs/security.md).
"""

from __future__ import annotations

import collections
import logging
import math
from typing import Any

from grid.protocol import messages as m

log = logging.getLogger(__name__)

#: the pump-flow limit |u| per doublet of each MPC preset [m3/h] (agents.ates_model; a test keeps them equal)
PRESET_U_MAX_M3_PER_H = {"paper2016": 5.0, "physical": 100.0}

#: reasons a message is dropped (the keys of MessageChecks.dropped)
REASONS = ("oversize", "schema", "run_id", "sender", "unknown_building", "period", "clock", "horizon", "bounds")


def _close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9)


class MessageChecks:
    """The checks for one run of one scenario; ``dropped`` counts the drops by reason."""

    def __init__(self, scenario: Any, run_id: str) -> None:
        self.sc = scenario
        self.run_id = run_id
        self.buildings = frozenset(scenario.building_ids)
        self.horizon = int(scenario.horizon)
        self.periods = int(scenario.periods)
        self.u_max = PRESET_U_MAX_M3_PER_H.get(scenario.mpc.preset, max(PRESET_U_MAX_M3_PER_H.values()))
        self.max_doublets = int(scenario.adoption.max_doublets) if scenario.adoption.enabled else 1
        self.dropped: collections.Counter[str] = collections.Counter()

    # ------------------------------------------------------------------ public
    def reason(self, key: str, msg: m.Message, doublets: int | None = None) -> str | None:
        """Why ``msg`` received on ``key`` must be dropped (a short text), or None when it may be used.

        ``doublets``: the sending building's doublets as far as the receiver knows
        (None: the scenario's maximum).
        """
        for check in (self._run, self._sender, self._period, self._content):
            why = check(key, msg, doublets)
            if why:
                return why
        return None

    def drop(self, key: str, why: str, who: str = "") -> None:
        """Count a drop under the reason's category (the text before the first colon) and log it."""
        self.dropped[why.split(":", 1)[0]] += 1
        log.warning("%sdropped message on %s: %s", f"{who}: " if who else "", key, why)

    def counts(self, bus: Any = None) -> dict[str, int]:
        """Drops by reason, with the samples ``bus`` dropped before parsing as ``oversize``."""
        out = dict(self.dropped)
        big = sum(getattr(bus, "dropped_oversize", {}).values())
        if big:
            out["oversize"] = out.get("oversize", 0) + big
        return out

    def count_invalid(self, exc: Exception) -> None:
        """Count a message :func:`grid.protocol.messages.decode_on_key` refused (another run's, or not well formed)."""
        self.dropped["run_id" if "is not this run's" in str(exc) else "schema"] += 1

    def flow_bound(self, doublets: int | None) -> float:
        n = self.max_doublets if doublets is None else max(0, int(doublets))
        # solver tolerance: a MIQP answer may sit a hair beyond its bound
        return self.u_max * n * (1 + 1e-4) + 1e-3

    # ------------------------------------------------------------------ the checks
    def _run(self, key: str, msg: m.Message, doublets: int | None) -> str | None:
        parts = key.split("/")
        if msg.run_id != self.run_id or len(parts) < 3 or parts[1] != self.run_id:
            return f"run_id: {msg.run_id!r} on {key!r} is not run {self.run_id!r}"
        return None

    def _sender(self, key: str, msg: m.Message, doublets: int | None) -> str | None:
        rest = key.split("/")[2:]
        want: str | None = None
        if rest[0] in ("coord", "aquifer") and len(rest) == 3 and rest[1] in ("round", "decision", "wells"):
            # one building's own key (coord/round/<id>, coord/decision/<id>, aquifer/wells/<id>)
            bid = rest[2]
            if bid not in self.buildings:
                return f"unknown_building: {bid!r} is not a building of the scenario"
            if getattr(msg, "agent_id", None) != bid:
                return f"sender: agent_id {getattr(msg, 'agent_id', None)!r} on {bid!r}'s key"
        if rest[0] in ("clock", "coord"):
            want = "coordinator"
        elif rest[0] == "aquifer":
            # a permit check is the coordinator's query payload on the aquifer's queryable
            want = "coordinator" if isinstance(msg, m.PermitCheck) else "aquifer"
        elif rest[0] == "notice" and len(rest) == 2:
            want = rest[1]
        elif rest[0] in ("agents", "permits") and len(rest) >= 3:
            bid = rest[1]
            if bid not in self.buildings and not isinstance(msg, m.PermitRequest):  # the authority denies those
                return f"unknown_building: {bid!r} is not a building of the scenario"
            agent_id = getattr(msg, "agent_id", bid)
            if agent_id != bid:
                return f"sender: agent_id {agent_id!r} on {bid!r}'s key"
            want = "coordinator" if rest[0] == "permits" and rest[2] == "reply" else bid
        if want is not None and msg.sender != want:
            return f"sender: {msg.sender!r} on a key of {want!r}"
        return None

    def _period(self, key: str, msg: m.Message, doublets: int | None) -> str | None:
        k = msg.period
        if isinstance(
            msg,
            (
                m.RunEnd,
                m.Notice,
                m.InteractionReply,
                m.PermitRequest,
                m.PermitReply,
                m.AquiferState,
                m.BuildingWells,
                m.AquiferSummary,
                m.AquiferField,
                m.Forecast,
                m.PermitCheck,
                m.PermitCheckReply,
            ),
        ):
            ok = -1 <= k <= self.periods
        else:
            ok = 0 <= k < self.periods
        if not ok:
            return f"period: {k} outside the run's periods 0..{self.periods - 1}"
        if isinstance(msg, m.RunEnd) and msg.periods_completed > self.periods:
            return f"period: {msg.periods_completed} periods completed of {self.periods}"
        return None

    def _clock_content(self, msg: m.Clock) -> str | None:
        """A clock of this scenario: its horizon, periods and period length, its buildings and time."""
        n = self.horizon
        if msg.horizon != n or msg.periods_total != self.periods or not _close(msg.period_h, self.sc.period_h):
            return (
                f"clock: horizon {msg.horizon}, {msg.periods_total} periods of {msg.period_h} h "
                f"(the scenario: {n}, {self.periods} of {self.sc.period_h} h)"
            )
        if not set(msg.agents) <= self.buildings:
            return f"unknown_building: {sorted(set(msg.agents) - self.buildings)} in the clock"
        if not _close(msg.sim_time_h, msg.period * self.sc.period_h):
            return f"clock: simulated time {msg.sim_time_h} h is not period {msg.period}'s"
        return None

    def _plan_content(self, msg: m.Plan, doublets: int | None) -> str | None:
        """A plan's arrays over the horizon, its flows within the building's pump limit."""
        n = self.horizon
        lens = {
            "u_m3_per_h": len(msg.u_m3_per_h),
            "energy_in_gj": len(msg.energy_in_gj),
            "demand_gj": len(msg.demand_gj),
            "s_h": len(msg.s_h),
            "s_n": len(msg.s_n),
            "q_s_gj": len(msg.q_s_gj) - 1,
        }
        if msg.forecast_gj is not None:
            lens["forecast_gj"] = len(msg.forecast_gj)
        bad = {f: v for f, v in lens.items() if v != n}
        if bad:
            return f"horizon: plan arrays {bad} (horizon {n}; q_s_gj has {n + 1})"
        lim = self.flow_bound(doublets)
        if max(abs(u) for u in msg.u_m3_per_h) > lim:
            return f"bounds: plan flow {max(msg.u_m3_per_h, key=abs):g} m3/h beyond {lim:.6g} m3/h"
        return None

    def _decision_content(self, msg: m.Decision) -> str | None:
        """A decision of the scenario's buildings, over the horizon, its flows within the pump limit."""
        n = self.horizon
        names = set(msg.accepted_u_m3_per_h) | set(msg.accepted_energy_gj) | set(msg.missing_agents)
        if not names <= self.buildings:
            return f"unknown_building: {sorted(names - self.buildings)} in the decision"
        bad = {a: len(v) for a, v in msg.accepted_energy_gj.items() if len(v) != n}
        if bad:
            return f"horizon: accepted_energy_gj lengths {bad} (horizon {n})"
        lim = self.flow_bound(None)
        over = {a: u for a, u in msg.accepted_u_m3_per_h.items() if abs(u) > lim}
        if over:
            return f"bounds: accepted flows {over} beyond {lim:.6g} m3/h"
        return None

    def _content(self, key: str, msg: m.Message, doublets: int | None) -> str | None:
        n = self.horizon
        if isinstance(msg, m.Clock):
            return self._clock_content(msg)
        if isinstance(msg, m.Plan):
            return self._plan_content(msg, doublets)
        if isinstance(msg, m.Decision):
            return self._decision_content(msg)
        if isinstance(msg, m.Round):
            for name, table in (("targets_gj", msg.targets_gj), ("duals_gj", msg.duals_gj)):
                if not set(table) <= self.buildings:
                    return f"unknown_building: {sorted(set(table) - self.buildings)} in {name}"
                bad = {a: len(v) for a, v in table.items() if len(v) != n}
                if bad:
                    return f"horizon: {name} lengths {bad} (horizon {n})"
        elif isinstance(msg, m.BuildingRound):
            bad = {
                f: len(v)
                for f, v in (("target_gj", msg.target_gj), ("dual_gj", msg.dual_gj))
                if v is not None and len(v) != n
            }
            if bad:
                return f"horizon: {bad} (horizon {n})"
        elif isinstance(msg, m.BuildingDecision):
            if msg.accepted_energy_gj and len(msg.accepted_energy_gj) != n:
                return f"horizon: accepted_energy_gj length {len(msg.accepted_energy_gj)} (horizon {n})"
            lim = self.flow_bound(None)
            if abs(msg.accepted_u_m3_per_h) > lim:
                return f"bounds: accepted flow {msg.accepted_u_m3_per_h:g} m3/h beyond {lim:.6g} m3/h"
        elif isinstance(msg, m.BuildingWells):
            well_lim = self.flow_bound(1)
            over_wells = [w.well_id for w in msg.wells if abs(w.flow_m3_per_h) > well_lim]
            if over_wells:
                return f"bounds: well flows of {over_wells} beyond {well_lim:.6g} m3/h"
        elif isinstance(msg, m.Applied):
            lim = self.flow_bound(doublets)
            if abs(msg.u_m3_per_h) > lim:
                return f"bounds: applied flow {msg.u_m3_per_h:g} m3/h beyond {lim:.6g} m3/h"
            if msg.doublets > self.max_doublets:
                return f"bounds: {msg.doublets} doublets (at most {self.max_doublets})"
            well_lim = self.flow_bound(1)
            over_wells = [w.well_id for w in msg.wells if abs(w.flow_m3_per_h) > well_lim]
            if over_wells:
                return f"bounds: well flows of {over_wells} beyond {well_lim:.6g} m3/h"
        elif isinstance(msg, m.InteractionReply):
            # the coefficients' coordinates (lengths, indices within well_ids, no pair twice) are the schema's
            w = len(msg.well_ids)
            if len(msg.building_ids) != w or len(msg.kinds) != w:
                return (
                    f"horizon: interaction has {len(msg.building_ids)} building_ids and {len(msg.kinds)} kinds "
                    f"for {w} well_ids"
                )
        return None
