"""Correcting the linear interaction model from the aquifer's simulated field as the run goes.

The coupling constraint bounds dT_j = sum_i |G[j, i]| held_i, a linear model
from unit-response runs in a reference flow field. The field the aquifer
simulates with the real flows differs from it: late in a season the model
was found 7-15 % optimistic (0.534 K simulated against a 0.5 K limit). So the
coordinator compares, after every period, the model's disturbance at each
well (from the energies actually applied) with the simulated one the
aquifer reports (``WellState.disturbance_k``, from its source-attributed
field) and scales row j of G by a factor

    c_j = max(1, largest simulated / modelled ratio seen so far x margin)

(counted only where the model predicts at least ``min_model_k``, so noise
around zero does not set it; capped at ``max_factor``). The factor only
grows: a margin calibrated from the field, conservative by construction.

A ratio cannot correct a model that predicts almost nothing where the field
shows a lot: in a dense city (d = 2.25) the linear model gave 0.005 K at a
well whose simulated disturbance was 0.52 K — years of neighbours' plumes
drifting in, which one season's unit response does not hold. So each well
also carries an offset, the disturbance the field shows beyond the
corrected model at the last step,

    b_j = min(0.8 dT_max, max(0, 1.05 simulated_j - c_j * modelled_j)),

added to every planned step of that well (a cvxpy Parameter of the coupling
set: new values each period, no rebuild). With both, the limit the
coordinator enforces on the corrected model holds in the simulated field
as far as the last period predicts the next. Both figures are reported side
by side per period (``max_planned_disturbance_k`` and
``simulated_disturbance_k``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from coordinator.algorithm import Interaction
from coordinator.constraints import WellSet, held_energy_gj

__all__ = ["InteractionCorrection", "model_disturbance_k"]


def model_disturbance_k(
    wells: WellSet,
    applied_gj: Mapping[str, list[float]],
    loss_a: Mapping[str, float],
    warm_share: float,
    cold_share: float,
) -> dict[str, float]:
    """The linear model's dT at every well now, from the applied energies [K]."""
    held = np.zeros(len(wells.well_ids))
    cache: dict[str, tuple[float, float]] = {}
    for j, (b, kind) in enumerate(zip(wells.building_ids, wells.kinds)):
        if b not in cache:
            w, c = held_energy_gj(applied_gj.get(b, []), loss_a.get(b, 0.99), warm_share, cold_share)
            cache[b] = (w[-1], c[-1])
        held[j] = cache[b][0] if kind == "warm" else cache[b][1]
    return dict(zip(wells.well_ids, (wells.g_opposite_k_per_gj @ held).tolist()))


@dataclass
class InteractionCorrection:
    """Per-well factors on the rows of G (see the module doc)."""

    min_model_k: float = 0.05
    margin: float = 1.05
    max_factor: float = 3.0
    #: offsets are capped at this fraction of the limit: an offset at the limit would leave the
    #: coupling set empty (nothing the agents plan can undo heat already in the ground), and the
    #: least-violating finish would then trade the balance for it
    max_offset_frac: float = 0.8
    limit_k: float = 0.5
    factors: dict[str, float] = field(default_factory=dict)
    last_ratio: dict[str, float] = field(default_factory=dict)
    offsets: dict[str, float] = field(default_factory=dict)

    def update(self, modelled_k: Mapping[str, float], simulated_k: Mapping[str, float]) -> None:
        for wid, pred in modelled_k.items():
            sim = simulated_k.get(wid)
            if sim is None:
                continue
            if pred >= self.min_model_k:
                ratio = sim / pred
                self.last_ratio[wid] = ratio
                want = min(self.max_factor, max(1.0, ratio * self.margin))
                if want > self.factors.get(wid, 1.0):
                    self.factors[wid] = want
            self.offsets[wid] = min(
                self.max_offset_frac * self.limit_k, max(0.0, sim * self.margin - self.factors.get(wid, 1.0) * pred)
            )

    @property
    def max_factor_seen(self) -> float:
        return max(self.factors.values(), default=1.0)

    @property
    def max_offset_k(self) -> float:
        return max(self.offsets.values(), default=0.0)

    def apply(self, it: Interaction) -> Interaction:
        c = np.asarray([self.factors.get(w, 1.0) for w in it.well_ids])
        off = tuple(float(self.offsets.get(w, 0.0)) for w in it.well_ids)
        return dataclasses.replace(it, g_k_per_gj=np.asarray(it.g_k_per_gj) * c[:, None], offset_k=off)
