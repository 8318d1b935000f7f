"""The permit check: would a new doublet keep every well's disturbance under the limit?

With ``buildings.permit_rule = "predicted"`` the permit authority asks the
aquifer, for a candidate doublet, what the field will do over the next years
if every doublet — the permitted ones and the candidate — runs its design
schedule (Rostampour et al., Applied Energy 242, 2019: manage the interaction
instead of fixing a distance). The answer is, at every well near the
candidate, the largest disturbance from other buildings' wells of the
opposite kind (what ``aquifer.scenario_model.field_disturbance_k`` measures) over
those years, and how much of it the candidate adds.

Design schedule (:func:`design_schedule`): the storage year starts with the
storage season, as :func:`aquifer.model.seasonal_schedule` and the demand
model (``demand.start_week`` is the week of period 0): the first half of every
year the warm wells inject at ``aquifer.warm_injection_temp_c`` and the cold
wells extract, the second half the reverse at ``aquifer.cold_injection_temp_c``;
each well at the flow that moves its design volume in one season
(Q = V / (26 x 168 h) for weeks). A well pumps from the step in which it is
built (``active_from_period``). Where the permit request said what its
building's doublets are expected to move in each season (``storage_volume_m3``,
``recovery_volume_m3``, from the building's own demand year), the seasons move
those volumes instead: a heat-dominated building gives its cold well more water
in winter than it takes back in summer, and the cold plume grows from year to
year, which the symmetric design schedule cannot show.

Method (:func:`predict_disturbance`). It starts from the model's source-
attributed field and steps it with the model's flow solver and transport
operator, like :func:`aquifer.forecast.forecast_field`, on copies (the running
model is never changed; a candidate well's cells come from
:func:`aquifer.embedded.well_cells`). Two economies keep a 5-year check within
seconds on a city:

* coarse steps: each season is cut into steps of about ``periods_per_step``
  periods (default 4: 7 steps of 3-4 weeks per 26-week season), one implicit
  step each with the TVD limiter; the season ends, where the plumes are
  largest, are step ends;
* few columns: transport is linear in ΔT for a given flow field, so instead of
  one column per source group it carries the sums that the disturbance needs —
  all warm parts, all cold parts, the unattributed part, the candidate's warm
  and cold parts, and for every building with a well within the thermal reach
  of the candidate its own part of the opposite kind. At a warm well of
  building b the disturbance is |all cold − b's cold|, without the candidate
  |all cold − b's cold − candidate's cold| (b not the candidate's building).
  The limiter is taken at the whole field (``TransportOperator.tvd_source_split``
  with ``total``), so the sums step exactly as the sums of the groups would.

Only the candidate's wells and the wells within the reach
(``aquifer.interaction_reach_factor`` R_th) of one of them are reported: the
candidate changes nothing beyond it (its coefficients are below 1e-4 K there).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from aquifer.embedded import EmbeddedAquifer, FlowSolver, Geometry, TransportOperator, well_cells, well_terms
from aquifer.forecast import _initial_parts, block_bicgstab_jacobi
from aquifer.model import HOURS_PER_DAY, AquiferSpec, Well, validate_well
from grid.errors import AquiferError, ConfigError

log = logging.getLogger("aquifer.permit_check")

__all__ = [
    "DEFAULT_PERIODS_PER_STEP",
    "DEFAULT_YEARS",
    "DesignStep",
    "DesignWell",
    "FieldSnapshot",
    "PermitPrediction",
    "design_schedule",
    "predict_disturbance",
]

#: how far ahead a permit is checked [years]
DEFAULT_YEARS = 5
#: periods per forecast step (one implicit step each; seasons are cut into steps of about this many)
DEFAULT_PERIODS_PER_STEP = 4


@dataclass(frozen=True)
class DesignWell:
    """A well on its design schedule: permitted (built or not yet) or a candidate."""

    well_id: str
    building_id: str
    kind: str
    x_m: float
    y_m: float
    #: stored per season [m³]
    volume_m3: float
    active_from_period: int = 0
    candidate: bool = False
    #: what its doublet moves in the storage season (cold -> warm) and in the recovery season
    #: (warm -> cold) of each year [m³]; None: ``volume_m3`` (the symmetric design schedule)
    storage_volume_m3: float | None = None
    recovery_volume_m3: float | None = None

    def season_volume_m3(self, sign: int) -> float:
        """What the doublet moves in a storage (``sign`` +1) or recovery (-1) season [m³]."""
        v = self.storage_volume_m3 if sign > 0 else self.recovery_volume_m3
        return self.volume_m3 if v is None else v


@dataclass(frozen=True)
class DesignStep:
    """``periods`` periods from ``first_period`` in one season: ``sign`` +1 storage (warm wells
    inject), -1 recovery; ``season_periods``: the length of that season (the flow moves a
    well's volume in it)."""

    first_period: int
    periods: int
    sign: int
    season_periods: int

    @property
    def end_period(self) -> int:
        """The last period of the step (its end is where the field is read)."""
        return self.first_period + self.periods - 1


def design_schedule(
    first_period: int,
    periods: int,
    *,
    periods_per_year: int = 52,
    start_week: int = 0,
    periods_per_step: int = DEFAULT_PERIODS_PER_STEP,
) -> list[DesignStep]:
    """The design schedule from ``first_period`` for ``periods`` periods, cut into steps.

    Period p lies in the storage season when ``(start_week + p) mod periods_per_year`` is in
    the first half of the year. Every run of periods in one season is cut into
    ceil(run / ``periods_per_step``) steps of (nearly) equal length.
    """
    for name, v, low in (
        ("first_period", first_period, 0),
        ("periods", periods, 1),
        ("periods_per_step", periods_per_step, 1),
    ):
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise ConfigError(name, v, f"an integer >= {low}")
    ppy = max(2, int(periods_per_year))
    half = ppy // 2

    def sign(p: int) -> int:
        return 1 if (start_week + p) % ppy < half else -1

    out: list[DesignStep] = []
    p, end = first_period, first_period + periods
    while p < end:
        s = sign(p)
        q = p
        while q < end and sign(q) == s:
            q += 1
        run = q - p
        n = math.ceil(run / periods_per_step)
        base, extra = divmod(run, n)
        for i in range(n):
            length = base + (1 if i < extra else 0)
            out.append(DesignStep(p, length, s, half if s > 0 else ppy - half))
            p += length
    return out


@dataclass(frozen=True)
class FieldSnapshot:
    """What a check reads from a model, copied (the model goes on stepping meanwhile)."""

    spec: AquiferSpec
    geom: Geometry
    op: TransportOperator
    flow: FlowSolver
    #: source-group labels ("building:kind"; "" unattributed) and their parts, (groups, cells) [K]
    groups: tuple[str, ...]
    parts_k: np.ndarray
    #: well id -> (cells, weights) of the wells in the model
    cells: Mapping[str, tuple[np.ndarray, np.ndarray]]

    @classmethod
    def of(cls, model: EmbeddedAquifer, flow_solver: FlowSolver | None = None) -> FieldSnapshot:
        """A copy of ``model``'s attributed field and wells (``flow_solver``: a private one, for a
        check that runs beside the model's own steps)."""
        if not isinstance(model, EmbeddedAquifer):
            raise ConfigError("model", type(model).__name__, "an EmbeddedAquifer with source attribution")
        return cls(
            spec=model.spec,
            geom=model.geom,
            op=model._op,
            flow=flow_solver or model._flow,
            groups=tuple(model._attr_groups),
            parts_k=_initial_parts(model),
            cells={wid: (ws.cells, ws.weights) for wid, ws in model._wells.items()},
        )


@dataclass(frozen=True)
class PermitPrediction:
    """Per reported well, the largest predicted disturbance over the steps and the candidate's share."""

    well_ids: tuple[str, ...]
    #: max over the steps of |other buildings' opposite-kind parts| [K]
    max_disturbance_k: np.ndarray
    #: that maximum minus the same maximum without the candidate's parts (a candidate well: all of it) [K]
    added_k: np.ndarray
    #: the period whose end holds the maximum
    at_period: np.ndarray
    steps: int
    compute_ms: float


def _opposite(kind: str) -> str:
    return "cold" if kind == "warm" else "warm"


def _candidate_building(wells: Sequence[DesignWell], period_h: float) -> str:
    """The one building of the candidate wells, the list and ``period_h`` checked (else :class:`ConfigError`)."""
    cand = [w for w in wells if w.candidate]
    if not cand:
        raise ConfigError("wells", "no candidate", "at least one candidate well")
    cand_b = {w.building_id for w in cand}
    if len(cand_b) != 1:
        raise ConfigError("wells", sorted(cand_b), "candidate wells of one building")
    bc = cand_b.pop()
    ids = [w.well_id for w in wells]
    if len(set(ids)) != len(ids):
        raise ConfigError("wells", "a repeated well id", "distinct well ids")
    if not math.isfinite(period_h) or period_h <= 0:
        raise ConfigError("period_h", period_h, "a finite number > 0")
    for w in wells:
        if w.kind not in ("warm", "cold"):
            raise ConfigError(f"wells[{w.well_id}].kind", w.kind, "one of warm, cold")
        if not (math.isfinite(w.volume_m3) and w.volume_m3 > 0):
            raise ConfigError(f"wells[{w.well_id}].volume_m3", w.volume_m3, "a finite number > 0")
        for name in ("storage_volume_m3", "recovery_volume_m3"):
            v = getattr(w, name)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"wells[{w.well_id}].{name}", v, "None or a finite number >= 0")
    return bc


