"""A building's MPC models: which one a period needs, and the cache of the compiled ones.

The storage model depends on the doublets a building has and on the measured
temperature difference between its wells (B = rho_w c_w dT tau with dT
measured, rounded to :data:`DELTA_T_STEP_K`; docs/runtime.md). Which model a
period needs is a pure function of the building's state
(:func:`model_key_for`: the number of doublets and the dT). The doublets fix
the compiled problem's structure (flow and store bounds); the dT is one of its
parameters (:meth:`agents.mpc.MpcController.retarget`). :class:`BuildingModels`
therefore keeps the compiled cvxpy problems (and their SCIP models) of the last
:data:`MODEL_CACHE_SIZE` numbers of doublets, because building one costs far
more than solving it, and sets the period's dT on the kept one: a model is
rebuilt only when the number of doublets changes. A model dropped from the cache
and built again plans as the one kept would have (to the solver's tolerance),
so the cache changes memory and CPU, not a plan. The transitions
(:mod:`agents.building_step`) take the cache as an explicit input.
"""

from __future__ import annotations

import logging
from typing import Any

from agents.building_state import BuildingSetup, BuildingState, active_doublets, model_params
from agents.mpc import MpcController, retargetable
from agents.plant import measured_delta_t_k
from grid.errors import SolverError
from grid.protocol import messages as m

log = logging.getLogger(__name__)

__all__ = [
    "BuildingModels",
    "model_key_for",
    "select_model",
    "draw_scenarios",
    "with_problem",
    "DELTA_T_STEP_K",
    "MIN_MODEL_DELTA_T_K",
    "MODEL_CACHE_SIZE",
    "ERROR_MODEL_LOOKBACK_PERIODS",
]

#: The storage model's dT is the measured one rounded to this step [K] (a new B, not a new
#: model, at most when the wells' temperatures moved by about this much).
DELTA_T_STEP_K = 0.5
#: Smallest dT the storage model uses [K] (a B of zero would make the MPC's flow free).
MIN_MODEL_DELTA_T_K = 1.0
#: MPC models (one per number of doublets; the dT is a parameter of each) an agent keeps. Each costs about
#: 8 MB (its cvxpy problem and SCIP model) and about 60 ms of CPU to build and solve
#: first (measured); at 100 buildings a cache of 8 held up to 75 MB per building
#: (3.7 GB of the run's PSS after 23 weeks), while returning to a dropped model
#: costs one rebuild
MODEL_CACHE_SIZE = 2
#: ``mpc.mode = "scenario"``: the error model fits the residuals of the forecasts of the last this many periods
ERROR_MODEL_LOOKBACK_PERIODS = 52


class BuildingModels:
    """The compiled MPC models of one building, the most recently used last.

    With a ``fixed`` controller (tests, benchmarks) that one plans every
    period and no model is picked or built. Also keeps the scenario MPC's
    error model of the current period (the same in every round).
    """

    def __init__(self, fixed: Any = None) -> None:
        self.fixed = fixed
        #: the compiled models by number of doublets, each set to the dT it last planned with
        self.controllers: dict[int, Any] = {}
        self.error_model_of: tuple[int, Any] | None = None

    def controller(self, key: tuple[int, float] | None) -> Any:
        """The model of ``key`` = (doublets, dT) (the fixed controller if there is one; None for no
        key, or when the kept model of those doublets is set to another dT)."""
        if self.fixed is not None:
            return self.fixed
        if key is None:
            return None
        ctrl = self.controllers.get(key[0])
        return ctrl if ctrl is not None and ctrl.params.delta_t_aq_k == key[1] else None

    def use(self, setup: BuildingSetup, key: tuple[int, float]) -> tuple[Any, bool]:
        """The model of ``key`` = (doublets, dT), made the most recently used: the kept model of
        those doublets set to the dT, or one built if none is kept or its parameters differ in more
        than the dT (then True)."""
        n = key[0]
        params = model_params(setup, *key)
        kept = self.controllers.pop(n, None)
        if kept is not None and retargetable(kept.params, params):
            if kept.params != params:
                kept.retarget(params)
            self.controllers[n] = kept
            return kept, False
        self.controllers[n] = build_controller(setup, params)
        while len(self.controllers) > MODEL_CACHE_SIZE:  # drop the least recently used other model
            old = next(x for x in self.controllers if x != n)
            del self.controllers[old]
        return self.controllers[n], True


