"""The field's own forecast: what each well's disturbance will be over the next H periods.

The coordinator bounds every well's disturbance from other buildings' wells of
the opposite kind. A static interaction matrix from one unit-response season
cannot see years of plumes; the field can. So before each period's rounds the
aquifer carries *today's* heat field forward H periods under the latest
accepted plans (the baseline) and reports, at every active well and every step
h = 1..H, the part of the field each source group (building and kind of the
injecting well) brings there. From it the coordinator takes

* the free response: the disturbance the well will see if every building pumps
  as planned (the sum of the other buildings' opposite-kind parts, as the
  aquifer measures ``WellState.disturbance_k``), and
* the sensitivities: each part per GJ its source group holds along the
  baseline (coordinator.forecast), so that a plan that holds more or less than
  the baseline moves the prediction in proportion.

Method. The forecast starts from the model's source-attributed field (the parts
add up to the field, docs/aquifer.md; on the MODFLOW 6 backend, MODFLOW 6's
field split by a shadow embedded model, :mod:`aquifer.shadow`, whose
``attributed_model()`` is the model passed here) and steps the parts with the model's own
flow solver and transport operator, with the baseline's well flows and the
scenario's injection temperatures. For speed it takes one implicit step per
period with first-order upstream advection (the model itself takes
``substeps`` steps with a TVD limiter): transport is then linear in ΔT for a
given flow field, so every part is one right-hand side of the same LU
factorisation, and one factorisation a period serves all groups. The price is
a little more numerical dispersion than the model's; its error is measured
against the field, period by period, in every run (``prediction_error_k`` in
summary.json) and in ``benchmarks/field.py``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from aquifer.attribution import WindowedAttribution
from aquifer.embedded import EmbeddedAquifer, well_terms
from aquifer.model import HOURS_PER_DAY
from grid.errors import AquiferError, ConfigError

log = logging.getLogger("aquifer.forecast")

__all__ = ["FieldForecast", "Forecaster", "forecast_field", "opposite_parts"]


@dataclass(frozen=True)
class FieldForecast:
    """Parts of the forecast field at the wells.

    ``parts_k[g, w, h]`` is source group ``groups[g]``'s ΔT [K] at well ``well_ids[w]`` at the
    end of forecast step h + 1 (h = 0 is the end of the coming period).
    """

    well_ids: tuple[str, ...]
    groups: tuple[str, ...]
    parts_k: np.ndarray
    compute_ms: float

    @property
    def steps(self) -> int:
        return int(self.parts_k.shape[2])


def _known_flows(model: EmbeddedAquifer, flows: Mapping[str, float]) -> dict[str, float]:
    """The finite flows of the model's wells (others ignored) [m³/h]."""
    return {w: float(q) for w, q in flows.items() if w in model._wells and np.isfinite(q)}


def _transport(
    model: EmbeddedAquifer, flows: Mapping[str, float], dt_h: float
) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
    """The implicit transport step of ``dt_h`` hours with these well flows [m³/h]: the model's
    own flow solve and transport matrix (matrix, storage / dt, face flows)."""
    placed = [(model._wells[w].cells, model._wells[w].weights) for w in flows]
    q_cell, sink = well_terms(model.geom.n, placed, [q * HOURS_PER_DAY for q in flows.values()])
    _, flow, q_chd = model._flow.solve(q_cell)
    mat, s_dt = model._op.matrix(dt_h / HOURS_PER_DAY, flow, sink + np.maximum(-q_chd, 0.0))
    return mat, s_dt, flow


def _initial_parts(model: EmbeddedAquifer) -> np.ndarray:
    """The model's attributed parts on the whole grid, (groups, cells) [K] (a copy)."""
    if model._win is not None:
        return np.vstack([model._win.part(g) for g in range(len(model._attr_groups))])
    if model._attr is None:
        raise ConfigError("model", "no source attribution", "an embedded model with attribution")
    return np.array(model._attr, copy=True)


