"""The coupling constraints of one period over the MPC horizon (docs/coordination.md).

Everything is written in the agents' energy vectors ``e_a[t] = B u_a[t]``
[GJ per period], t = 0..N-1, the ADMM coupling variable.

**Held energy.** A doublet moves water between its wells; what a well holds
relative to the ambient aquifer is what heats or cools its neighbours. Per
period (loss factor A of the agent's storage model, shares h_w, h_c of a
GJ of ``B u`` that end up warm / cold relative to ambient)::

    W[t+1] = max(0, A W[t] + h_w e[t])     warm well: injects when e > 0, gives back when e < 0
    C[t+1] = max(0, A C[t] - h_c e[t])     cold well: the reverse

A well that is empty gives back ambient water, so what it holds never goes
below zero. With ``h_w = (T_warm - T_amb) / (T_warm - T_cold)`` (0.5 for
16 / 12 / 8 °C) this is the energy the aquifer model's wells hold when it is
driven with the same flows. W and C are convex in e (a max of increasing
affine maps of convex functions), so the constraints below are convex; in
an optimisation they are written exactly with epigraph variables
``w >= A w_prev + h e, w >= 0`` (the coefficients that multiply them are
non-negative, so the smallest w, the true one, is the one that matters).
The values at t = 0 come from the applied history (same recursion from an
aquifer at ambient temperature).

**Thermal interaction** (every well j, every step t = 1..N)::

    dT_j[t] = sum_{i: other building, opposite kind} |G[j, i]| * held_i[t] <= dT_max   [K]

G [K per GJ] from the aquifer's unit-response runs; a warm source heats and
a cold one cools, so the sum over sources of one kind has one sign and
``|sum G held| = sum |G| held``.

**Net-zero balance.** Periods are grouped into consecutive balancing windows
of ``window_periods`` periods (window w covers periods wW .. (w+1)W - 1).
For every window whose last period lies inside the horizon::

    | sum of applied e since the window start + sum of planned e inside the window | <= tolerance   [GJ]

area-wide (all agents summed) or per building (``scope = "building"``, each
building its own row and the same tolerance). A window whose end is beyond
the horizon is not constrained yet (mid-window imbalance is what seasonal
storage does).

:class:`CouplingSet` holds the constraint data of a fixed structure (agents,
wells, horizon) as cvxpy ``Parameter``s, so problems built on it are built
once and only re-valued per period; :meth:`CouplingSet.evaluate` measures a
set of energy vectors exactly in numpy. The cvxpy rows themselves are written by
:mod:`coordinator.coupling_rows`; the ADMM coordinator step, the Euclidean
projection onto the coupling set, is :mod:`coordinator.projection`.
"""

from __future__ import annotations

import collections
import functools
import logging
import operator
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, overload

import numpy as np
from numpy.typing import ArrayLike

from coordinator.coupling_rows import balance_constraints, interaction_constraints
from grid.errors import ConfigError, require_finite_array, require_range
from grid.protocol.scenario import BALANCE_SCOPES, AquiferSection, CoordinationSection

if TYPE_CHECKING:
    import cvxpy as cp
    import scipy.sparse as sps

log = logging.getLogger(__name__)

SCOPES = BALANCE_SCOPES

#: The scenario's defaults ([coordination], [aquifer]): the one set of coupling defaults, which
#: :class:`CouplingSettings` takes its own from.
_COORDINATION = CoordinationSection()
_AQUIFER = AquiferSection()


def _held_shares(warm_c: float, cold_c: float, ambient_c: float) -> tuple[float, float]:
    """(warm, cold) share of B*u held relative to the ambient aquifer (warm > ambient > cold)."""
    if not (warm_c > ambient_c > cold_c):
        raise ConfigError("temperatures", (warm_c, ambient_c, cold_c), "warm > ambient > cold")
    span = warm_c - cold_c
    return (warm_c - ambient_c) / span, (ambient_c - cold_c) / span


#: CouplingSettings field -> its [coordination] key
_FROM_COORDINATION = {
    "interaction_limit_k": "interaction_limit_k",
    "balance_window_periods": "balance_window_periods",
    "balance_tolerance_gj": "balance_tolerance_gj",
    "balance_scope": "balance_scope",
    "interaction": "enforce_interaction",
    "balance": "enforce_balance",
}
_DEFAULT_SHARES = _held_shares(_AQUIFER.warm_injection_temp_c, _AQUIFER.cold_injection_temp_c, _AQUIFER.ambient_temp_c)

