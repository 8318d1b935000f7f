"""Scenario-based (chance-constrained) MPC of one building: ``mpc.mode = "scenario"`` (docs/mpc.md).

The deterministic MPC (:mod:`agents.mpc`) plans on one demand trajectory, the
forecast. This controller plans on S demand scenarios

    d^s = f + e^s,   s = 1..S,

the forecast ``f`` plus S error trajectories drawn from the forecast's error
model (:class:`ForecastErrorModel`: the residuals actual - forecast per lead,
as ``benchmarks/forecast.py`` measures them), and solves one MIQP:

    min   (1/S) sum_s J(u^s, s_h^s, s_n^s; d^s)                 expected cost (4a)
    s.t.  for every s: (4b)-(4e) of agents.mpc on d^s           every sampled scenario
          u^s_0 = u^1_0, s_h^s_0 = s_h^1_0, s_n^s_0 = s_n^1_0   shared first stage

Each scenario is one copy of the deterministic problem (the same
:class:`agents.mpc._Problem`, its own DPP parameters), so the energy-content
bounds (4d), the flow bounds (4e) and the flow model's demand-dependent rows
(no over-delivery, the modes Table 1 allows) hold in every sampled scenario.
The first stage -- this period's flow and mode binaries, the only decisions
the plant applies -- is shared; the later stages are per scenario
(**recourse**): the MPC re-plans every period on the demand it has then
seen, and a plan that had to serve every scenario with one later flow (open
loop) would be held to the smallest demand of all scenarios at every step,
far more cautious than the closed loop it predicts. The scenarios are a fan
(one branch point, at step 1), so each scenario's later stages know that
scenario's whole future: a two-stage approximation of the multi-stage
problem, as in Rostampour & Keviczky (2019).

The first-stage constraints that depend on the demand sample are an interval
on u_0 for given modes (no over-delivery and the modes Table 1 allows at step
0), so one sampled scenario supports the convex problem (d = 1). Campi &
Garatti (2008, "The exact feasibility of randomized solutions of uncertain
convex programs", SIAM J. Optim. 19(3)) bound the probability that the
scenario solution violates a new demand's constraints by more than epsilon::

    P^S{ V(x*_S) > eps } <= sum_{i=0}^{d-1} C(S, i) eps^i (1 - eps)^(S - i) = beta

so with d = 1, S >= ln(beta) / ln(1 - eps) (:func:`sample_size`); eps = 0.25,
beta = 0.1 needs S = 9, and the default S = 10 gives beta = 0.056
(:func:`confidence`). With the mode binaries the bound holds per fixed mode
choice only (the mixed-integer Helly dimension is larger: 2^2 (1 + 1) - 1 = 7
for two binaries and one flow, Calafiore, Lyons & Fagiano 2012), so the
closed loop's empirical violation rate (``benchmarks/stochastic.py``) is the
evidence, not the bound.

The plan handed on (the coordinator's ``Plan``) is the shared first stage
followed by the expected later stages: u, energy in, output and backup are the
mean over the scenarios (Q_s is linear in u, so the expected trajectory is
the simulated one). A coupling term (ADMM) applies to every scenario's energy
in, so the objective carries its expectation.

Scenario draws: :meth:`ScenarioMpcController.new_period` draws S error
trajectories with ``numpy.random.default_rng(SeedSequence([seed, period]))``:
the same draws in every coordination round of a period, and none kept in the
controller's state (a restarted building draws the same).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import cvxpy as cp
import numpy as np
from numpy.typing import ArrayLike

from agents import ates_model as am
from agents.ates_model import AtesParams
from agents.mpc import CostWeights, CouplingTerms, MpcController, MpcPlan, VolumeCap, _Problem
from agents.standard_form import export
from grid.errors import ConfigError, require_finite_array, require_range
from grid.scip import ScipAdapter

if TYPE_CHECKING:
    from grid.protocol.local_problem import LocalProblem

log = logging.getLogger(__name__)

__all__ = [
    "MPC_MODES",
    "ScenarioSpec",
    "ForecastErrorModel",
    "ScenarioMpcController",
    "confidence",
    "sample_size",
    "forecast_residuals",
]

#: ``mpc.mode`` (grid.protocol.scenario.MPC_MODES; a test keeps the two equal)
MPC_MODES = ("deterministic", "scenario")
#: the scenario keys' ranges (as the scenario schema's)
MAX_SCENARIOS = 100
MAX_EPSILON = 0.5
MAX_BETA = 0.5


def confidence(scenarios: int, epsilon: float, support: int = 1) -> float:
    """beta = sum_{i<d} C(S, i) eps^i (1 - eps)^(S - i): the probability that S scenarios give a
    solution violating more than ``epsilon`` (Campi & Garatti 2008; d = ``support``)."""
    S = am.require_int("mpc.scenarios", scenarios, 1)
    eps = require_range("mpc.epsilon", epsilon, 0.0, 1.0, low_open=True, high_open=True)
    d = am.require_int("support", support, 1)
    return float(sum(math.comb(S, i) * eps**i * (1.0 - eps) ** (S - i) for i in range(min(d, S + 1))))


def sample_size(epsilon: float, beta: float, support: int = 1) -> int:
    """The smallest S with :func:`confidence` (S, epsilon, support) <= beta."""
    require_range("mpc.epsilon", epsilon, 0.0, 1.0, low_open=True, high_open=True)
    require_range("mpc.beta", beta, 0.0, 1.0, low_open=True, high_open=True)
    S = max(1, int(support))
    while confidence(S, epsilon, support) > beta:
        S += 1
    return S


@dataclass(frozen=True)
class ScenarioSpec:
    """The scenario keys: S (``mpc.scenarios``), eps (``mpc.epsilon``), beta (``mpc.beta``).

    Out of range is a :class:`ConfigError` naming the key, its value and the
    allowed range. S below the sample size of (eps, beta) is allowed here (the
    scenario file refuses it; tests use S = 1 and 2).
    """

    scenarios: int = 10
    epsilon: float = 0.25
    beta: float = 0.1

    def __post_init__(self) -> None:
        s = self.scenarios
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or not 1 <= s <= MAX_SCENARIOS:
            raise ConfigError("mpc.scenarios", s, f"allowed range [1, {MAX_SCENARIOS}] (an integer)")
        require_range("mpc.epsilon", self.epsilon, 0.0, MAX_EPSILON, low_open=True)
        require_range("mpc.beta", self.beta, 0.0, MAX_BETA, low_open=True)

    @classmethod
    def of(cls, mpc: Any) -> ScenarioSpec:
        """The spec of a scenario's ``[mpc]`` section."""
        return cls(int(mpc.scenarios), float(mpc.epsilon), float(mpc.beta))

    @property
    def required(self) -> int:
        """The scenario approach's sample size for (epsilon, beta), one support constraint."""
        return sample_size(self.epsilon, self.beta)

    @property
    def achieved_beta(self) -> float:
        """beta of this S and epsilon."""
        return confidence(self.scenarios, self.epsilon)