def _placed(snap: FieldSnapshot, wells: Sequence[DesignWell]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each well's (cells, weights): the model's own for its wells, placed on the grid for the others."""
    geom, spec = snap.geom, snap.spec
    placed: list[tuple[np.ndarray, np.ndarray]] = []
    for w in wells:
        if w.well_id in snap.cells and not w.candidate:
            placed.append(snap.cells[w.well_id])
        else:
            well = validate_well(spec.grid, Well(w.well_id, w.building_id, float(w.x_m), float(w.y_m), kind=w.kind))  # type: ignore[arg-type]
            placed.append(well_cells(spec, geom, well))
    return placed


def _columns(
    snap: FieldSnapshot, wells: Sequence[DesignWell], report: list[int]
) -> tuple[dict[tuple[str, str], int], np.ndarray, list[list[int]]]:
    """The field's columns (0 all warm, 1 all cold, 2 unattributed, 3 candidate warm, 4 candidate cold,
    then each reported well's own building's opposite kind), their initial values and, per well, the
    columns its injection feeds."""
    own: dict[tuple[str, str], int] = {}
    for i in report:
        key = (wells[i].building_id, _opposite(wells[i].kind))
        own.setdefault(key, 5 + len(own))
    ncol = 5 + len(own)
    x0 = np.zeros((snap.geom.n, ncol))
    for g, label in enumerate(snap.groups):
        b, _, kind = label.rpartition(":")
        row = snap.parts_k[g]
        if kind in ("warm", "cold"):
            x0[:, 0 if kind == "warm" else 1] += row
            if (b, kind) in own:
                x0[:, own[(b, kind)]] += row
        else:
            x0[:, 2] += row
    feeds = []
    for w in wells:
        cols = [0 if w.kind == "warm" else 1]
        if (w.building_id, w.kind) in own:
            cols.append(own[(w.building_id, w.kind)])
        if w.candidate:
            cols.append(3 if w.kind == "warm" else 4)
        feeds.append(cols)
    return own, x0, feeds


def _advance(
    snap: FieldSnapshot,
    wells: Sequence[DesignWell],
    placed: list[tuple[np.ndarray, np.ndarray]],
    feeds: list[list[int]],
    step: DesignStep,
    x: np.ndarray,
    *,
    period_h: float,
    inj_temps_c: tuple[float, float],
    tvd: bool,
    rtol: float,
    dtype: type,
) -> np.ndarray:
    """The field's columns ``x`` carried over one design step (every built well at its season's flow)."""
    geom = snap.geom
    amb = snap.spec.properties.ambient_temp_c
    rc = geom.rho_c_w
    warm_inj_temp_c, cold_inj_temp_c = inj_temps_c
    dt_h = step.periods * period_h
    q_h = []
    for w in wells:
        built = w.active_from_period <= step.end_period
        q = w.season_volume_m3(step.sign) / (step.season_periods * period_h) if built else 0.0
        q_h.append(q * step.sign * (1 if w.kind == "warm" else -1))
    q_cell, sink = well_terms(geom.n, placed, [q * HOURS_PER_DAY for q in q_h])
    src = np.zeros((geom.n, x.shape[1]))
    for w, (cells, weights), q, cols in zip(wells, placed, q_h, feeds):
        if q > 0:
            t_inj = warm_inj_temp_c if w.kind == "warm" else cold_inj_temp_c
            amount = rc * q * HOURS_PER_DAY * weights * (t_inj - amb)
            for c in cols:
                np.add.at(src[:, c], cells, amount)
    _, flow, q_chd = snap.flow.solve(q_cell)
    mat, s_dt = snap.op.matrix(dt_h / HOURS_PER_DAY, flow, sink + np.maximum(-q_chd, 0.0))
    inv_diag = 1.0 / mat.diagonal()
    mat_t = mat.astype(dtype)
    rhs = s_dt.astype(dtype)[:, None] * x + src.astype(dtype)
    x = block_bicgstab_jacobi(mat_t, inv_diag, rhs, x, rtol)
    if tvd:
        cols64 = x.T.astype(np.float64)
        corr = snap.op.tvd_source_split(flow, cols64, total=cols64[0] + cols64[1] + cols64[2])
        x = block_bicgstab_jacobi(mat_t, inv_diag, rhs + corr.T.astype(dtype), x, rtol)
    if not np.all(np.isfinite(x)):
        raise AquiferError(f"permit check: the field is not finite after period {step.end_period}")
    return x


def predict_disturbance(
    snap: FieldSnapshot,
    wells: Sequence[DesignWell],
    schedule: Sequence[DesignStep],
    *,
    period_h: float,
    warm_inj_temp_c: float,
    cold_inj_temp_c: float,
    reach_m: float | None = None,
    tvd: bool = True,
    rtol: float = 1e-6,
    dtype: type = np.float32,
) -> PermitPrediction:
    """The candidate wells' (``DesignWell.candidate``, all of one building) effect over ``schedule``.

    ``wells``: every well on its design schedule, the candidates included (a well of the
    model not listed stays idle); ``reach_m``: report only the candidates and the wells
    within this distance of a candidate well (None: every listed well). Raises
    :class:`ConfigError` for a well outside the model's grid or a bad list, and
    :class:`AquiferError` when a transport solve does not converge.
    """
    t0 = time.perf_counter()
    bc = _candidate_building(wells, period_h)
    placed = _placed(snap, wells)
    # the wells reported: the candidates and the wells within reach of one
    cand_xy = [(w.x_m, w.y_m) for w in wells if w.candidate]
    report = [
        i
        for i, w in enumerate(wells)
        if w.candidate or reach_m is None or min(math.dist((w.x_m, w.y_m), c) for c in cand_xy) <= reach_m
    ]
    own, x0, feeds = _columns(snap, wells, report)
    ncol = x0.shape[1]
    # per reported well: the column of the opposite kind, its own building's, and the candidate's
    opp = np.array([1 if wells[i].kind == "warm" else 0 for i in report])
    own_col = np.array([own[(wells[i].building_id, _opposite(wells[i].kind))] for i in report])
    cand_col = np.array([4 if wells[i].kind == "warm" else 3 for i in report])
    other_b = np.array([wells[i].building_id != bc for i in report])
    is_cand = np.array([wells[i].candidate for i in report])
    n_rep = len(report)
    best = np.zeros(n_rep)
    best_without = np.zeros(n_rep)
    at = np.zeros(n_rep, dtype=np.int64)
    x: np.ndarray = np.ascontiguousarray(x0, dtype=dtype)
    temps = (warm_inj_temp_c, cold_inj_temp_c)
    for step in schedule:
        x = _advance(
            snap, wells, placed, feeds, step, x, period_h=period_h, inj_temps_c=temps, tvd=tvd, rtol=rtol, dtype=dtype
        )
        vals = np.array([x[placed[i][0]].T.astype(np.float64) @ placed[i][1] for i in report]).reshape(n_rep, ncol)
        r = np.arange(n_rep)
        signed = vals[r, opp] - vals[r, own_col]
        with_c = np.abs(signed)
        without_c = np.abs(signed - np.where(other_b, vals[r, cand_col], 0.0))
        up = with_c > best
        best = np.where(up, with_c, best)
        at = np.where(up, step.end_period, at)
        best_without = np.maximum(best_without, without_c)
    added = np.where(is_cand, best, best - best_without)
    ms = (time.perf_counter() - t0) * 1e3
    log.info(
        "permit check of %s: %d wells on the design schedule, %d reported, %d columns, %d steps in %.0f ms",
        bc,
        len(wells),
        n_rep,
        ncol,
        len(schedule),
        ms,
    )
    return PermitPrediction(
        tuple(wells[i].well_id for i in report),
        best,
        added,
        at,
        len(schedule),
        ms,
    )