def build_controller(setup: BuildingSetup, params: Any) -> Any:
    """A new MPC for ``params``: the deterministic one, or with ``mpc.mode = "scenario"`` the scenario MPC."""
    sc = setup.scenario
    kwargs: dict[str, Any] = dict(
        horizon=sc.horizon,
        mip_gap=sc.mpc.mip_gap,
        time_limit_s=sc.mpc.time_limit_s,
        year_periods=setup.year_periods,
    )
    if sc.mpc.mode == "scenario":
        from agents.scenario_mpc import ScenarioMpcController, ScenarioSpec

        spec = ScenarioSpec.of(sc.mpc)
        return ScenarioMpcController(
            params,
            scenarios=spec.scenarios,
            epsilon=spec.epsilon,
            beta=spec.beta,
            seed=setup.scenario_seed,
            # its first period plans deterministically while the S copies compile (seconds)
            background_compile=True,
            **kwargs,
        )
    return MpcController(params, **kwargs)


def model_key_for(setup: BuildingSetup, state: BuildingState, k: int) -> tuple[int, float]:
    """The model period k needs: its active doublets and their measured dT, rounded to
    :data:`DELTA_T_STEP_K` within [:data:`MIN_MODEL_DELTA_T_K`, the injection temperatures' difference]
    (the preset's dT when the plant is not coupled or has no doublet)."""
    active = active_doublets(state, k)
    n = len(active)
    dt = setup.base_params.delta_t_aq_k
    if setup.coupled and n:
        warm_c, cold_c, amb_c = setup.temps_c
        heating = float(setup.forecast(min(k, len(setup.demand_gj) - setup.scenario.horizon))[0]) > 0
        measured = measured_delta_t_k(
            active,
            dict(state.well_temps_c),
            heating,
            warm_c,
            cold_c,
            amb_c,
            setup.scenario.buildings.free_cooling_limit_c,
        )
        dt = min(max(round(measured / DELTA_T_STEP_K) * DELTA_T_STEP_K, MIN_MODEL_DELTA_T_K), warm_c - cold_c)
    return (n, float(dt))


def select_model(setup: BuildingSetup, state: BuildingState, models: BuildingModels, k: int) -> BuildingState:
    """The state with period k's model in use: the kept model of its doublets set to its dT, or one
    built into ``models`` (counted in the totals' ``model_rebuilds``); unchanged with a fixed
    controller."""
    if models.fixed is not None:
        return state
    key = model_key_for(setup, state, k)
    if key == state.model_key and models.controller(key) is not None:
        return state
    ctrl, built = models.use(setup, key)
    totals = dict(state.totals)
    if built:
        totals["model_rebuilds"] += 1
    return state.replace(model_key=key, params=ctrl.params, totals=totals)


def draw_scenarios(setup: BuildingSetup, ctrl: Any, models: BuildingModels, k: int) -> None:
    """The scenario MPC's draws of period k (the same in every round): the error model fitted
    to the residuals of the building's own forecasts so far (none yet: zero errors)."""
    new_period = getattr(ctrl, "new_period", None)
    if new_period is None:
        return
    from agents.scenario_mpc import ForecastErrorModel, forecast_residuals

    if models.error_model_of is None or models.error_model_of[0] != k:
        res = forecast_residuals(setup.forecast, setup.demand_gj, k, ERROR_MODEL_LOOKBACK_PERIODS)
        models.error_model_of = (k, ForecastErrorModel.fit(res, setup.scenario.horizon))
    new_period(k, models.error_model_of[1])


def with_problem(ctrl: Any, plan: m.Plan, building_id: str) -> m.Plan:
    """The plan with the period's MIQP attached (standard form); unchanged if none can be made."""
    try:
        return plan.model_copy(update=dict(problem=ctrl.local_problem()))
    except (SolverError, ValueError) as exc:
        log.warning("%s: period %d: no local problem to ship (%s)", building_id, plan.period, exc)
        return plan