@dataclass(frozen=True)
class ForecastErrorModel:
    """The forecast's error e_k = actual - forecast at lead k + 1 (k = 0..N-1) [GJ].

    Gaussian with standard deviation ``sigma_gj[k]`` per lead and correlation
    ``phi`` between consecutive leads of one forecast (AR(1) over the lead):
    x_0 = z_0, x_k = phi x_{k-1} + sqrt(1 - phi^2) z_k, e_k = sigma_k x_k.
    All zero: the forecast is exact (a scenario MPC on it is the deterministic one).
    """

    sigma_gj: np.ndarray
    phi: float = 0.0

    def __post_init__(self) -> None:
        sig = require_finite_array("error_model.sigma_gj", self.sigma_gj)
        if sig.ndim != 1 or sig.size < 1 or np.any(sig < 0):
            raise ConfigError("error_model.sigma_gj", self.sigma_gj, "a non-empty array of values >= 0")
        require_range("error_model.phi", self.phi, -1.0, 1.0, low_open=True, high_open=True)
        object.__setattr__(self, "sigma_gj", sig)

    @property
    def horizon(self) -> int:
        return int(self.sigma_gj.size)

    @classmethod
    def zero(cls, horizon: int) -> ForecastErrorModel:
        return cls(np.zeros(am.require_int("horizon", horizon, 1)))

    @classmethod
    def fit(cls, residuals: Sequence[ArrayLike], horizon: int, min_count: int = 2) -> ForecastErrorModel:
        """The model of measured residuals: each item one forecast's actual - forecast over the leads
        observed so far (lead 1 first; shorter items are forecasts whose later weeks lie ahead).

        sigma_k is the root mean square at lead k (bias included); a lead with fewer than
        ``min_count`` residuals takes the last lead's sigma that has them (none: 0). phi is the
        pooled correlation of consecutive leads' standardised residuals, clipped to [0, 0.99].
        """
        N = am.require_int("horizon", horizon, 1)
        rows = [require_finite_array("residuals", r)[:N] for r in residuals]
        sigma = np.zeros(N)
        last = 0.0
        for k in range(N):
            vals = np.array([r[k] for r in rows if r.size > k])
            if vals.size >= min_count:
                last = float(np.sqrt(np.mean(vals**2)))
            sigma[k] = last
        num = den_a = den_b = 0.0
        for r in rows:
            n = min(r.size, N)
            if n < 2:
                continue
            ok = sigma[:n] > 0
            x = np.where(ok, r[:n] / np.where(ok, sigma[:n], 1.0), 0.0)
            num += float(x[:-1] @ x[1:])
            den_a += float(x[:-1] @ x[:-1])
            den_b += float(x[1:] @ x[1:])
        phi = num / math.sqrt(den_a * den_b) if den_a > 0 and den_b > 0 else 0.0
        return cls(sigma, float(min(max(phi, 0.0), 0.99)))

    def sample(self, rng: np.random.Generator, scenarios: int) -> np.ndarray:
        """S error trajectories (S x N) [GJ]."""
        S, N = int(scenarios), self.horizon
        z = rng.standard_normal((S, N))
        x = np.empty_like(z)
        x[:, 0] = z[:, 0]
        c = math.sqrt(1.0 - self.phi**2)
        for k in range(1, N):
            x[:, k] = self.phi * x[:, k - 1] + c * z[:, k]
        out: np.ndarray = self.sigma_gj * x
        return out


