"""What a building is for a run and what it carries from message to message.

:class:`BuildingSetup` is fixed for the run (its scenario, site, demand,
forecast and storage parameters); :class:`BuildingState` is what changes:
the measured store, its doublets and their yearly volumes, the wells'
temperatures, the adoption draws and permits, the plan of the current
period and the run's totals. The transitions (:mod:`agents.building_step`)
take a state and return a new one; the helpers here read them and change
nothing.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agents.ates_model import AtesParams, get_preset
from agents.building_demand import BuildingDemand, building_climatology, building_demand_detail
from agents.forecast import ForecastSpec, forecast_window
from agents.mpc import VolumeCap
from agents.plant import Doublet, check_injection_temps
from grid import physics
from grid.errors import require_finite_array
from grid.protocol import messages as m
from grid.protocol.scenario import BuildingSite, Scenario, periods_per_year

__all__ = [
    "BuildingSetup",
    "BuildingState",
    "initial_state",
    "active_doublets",
    "volume_left_m3",
    "roll_volume_year",
    "volume_cap",
    "model_params",
    "SCENARIO_STREAM",
    "ADOPTION_STREAM",
]

#: ``mpc.mode = "scenario"``: the scenario draws' stream of the scenario seed (per building, per period)
SCENARIO_STREAM = 0x5CE7
#: the adoption draws' stream of the scenario seed (one draw per building and period)
ADOPTION_STREAM = 0xAD07


@dataclass(frozen=True)
class BuildingSetup:
    """A building for the run: what its transitions read and never change.

    ``demand`` is the actual demand (what the plant serves) with its outdoor
    temperature and peak hours; ``climatology_gj`` what the forecasts other
    than ``perfect`` plan on (checked finite, so no NaN reaches a solver);
    ``coupled`` whether the plant works on the measured well temperatures (the
    ``flow`` output model); ``temps_c`` the warm and cold injection and the
    ambient temperature [°C].
    """

    scenario: Scenario
    site: BuildingSite
    building_id: str
    run_id: str
    keys: m.Keys
    base_params: AtesParams
    coupled: bool
    year_periods: int
    demand: BuildingDemand
    forecast_spec: ForecastSpec
    climatology_gj: np.ndarray | None
    temps_c: tuple[float, float, float]
    max_injection_temp_c: float
    #: mpc.mode = "scenario": the seed of the scenario draws (agents.scenario_mpc), on a stream of its
    #: own, so the adoption draws stay those of a deterministic run
    scenario_seed: int

    @classmethod
    def of(cls, scenario: Scenario, building_id: str, run_id: str) -> BuildingSetup:
        """The setup of building ``building_id`` in ``scenario`` (refuses injection temperatures above
        the limit: every flow the MPC plans injects at them, Dutch rules)."""
        site = scenario.site(building_id)
        base = get_preset(scenario.mpc.preset)
        spec = ForecastSpec.of(scenario.mpc)
        a = scenario.aquifer
        check_injection_temps(a.warm_injection_temp_c, a.cold_injection_temp_c, a.max_injection_temp_c)
        return cls(
            scenario=scenario,
            site=site,
            building_id=building_id,
            run_id=run_id,
            keys=m.Keys(run_id),
            base_params=base,
            coupled=base.output_model == "flow",
            year_periods=periods_per_year(scenario.period_h),
            demand=building_demand_detail(scenario, site),
            forecast_spec=spec,
            climatology_gj=None
            if spec.perfect
            else require_finite_array("climatology_gj", building_climatology(scenario, site)),
            temps_c=(a.warm_injection_temp_c, a.cold_injection_temp_c, a.ambient_temp_c),
            max_injection_temp_c=a.max_injection_temp_c,
            scenario_seed=int(
                np.random.SeedSequence([scenario.seed, SCENARIO_STREAM, site.index]).generate_state(1)[0]
            ),
        )

    @property
    def demand_gj(self) -> np.ndarray:
        """The actual demand per period [GJ] (> 0 heat)."""
        return self.demand.net_gj

    @property
    def own_keys(self) -> tuple[str, str, str]:
        """The keys of this building's round, decision and wells: its own (``security.per_building_keys``),
        or the broadcast ones every building receives."""
        k, bid = self.keys, self.building_id
        if self.scenario.security.per_building_keys:
            return k.round_of(bid), k.decision_of(bid), k.wells_of(bid)
        return k.round, k.decision, k.aquifer_state

    @property
    def subscriptions(self) -> tuple[str, ...]:
        """The keys this building receives on: the clock, its round, decision and wells (:attr:`own_keys`),
        the public decision summary (``security.per_building_keys``), the run's end and its permit replies."""
        k = self.keys
        rnd, dec, wells = self.own_keys
        public = (k.decision_summary,) if self.scenario.security.per_building_keys else ()
        return (k.clock, rnd, dec, *public, k.run_end, wells, k.permit_reply(self.building_id))

    def envelope(self, period: int) -> dict[str, Any]:
        """The envelope of a message this building sends about ``period``."""
        return dict(
            sender=self.building_id,
            run_id=self.run_id,
            period=period,
            sim_time_h=max(period, 0) * self.scenario.period_h,
        )

    def forecast(self, k: int) -> np.ndarray:
        """The demand forecast of periods k..k+N-1 made at the start of period k (``mpc.forecast``)."""
        return forecast_window(
            self.forecast_spec, k, self.scenario.horizon, actual_gj=self.demand_gj, climatology_gj=self.climatology_gj
        )

    def period_weather(self, k: int) -> dict[str, Any]:
        """Period k's outdoor temperature and peak hours for the Applied message (those the model has)."""
        out: dict[str, Any] = {}
        for name in ("outdoor_temp_c", "heat_peak_gj_per_h", "cool_peak_gj_per_h"):
            series = getattr(self.demand, name)
            if series is not None and k < len(series) and math.isfinite(float(series[k])):
                out[name] = float(series[k])
        return out