#: Constraint values within this fraction of their limit count as binding.
BINDING_REL = 1e-6

#: A least violation (the slack form's normalised sum, :meth:`CouplingSet.constraints`) at most
#: this counts as a point of the coupling set.
FEASIBLE_VIOLATION = 1e-6

#: From this many wells on, the interaction constraints use G as a sparse matrix and the
#: held-energy recursion is vectorised (two expressions instead of two per well): the
#: projection and the finish then grow with the coefficients within reach, linearly in
#: the buildings for a fixed neighbourhood. Below it the per-well form of before (the
#: shipped 10-building city has at most about 60 wells).
SPARSE_MIN_WELLS = 64


@dataclass(frozen=True)
class CouplingSettings:
    """Limits of the two coupling constraints (units in the names).

    The defaults are the scenario's (``[coordination]``, and the shares of ``[aquifer]``'s
    injection temperatures); :meth:`from_scenario` takes a scenario's own.
    """

    interaction_limit_k: float = _COORDINATION.interaction_limit_k
    balance_window_periods: int = _COORDINATION.balance_window_periods
    balance_tolerance_gj: float = _COORDINATION.balance_tolerance_gj
    balance_scope: str = _COORDINATION.balance_scope
    interaction: bool = _COORDINATION.enforce_interaction
    balance: bool = _COORDINATION.enforce_balance
    #: share of B*u held warm / cold relative to the ambient aquifer
    warm_share: float = _DEFAULT_SHARES[0]
    cold_share: float = _DEFAULT_SHARES[1]

    def __post_init__(self) -> None:
        require_range("interaction_limit_k", self.interaction_limit_k, 0.0, None, low_open=True)
        if (
            isinstance(self.balance_window_periods, bool)
            or not isinstance(self.balance_window_periods, int)
            or self.balance_window_periods < 1
        ):
            raise ConfigError("balance_window_periods", self.balance_window_periods, "an integer >= 1")
        require_range("balance_tolerance_gj", self.balance_tolerance_gj, 0.0, None)
        if self.balance_scope not in SCOPES:
            raise ConfigError("balance_scope", self.balance_scope, "one of " + ", ".join(SCOPES))
        require_range("warm_share", self.warm_share, 0.0, 1.0)
        require_range("cold_share", self.cold_share, 0.0, 1.0)

    @classmethod
    def from_temperatures(cls, warm_c: float, cold_c: float, ambient_c: float, **kw: Any) -> CouplingSettings:
        """Shares from the injection and ambient temperatures (warm > ambient > cold)."""
        warm, cold = _held_shares(warm_c, cold_c, ambient_c)
        return cls(warm_share=warm, cold_share=cold, **kw)

    @classmethod
    def from_scenario(cls, coordination: CoordinationSection, aquifer: AquiferSection) -> CouplingSettings:
        """A scenario's limits (``[coordination]``, resolved) and held-energy shares (``[aquifer]``)."""
        a = aquifer
        limits = {name: getattr(coordination, key) for name, key in _FROM_COORDINATION.items()}
        return cls.from_temperatures(a.warm_injection_temp_c, a.cold_injection_temp_c, a.ambient_temp_c, **limits)


# --------------------------------------------------------------------------- pure functions