def block_bicgstab_jacobi(
    mat: sp.csr_matrix, inv_diag: np.ndarray, rhs: np.ndarray, x0: np.ndarray, rtol: float, maxiter: int = 500
) -> np.ndarray:
    """Jacobi-preconditioned BiCGSTAB on every column of ``rhs`` (n, m) at once.

    The same iteration as :func:`aquifer.linsolve.bicgstab_jacobi`, one independent
    system per column with its own scalars, so that a step costs two sparse products
    with an (n, m) block instead of m pairs of products (or one LU factorisation, which
    measured slower here); the columns still iterating are kept together and a column
    leaves the block once its residual is below ``rtol`` of its right-hand side (a zero
    right-hand side gives a zero column). Works in the dtype of ``rhs``.
    """
    x = np.zeros_like(rhs)
    norm_b = np.sqrt(np.einsum("ij,ij->j", rhs, rhs))
    act = np.flatnonzero(norm_b > 0.0)
    if act.size == 0:
        return x
    xa = np.ascontiguousarray(x0[:, act])
    r = rhs[:, act] - mat @ xa
    target = rtol * norm_b[act]
    r_hat = r.copy()
    m = act.size
    rho, alpha, omega = np.ones(m, rhs.dtype), np.ones(m, rhs.dtype), np.ones(m, rhs.dtype)
    v = np.zeros_like(xa)
    p = np.zeros_like(xa)
    d = inv_diag.astype(rhs.dtype)[:, None]

    def keep(live: np.ndarray) -> None:
        nonlocal act, xa, r, r_hat, v, p, rho, alpha, omega, target
        x[:, act[~live]] = xa[:, ~live]
        act, xa, r, r_hat, v, p = act[live], xa[:, live], r[:, live], r_hat[:, live], v[:, live], p[:, live]
        rho, alpha, omega, target = rho[live], alpha[live], omega[live], target[live]

    keep(np.sqrt(np.einsum("ij,ij->j", r, r)) > target)
    for _ in range(maxiter):
        if act.size == 0:
            return x
        rho_new = np.einsum("ij,ij->j", r_hat, r)
        beta = (rho_new / np.where(rho == 0, 1, rho)) * (alpha / np.where(omega == 0, 1, omega))
        rho = rho_new
        p = r + beta * (p - omega * v)
        p_hat = d * p
        v = mat @ p_hat
        rv = np.einsum("ij,ij->j", r_hat, v)
        alpha = rho / np.where(rv == 0, 1, rv)
        s = r - alpha * v
        s_hat = d * s
        t = mat @ s_hat
        tt = np.einsum("ij,ij->j", t, t)
        omega = np.einsum("ij,ij->j", t, s) / np.where(tt > 0, tt, 1)
        xa += alpha * p_hat + omega * s_hat
        r = s - omega * t
        keep((np.sqrt(np.einsum("ij,ij->j", r, r)) > target) & (omega != 0) & (rho_new != 0))
    if act.size:
        raise AquiferError(f"forecast transport solve did not reach rtol {rtol:g} in {maxiter} iterations")
    return x


def forecast_field(
    model: EmbeddedAquifer,
    flows_by_step: Sequence[Mapping[str, float]],
    inj_temp_c: Mapping[str, float],
    period_h: float,
    substeps: int = 1,
    tvd: bool = True,
    rtol: float = 1e-6,
    dtype: Any = np.float32,
) -> FieldForecast:
    """Carry the model's attributed field forward ``len(flows_by_step)`` periods.

    ``flows_by_step[h][well_id]``: the baseline's well flow in step h [m³/h] (> 0 injection;
    wells not named are idle); ``inj_temp_c[well_id]``: the temperature an injecting well
    injects at [°C]. The model itself is not changed.
    """
    t0 = time.perf_counter()
    if not isinstance(model, EmbeddedAquifer):
        raise ConfigError("model", type(model).__name__, "an EmbeddedAquifer")
    geom = model.geom
    amb = model.spec.properties.ambient_temp_c
    groups = model._attr_groups
    wells = list(model._wells.items())
    well_ids = tuple(w for w, _ in wells)
    n, steps = geom.n, len(flows_by_step)
    out = np.zeros((len(groups), len(wells), steps))
    x: np.ndarray = np.ascontiguousarray(_initial_parts(model).T, dtype=dtype)  # (cells, groups)
    for h, step_flows in enumerate(flows_by_step):
        flows = _known_flows(model, step_flows)
        src: np.ndarray = np.zeros((n, len(groups)), dtype=dtype)
        for wid, q_h in flows.items():
            if q_h > 0:
                ws = model._wells[wid]
                g = model._attr_of.get(wid, groups.index(""))
                heat = geom.rho_c_w * q_h * HOURS_PER_DAY * ws.weights * (inj_temp_c[wid] - amb)
                np.add.at(src[:, g], ws.cells, heat.astype(dtype))
        mat, s_dt, flow = _transport(model, flows, period_h / substeps)
        inv_diag = 1.0 / mat.diagonal()
        mat_t = mat.astype(dtype)
        s_t: np.ndarray = s_dt.astype(dtype)[:, None]
        for _ in range(substeps):
            rhs = s_t * x + src
            x = block_bicgstab_jacobi(mat_t, inv_diag, rhs, x, rtol)
            if tvd:
                corr: np.ndarray = model._op.tvd_source_split(flow, x.T.astype(np.float64)).T.astype(dtype)
                x = block_bicgstab_jacobi(mat_t, inv_diag, rhs + corr, x, rtol)
        for w, (_, ws) in enumerate(wells):
            out[:, w, h] = ws.weights @ x[ws.cells]
    ms = (time.perf_counter() - t0) * 1e3
    log.debug("forecast of %d wells, %d groups, %d steps in %.0f ms", len(wells), len(groups), steps, ms)
    return FieldForecast(well_ids, tuple(groups), out, ms)