def _zero_totals() -> dict[str, float]:
    return dict(
        clamped_gj=0.0,
        unmet_gj=0.0,
        ground_energy_gj=0.0,
        model_rebuilds=0,
        clamped_volume_m3=0.0,
        forecast_error_gj=0.0,
        unplanned_backup_gj=0.0,
        injection_temp_violations=0.0,
    )


@dataclass(frozen=True)
class BuildingState:
    """What a building carries between messages (and, all but the plan and the staleness marks,
    across a restart in its checkpoint: :mod:`agents.building_checkpoint`).

    The mappings are never changed in place: a transition replaces them.
    """

    #: the stored energy measured after the last applied period [GJ]
    q_s_gj: float = 0.0
    #: the period whose clock the building last answered, and the last period it applied
    period: int = -1
    applied_through: int = -1
    doublets: tuple[Doublet, ...] = ()
    #: the storage year (52-period years from period 0) and the volume injected into each well in it [m³]
    volume_year: int = 0
    injected_m3: Mapping[str, float] = field(default_factory=dict)
    #: the wells' temperatures of the last aquifer report [°C]
    well_temps_c: Mapping[str, float] = field(default_factory=dict)
    #: the adoption draws' generator state (numpy PCG64, one draw per period)
    rng_state: Mapping[str, Any] = field(default_factory=dict)
    #: the last period begun (its draw made, its model picked)
    begun: int = -1
    request_no: int = 0
    #: (request_no, period asked) of the permit request waiting for its reply
    pending_request: tuple[int, int] | None = None
    denials: int = 0
    next_request_period: int = 0
    gave_up: bool = False
    permit_log: tuple[dict[str, Any], ...] = ()
    #: (backup + unmet, |demand|) per applied period [GJ]
    backup_history: tuple[tuple[float, float], ...] = ()
    totals: Mapping[str, float] = field(default_factory=_zero_totals)
    #: the plan of the current period (the last one sent)
    plan: m.Plan | None = None
    solve_failures: int = 0
    #: the MPC model in use (number of doublets, dT) and its parameters (agents.building_models)
    model_key: tuple[int, float] | None = None
    params: AtesParams | None = None
    #: the newest valid Clock's and Decision's periods seen (older clocks, rounds and decisions are stale)
    newest_clock: int = -1
    newest_decided: int = -1
    stale_skipped: int = 0

    def replace(self, **changes: Any) -> BuildingState:
        """This state with ``changes``."""
        return dataclasses.replace(self, **changes)

    @property
    def model_params(self) -> AtesParams:
        """The parameters of the model in use (set by :func:`initial_state`)."""
        if self.params is None:
            raise ValueError("a building state without its model's parameters")
        return self.params


