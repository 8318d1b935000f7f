"""The coupling constraint from the field's own forecast (docs/coordination.md, §1).

Before each period's rounds the aquifer carries its heat field forward H periods
under the latest accepted plans, the *baseline* (``grid.protocol.messages.Forecast``,
made by ``aquifer.forecast``), and reports at every well the part each source group
(building and kind) brings there, step by step. The coordinator turns that into

    dT_j[t] = F_j[t] + sum_i S_ji[t] (held_i[t] - held_base_i[t])         t = 1..H

* ``F_j[t]``: the free response, the disturbance the field will show at well j if
  every building pumps as in the baseline (the forecast's ``disturbance_k``);
* ``held_base_i[t]``: what well i holds along the baseline (the held-energy recursion
  of :mod:`coordinator.constraints`, from the applied history and the baseline's energies);
* ``S_ji[t]``: the sensitivity, group i's part at j per GJ the group holds along the
  baseline at that step, ``|part_ij[t]| / held_base_i[t]`` (split equally over the group's
  wells, as its flow is). Where a group holds less than :data:`MIN_HELD_GJ` along the
  baseline (a new well, an empty one) its part cannot be scaled, and the static unit-response
  coefficient stands in. Sensitivities below :data:`MIN_SENSITIVITY_K_PER_GJ` are set to
  0: their part stays in the offset, fixed at the baseline.

Written as ``S[t] @ held[t] + offset[t]`` with ``offset = F - S held_base``, it is the
coupling set's per-step coefficients and offsets (:class:`coordinator.constraints.WellSet`);
at the baseline it gives the forecast exactly, and a plan that holds more or less than the
baseline moves it in proportion. Nothing of the field after the forecast enters: the
prediction each Decision carries is scored later against the states that come
(:func:`prediction_errors`).
"""

from __future__ import annotations

import collections
import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from coordinator.algorithm import Interaction
from coordinator.constraints import HeldState, held_energy_gj
from coordinator.held import plan_energy_per_flow
from grid.protocol import messages as m

__all__ = [
    "MIN_HELD_GJ",
    "MIN_SENSITIVITY_K_PER_GJ",
    "ForecastCoupling",
    "baseline_energy",
    "coupling_from_forecast",
    "planned_flows",
    "PredictionScores",
    "prediction_errors",
]

#: a source group holding less than this along the baseline is scaled by the static coefficient [GJ]
MIN_HELD_GJ = 1.0

#: sensitivities below this are dropped (their part is kept in the offset, at the baseline)
#: [K/GJ]. A well holds at most ~10^4 GJ (100 000 m³ a season at 4 K: 1 700 GJ), so a dropped
#: coefficient moves a prediction by less than 10^-5 K, the forecast's own precision. The
#: forecast's parts reach 10^-36 K/GJ at the edge of a plume; kept, such coefficients (and
#: the rows they leave empty) made the finish's interior-point solve fail (Clarabel
#: NumericalError in 7 of 31 coordinated periods of the dense city at d = 1.75).
MIN_SENSITIVITY_K_PER_GJ = 1e-9


def baseline_energy(
    accepted_gj: Mapping[str, Sequence[float]], agents: Sequence[str], horizon: int
) -> dict[str, np.ndarray]:
    """The baseline of the next period: the last decision's accepted energies shifted one step
    (the last step repeated; an agent without one idles) [GJ]."""
    out = {}
    for a in agents:
        e = np.asarray(accepted_gj.get(a, ()), dtype=float)
        if e.size < 2:
            out[a] = np.zeros(horizon)
            continue
        shifted = np.concatenate([e[1:], np.full(max(horizon - (e.size - 1), 0), e[-1])])
        out[a] = shifted[:horizon]
    return out


@dataclass(frozen=True)
class ForecastCoupling:
    """An :class:`Interaction` with per-step sensitivities and offsets, and what went into it."""

    interaction: Interaction
    #: per well, the free response F over the forecast's steps [K]
    free_k: dict[str, np.ndarray]
    #: columns scaled by the static coefficient (a group holding too little along the baseline)
    static_columns: int


