"""The building's MIQP model predictive controller (paper eq. 4, solved with SCIP).

One :class:`MpcController` builds the cvxpy problem **once** with
``cp.Parameter``s (DPP) for the state, the demand forecast, the mode data
derived from it, the coordinator's coupling terms and the storage model's
B = rho_w c_w dT tau (the wells' measured dT changes it:
:meth:`MpcController.retarget`), then re-solves it each period with new
parameter values only. The objective's scale is the one of the model's
first dT (a constant of the compiled problem; it changes no argmin).

Problem over the horizon k = 0..N-1 (forecast weeks t..t+N-1)::

    min   sum_k c1 (Q_b,k + Q_th,k)^2 + c2 (P_hp,k s_h,k)^2 + c3 P_s,k^2     (4a)
          [+ c_backup * sum_k |Q_b,k + Q_th,k|]            (physical preset)
          [+ rho/2 * ||B u - target + dual||^2]             (coupling, ADMM)
    s.t.  Q_s,k+1 = A Q_s,k + B u_k,  Q_s,0 = measured state              (4b)
          Q_th,k  = (alpha s_h,k + s_n,k) Q_s,k   (exact big-M linearisation)
          MLD rows (4c) with M = max Q_b, m = min Q_b, eps
          s_h,k + s_n,k <= 1, storing where |Q_b,k| < dead band
          Q_min <= Q_s,k <= Q_max,  k = 1..N                               (4d)
          (s_n,k + s_h,k) u_min <= u_k <= (s_n,k + s_h,k) u_max            (4e)

Step 0 uses the measured state directly (``Q_th,0 = (alpha s_h,0 + s_n,0)
Q_s,0`` is parameter times variable, exact without big-M), so a state
outside (4d) is still solvable when one move brings it back.

The ``"flow"`` output model (physical preset) splits ``u = u_h + u_n`` with
``u_h in [u_min, -u_run] * s_h`` and ``u_n in [u_run, u_max] * s_n`` (the
semi-continuous pump), ``Q_th = B (alpha u_h + u_n)``, no over-delivery, and
uses only the implication half of (4c): the pump may stay off while a backup
boiler/chiller covers the demand. It also keeps the wells' yearly permit
volumes (:class:`VolumeCap`): per storage year the warm wells take at most
tau * sum u_n and the cold wells tau * sum (-u_h) of what is left of it.

All energies in GJ, flows in m3/h (see :mod:`agents.ates_model`).
"""

from __future__ import annotations

import logging
import math
import time
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cvxpy as cp
import numpy as np
from numpy.typing import ArrayLike

from agents import ates_model as am
from agents.ates_model import AtesParams
from agents.standard_form import export
from grid.errors import ConfigError, InfeasibleError, SolverError, require_finite_array, require_range
from grid.scip import ScipAdapter

if TYPE_CHECKING:
    from grid.protocol.local_problem import LocalProblem

log = logging.getLogger(__name__)

#: Integrality tolerance when reading binaries back from the solver.
_INT_TOL = 1e-4


@dataclass(frozen=True)
class CostWeights:
    """Objective weights of (4a), all >= 0.

    ``c1`` weighs the squared tracking gap (Q_b + Q_th)^2, ``c2`` the squared
    heat-pump electricity, ``c3`` the squared groundwater-pump electricity,
    each per GJ^2 (energies in GJ per period). ``c_backup`` is a linear cost
    per GJ of demand left to the backup boiler/chiller (0 = the paper's
    objective). Costs are in arbitrary "cost units".
    """

    c1: float = 1.0
    c2: float = 0.5
    c3: float = 1e-3
    c_backup: float = 0.0

    def __post_init__(self) -> None:
        for name in ("c1", "c2", "c3", "c_backup"):
            require_range(f"weights.{name}", getattr(self, name), 0.0, None)

    def as_dict(self) -> dict[str, float]:
        return {"c1": self.c1, "c2": self.c2, "c3": self.c3, "c_backup": self.c_backup}


#: Default weights per preset name (documented in docs/mpc.md).
DEFAULT_WEIGHTS: dict[str, CostWeights] = {
    "paper2016": CostWeights(c1=1.0, c2=0.5, c3=1e-3, c_backup=0.0),
    "physical": CostWeights(c1=1e-3, c2=1e-3, c3=1e-3, c_backup=1.0),
}


def default_weights(params: AtesParams) -> CostWeights:
    """The preset's documented default weights (paper2016's for unknown names)."""
    return DEFAULT_WEIGHTS.get(params.name, DEFAULT_WEIGHTS["paper2016"])