def held_energy_gj(
    energy_in_gj: ArrayLike,
    loss_a: float,
    warm_share: float,
    cold_share: float,
    warm0_gj: float = 0.0,
    cold0_gj: float = 0.0,
    warm_out_share: float | None = None,
    cold_out_share: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(warm, cold) held energy [GJ], len(e) + 1 values each, starting at (warm0, cold0).

    ``warm_share`` / ``cold_share`` apply to what a well takes in (the warm well when e > 0,
    the cold one when e < 0); ``warm_out_share`` / ``cold_out_share`` (default: the same) to
    what it gives back, at most the intake share (:class:`HeldShares`)."""
    e = require_finite_array("energy_in_gj", energy_in_gj)
    wo = warm_share if warm_out_share is None else min(warm_out_share, warm_share)
    co = cold_share if cold_out_share is None else min(cold_out_share, cold_share)
    w = np.empty(e.size + 1)
    c = np.empty(e.size + 1)
    w[0], c[0] = float(warm0_gj), float(cold0_gj)
    for t, et in enumerate(e):
        w[t + 1] = max(0.0, loss_a * w[t] + (warm_share if et > 0 else wo) * et)
        c[t + 1] = max(0.0, loss_a * c[t] - (cold_share if et < 0 else co) * et)
    return w, c


@dataclass(frozen=True)
class HeldShares:
    """The shares of a GJ of ``B u`` a building's wells take in and give back, from measured
    temperatures (docs/coordination.md, §1, "held energy from measured temperatures").

    With ``dT_B`` the temperature difference of the agent's storage model (B = rho_w c_w dT_B tau):
    a warm well injecting at T_inj holds ``(T_inj - T_amb) / dT_B`` per GJ (``warm_in``) and gives
    back ``(T_well - T_amb) / dT_B`` per GJ extracted at its measured temperature T_well
    (``warm_out``); the cold well the same below ambient. A give-back share above the intake
    share is cut to it (the held energy then stays convex in the plan: max of two slopes).
    """

    warm_in: float
    warm_out: float
    cold_in: float
    cold_out: float

    def __post_init__(self) -> None:
        for name in ("warm_in", "warm_out", "cold_in", "cold_out"):
            require_range(name, getattr(self, name), 0.0, 10.0)

    @classmethod
    def measured(
        cls,
        delta_t_model_k: float,
        warm_inj_c: float,
        cold_inj_c: float,
        ambient_c: float,
        warm_well_c: float | None,
        cold_well_c: float | None,
    ) -> HeldShares:
        """Shares from the injection temperatures and the wells' measured temperatures [°C]
        (None: a well not measured yet gives back what it took in)."""
        dt = require_range("delta_t_model_k", delta_t_model_k, 0.0, None, low_open=True)
        w_in = max(0.0, (warm_inj_c - ambient_c) / dt)
        c_in = max(0.0, (ambient_c - cold_inj_c) / dt)
        w_out = w_in if warm_well_c is None else min(w_in, max(0.0, (warm_well_c - ambient_c) / dt))
        c_out = c_in if cold_well_c is None else min(c_in, max(0.0, (ambient_c - cold_well_c) / dt))
        return cls(w_in, w_out, c_in, c_out)


def balance_windows(period: int, horizon: int, window: int) -> list[tuple[int, int, int]]:
    """Windows whose last period lies in the horizon: (window index, first step, last step) of the plan.

    Steps are horizon indices t (period + t); the first step of the current
    window is 0 (its earlier periods are history).
    """
    out = []
    w = period // window
    while True:
        end = (w + 1) * window - 1
        if end > period + horizon - 1:
            break
        out.append((w, max(0, w * window - period), end - period))
        w += 1
    return out


def max_balance_rows(horizon: int, window: int) -> int:
    """Most windows that can end inside one horizon."""
    return (horizon - 1) // window + 1


@dataclass(frozen=True)
class HeldState:
    """What each agent's wells hold now [GJ] (warm, cold) and their :class:`HeldShares`, from
    the measured flows and temperatures (coordinator.held); agents left out fall back to the
    applied history's recursion with the settings' nominal shares."""

    held0_gj: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    shares: Mapping[str, HeldShares] = field(default_factory=dict)

    def of(self, agent: str) -> HeldShares | None:
        return self.shares.get(agent)


# --------------------------------------------------------------------------- the wells of the coupling set


@dataclass(frozen=True)
class WellSet:
    """The wells that take part: ids, owners, kinds, |G| restricted to other buildings' opposite wells."""

    well_ids: tuple[str, ...]
    building_ids: tuple[str, ...]
    kinds: tuple[str, ...]
    #: |G[j, i]| where i is another building's well of the opposite kind, else 0 [K/GJ]
    g_opposite_k_per_gj: np.ndarray
    #: the disturbance not carried by the coefficients, per well (shape (wells,)) or per well and
    #: step (shape (wells, N)) [K] (not part of the structure: a Parameter of the coupling set,
    #: re-valued every period); with a field forecast, the free response minus the sensitivities
    #: times the baseline's held energy (coordinator.forecast)
    offset_k: np.ndarray | None = None
    #: per step t = 1..H, the sensitivities of each well's disturbance to each well's held energy
    #: in the field's current state, shape (H, wells, wells) [K/GJ], restricted like
    #: ``g_opposite_k_per_gj``; None: the static G on every step of the horizon. Only the first H
    #: steps are constrained then (the forecast's horizon).
    g_steps_k_per_gj: np.ndarray | None = None

    @classmethod
    def from_interaction(
        cls,
        well_ids: Sequence[str],
        building_ids: Sequence[str],
        kinds: Sequence[str],
        g_k_per_gj: ArrayLike,
        agents: Sequence[str],
        offset_k: ArrayLike | None = None,
        g_steps_k_per_gj: ArrayLike | None = None,
    ) -> WellSet:
        """Keep the wells of ``agents`` (a lost agent's wells leave the coupling set).

        ``g_steps_k_per_gj`` (H, n, n): per-step sensitivities per well (already per well: no
        share of a building's doublets is applied), masked to other buildings' opposite wells."""
        g = np.asarray(g_k_per_gj, dtype=float)
        n = len(well_ids)
        if g.shape != (n, n) or len(building_ids) != n or len(kinds) != n:
            raise ConfigError("interaction", g.shape, f"G of shape ({n}, {n}) with one building and kind per well")
        if not np.all(np.isfinite(g)):
            raise ConfigError("interaction.g_k_per_gj", "NaN/inf", "finite coefficients")
        for kind in kinds:
            if kind not in ("warm", "cold"):
                raise ConfigError("interaction.kinds", kind, "'warm' or 'cold'")
        keep = [i for i in range(n) if building_ids[i] in set(agents)]
        b = np.asarray([building_ids[i] for i in keep])
        k = np.asarray([kinds[i] for i in keep])
        mask = (b[:, None] != b[None, :]) & (k[:, None] != k[None, :]) if keep else np.zeros((0, 0), bool)
        # a building with several doublets splits its flow, and so its held energy, equally over them:
        # column i carries 1 / (wells of that building and kind) of the building's held energy
        count = collections.Counter(zip(b.tolist(), k.tolist()))
        share = np.asarray([1.0 / count[(bi, ki)] for bi, ki in zip(b.tolist(), k.tolist())])
        gk = np.abs(g[np.ix_(keep, keep)]) * mask * (share[None, :] if keep else 1.0)
        off = None
        if offset_k is not None:
            raw = np.asarray(offset_k, dtype=float)
            if raw.ndim == 2:
                if raw.shape[0] != n or not np.all(np.isfinite(raw)):
                    raise ConfigError("offset_k", raw.shape, f"finite values of shape ({n},) or ({n}, N)")
                off = raw[keep]
            else:
                off = np.maximum(require_finite_array("offset_k", raw, n)[keep], 0.0)
        steps = None
        if g_steps_k_per_gj is not None:
            gs = np.asarray(g_steps_k_per_gj, dtype=float)
            if gs.ndim != 3 or gs.shape[1:] != (n, n) or gs.shape[0] < 1:
                raise ConfigError("g_steps_k_per_gj", gs.shape, f"shape (H >= 1, {n}, {n})")
            if not np.all(np.isfinite(gs)):
                raise ConfigError("g_steps_k_per_gj", "NaN/inf", "finite sensitivities")
            steps = np.abs(gs[:, keep][:, :, keep]) * mask[None, :, :]
        return cls(tuple(well_ids[i] for i in keep), tuple(b.tolist()), tuple(k.tolist()), gk, off, steps)

    @property
    def steps(self) -> int | None:
        """How many horizon steps the per-step sensitivities cover (None: the static G, every step)."""
        return None if self.g_steps_k_per_gj is None else int(self.g_steps_k_per_gj.shape[0])

    def row_coefficients(self, wells: np.ndarray, steps: np.ndarray) -> sps.coo_matrix:
        """The coefficients of the interaction rows (well ``wells[r]``, step ``steps[r]``, 0-based)
        on the wells' held energy at that step: a (rows, wells) sparse matrix."""
        import scipy.sparse as sps

        if self.g_steps_k_per_gj is None:
            sub = self.g_sparse()[wells].tocoo()
        else:
            sub = sps.coo_matrix(self.g_steps_k_per_gj[steps, wells, :])
        sub.eliminate_zeros()
        return sub

    @property
    def key(self) -> tuple[object, ...]:
        steps = None if self.g_steps_k_per_gj is None else self.g_steps_k_per_gj.tobytes()
        return (self.well_ids, self.building_ids, self.kinds, self.g_opposite_k_per_gj.tobytes(), steps)

    def g_sparse(self) -> sps.csr_matrix:
        """``g_opposite_k_per_gj`` as a sparse matrix (made once; the coupling constraints of large
        sets use it, so their size grows with the coefficients within reach, not with wells²)."""
        cached = self.__dict__.get("_g_sparse")
        if cached is None:
            import scipy.sparse as sps

            cached = sps.csr_matrix(self.g_opposite_k_per_gj)
            object.__setattr__(self, "_g_sparse", cached)
        return cached


# --------------------------------------------------------------------------- report


@dataclass(frozen=True)
class Binding:
    name: str
    value: float
    limit: float
    unit: str


@dataclass
class CouplingReport:
    """Exact values of the coupling constraints for a set of energy vectors."""

    #: dT_j[t], shape (wells, N), steps 1..N [K]
    disturbance_k: np.ndarray
    well_ids: tuple[str, ...]
    max_disturbance_k: float
    max_disturbance_well: str
    max_disturbance_step: int
    interaction_violation_k: float
    #: one entry per balance row: (label, value [GJ])
    balance_values_gj: list[tuple[str, float]]
    balance_violation_gj: float
    interaction_limit_k: float
    balance_tolerance_gj: float
    binding: list[Binding] = field(default_factory=list)

    @property
    def max_violation(self) -> dict[str, float]:
        return {"interaction_k": self.interaction_violation_k, "balance_gj": self.balance_violation_gj}

    def feasible(self, tol_k: float = 1e-9, tol_gj: float = 1e-9) -> bool:
        return self.interaction_violation_k <= tol_k and self.balance_violation_gj <= tol_gj

    @property
    def normalized_violation(self) -> float:
        """Violations over their limits, summed (dimensionless)."""
        return self.interaction_violation_k / self.interaction_limit_k + self.balance_violation_gj / max(
            self.balance_tolerance_gj, 1.0
        )


# --------------------------------------------------------------------------- the coupling set


class CouplingSet:
    """Coupling constraints of a fixed structure with per-period Parameters.

    Structure: the agents (in order), the wells (:class:`WellSet`), the
    horizon N and the settings. Per period :meth:`set_period` gives the
    values (loss factors, held energies at t = 0, balance rows).
    """

    def __init__(self, agents: Sequence[str], wells: WellSet | None, horizon: int, settings: CouplingSettings) -> None:
        self.agents = tuple(agents)
        if not self.agents:
            raise ConfigError("agents", agents, "at least one agent")
        self.index = {a: i for i, a in enumerate(self.agents)}
        self.N = int(horizon)
        self.settings = settings
        self.wells = wells if (wells is not None and settings.interaction) else None
        if self.wells is not None:
            unknown = set(self.wells.building_ids) - set(self.agents)
            if unknown:
                raise ConfigError("wells", sorted(unknown), "wells of coupled agents only")
        n, N = len(self.agents), self.N
        nw = len(self.wells.well_ids) if self.wells is not None else 0
        self.n_wells = nw
        #: the interaction rows are constrained on steps 1..H (every step with the static G)
        ws_steps = self.wells.steps if self.wells is not None else None
        self.H = N if ws_steps is None else min(N, ws_steps)
        self.R = max_balance_rows(N, settings.balance_window_periods) if settings.balance else 0
        rows = self.R * (n if settings.balance_scope == "building" else 1)
        self.n_balance_rows = rows
        #: cvxpy Parameters, made on the first call of constraints(): evaluating
        #: plans (the cycle, for every algorithm) does not import cvxpy
        self._par: dict[str, cp.Parameter] | None = None
        self._labels: list[str] = [""] * rows
        self._period_set = False
        # numpy copies of the values (for evaluate)
        self._loss = np.full(n, 0.99)
        self._held0 = np.zeros(nw)
        #: per agent, the intake and give-back shares of the warm and of the cold well (4, agents)
        self._shares = self._nominal_shares()
        self._mask = np.zeros((rows, N))
        self._history = np.zeros(rows)
        self._offset = np.zeros((nw, N))
        if self.wells is not None and self.wells.offset_k is not None:
            self.set_offset(self.wells.offset_k)

    @property
    def key(self) -> tuple[object, ...]:
        return (self.agents, self.wells.key if self.wells is not None else None, self.N, self.settings)

    # -- per-period values ----------------------------------------------------
    def set_period(
        self,
        period: int,
        loss_a: Mapping[str, float],
        applied_gj: Mapping[str, Sequence[float]],
        held: HeldState | None = None,
    ) -> None:
        """Values of period ``period``: each agent's loss factor and applied history.

        ``applied_gj[a][s]`` is the energy agent a applied in period s,
        s = 0..period-1 (a period without an applied move counts 0). ``held``: the agents'
        held energies now and their shares from measured temperatures (:class:`HeldState`);
        an agent it does not name gets the history's recursion with the settings' shares.
        """
        s = self.settings
        loss = np.array([float(loss_a[a]) for a in self.agents])
        if not np.all(np.isfinite(loss)) or np.any(loss < 0) or np.any(loss >= 1):
            raise ConfigError("loss_a", loss.tolist(), "finite values in [0, 1)")
        hist = {a: require_finite_array(f"applied_gj[{a}]", applied_gj.get(a, ())) for a in self.agents}
        for a, h in hist.items():
            if h.size > period:
                raise ConfigError(f"len(applied_gj[{a}])", h.size, f"at most period = {period}")
        held0 = np.zeros(self.n_wells)
        if self.wells is not None:
            cache: dict[str, tuple[float, float]] = {}
            for j, (b, kind) in enumerate(zip(self.wells.building_ids, self.wells.kinds)):
                if b not in cache:
                    if held is not None and b in held.held0_gj:
                        cache[b] = held.held0_gj[b]
                    else:
                        w, c = held_energy_gj(hist[b], loss[self.index[b]], s.warm_share, s.cold_share)
                        cache[b] = (w[-1], c[-1])
                held0[j] = cache[b][0] if kind == "warm" else cache[b][1]
        shares = self._nominal_shares()
        if held is not None:
            for a, sh in held.shares.items():
                if a in self.index:
                    shares[:, self.index[a]] = (
                        sh.warm_in,
                        min(sh.warm_out, sh.warm_in),
                        sh.cold_in,
                        min(sh.cold_out, sh.cold_in),
                    )
        self._shares = shares
        mask = np.zeros((self.n_balance_rows, self.N))
        history = np.zeros(self.n_balance_rows)
        labels = [""] * self.n_balance_rows
        if self.n_balance_rows:
            W = s.balance_window_periods
            for r, (window, t0, t1) in enumerate(balance_windows(period, self.N, W)):
                start = window * W
                if s.balance_scope == "area":
                    mask[r, t0 : t1 + 1] = 1.0
                    history[r] = sum(float(np.sum(h[start:period])) for h in hist.values()) if t0 == 0 else 0.0
                    labels[r] = f"net balance, window {window} (periods {start}-{start + W - 1})"
                else:
                    for i, a in enumerate(self.agents):
                        row = r * len(self.agents) + i
                        mask[row, t0 : t1 + 1] = 1.0
                        history[row] = float(np.sum(hist[a][start:period])) if t0 == 0 else 0.0
                        labels[row] = f"net balance of {a}, window {window} (periods {start}-{start + W - 1})"
        self._loss, self._held0, self._mask, self._history, self._labels = loss, held0, mask, history, labels
        self._period_set = True
        if self._par is not None:
            self._set_parameters(self._par)

    def _nominal_shares(self) -> np.ndarray:
        """The settings' shares for every agent, intake = give-back, shape (4, agents)."""
        s = self.settings
        col = np.array([[s.warm_share], [s.warm_share], [s.cold_share], [s.cold_share]])
        return np.tile(col, (1, len(self.agents)))

    def set_offset(self, offset_k: ArrayLike | None) -> None:
        """The disturbance the coefficients do not carry [K]: per well (the same on every step,
        at least 0) or per well and step, shape (wells, N) (a field forecast's free response
        less the sensitivities times the baseline; any sign). Zero when None."""
        nw, N = self.n_wells, self.N
        if offset_k is None:
            off = np.zeros((nw, N))
        else:
            raw = np.asarray(offset_k, dtype=float)
            if raw.ndim == 2:
                if raw.shape != (nw, N) or not np.all(np.isfinite(raw)):
                    raise ConfigError("offset_k", raw.shape, f"finite values of shape ({nw},) or ({nw}, {N})")
                off = raw.copy()
            else:
                off = np.repeat(np.maximum(require_finite_array("offset_k", raw, nw), 0.0)[:, None], N, axis=1)
        self._offset = off
        if self._par is not None and "offset" in self._par:
            self._par["offset"].value = off

    def _set_parameters(self, par: dict[str, cp.Parameter]) -> None:
        par["loss"].value = self._loss
        if "coef_e" in par:
            par["coef_e"].value, par["coef_p"].value = self._well_coefficients()
        if "offset" in par:
            par["offset"].value = self._offset
        if "held_start" in par and self.wells is not None:
            owner = [self.index[b] for b in self.wells.building_ids]
            par["held_start"].value = self._loss[owner] * self._held0
        if "mask" in par:
            par["mask"].value = self._mask
            par["history"].value = self._history

    def _parameters(self) -> dict[str, cp.Parameter]:
        if self._par is None:
            import cvxpy as cp

            n, N, nw, rows = len(self.agents), self.N, self.n_wells, self.n_balance_rows
            par = {"loss": cp.Parameter(n, nonneg=True, name="loss_a")}
            if nw:
                #: per well, the held energy's slopes on its owner's e and on e+ = max(e, 0)
                par["coef_e"] = cp.Parameter(nw, name="held_coef_e")
                par["coef_p"] = cp.Parameter(nw, nonneg=True, name="held_coef_p")
                #: A * held energy at t = 0, per well [GJ]
                par["held_start"] = cp.Parameter(nw, nonneg=True, name="held_start")
                par["offset"] = cp.Parameter((nw, N), name="interaction_offset")
            if rows:
                par["mask"] = cp.Parameter((rows, N), name="balance_mask")
                par["history"] = cp.Parameter(rows, name="balance_history")
            self._par = par
            self._set_parameters(par)
        return self._par

    def _well_coefficients(self) -> tuple[np.ndarray, np.ndarray]:
        """Per well, the held energy's slope on its owner's e and on e+ = max(e, 0).

        warm: max(in e, out e) = out e + (in - out) e+; cold: max(-in e, -out e) = -in e +
        (in - out) e+ (in >= out, so both slopes on e+ are >= 0 and the smallest e+ >= e, 0
        is the true one)."""
        if self.wells is None:
            return np.zeros(0), np.zeros(0)
        owner = [self.index[b] for b in self.wells.building_ids]
        sh = self._shares[:, owner]
        warm = np.asarray([k == "warm" for k in self.wells.kinds])
        coef_e = np.where(warm, sh[1], -sh[2])
        coef_p = np.where(warm, sh[0] - sh[1], sh[2] - sh[3])
        return coef_e, np.maximum(coef_p, 0.0)

    @property
    def held0_gj(self) -> np.ndarray:
        return self._held0.copy()

    @property
    def offset_k(self) -> np.ndarray:
        """Per well and step, the offset of :meth:`set_offset` [K] (a copy, shape (wells, N))."""
        return self._offset.copy()

    @property
    def active_balance_rows(self) -> list[int]:
        return [r for r in range(self.n_balance_rows) if self._labels[r]]

    # -- constraints on cvxpy expressions ------------------------------------
    @overload
    def constraints(
        self,
        energy: Mapping[str, cp.Expression],
        slack: Literal[False] = ...,
        margin_rel: float = ...,
        interaction_rows: np.ndarray | None = ...,
    ) -> tuple[list[cp.Constraint], None]: ...

    @overload
    def constraints(
        self,
        energy: Mapping[str, cp.Expression],
        slack: Literal[True],
        margin_rel: float = ...,
        interaction_rows: np.ndarray | None = ...,
    ) -> tuple[list[cp.Constraint], cp.Expression]: ...

    def constraints(
        self,
        energy: Mapping[str, cp.Expression],
        slack: bool = False,
        margin_rel: float = 0.0,
        interaction_rows: np.ndarray | None = None,
    ) -> tuple[list[cp.Constraint], cp.Expression | None]:
        """Constraints on ``energy[a]`` (affine, length N) and, with ``slack``,
        the normalized violation to minimise (else None).

        ``margin_rel`` tightens each limit by that fraction of its scale (the
        exact finish keeps a solver-tolerance margin). ``interaction_rows``
        (flat indices ``well * N + step``) keeps only those interaction rows
        (:class:`coordinator.projection.ActiveSetProjection`; with ``slack`` each kept row has its own
        slack); None keeps all.
        """
        import cvxpy as cp

        par = self._parameters()
        cons: list[cp.Constraint] = []
        viol: list[cp.Expression] = []
        if self.wells is not None and self.n_wells:
            large = self.n_wells >= SPARSE_MIN_WELLS
            cons, viol = interaction_constraints(self, energy, par, slack, margin_rel, interaction_rows, large)
        if self.n_balance_rows:
            more, more_viol = balance_constraints(self, energy, par, slack, margin_rel)
            cons += more
            viol += more_viol
        # 0 + e is e in cvxpy: the same expression as sum(viol)
        violation = (functools.reduce(operator.add, viol) if viol else cp.Constant(0.0)) if slack else None
        return cons, violation

    def disturbance_of_held(self, held: np.ndarray) -> np.ndarray:
        """dT [K] of every well and step (shape (wells, N)) for held energies ``held`` (wells, N):
        coefficients times held energy plus the offsets; 0 on the steps beyond H (not
        constrained, not predicted)."""
        assert self.wells is not None
        if self.wells.g_steps_k_per_gj is None:
            g = self.wells.g_sparse() if self.n_wells >= SPARSE_MIN_WELLS else self.wells.g_opposite_k_per_gj
            static: np.ndarray = np.asarray(g @ held) + self._offset
            return static
        H = self.H
        dist = np.zeros((self.n_wells, self.N))
        dist[:, :H] = np.einsum("tji,it->jt", self.wells.g_steps_k_per_gj[:H], held[:, :H]) + self._offset[:, :H]
        return dist

    # -- exact evaluation --------------------------------------------------------
    def evaluate(self, energies: Mapping[str, ArrayLike], top: int = 3) -> CouplingReport:
        """The constraint values of these energy vectors (numpy, exact recursion)."""
        if not self._period_set:
            raise ConfigError("coupling set", "no period values", "set_period() before evaluate()")
        s = self.settings
        N = self.N
        e = {a: require_finite_array(f"energy[{a}]", energies[a], N) for a in self.agents}
        binding: list[Binding] = []
        if self.wells is not None and self.n_wells:
            held = np.zeros((self.n_wells, N))
            for j, (b, kind) in enumerate(zip(self.wells.building_ids, self.wells.kinds)):
                a_loss = self._loss[self.index[b]]
                sh = self._shares[:, self.index[b]]
                w, c = held_energy_gj(
                    e[b],
                    a_loss,
                    sh[0],
                    sh[2],
                    self._held0[j] if kind == "warm" else 0.0,
                    self._held0[j] if kind == "cold" else 0.0,
                    sh[1],
                    sh[3],
                )
                held[j] = (w if kind == "warm" else c)[1:]
            dist = self.disturbance_of_held(held)
            j_max, t_max = np.unravel_index(int(np.argmax(dist)), dist.shape)
            dmax = float(dist[j_max, t_max])
            well, step = self.wells.well_ids[j_max], int(t_max) + 1
            per_well = dist.max(axis=1)
            for jj in np.argsort(-per_well)[:top]:
                if per_well[jj] >= s.interaction_limit_k * (1.0 - BINDING_REL):
                    binding.append(
                        Binding(
                            f"interaction at {self.wells.well_ids[jj]}", float(per_well[jj]), s.interaction_limit_k, "K"
                        )
                    )
        else:
            dist = np.zeros((0, N))
            dmax, well, step = 0.0, "", 0
        bal: list[tuple[str, float]] = []
        bviol = 0.0
        if self.n_balance_rows:
            for r in self.active_balance_rows:
                if s.balance_scope == "area":
                    total = sum(e.values())
                else:
                    total = e[self.agents[r % len(self.agents)]]
                v = float(self._history[r] + self._mask[r] @ total)
                bal.append((self._labels[r], v))
                bviol = max(bviol, abs(v) - s.balance_tolerance_gj)
                if abs(v) >= s.balance_tolerance_gj * (1.0 - BINDING_REL):
                    binding.append(Binding(self._labels[r][:128], v, s.balance_tolerance_gj, "GJ"))
        return CouplingReport(
            disturbance_k=dist,
            well_ids=self.wells.well_ids if self.wells is not None else (),
            max_disturbance_k=dmax,
            max_disturbance_well=well,
            max_disturbance_step=step,
            interaction_violation_k=max(0.0, dmax - s.interaction_limit_k),
            balance_values_gj=bal,
            balance_violation_gj=max(0.0, bviol),
            interaction_limit_k=s.interaction_limit_k,
            balance_tolerance_gj=s.balance_tolerance_gj,
            binding=binding,
        )


__all__ = [
    "CouplingSettings",
    "CouplingSet",
    "CouplingReport",
    "Binding",
    "WellSet",
    "held_energy_gj",
    "balance_windows",
    "max_balance_rows",
    "SCOPES",
]