def coupling_from_forecast(
    base: Interaction,
    fc: m.Forecast,
    applied_gj: Mapping[str, Sequence[float]],
    baseline_gj: Mapping[str, np.ndarray],
    loss_a: Mapping[str, float],
    warm_share: float,
    cold_share: float,
    horizon: int,
    sensitivities: np.ndarray | None = None,
    held_state: HeldState | None = None,
) -> ForecastCoupling:
    """Per-step sensitivities and offsets for ``base``'s wells (module doc).

    ``base.g_k_per_gj`` (the static unit-response G) stands in where the forecast cannot
    scale a group; wells the forecast does not cover keep the static row and no offset.
    ``sensitivities`` (H, n, n) from an earlier period are kept as they are (refreshed every
    few periods, ``coordination.sensitivity_refresh_periods``); the offsets are always this
    forecast's. ``held_state``: the held energies now and the shares from measured temperatures
    (as the coupling set uses them), else the applied history's recursion with the given shares.
    """
    ids = list(base.well_ids)
    n, H = len(ids), min(int(fc.steps), int(horizon))
    count = collections.Counter(zip(base.building_ids, base.kinds))
    pos = {w: j for j, w in enumerate(ids)}
    bld, kinds = np.asarray(base.building_ids), np.asarray(base.kinds)
    mask = (bld[:, None] != bld[None, :]) & (kinds[:, None] != kinds[None, :])
    held = _baseline_held(base, applied_gj, baseline_gj, loss_a, warm_share, cold_share, H, held_state)
    fc_row = {wid: r for r, wid in enumerate(fc.well_ids)}
    static_cols = 0
    if sensitivities is not None and sensitivities.shape == (H, n, n):
        steps = np.array(sensitivities, copy=True)
    else:
        # the static coefficients on every step (a building's held energy split over its wells
        # of a kind, as its flow is); the columns the forecast scales are replaced below
        share = np.asarray([1.0 / count[(b, k)] for b, k in zip(base.building_ids, base.kinds)])
        g_static = np.abs(np.asarray(base.g_k_per_gj, dtype=float))
        steps = np.repeat((g_static * share[None, :])[None, :, :], H, axis=0)
        members: dict[tuple[str, str], list[int]] = collections.defaultdict(list)
        for i, key in enumerate(zip(base.building_ids, base.kinds)):
            members[key].append(i)
        for src in fc.sources:
            j = pos.get(fc.well_ids[src.well])
            cols = members.get((src.building_id, src.kind), [])
            if j is None or not cols:
                continue  # a group outside the coupling set (a lost agent's wells): in the offset
            sign = 1.0 if src.kind == "warm" else -1.0
            part = np.maximum(sign * np.asarray(src.part_k[:H], dtype=float), 0.0)
            h = held[cols[0]]
            ok = h >= MIN_HELD_GJ
            static_cols += int(not ok.all())
            for i in cols:
                steps[:, j, i] = np.where(ok, part / np.where(ok, h, 1.0) / len(cols), steps[:, j, i])
    steps = steps * mask[None, :, :]
    steps[steps < MIN_SENSITIVITY_K_PER_GJ] = 0.0
    offset = np.zeros((n, horizon))
    free: dict[str, np.ndarray] = {}
    explained = np.einsum("tji,it->jt", steps, held)
    for j, wid in enumerate(ids):
        r = fc_row.get(wid)
        if r is None:
            continue
        f = np.asarray(fc.disturbance_k[r][:H], dtype=float)
        free[wid] = f
        offset[j, :H] = f - explained[j]
    it = Interaction(
        base.well_ids,
        base.building_ids,
        base.kinds,
        base.g_k_per_gj,
        offset_k=offset,
        g_steps_k_per_gj=steps,
    )
    return ForecastCoupling(it, free, static_cols)