def forecast_residuals(
    forecast: Callable[[int], np.ndarray], actual_gj: ArrayLike, t: int, lookback: int = 52
) -> list[np.ndarray]:
    """The residuals actual - forecast of the forecasts made at periods max(0, t - lookback)..t-1, each
    over its leads whose actual demand is known at the start of period t (``forecast(k)`` the window
    made at k, ``actual_gj`` the actual demand; only its periods before t are read)."""
    actual = np.asarray(actual_gj, dtype=float)
    out = []
    for k in range(max(0, int(t) - int(lookback)), int(t)):
        f = np.asarray(forecast(k), dtype=float)
        n = min(f.size, int(t) - k)
        out.append(actual[k : k + n] - f[:n])
    return out


@dataclass
class _Joint:
    """The scenario problem as :meth:`agents.mpc.MpcController._run` sees one (problem, solver, u)."""

    problem: cp.Problem
    scip: ScipAdapter
    u: cp.Variable
    fixed: bool = False


@dataclass
class ScenarioPlan:
    """The last solve's per-scenario answer (diagnostics and tests)."""

    demand_gj: np.ndarray  # S x N
    plans: list[MpcPlan] = field(default_factory=list)


class ScenarioMpcController:
    """The scenario MPC (module doc): S copies of the deterministic MIQP with a shared first stage.

    Same interface as :class:`agents.mpc.MpcController` (``solve``, ``local_problem``,
    ``params``, ``horizon``, ``weights``) plus :meth:`new_period` / :meth:`set_errors` for the
    scenario draws. ``error_model`` (default: zero errors) gives the draws; ``seed`` with the
    period seeds them. Other keywords go to the deterministic controller it keeps (the
    fixed-mode QP, input checks and the plan's read-out).

    ``recourse_binary_steps``: the steps whose modes are binary in every scenario copy (the
    rest relaxed to [0, 1], as the deterministic MPC relaxes its steps from ``binary_steps``
    on). Default: 1 -- only the shared first stage, the one the plant applies, is binary; the
    later modes are predictions (binary recourse on the physical preset's 4 steps solves
    about 1.5 times as slowly at S = 10, docs/mpc.md). With S = 1 the default is the
    deterministic ``binary_steps``: one scenario is the deterministic problem.

    ``background_compile``: compile the S copies in a thread from construction on (the first
    solve's cvxpy compile takes seconds at S = 10); every solve of the first period passed to
    :meth:`new_period` is then the deterministic MPC's, and later solves wait for the compile.
    """

    def __init__(
        self,
        params: AtesParams,
        horizon: int | None = None,
        weights: CostWeights | None = None,
        *,
        scenarios: int = 10,
        epsilon: float = 0.25,
        beta: float = 0.1,
        error_model: ForecastErrorModel | None = None,
        seed: int = 0,
        recourse_binary_steps: int | None = None,
        background_compile: bool = False,
        **mpc_kwargs: Any,
    ) -> None:
        t0 = time.perf_counter()
        self.spec = ScenarioSpec(scenarios, epsilon, beta)
        if not isinstance(params, AtesParams):
            raise ConfigError("params", type(params).__name__, "an AtesParams instance")
        if params.mode_rule == "paper":
            raise ConfigError(
                "mpc.mode",
                "scenario",
                "'deterministic' with a preset whose mode_rule is 'paper' (paper2016)",
                "its (4c) forces the modes from each scenario's demand sign, so a shared first stage "
                "is infeasible whenever the scenarios disagree; use the 'physical' preset",
            )
        self.seed = am.require_int("seed", seed, 0)
        self.nominal = MpcController(params, horizon, weights, **mpc_kwargs)
        nom = self.nominal
        self.params, self.horizon, self.weights = nom.params, nom.horizon, nom.weights
        self.binary_steps, self.mip_gap, self.time_limit_s = nom.binary_steps, nom.mip_gap, nom.time_limit_s
        S, N = self.spec.scenarios, self.horizon
        self.error_model = ForecastErrorModel.zero(N) if error_model is None else error_model
        self._check_model(self.error_model)
        self.errors = np.zeros((S, N))
        if recourse_binary_steps is None:
            recourse_binary_steps = self.binary_steps if S == 1 else 1
        #: binary mode steps of every scenario copy (step 0 shared; the later ones are recourse)
        self.recourse_binary_steps = min(am.require_int("recourse_binary_steps", recourse_binary_steps, 1), N)
        self.parts = [
            _Problem(
                self.params,
                N,
                self.weights,
                fixed=False,
                n_binary=self.recourse_binary_steps,
                storing_guard=nom.storing_guard,
                year_periods=nom.year_periods,
            )
            for _ in range(S)
        ]
        first = self.parts[0]
        if S == 1:
            problem = first.problem  # exactly the deterministic problem
        else:
            cons = [c for part in self.parts for c in part.problem.constraints]
            for part in self.parts[1:]:
                cons += [part.u[0] == first.u[0], part.s_h[0] == first.s_h[0], part.s_n[0] == first.s_n[0]]
            # one cone for every scenario's squares (as agents.mpc: one sum_squares solves faster)
            objective = cp.sum_squares(cp.hstack([part.squares for part in self.parts]))
            linear = [part.linear for part in self.parts if part.linear is not None]
            for lin in linear:
                objective = objective + lin
            problem = cp.Problem(cp.Minimize(objective / (S * first.scale2)), cons)
        self._joint = _Joint(problem, ScipAdapter(persistent=True), first.u)
        self.last: ScenarioPlan | None = None
        #: background compile: the period of the first new_period (planned deterministically)
        self._period: int | None = None
        self._first_period: int | None = None
        self._compiler: threading.Thread | None = None
        if background_compile:
            self._compiler = threading.Thread(target=self._compile, name="scenario-mpc-compile", daemon=True)
            self._compiler.start()
        self.build_ms = (time.perf_counter() - t0) * 1e3

    # -- scenarios ----------------------------------------------------------------
    def _check_model(self, model: ForecastErrorModel) -> None:
        if not isinstance(model, ForecastErrorModel) or model.horizon != self.horizon:
            raise ConfigError("error_model", model, f"a ForecastErrorModel over the horizon of {self.horizon}")

    def new_period(self, period: int, error_model: ForecastErrorModel | None = None) -> np.ndarray:
        """Draw this period's S error trajectories (S x N) from ``error_model`` (kept for later
        periods; default the one held) with ``default_rng(SeedSequence([seed, period]))``."""
        k = am.require_int("period", period, 0)
        self._period = k
        if self._first_period is None:
            self._first_period = k
        if error_model is not None:
            self._check_model(error_model)
            self.error_model = error_model
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, k]))
        self.errors = self.error_model.sample(rng, self.spec.scenarios)
        return self.errors

    def set_errors(self, errors: ArrayLike) -> None:
        """Hand-made error trajectories (S x N) [GJ] for the next solves."""
        S, N = self.spec.scenarios, self.horizon
        e = require_finite_array("scenario errors_gj", np.asarray(errors, dtype=float).ravel(), S * N)
        self.errors = e.reshape(S, N)

    # -- solving ------------------------------------------------------------------
    def solve(
        self,
        q_s0_gj: float,
        demand_forecast_gj: ArrayLike,
        coupling: CouplingTerms | None = None,
        fixed_modes: tuple[ArrayLike, ArrayLike] | None = None,
        volume_cap: VolumeCap | None = None,
    ) -> MpcPlan:
        """The scenario MIQP over ``forecast + errors`` (see :meth:`agents.mpc.MpcController.solve`).

        With ``fixed_modes`` (the coordinator's fixed-binary finish) the deterministic
        fixed-mode QP on the forecast answers: the modes of every step are then given.
        """
        if fixed_modes is not None or self.compiling_period:
            return self.nominal.solve(q_s0_gj, demand_forecast_gj, coupling, fixed_modes, volume_cap)
        if self._compiler is not None:
            self._compiler.join()  # the compile started with the model (background_compile)
        t0 = time.perf_counter()
        nom, N, p = self.nominal, self.horizon, self.params
        q0 = require_finite_array("q_s0_gj", [q_s0_gj], 1)[0]
        d = require_finite_array("demand_forecast_gj", demand_forecast_gj, N)
        coup = nom._coupling_values(coupling)
        if volume_cap is not None and p.output_model != "flow":
            raise ConfigError("volume_cap", volume_cap, "None unless output_model = 'flow'")
        demand = d[None, :] + self.errors
        require_finite_array("scenario demand_gj", demand.ravel(), demand.size)
        for part, d_s in zip(self.parts, demand):
            nom._set_parameters(part, q0, d_s, coup, volume_cap)
        status, solver_status, solver_ms = nom._run(self._joint)  # type: ignore[arg-type]
        plans = [
            nom._extract(part, q0, d_s, status, solver_status, solver_ms, total=self._part_cost(part))
            for part, d_s in zip(self.parts, demand)
        ]
        self.last = ScenarioPlan(demand, plans)
        plan = self._expected(plans, q0, demand, float(self._joint.problem.value) * self.parts[0].scale2)
        plan.solve_ms = (time.perf_counter() - t0) * 1e3
        return plan

    def retarget(self, params: AtesParams) -> None:
        """Plan from now on with the storage model of ``params`` (another dT only; see
        :meth:`agents.mpc.MpcController.retarget`): the deterministic model and every scenario copy
        take its B as a parameter, nothing is compiled again."""
        self.nominal.retarget(params)
        self.params = self.nominal.params
        for part in self.parts:
            part.set_storage(self.params)

    def local_problem(self) -> LocalProblem:
        """The first scenario's copy of the last MIQP (its demand, the shared first stage's
        binaries) in standard form, for the coordinator's centralized mode and ADMM finish."""
        return export(self.parts[0], self.horizon, self.params)

    # -- internals ------------------------------------------------------------------
    @property
    def compiling_period(self) -> bool:
        """True in the first period of a model built with ``background_compile``: its plans are
        the deterministic MPC's while the S copies compile (whatever the compile's progress, so
        the plans never depend on the machine's speed)."""
        return self._compiler is not None and self._period is not None and self._period == self._first_period

    def _compile(self) -> None:
        """cvxpy's compile of the scenario problem (what its first solve does), into the
        problem's cache, on placeholder parameter values (the solves set their own)."""
        try:
            nom, N = self.nominal, self.horizon
            zero = np.zeros(N)
            for part in self.parts:
                nom._set_parameters(part, 0.0, zero, (0.0, zero), None)
            self._joint.problem.get_problem_data(solver=self._joint.scip)
        except Exception as exc:  # pragma: no cover - the first solve compiles again and reports it
            log.warning("scenario MPC: background compile failed (%s); the first solve compiles", exc)

    @staticmethod
    def _part_cost(part: _Problem) -> float:
        sq = np.asarray(part.squares.value, dtype=float)
        lin = 0.0 if part.linear is None else float(np.asarray(part.linear.value, dtype=float))
        return (float(sq @ sq) + lin) * part.scale2

    def _expected(self, plans: list[MpcPlan], q0: float, demand: np.ndarray, cost: float) -> MpcPlan:
        """The shared first stage, then the scenarios' mean."""
        p = self.params

        def mean(name: str) -> np.ndarray:
            return np.asarray(np.mean([getattr(x, name) for x in plans], axis=0))

        u = mean("u_m3_per_h")
        u[0] = plans[0].u_m3_per_h[0]
        s_h, s_n = mean("s_h"), mean("s_n")
        s_h[0], s_n[0] = plans[0].s_h[0], plans[0].s_n[0]
        q_th = mean("q_th_gj")
        d_mean = demand.mean(axis=0)
        return MpcPlan(
            u_m3_per_h=u,
            q_s_gj=am.simulate(q0, u, p),
            q_th_gj=q_th,
            s_h=s_h,
            s_n=s_n,
            energy_in_gj=am.aquifer_energy_gj(u, p),
            backup_gj=mean("backup_gj"),
            electricity_gj=mean("electricity_gj"),
            cost=cost,
            status=plans[0].status,
            solve_ms=math.nan,
            solver_ms=plans[0].solver_ms,
            local_cost=float(np.mean([x.local_cost for x in plans])),
            solver_status=plans[0].solver_status,
            demand_gj=d_mean,
        )