class Forecaster:
    """Forecasts of one model, each group's part carried only on a window around its wells.

    A group's part of the field is local: after 40 weeks of a 10-building city each part
    above 1e-4 K covered 3-5 % of the grid. So with ``reach_m`` the forecast steps the parts
    as :class:`aquifer.attribution.WindowedAttribution` does (every cell within ``reach_m``
    of one of the group's wells; the same matrix restricted to the windows, one block
    system, the field's Jacobi-BiCGSTAB; heat beyond a window is dropped), at a cost that
    grows with the windows' cells instead of groups x cells. The layout is kept while the
    groups and wells stay the same. ``reach_m`` None: :func:`forecast_field` on the whole grid.
    """

    def __init__(self, reach_m: float | None) -> None:
        self.reach_m = reach_m
        self._win: WindowedAttribution | None = None
        self._key: tuple[object, ...] | None = None
        #: the largest |part| dropped at the start (beyond its window) in the last forecast [K]
        self.dropped_k = 0.0

    def forecast(
        self,
        model: EmbeddedAquifer,
        flows_by_step: Sequence[Mapping[str, float]],
        inj_temp_c: Mapping[str, float],
        period_h: float,
        substeps: int = 1,
        tvd: bool = True,
        rtol: float = 1e-8,
    ) -> FieldForecast:
        """As :func:`forecast_field` (same arguments), on the windows."""
        if self.reach_m is None:
            return forecast_field(model, flows_by_step, inj_temp_c, period_h, substeps=substeps, tvd=tvd)
        t0 = time.perf_counter()
        if not isinstance(model, EmbeddedAquifer):
            raise ConfigError("model", type(model).__name__, "an EmbeddedAquifer")
        amb = model.spec.properties.ambient_temp_c
        groups = model._attr_groups
        wells = list(model._wells.items())
        key = (groups, tuple(w for w, _ in wells))
        if self._win is None or self._key != key:
            xs, ys = model.cell_centres_m()
            self._win = WindowedAttribution(model._op, xs, ys, self.reach_m, groups, model._attributed_wells())
            self._key = key
        win = self._win
        full = _initial_parts(model)
        _ = win.cells  # lay out
        win.x = np.ascontiguousarray(full[win.blk, win.gidx])
        kept = np.zeros_like(full)
        kept[win.blk, win.gidx] = win.x
        self.dropped_k = float(np.abs(full - kept).max(initial=0.0))
        steps = len(flows_by_step)
        out = np.zeros((len(groups), len(wells), steps))
        for h, step_flows in enumerate(flows_by_step):
            flows = _known_flows(model, step_flows)
            mat, s_dt, flow = _transport(model, flows, period_h / substeps)
            win.step(model._op, mat, s_dt, flow, flows, inj_temp_c, amb, substeps, 1 if tvd else 0, rtol=rtol)
            out[:, :, h] = win.at_wells().T  # (wells, groups), in the model's well order
        ms = (time.perf_counter() - t0) * 1e3
        log.debug("windowed forecast: %d groups on %d cells, %d steps in %.0f ms", len(groups), win.cells, steps, ms)
        return FieldForecast(tuple(w for w, _ in wells), tuple(groups), out, ms)


def opposite_parts(
    fc: FieldForecast, building_of: Mapping[str, str], kind_of: Mapping[str, str]
) -> dict[str, dict[str, np.ndarray]]:
    """Per well, the parts that count in its disturbance: other buildings' groups of the opposite
    kind (``"building:kind"`` labels), each an (H,) signed series [K]."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for w, wid in enumerate(fc.well_ids):
        b, kind = building_of[wid], kind_of[wid]
        opposite = "cold" if kind == "warm" else "warm"
        mine: dict[str, np.ndarray] = {}
        for g, label in enumerate(fc.groups):
            src_b, _, src_kind = label.rpartition(":")
            if src_kind == opposite and src_b != b:
                series = fc.parts_k[g, w]
                if np.any(np.abs(series) > 0.0):
                    mine[label] = series
        out[wid] = mine
    return out