def _baseline_held(
    base: Interaction,
    applied_gj: Mapping[str, Sequence[float]],
    baseline_gj: Mapping[str, np.ndarray],
    loss_a: Mapping[str, float],
    warm_share: float,
    cold_share: float,
    H: int,
    held_state: HeldState | None,
) -> np.ndarray:
    """What each well's group holds along the baseline [GJ], (wells, H); index t: after step t + 1."""
    bld, kinds = np.asarray(base.building_ids), np.asarray(base.kinds)
    held = np.zeros((len(base.well_ids), H))
    for b in set(base.building_ids):
        loss = loss_a.get(b, 0.99)
        if held_state is not None and b in held_state.held0_gj:
            w0, c0 = held_state.held0_gj[b]
        else:
            w, c = held_energy_gj(applied_gj.get(b, ()), loss, warm_share, cold_share)
            w0, c0 = w[-1], c[-1]
        sh = held_state.of(b) if held_state is not None else None
        e = np.asarray(baseline_gj.get(b, np.zeros(H)), dtype=float)[:H]
        e = np.concatenate([e, np.zeros(H - e.size)])
        if sh is None:
            wb, cb = held_energy_gj(e, loss, warm_share, cold_share, w0, c0)
        else:
            wb, cb = held_energy_gj(e, loss, sh.warm_in, sh.cold_in, w0, c0, sh.warm_out, sh.cold_out)
        held[(bld == b) & (kinds == "warm")] = wb[1 : H + 1]
        held[(bld == b) & (kinds == "cold")] = cb[1 : H + 1]
    return held


def planned_flows(plans: Mapping[str, m.Plan], accepted_gj: Mapping[str, Sequence[float]]) -> dict[str, list[float]]:
    """Accepted energies as pump flows over the horizon [m³/h]: e / B with each agent's B from
    its own plan (B = e / u on the steps it pumps); an agent whose plan never pumps, and so
    tells no B, is left out (its accepted energies are zero)."""
    out = {}
    for a, e in accepted_gj.items():
        plan = plans.get(a)
        b = plan_energy_per_flow(plan) if plan is not None else None
        if b is None:
            continue
        out[a] = [round(float(x) / b, 6) for x in e]
    return out


@dataclass
class PredictionScores:
    """The absolute prediction errors [K] of :func:`prediction_errors`, kept as they become
    final: value h of Decision k is scored once, when the state of period k + h - 1 exists, so
    a run that reports its errors every period scores each prediction once, not every period."""

    steps: tuple[int, ...]
    #: h -> Decision period -> that Decision's errors at lead time h
    errors: dict[int, dict[int, list[float]]] = dataclasses.field(default_factory=dict)

    def update(
        self,
        decisions: Mapping[int, Mapping[str, Sequence[float]]],
        simulated: Mapping[int, Mapping[str, float]],
    ) -> None:
        for h in self.steps:
            done = self.errors.setdefault(h, {})
            for k, per_well in decisions.items():
                if k in done:
                    continue
                state = simulated.get(k + h - 1)
                if state is None:
                    continue
                done[k] = [
                    abs(float(series[h - 1]) - float(state[wid]))
                    for wid, series in per_well.items()
                    if len(series) >= h and wid in state
                ]

    def summary(self) -> dict[str, dict[str, float | int | None]]:
        out: dict[str, dict[str, float | int | None]] = {}
        for h in self.steps:
            per = self.errors.get(h, {})
            a = np.asarray([e for k in sorted(per) for e in per[k]], dtype=float)
            out[f"h{h}"] = dict(
                count=int(a.size),
                median=float(np.median(a)) if a.size else None,
                p95=float(np.percentile(a, 95)) if a.size else None,
                max=float(a.max()) if a.size else None,
            )
        return out


def prediction_errors(
    decisions: Mapping[int, Mapping[str, Sequence[float]]],
    simulated: Mapping[int, Mapping[str, float]],
    steps: Sequence[int],
) -> dict[str, dict[str, float | int | None]]:
    """Absolute prediction errors [K] at lead times ``steps`` (h = 1 .. H).

    ``decisions[k][well]`` is the prediction a Decision of period k made for steps 1..H;
    ``simulated[p][well]`` the ``disturbance_k`` of the AquiferState of period p. Value h of
    period k is scored against the state of period k + h - 1, where it exists.
    """
    scores = PredictionScores(tuple(steps))
    scores.update(decisions, simulated)
    return scores.summary()