def initial_state(setup: BuildingSetup) -> BuildingState:
    """A building at the start of the run: its preplaced doublet (the smaller of its existing wells'
    volumes, else the design volume), nothing stored, its adoption stream at its start."""
    site, b = setup.site, setup.scenario.buildings
    doublets = (
        (Doublet(site.warm_well_id, site.cold_well_id, 0, min(site.existing_volume_m3) or b.design_volume_m3),)
        if site.preplaced
        else ()
    )
    rng = np.random.default_rng(np.random.SeedSequence([setup.scenario.seed, ADOPTION_STREAM, site.index]))
    return BuildingState(doublets=doublets, rng_state=rng.bit_generator.state, params=setup.base_params)


def active_doublets(state: BuildingState, k: int) -> list[Doublet]:
    """The doublets that pump in period k."""
    return [d for d in state.doublets if d.active_from <= k]


def roll_volume_year(setup: BuildingSetup, state: BuildingState, k: int) -> BuildingState:
    """The state in period k's storage year: a new storage year starts every well's count afresh."""
    year = physics.storage_year(k, setup.year_periods)
    if year == state.volume_year:
        return state
    return state.replace(volume_year=year, injected_m3={})


def volume_left_m3(setup: BuildingSetup, state: BuildingState, k: int) -> dict[str, float]:
    """What each well of the active doublets may still take in period k's storage year [m³]."""
    injected = roll_volume_year(setup, state, k).injected_m3
    tol = setup.scenario.buildings.design_volume_tolerance
    out: dict[str, float] = {}
    for d in active_doublets(state, k):
        if d.volume_m3 is None:
            continue
        limit = physics.yearly_volume_limit_m3(d.volume_m3, tol)
        for well in (d.warm_well_id, d.cold_well_id):
            out[well] = max(limit - injected.get(well, 0.0), 0.0)
    return out


def volume_cap(setup: BuildingSetup, state: BuildingState, k: int) -> VolumeCap | None:
    """The MPC's :class:`agents.mpc.VolumeCap` of period k (None without limited doublets).

    The building's flow is split equally over its doublets, so the doublet
    with the least left bounds the building: n times that is what all its
    warm (cold) wells may still take together."""
    active = [d for d in active_doublets(state, k) if d.volume_m3 is not None]
    if not setup.coupled or not active or len(active) != len(active_doublets(state, k)):
        return None
    left = volume_left_m3(setup, state, k)
    n = len(active)
    tol = setup.scenario.buildings.design_volume_tolerance
    year = min(physics.yearly_volume_limit_m3(float(d.volume_m3 or 0.0), tol) for d in active)
    return VolumeCap(
        first_year_steps=setup.year_periods - k % setup.year_periods,
        warm_left_m3=n * min(left[d.warm_well_id] for d in active),
        cold_left_m3=n * min(left[d.cold_well_id] for d in active),
        year_m3=n * year,
    )


def model_params(setup: BuildingSetup, n: int, delta_t_k: float) -> AtesParams:
    """The storage model for n doublets at a measured dT (flow bounds, volumes and store scale
    with n; each well holds the scenario's design volume, ``buildings.design_volume_m3``)."""
    p = setup.base_params
    if not setup.coupled or n <= 0:
        return p
    volume = setup.scenario.buildings.design_volume_m3
    # the store's bounds are the preset's for its own well volume, scaled to the design volume
    scale = n * (volume / p.well_volume_m3 if p.well_volume_m3 else 1.0)
    return p.replace(
        u_min_m3_per_h=p.u_min_m3_per_h * n,
        u_max_m3_per_h=p.u_max_m3_per_h * n,
        q_min_gj=p.q_min_gj * scale,
        q_max_gj=p.q_max_gj * scale,
        well_volume_m3=volume * n,
        delta_t_aq_k=delta_t_k,
    )
