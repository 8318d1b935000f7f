"""A source attribution for a field that has none: MODFLOW 6's heat field split by source.

MODFLOW 6 carries one temperature field; the coordinator's forecast
(:mod:`aquifer.forecast`) and the simulated disturbance at a well
(``WellState.disturbance_k``) need it split by *source group* (building and kind
of the injecting well), as the embedded model carries its own
(:meth:`aquifer.embedded.EmbeddedAquifer.set_attribution`). So the MODFLOW 6
backend keeps a *shadow* beside its field: an embedded model on the same grid
(:func:`aquifer.embedded.build_geometry` of the same spec, its flow solver and
transport operator) with full source attribution, stepped with the same applied
flows and injection temperatures. After every period

1. the shadow's parts have been advanced one period by the embedded operator
   from a state that summed to MODFLOW 6's field at the start of the period;
2. MODFLOW 6's new field is split over the groups in proportion to those parts
   (:func:`split_field`), and the split becomes the shadow's state (its parts
   and its field): the parts add up to MODFLOW 6's field exactly, and the
   shadow never drifts from MODFLOW 6 by more than one period of the two
   operators' difference (``max_correction_k``).

The split is what the forecast starts from and what the backend reports as the
field-attributed disturbance. Heat MODFLOW 6 has where the shadow has none
(a plume's fringe one backend spreads a little further) cannot be attributed
and goes to the unlabelled group ``""``, which counts in no well's disturbance
(``max_unattributed_k``: its largest value at a well).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping

import numpy as np

from aquifer.embedded import EmbeddedAquifer
from aquifer.model import AquiferSpec, Well
from grid.errors import ConfigError

__all__ = ["ShadowAttribution", "split_field", "SPLIT_FLOOR_K"]

log = logging.getLogger("aquifer.shadow")

#: a cell whose parts hold less than this in all (sum of |part|) is not split: its field is unattributed [K]
SPLIT_FLOOR_K = 1e-6


def split_field(parts_k: np.ndarray, field_k: np.ndarray, rest: int, floor_k: float = SPLIT_FLOOR_K) -> np.ndarray:
    """Split ``field_k`` (cells,) over the groups in proportion to ``parts_k`` (groups, cells) [K].

    Per cell, with P and N the sums of the positive and of the negative parts' sizes
    and d = field − (P − N) the gap to close: every part moves by |part| d / (P + N)
    (so a cell whose parts are all of the field's sign is split by shares,
    part × field / Σ parts). A part never changes sign: when |d| > P + N the parts of
    the sign that opposes the field drop to zero and the others take the field in
    their proportions; a field with no part of its sign, or a cell whose parts hold
    less than ``floor_k`` in all, goes to group ``rest``. The result sums to
    ``field_k`` in every cell (to round-off). Pure: the inputs are not changed.
    """
    parts = np.asarray(parts_k, dtype=float)
    field = np.asarray(field_k, dtype=float)
    if parts.ndim != 2 or field.shape != parts.shape[1:]:
        raise ConfigError("parts_k", parts.shape, f"(groups, {field.size}) parts of a field of {field.size} cells")
    if not 0 <= rest < parts.shape[0]:
        raise ConfigError("rest", rest, f"a group index in [0, {parts.shape[0]})")
    pos = np.where(parts > 0.0, parts, 0.0)
    neg = np.where(parts < 0.0, -parts, 0.0)
    p_sum, n_sum = pos.sum(axis=0), neg.sum(axis=0)
    size = p_sum + n_sum
    gap = field - (p_sum - n_sum)
    held = size >= floor_k
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where(held, gap / np.where(held, size, 1.0), 0.0)
    out = parts + np.abs(parts) * np.clip(r, -1.0, 1.0)
    # |d| > P + N: only the parts of the field's sign are left, scaled to the field
    up, down = held & (r > 1.0), held & (r < -1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale_up = np.where(p_sum > 0.0, field / np.where(p_sum > 0.0, p_sum, 1.0), 0.0)
        scale_down = np.where(n_sum > 0.0, -field / np.where(n_sum > 0.0, n_sum, 1.0), 0.0)
    out[:, up] = pos[:, up] * scale_up[up]
    out[:, down] = -neg[:, down] * scale_down[down]
    # what no part can take: cells below the floor, a field with no part of its sign
    out[rest] += field - out.sum(axis=0)
    split: np.ndarray = out
    return split


class ShadowAttribution:
    """An embedded model beside a field without attribution, re-split to that field every period
    (module doc). ``groups[well_id]``: each well's source group; ``substeps``: implicit steps a
    period (as the field's own model)."""

    def __init__(self, spec: AquiferSpec, groups: Mapping[str, str], substeps: int) -> None:
        self.model = EmbeddedAquifer(spec, substeps=substeps, attribution=groups)
        self.max_correction_k = 0.0
        self.max_unattributed_k = 0.0
        self.step_ms: list[float] = []

    def add_well(self, well: Well, group: str | None = None) -> None:
        self.model.add_well(well, group)

    def step(
        self,
        flows_m3_per_h: Mapping[str, float],
        inj_temp_c: Mapping[str, float],
        period_h: float,
        field_k: np.ndarray,
    ) -> None:
        """Advance the parts one period with the applied flows, then split ``field_k`` (the
        field's ΔT at the end of the period, embedded cell order) by them."""
        t0 = time.perf_counter()
        model = self.model
        model.step(flows_m3_per_h, inj_temp_c, period_h)
        assert model._attr is not None  # full attribution, set in __init__
        wells = list(model._wells.values())
        gap = field_k - model._attr.sum(axis=0)
        self.max_correction_k = max(
            self.max_correction_k, max((abs(float(gap[w.cells] @ w.weights)) for w in wells), default=0.0)
        )
        rest = model._attr_groups.index("")
        model._attr = split_field(model._attr, field_k, rest)
        model.theta = np.array(field_k, dtype=float, copy=True)
        self.max_unattributed_k = max(
            self.max_unattributed_k,
            max((abs(float(model._attr[rest, w.cells] @ w.weights)) for w in wells), default=0.0),
        )
        ms = (time.perf_counter() - t0) * 1e3
        self.step_ms.append(ms)
        log.debug("shadow attribution of period %d in %.0f ms", model.period - 1, ms)

    def attributed_delta_t_k(self, well_id: str) -> dict[str, float]:
        return self.model.attributed_delta_t_k(well_id)