@dataclass(frozen=True)
class CouplingTerms:
    """ADMM augmented term (rho/2) ||energy_in - target + dual||^2 [GJ].

    ``target_gj`` and ``dual_gj`` have one entry per horizon step (energy put
    into storage per period, B*u), ``rho`` >= 0 per GJ^2.
    """

    target_gj: np.ndarray
    dual_gj: np.ndarray
    rho: float

    def penalty(self, energy_in_gj: ArrayLike) -> float:
        """The term's value (rho/2) ||energy_in - target + dual||^2 [cost units]."""
        r = (
            np.asarray(energy_in_gj, dtype=float)
            - np.asarray(self.target_gj, dtype=float)
            + np.asarray(self.dual_gj, dtype=float)
        )
        return 0.5 * float(self.rho) * float(r @ r)


@dataclass(frozen=True)
class VolumeCap:
    """The yearly permit volumes as the MPC sees them [m³, the building's doublets together].

    Horizon steps ``0 .. first_year_steps - 1`` lie in the current storage
    year, in which the warm wells may still take ``warm_left_m3`` (injected
    while cooling, tau * u_n per step) and the cold wells ``cold_left_m3``
    (injected while heating, tau * (-u_h)); every later storage year inside
    the horizon (``year_periods`` steps each) allows ``year_m3`` to each kind.
    """

    first_year_steps: int
    warm_left_m3: float
    cold_left_m3: float
    year_m3: float

    def rows(self, horizon: int, year_periods: int, slots: int, tau_h: float) -> tuple[np.ndarray, ...]:
        """(year mask [slots x N], warm budget, cold budget [slots]) in m³/h-periods.

        A slot without steps becomes the whole horizon against the sum of every
        budget: redundant, and never an empty row (the kept SCIP model's rows stay put).
        """
        first = am.require_int("volume_cap.first_year_steps", self.first_year_steps, 1)
        for name in ("warm_left_m3", "cold_left_m3", "year_m3"):
            require_range(f"volume_cap.{name}", getattr(self, name), 0.0, None)
        step_slot = np.array([0 if k < first else 1 + (k - first) // year_periods for k in range(horizon)])
        mask = np.zeros((slots, horizon))
        warm = np.full(slots, self.year_m3 / tau_h)
        cold = np.full(slots, self.year_m3 / tau_h)
        warm[0], cold[0] = self.warm_left_m3 / tau_h, self.cold_left_m3 / tau_h
        for y in range(slots):
            mask[y] = step_slot == y
        empty = ~mask.any(axis=1)
        if empty.any():
            total_w, total_c = warm[~empty].sum(), cold[~empty].sum()
            mask[empty] = 1.0
            warm[empty], cold[empty] = total_w, total_c
        return mask, warm, cold


@dataclass
class MpcPlan:
    """One solve's answer. Arrays have the horizon length N unless noted."""

    u_m3_per_h: np.ndarray
    #: Stored energy, N + 1 values starting with the measured state [GJ].
    q_s_gj: np.ndarray
    q_th_gj: np.ndarray
    s_h: np.ndarray
    s_n: np.ndarray
    #: B * u: net energy put into storage per step [GJ].
    energy_in_gj: np.ndarray
    #: Demand the ATES does not meet, Q_b + Q_th [GJ], signed like the demand.
    backup_gj: np.ndarray
    #: Heat pump + groundwater pump electricity [GJ], >= 0.
    electricity_gj: np.ndarray
    #: Objective value as minimised (including any coupling term).
    cost: float
    status: str
    solve_ms: float
    solver_ms: float
    #: Objective without the coupling term.
    local_cost: float = math.nan
    #: Solver's own status string (e.g. SCIP's "optimal", "gaplimit").
    solver_status: str = ""
    demand_gj: np.ndarray = field(default_factory=lambda: np.zeros(0))


class _Problem:
    """The cvxpy problem and its handles (one per mode treatment)."""

    def __init__(
        self,
        params: AtesParams,
        horizon: int,
        weights: CostWeights,
        fixed: bool,
        n_binary: int,
        storing_guard: bool = True,
        year_periods: int = 52,
    ):
        self.params, self.N = params, horizon
        self.fixed = fixed
        self.storing_guard = storing_guard
        self._parameters(weights, n_binary)
        # -- variables and dynamics (4b), bounds (4d) -----------------------
        p, N = params, horizon
        self.u = cp.Variable(N, name="u")
        self.q = cp.Variable(N + 1, name="q_s")
        q, u = self.q, self.u
        cons = [
            q[0] == self.q0,
            q[1:] == p.loss_a * q[:-1] + self.b * u,
            q[1:] >= p.q_min_gj,
            q[1:] <= p.q_max_gj,
        ]
        if p.output_model == "stored":
            q_th, p_hp, p_s = self._stored_output(cons)
        else:
            q_th, p_hp, p_s = self._flow_output(cons, year_periods)
        if not fixed:
            cons += self._mode_rows()
        objective = self._objective(weights, q_th, p_hp, p_s)
        if hasattr(self, "year_mask"):
            self.set_volume_cap(None)
        self.scip = ScipAdapter(persistent=True)
        self.problem = cp.Problem(cp.Minimize(objective / self.scale2), cons)
        self.n_binary = 0 if fixed else n_binary

    def _parameters(self, weights: CostWeights, n_binary: int) -> None:
        """The problem's parameters; the modes: parameters of the fixed-mode QP, (partly binary)
        variables of the MIQP."""
        p, N = self.params, self.N
        self.q0 = cp.Parameter(name="q0")
        self.d = cp.Parameter(N, name="demand")
        #: B = rho_w c_w dT tau of the measured dT [GJ per (m3/h) per period] (set_storage)
        self.b = cp.Parameter(nonneg=True, name="b_gj_h_per_m3", value=p.b_gj_h_per_m3)
        #: sqrt(rho/2) * B, the coupling term's weight of u (one parameter: a product of two
        #: parameters with a variable would not be DPP) [GJ per (m3/h), per unit cost^0.5]
        self.coupling_gain = cp.Parameter(nonneg=True, name="coupling_gain", value=0.0)
        self.w = cp.Parameter(N, name="coupling_offset", value=np.zeros(N))
        self.s_h: cp.Parameter | cp.Expression
        self.s_n: cp.Parameter | cp.Expression
        if self.fixed:
            self.s_h = cp.Parameter(N, nonneg=True, name="s_h")
            self.s_n = cp.Parameter(N, nonneg=True, name="s_n")
        else:
            self.d_mode = cp.Parameter(N, name="demand_mode")
            self.big_m = cp.Parameter(nonneg=True, name="M")
            self.small_m = cp.Parameter(nonpos=True, name="m")
            if self.storing_guard:
                self.heat_ok = cp.Parameter(N, nonneg=True, name="heat_ok")
                self.cool_ok = cp.Parameter(N, nonneg=True, name="cool_ok")
            self.s_h, self.s_n = self._mode_variables(N, n_binary)
        if p.output_model == "flow" or weights.c_backup > 0:
            self.d_pos = cp.Parameter(N, nonneg=True, name="demand_pos")
            self.d_neg = cp.Parameter(N, nonneg=True, name="demand_neg")
            #: sign(demand) * B, the backup term's weight of the flow output (DPP, as coupling_gain)
            self.sign_b = cp.Parameter(N, name="demand_sign_b")

    def _stored_output(self, cons: list[cp.Constraint]) -> tuple[cp.Expression, cp.Expression, cp.Expression]:
        """Q_th, heat-pump and pump electricity of the ``stored`` output model, with its flow bounds."""
        p, N = self.params, self.N
        q, u, s_h, s_n = self.q, self.u, self.s_h, self.s_n
        if self.fixed:
            q_th = cp.multiply(p.alpha * s_h + s_n, q[:-1])
            p_hp = cp.multiply(s_h, q[:-1]) / (p.cop - 1.0)
        else:
            z_h = self._bilinear(s_h, cons, N, p)
            z_n = self._bilinear(s_n, cons, N, p)
            q_th = p.alpha * z_h + z_n
            p_hp = z_h / (p.cop - 1.0)
        on = s_h + s_n
        cons += [u >= p.u_min_m3_per_h * on, u <= p.u_max_m3_per_h * on]
        return q_th, p_hp, p.pump_gj_per_m3_per_h * u

    def _flow_output(
        self, cons: list[cp.Constraint], year_periods: int
    ) -> tuple[cp.Expression, cp.Expression, cp.Expression]:
        """Q_th, heat-pump and pump electricity of the ``flow`` output model: its heating and cooling
        flows, no over-delivery, and the permits' yearly volumes (one row per storage year in the
        horizon and well kind)."""
        p, N = self.params, self.N
        b, alpha = self.b, p.alpha
        s_h, s_n = self.s_h, self.s_n
        self.u_h = cp.Variable(N, name="u_heat")
        self.u_n = cp.Variable(N, name="u_cool")
        u_run = p.u_run_min_m3_per_h
        cons += [
            self.u == self.u_h + self.u_n,
            self.u_h >= p.u_min_m3_per_h * s_h,
            self.u_h <= -u_run * s_h,
            self.u_n >= u_run * s_n,
            self.u_n <= p.u_max_m3_per_h * s_n,
            # no over-delivery: the ATES serves at most the demand
            -alpha * b * self.u_h <= self.d_pos,
            b * self.u_n <= self.d_neg,
        ]
        #: the flow the exchanger turns into output, Q_th = B * flow_output [m3/h]
        self.flow_output: cp.Expression = alpha * self.u_h + self.u_n
        q_th = b * self.flow_output
        p_hp = b * self.u_h / (p.cop - 1.0)
        p_s = p.pump_gj_per_m3_per_h * (self.u_n - self.u_h)
        self.year_periods = year_periods
        self.year_slots = 1 + math.ceil(max(N - 1, 0) / year_periods)
        Y = self.year_slots
        self.year_mask = cp.Parameter((Y, N), nonneg=True, name="year_mask")
        self.warm_left = cp.Parameter(Y, nonneg=True, name="warm_volume_left")
        self.cold_left = cp.Parameter(Y, nonneg=True, name="cold_volume_left")
        cons += [self.year_mask @ self.u_n <= self.warm_left, self.year_mask @ (-self.u_h) <= self.cold_left]
        return q_th, p_hp, p_s

    def _mode_rows(self) -> list[cp.Constraint]:
        """The mode logic (4c) of the MIQP, with the storing / exclusivity rows."""
        p, s_h, s_n = self.params, self.s_h, self.s_n
        eps = p.eps_gj
        dm, M, m = self.d_mode, self.big_m, self.small_m
        cons: list[cp.Constraint] = []
        if p.mode_rule == "paper":
            cons += [
                -dm + (M - eps) * s_h >= -eps,
                dm - (m + eps) * s_n >= -eps,
            ]
        cons += [
            dm + (eps - m) * (1 - s_h) >= eps,
            dm - (eps + M) * (1 - s_n) <= -eps,
        ]
        if self.storing_guard:
            # eps = 1e-6 sits inside SCIP's feasibility tolerance: without
            # these rows a zero-demand week can come back with both modes
            # on (and twice the flow bound in 4e). Storing is storing.
            cons += [
                s_h + s_n <= 1,
                s_h <= self.heat_ok,
                s_n <= self.cool_ok,
            ]
        return cons

    def _objective(
        self, weights: CostWeights, q_th: cp.Expression, p_hp: cp.Expression, p_s: cp.Expression
    ) -> cp.Expression:
        """The objective, unscaled (the problem divides it by ``scale2``).

        All squared terms go into ONE sum_squares: cvxpy hands SCIP one
        second-order cone instead of one per term, which SCIP solves about
        twice as fast (measured; docs/mpc.md).
        """
        p = self.params
        gap = self.d + q_th
        squares = [
            math.sqrt(wt) * term for wt, term in ((weights.c1, gap), (weights.c2, p_hp), (weights.c3, p_s)) if wt > 0
        ]
        squares.append(self.coupling_gain * self.u - self.w)  # coupling
        #: the objective's two parts, for problems built from several copies (agents.scenario_mpc)
        self.squares: cp.Expression = cp.hstack(squares)
        self.linear: cp.Expression | None = None
        objective: cp.Expression = cp.sum_squares(self.squares)
        if weights.c_backup > 0:
            if p.output_model == "flow":
                # no over-delivery => |gap| = |Q_b| + sign(Q_b) Q_th, linear
                # sign(Q_b) Q_th = sign(Q_b) B flow_output: one parameter times the flows (DPP)
                self.linear = weights.c_backup * cp.sum(
                    self.d_pos + self.d_neg + cp.multiply(self.sign_b, self.flow_output)
                )
            else:
                self.linear = weights.c_backup * cp.sum(cp.abs(gap))
            objective = objective + self.linear
        # the scale of the model's first dT: a constant of the compiled problem (a later dT
        # changes the objective's size by a factor, never its argmin)
        scale = p.energy_scale_gj
        self.scale2 = scale * scale
        return objective

    def set_storage(self, params: AtesParams) -> None:
        """The storage model of ``params`` (its dT: B) for the next solve; every other field must be
        the built model's (:meth:`MpcController.retarget` checks)."""
        self.params = params
        self.b.value = params.b_gj_h_per_m3

    def set_volume_cap(self, cap: VolumeCap | None) -> None:
        """The cap's parameters (flow model); None: a cap that never binds."""
        p, N = self.params, self.N
        if cap is None:
            never = 1.0 + N * max(p.u_max_m3_per_h, -p.u_min_m3_per_h)  # more than any plan pumps [m³/h-periods]
            cap = VolumeCap(N, never * p.tau_h, never * p.tau_h, never * p.tau_h)
        self.year_mask.value, self.warm_left.value, self.cold_left.value = cap.rows(
            N, self.year_periods, self.year_slots, p.tau_h
        )

    def set_fixed_modes(self, s_h: np.ndarray, s_n: np.ndarray) -> None:
        """The modes of the fixed-mode QP (its parameters)."""
        if not (isinstance(self.s_h, cp.Parameter) and isinstance(self.s_n, cp.Parameter)):
            raise TypeError("the modes of the MIQP are variables, not parameters")
        self.s_h.value, self.s_n.value = s_h, s_n

    @staticmethod
    def _mode_variables(N: int, n_binary: int) -> tuple[cp.Expression, cp.Expression]:
        if n_binary >= N:
            return cp.Variable(N, boolean=True, name="s_h"), cp.Variable(N, boolean=True, name="s_n")
        parts = []
        for name in ("s_h", "s_n"):
            sb = cp.Variable(n_binary, boolean=True, name=f"{name}_int")
            sr = cp.Variable(N - n_binary, bounds=[0.0, 1.0], name=f"{name}_relaxed")
            parts.append(cp.hstack([sb, sr]))
        return parts[0], parts[1]

    def _bilinear(self, s: cp.Expression, cons: list[cp.Constraint], N: int, p: AtesParams) -> cp.Variable:
        """z = s * q exactly: step 0 with the measured state, steps 1.. by big-M from (4d)."""
        z = cp.Variable(N, name="z")
        qmin, qmax = p.q_min_gj, p.q_max_gj
        qk, sk, zk = self.q[1:N], s[1:], z[1:]
        cons += [
            z[0] == self.q0 * s[0],
            zk >= qmin * sk,
            zk <= qmax * sk,
            zk >= qk - qmax * (1 - sk),
            zk <= qk - qmin * (1 - sk),
        ]
        return z


class MpcController:
    """Paper eq. (4) as a DPP cvxpy problem, re-solved every period.

    ``horizon`` defaults to the preset's N; ``weights`` to the preset's
    defaults (:data:`DEFAULT_WEIGHTS`). ``binary_steps`` (default: the
    preset's) keeps the modes binary on the first steps only and relaxes the
    rest to [0, 1]. ``mip_gap`` and ``time_limit_s`` go to SCIP as
    ``limits/gap`` and ``limits/time``; ``qp_solver`` solves the fixed-mode QP.
    ``scip_interface="persistent"`` (default) keeps one SCIP model between
    re-solves (:class:`grid.scip.ScipAdapter`); ``"stock"`` uses cvxpy's own SCIP
    interface, which rebuilds the SCIP model every call. ``storing_guard=False``
    drops the storing-mode rows and the dead band (only to demonstrate the
    eps trap; never in production). ``year_periods`` is the length of a
    storage year in periods, for the yearly volume caps of the flow model
    (:class:`VolumeCap`, given per solve).
    """

    def __init__(
        self,
        params: AtesParams,
        horizon: int | None = None,
        weights: CostWeights | None = None,
        *,
        binary_steps: int | None = None,
        mip_gap: float = 1e-3,
        time_limit_s: float = 10.0,
        qp_solver: str = "CLARABEL",
        scip_interface: str = "persistent",
        storing_guard: bool = True,
        year_periods: int = 52,
    ) -> None:
        if not isinstance(params, AtesParams):
            raise ConfigError("params", type(params).__name__, "an AtesParams instance")
        N = am.require_int("horizon", params.horizon if horizon is None else horizon, 1)
        self.params = params
        self.horizon = N
        self.weights = default_weights(params) if weights is None else weights
        if not isinstance(self.weights, CostWeights):
            raise ConfigError("weights", weights, "a CostWeights instance or None")
        nb = params.binary_steps if binary_steps is None else binary_steps
        nb = self.horizon if nb is None else am.require_int("binary_steps", nb, 1)
        self.binary_steps = min(nb, self.horizon)
        self.mip_gap = require_range("mip_gap", mip_gap, 0.0, 1.0)
        self.time_limit_s = require_range("time_limit_s", time_limit_s, 0.0, None, low_open=True)
        self.qp_solver = qp_solver
        if scip_interface not in ("persistent", "stock"):
            raise ConfigError("scip_interface", scip_interface, "one of 'persistent', 'stock'")
        self.scip_interface = scip_interface
        self.year_periods = am.require_int("year_periods", year_periods, 1)
        t0 = time.perf_counter()
        self.storing_guard = bool(storing_guard)
        self._miqp = _Problem(
            params,
            self.horizon,
            self.weights,
            fixed=False,
            n_binary=self.binary_steps,
            storing_guard=self.storing_guard,
            year_periods=self.year_periods,
        )
        self._qp: _Problem | None = None
        self.build_ms = (time.perf_counter() - t0) * 1e3
        log.debug("built MIQP for %s, N=%d, %d binary steps", params.name, self.horizon, self.binary_steps)

    # -- public ---------------------------------------------------------------
    def solve(
        self,
        q_s0_gj: float,
        demand_forecast_gj: ArrayLike,
        coupling: CouplingTerms | None = None,
        fixed_modes: tuple[ArrayLike, ArrayLike] | None = None,
        volume_cap: VolumeCap | None = None,
    ) -> MpcPlan:
        """Solve one period's problem. ``volume_cap``: the wells' yearly volumes
        (flow model only; None = no limit). Raises ConfigError on bad input (before
        any solver runs), InfeasibleError / SolverError when no usable optimum
        comes back."""
        t0 = time.perf_counter()
        N, p = self.horizon, self.params
        q0 = require_finite_array("q_s0_gj", [q_s0_gj], 1)[0]
        d = require_finite_array("demand_forecast_gj", demand_forecast_gj, N)
        coup = self._coupling_values(coupling)
        if volume_cap is not None and p.output_model != "flow":
            raise ConfigError("volume_cap", volume_cap, "None unless output_model = 'flow'")
        if fixed_modes is None:
            prob = self._miqp
        else:
            s_h, s_n = self._check_fixed_modes(fixed_modes, d)
            if self._qp is None:
                self._qp = _Problem(p, N, self.weights, fixed=True, n_binary=0, year_periods=self.year_periods)
            prob = self._qp
            prob.set_fixed_modes(s_h, s_n)
        self._set_parameters(prob, q0, d, coup, volume_cap)

        status, solver_status, solver_ms = self._run(prob)
        plan = self._extract(prob, q0, d, status, solver_status, solver_ms)
        plan.solve_ms = (time.perf_counter() - t0) * 1e3
        return plan

    def retarget(self, params: AtesParams) -> None:
        """Plan from now on with the storage model of ``params``, which may differ from the
        current ones in the wells' dT (``delta_t_aq_k``, so B) only: the compiled problem keeps
        its structure, and its B is a parameter. Raises ConfigError (a ValueError) for any other
        difference (flow or store bounds, presets: those need a new controller)."""
        if not isinstance(params, AtesParams):
            raise ConfigError("params", type(params).__name__, "an AtesParams instance")
        if not retargetable(self.params, params):
            raise ConfigError(
                "params",
                params.name,
                "the model's parameters with another delta_t_aq_k only",
                "a change of any other field needs a new MpcController",
            )
        self.params = params
        for prob in (self._miqp, self._qp):
            if prob is not None:
                prob.set_storage(params)

    def local_problem(self) -> LocalProblem:
        """The MIQP of the last :meth:`solve` without a coupling term, as a
        solver-neutral :class:`grid.protocol.local_problem.LocalProblem` (what the
        coordinator stacks in centralized mode and in the ADMM finish), with
        the binaries of the last MIQP solution. See :mod:`agents.standard_form`."""
        return export(self._miqp, self.horizon, self.params)

    # -- internals --------------------------------------------------------------
    def _set_parameters(
        self,
        prob: _Problem,
        q0: float,
        d: np.ndarray,
        coup: tuple[float, np.ndarray],
        volume_cap: VolumeCap | None,
    ) -> None:
        """One solve's parameter values of ``prob``: state, demand and the mode data from it
        (MIQP), volume cap, coupling (inputs already checked finite)."""
        p = self.params
        prob.set_storage(p)
        if not prob.fixed:
            self._set_mode_data(prob, d)
        if hasattr(prob, "year_mask"):
            prob.set_volume_cap(volume_cap)
        prob.q0.value = q0
        prob.d.value = d
        if hasattr(prob, "d_pos"):
            d_mode = _deadbanded(d, p)
            prob.d_pos.value = np.maximum(d_mode, 0.0)
            prob.d_neg.value = np.maximum(-d_mode, 0.0)
            prob.sign_b.value = np.sign(d_mode) * p.b_gj_h_per_m3
        sqrt_half_rho, prob.w.value = coup
        prob.coupling_gain.value = sqrt_half_rho * p.b_gj_h_per_m3

    def _coupling_values(self, coupling: CouplingTerms | None) -> tuple[float, np.ndarray]:
        N = self.horizon
        if coupling is None:
            return 0.0, np.zeros(N)
        target = require_finite_array("coupling.target_gj", coupling.target_gj, N)
        dual = require_finite_array("coupling.dual_gj", coupling.dual_gj, N)
        rho = require_range("coupling.rho", coupling.rho, 0.0, None)
        r = math.sqrt(rho / 2.0)
        return r, r * (target - dual)

    def _set_mode_data(self, prob: _Problem, d: np.ndarray) -> None:
        p = self.params
        d_mode = _deadbanded(d, p) if prob.storing_guard else d
        prob.d_mode.value = d_mode
        prob.big_m.value = max(float(d_mode.max()), 0.0)
        prob.small_m.value = min(float(d_mode.min()), 0.0)
        if prob.storing_guard:
            prob.heat_ok.value, prob.cool_ok.value = _mode_allowed(d_mode, p)

    def _check_fixed_modes(
        self, fixed_modes: tuple[ArrayLike, ArrayLike], d: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        N, p = self.horizon, self.params
        try:
            s_h_in, s_n_in = fixed_modes
        except (TypeError, ValueError):
            raise ConfigError("fixed_modes", fixed_modes, "a pair (s_h, s_n) of 0/1 arrays") from None
        s_h = require_finite_array("fixed_modes.s_h", s_h_in, N)
        s_n = require_finite_array("fixed_modes.s_n", s_n_in, N)
        for name, s in (("s_h", s_h), ("s_n", s_n)):
            bad = np.flatnonzero((s != 0) & (s != 1))
            if bad.size:
                k = int(bad[0])
                raise ConfigError(f"fixed_modes.{name}[{k}]", float(s[k]), "0 or 1")
        heat_ok, cool_ok = _mode_allowed(_deadbanded(d, p), p)
        need_h, need_n = (heat_ok, cool_ok) if p.mode_rule == "paper" else (0 * heat_ok, 0 * cool_ok)
        for name, s, ok, need in (("s_h", s_h, heat_ok, need_h), ("s_n", s_n, cool_ok, need_n)):
            bad = np.flatnonzero((s > ok) | (s < need))
            if bad.size:
                k = int(bad[0])
                raise ConfigError(
                    f"fixed_modes.{name}[{k}]",
                    float(s[k]),
                    f"{int(need[k])}..{int(ok[k])} for demand {d[k]:g} GJ (Table 1)",
                )
        return s_h, s_n

    def _run(self, prob: _Problem) -> tuple[str, str, float]:
        problem = prob.problem
        try:
            if prob.fixed:
                problem.solve(solver=self.qp_solver)
            else:
                solver = prob.scip if self.scip_interface == "persistent" else cp.SCIP
                with warnings.catch_warnings():
                    # statuses are checked below; cvxpy's "may be inaccurate"
                    # warning fires on SCIP's gap limit, which is our choice
                    warnings.simplefilter("ignore", UserWarning)
                    problem.solve(
                        solver=solver,
                        scip_params={"limits/gap": self.mip_gap, "limits/time": self.time_limit_s},
                    )
        except cp.error.SolverError as exc:
            raise SolverError("solver_error", str(exc)) from exc
        stats = problem.solver_stats
        solver_ms = float(stats.solve_time or 0.0) * 1e3 if stats is not None else math.nan
        extra = (stats.extra_stats or {}) if stats is not None else {}
        solver_status = str(extra.get("scip_status", problem.status)) if isinstance(extra, dict) else problem.status
        status = problem.status
        if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            raise InfeasibleError("infeasible", f"{solver_status}")
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or prob.u.value is None:
            raise SolverError(str(status), f"solver status {solver_status}")
        if status == cp.OPTIMAL or solver_status in ("optimal", "gaplimit"):
            ours = "optimal"
        else:
            ours = f"inaccurate:{solver_status}"
        return ours, solver_status, solver_ms

    def _extract(
        self,
        prob: _Problem,
        q0: float,
        d: np.ndarray,
        status: str,
        solver_status: str,
        solver_ms: float,
        total: float | None = None,
    ) -> MpcPlan:
        """The plan of ``prob``'s solution; ``total``: its objective value when ``prob`` is one
        part of a larger problem (default: the solved problem's value)."""
        p = self.params
        u = np.asarray(prob.u.value, dtype=float).copy()
        if prob.fixed:
            s_h = np.asarray(prob.s_h.value, dtype=float).copy()
            s_n = np.asarray(prob.s_n.value, dtype=float).copy()
        else:
            s_h = np.clip(np.asarray(prob.s_h.value, dtype=float), 0.0, 1.0)
            s_n = np.clip(np.asarray(prob.s_n.value, dtype=float), 0.0, 1.0)
            nb = prob.n_binary
            for name, s in (("s_h", s_h), ("s_n", s_n)):
                frac = np.abs(s[:nb] - np.round(s[:nb]))
                if frac.max(initial=0.0) > _INT_TOL:
                    raise SolverError("inaccurate", f"{name} not integral: {s[:nb][frac > _INT_TOL]}")
                s[:nb] = np.round(s[:nb])
            both = np.flatnonzero(s_h[:nb] + s_n[:nb] > 1.5)
            if both.size:
                raise SolverError("inaccurate", f"both modes on at step {int(both[0])}")
            off = (s_h[:nb] + s_n[:nb]) == 0
            u[:nb][off] = 0.0  # storing mode: (4e) forces u = 0 up to tolerance
        if p.output_model == "flow":
            # sign of the flow follows the mode; clean tolerance-level noise
            run = p.u_run_min_m3_per_h
            nb = prob.n_binary
            u[:nb] = np.where(s_h[:nb] > 0.5, np.minimum(u[:nb], -run), u[:nb])
            u[:nb] = np.where(s_n[:nb] > 0.5, np.maximum(u[:nb], run), u[:nb])
        q_s = am.simulate(q0, u, p)
        q_th = am.thermal_output(q_s[:-1], u, s_h, s_n, p)
        energy_in = am.aquifer_energy_gj(u, p)
        elec = am.heat_pump_electricity_gj(q_s[:-1], u, s_h, p) + am.pump_electricity_gj(u, p)
        if total is None:
            total = float(prob.problem.value) * prob.scale2
        local = _local_cost(self.weights, d + q_th, q_s[:-1], u, s_h, p)
        return MpcPlan(
            u_m3_per_h=u,
            q_s_gj=q_s,
            q_th_gj=q_th,
            s_h=s_h,
            s_n=s_n,
            energy_in_gj=energy_in,
            backup_gj=d + q_th,
            electricity_gj=elec,
            cost=total,
            status=status,
            solve_ms=math.nan,
            solver_ms=solver_ms,
            local_cost=local,
            solver_status=solver_status,
            demand_gj=d.copy(),
        )


def retargetable(built: AtesParams, params: AtesParams) -> bool:
    """True if a controller built for ``built`` can plan with ``params`` (:meth:`MpcController.retarget`):
    the two differ at most in the wells' dT."""
    return params.replace(delta_t_aq_k=built.delta_t_aq_k) == built


def stage_cost(
    weights: CostWeights, params: AtesParams, backup_gj: float, q_s_gj: float, u_m3_per_h: float, s_h: float
) -> float:
    """The objective's terms (4a) + backup for one applied period [cost units]."""
    return _local_cost(
        weights, np.array([backup_gj]), np.array([q_s_gj]), np.array([u_m3_per_h]), np.array([s_h]), params
    )


def _local_cost(
    w: CostWeights, gap: np.ndarray, q_s: np.ndarray, u: np.ndarray, s_h: np.ndarray, p: AtesParams
) -> float:
    """(4a) (+ backup term) evaluated on a plan, without the coupling term."""
    p_hp = am.heat_pump_electricity_gj(q_s, u, s_h, p)
    p_s = am.pump_electricity_gj(u, p)
    return float(
        w.c1 * np.sum(gap**2) + w.c2 * np.sum(p_hp**2) + w.c3 * np.sum(p_s**2) + w.c_backup * np.sum(np.abs(gap))
    )


def _mode_allowed(d_mode: np.ndarray, p: AtesParams) -> tuple[np.ndarray, np.ndarray]:
    """0/1 arrays: where heating (s_h) / cooling (s_n) may be on.

    Table 1 by the demand's sign outside the dead band. With the ``"flow"``
    model the ATES never over-delivers, so a mode can only run where the
    demand is at least what the minimum pump flow delivers (alpha B u_run
    heating, B u_run cooling): the data already decide those binaries.
    """
    s_h, s_n = am.modes_from_demand(d_mode, p)
    if p.output_model == "flow" and p.u_run_min_m3_per_h > 0:
        e_run = p.b_gj_h_per_m3 * p.u_run_min_m3_per_h * (1.0 - 1e-9)
        s_h = s_h * (d_mode >= p.alpha * e_run)
        s_n = s_n * (-d_mode >= e_run)
    return s_h.astype(float), s_n.astype(float)


def _deadbanded(d: np.ndarray, params: AtesParams) -> np.ndarray:
    """Demand with |d| below the dead band set to 0 (storing mode)."""
    return np.where(am.storing_mask(d, params), 0.0, d)


__all__ = [
    "MpcController",
    "MpcPlan",
    "CostWeights",
    "CouplingTerms",
    "VolumeCap",
    "DEFAULT_WEIGHTS",
    "default_weights",
    "retargetable",
    "stage_cost",
]
