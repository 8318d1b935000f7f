"""One building as its own process: the agent side of the period cycle.

``python -m agents --id b03 --connect tcp/127.0.0.1:7447 --run-id RUN --scenario smoke``

The agent

* subscribes to the run's ``clock``, its own ``coord/round/<id>``,
  ``coord/decision/<id>`` and ``aquifer/wells/<id>``, the public
  ``coord/summary`` and ``coord/end`` (with ``security.per_building_keys =
  false`` the broadcast ``coord/round``, ``coord/decision`` and
  ``aquifer/state``, of which it reads its own part) and to the coordinator's
  liveliness token, then declares its own token ``ates/<run>/agents/<id>/alive``;
* on ``Clock`` (when it is in the agent set) solves its MPC over the horizon
  from its measured state and its demand forecast and publishes a ``Plan``
  (round 0);
* on its ``BuildingRound`` re-solves with the coordinator's coupling terms
  (``CouplingTerms(target, dual, rho)``) or, with ``fix_binaries``, with its
  last modes fixed, and publishes the plan with that round number;
* on its ``BuildingDecision`` applies its accepted first move (Algorithm 1, step 3),
  advances its state with the ATES model, and publishes ``Applied`` with the
  two well flows (see :func:`well_flows`);
* on ``RunEnd`` exits.

In a two-way coupled city (``[adoption]``) the building starts on its
conventional system and publishes a zero "conventional" plan each period;
at the start of every period it decides by its seeded economic rule
(:mod:`agents.adoption`) whether to ask the permit authority for a doublet
(``PermitRequest`` on ``permits/<id>/request``); a granted doublet pumps from
the reply's ``active_from_period`` and may inject the reply's yearly
``design_volume_m3`` (plus ``buildings.design_volume_tolerance``) into each
of its wells per storage year (the 52-period years from the run's start):
the MPC plans within what is left of it and the plant clamps at it. The
plant step (:mod:`agents.plant`) uses the well temperatures of the last
``AquiferState`` (the heat pump's COP follows the warm well's), and the MPC's
storage model is rebuilt for the doublets the building has and for the
measured temperature difference between its wells (B = rho_w c_w dT tau
with dT measured, rounded to :data:`DELTA_T_STEP_K`; see docs/runtime.md).

A solver failure inside the agent is a typed :class:`grid.errors.SolverError`
and gives the safe fallback plan (storing mode, zero flow, backup covers the
demand), reported in the plan's status.

Without a coordinator — its token disappears, or no clock arrives within
``coordination.coordinator_timeout_s`` — the agent says so (a ``Notice`` and
a log line) and goes on alone: each remaining period it solves its local MPC
(local constraints only), applies the first move and publishes ``Plan`` and
``Applied`` with ``local_only = true``, until the scenario's last period.
Local control is for a coordinator that is really gone: while the agent's
own link to the router is down (a router restart), for
:data:`RECONNECT_GRACE_S` after it came back, or while a liveliness query
still finds the coordinator's token, the agent waits instead; a router gone
for longer than ``coordinator_timeout_s`` does mean local control.

Rejoining (an agent that was paused, partitioned or cut off): the messages
that queued up meanwhile are read as one batch, and a ``Clock``, ``Round``
or ``Decision`` of a period older than the newest ``Clock`` in it, or a
``Clock`` or ``Round`` of a period whose ``Decision`` is in it, is skipped
(counted in ``stale_skipped``): the agent never plans or applies a period
that has passed. It answers the newest clock still open and announces the
rejoin with a ``Notice`` naming the periods it missed. An agent under local
control that sees a live coordinator's clock of a period it has not applied
yet leaves local control there (also with a ``Notice``).

This module imports numpy, cvxpy/SCIP (through :mod:`agents.mpc`), pydantic
and zenoh only: no flopy, no rerun, no mcap (measured: numpy, cvxpy, SCIP and zenoh import in about 1 s and 120 MB; flopy, mcap and rerun add 3 s and 140 MB).
"""

from __future__ import annotations

import logging
import math
import os
import queue
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from agents import demand as dm
from agents.adoption import PayBackInputs, expected_season_volumes_m3, payback_years, wants_doublet
from agents.ates_model import get_preset
from agents.demand import HOURS_PER_YEAR, PERIOD0_DAY_OF_YEAR
from agents.forecast import ForecastSpec, forecast_window, unforeseen_gj
from agents.mpc import CouplingTerms, MpcController, VolumeCap, stage_cost
from agents.plant import Doublet, apply_flow, check_injection_temps, injection_temp_violations, measured_delta_t_k
from agents.step import conventional_plan, plan_message, solve_plan
from grid import physics
from grid import weather as wx
from grid.errors import ConfigError, GridError, MessageError, SolverError, require_finite_array
from grid.protocol import messages as m
from grid.protocol import privacy
from grid.protocol.checks import MessageChecks
from grid.protocol.scenario import BuildingSite, Scenario, periods_per_year
from grid.runtime.bus import Bus, bus_connected, bus_link_losses
from grid.runtime.proc import StopFlag, read_stats, write_stats

if TYPE_CHECKING:  # pragma: no cover
    from grid.weather import HourlyWeather

log = logging.getLogger("agents.process")

#: Modules an agent process must not load (measured: numpy, cvxpy, SCIP and zenoh import in about 1 s and 120 MB; flopy, mcap and rerun add 3 s and 140 MB).
HEAVY_MODULES = frozenset({"flopy", "rerun", "mcap", "matplotlib"})

#: After the coordinator's token disappears, wait this long for its RunEnd [s].
COORD_GONE_GRACE_S = 0.5
#: After the router link came back, the tokens of the others take this long to reappear [s].
RECONNECT_GRACE_S = 5.0

#: The storage model's dT is the measured one rounded to this step [K] (a new model at most
#: when the wells' temperatures moved by about this much).
DELTA_T_STEP_K = 0.5
#: MPC models (one per number of doublets and dT step) an agent keeps. Each costs about
#: 8 MB (its cvxpy problem and SCIP model) and about 60 ms of CPU to build and solve
#: first (measured); at 100 buildings a cache of 8 held up to 75 MB per building
#: (3.7 GB of the run's PSS after 23 weeks), while returning to a dropped model
#: costs one rebuild
MODEL_CACHE_SIZE = 2
#: ``mpc.mode = "scenario"``: the scenario draws' stream of the scenario seed (per building, per period)
SCENARIO_STREAM = 0x5CE7
#: ... and the forecasts whose residuals fit the error model: those of the last this many periods
ERROR_MODEL_LOOKBACK_PERIODS = 52
#: Smallest dT the storage model uses [K] (a B of zero would make the MPC's flow free).
MIN_MODEL_DELTA_T_K = 1.0
#: A permit request unanswered this many periods is given up (and may be asked again).
PERMIT_TIMEOUT_PERIODS = 2


#: Version of the agent checkpoint file (``proc/agent-<id>.ckpt.json``); 2 added the doublets'
#: yearly volumes and the volume injected into each well this storage year (a version 1 file is
#: still read: its doublets get the scenario's design volume, its storage year counts start at 0).
CHECKPOINT_FORMAT = 2
CHECKPOINT_FORMATS_READ = (1, 2)


def checkpoint_path(stats_file: str | os.PathLike[str] | None) -> Path | None:
    """The checkpoint beside an agent's statistics file (``agent-b03.json`` -> ``agent-b03.ckpt.json``)."""
    if not stats_file:
        return None
    p = Path(stats_file)
    return p.with_name(p.stem + ".ckpt.json")


# --------------------------------------------------------------------------- pure helpers


def demand_series_gj(sc: Scenario, site: BuildingSite, weeks: int | None = None) -> np.ndarray:
    """The building's weekly demand for the run plus one horizon [GJ/week].

    Seeded: the weather series from the scenario seed (one climate for the
    area), the building's noise from its own seed, its size from its
    ``demand_scale``. This is the actual demand the plant serves; the MPC
    plans on it only with ``mpc.forecast = "perfect"`` (as the paper assumes
    the demand known a priori), else on a forecast (:mod:`agents.forecast`).
    """
    return building_demand(sc, site, weeks)[0]


@dataclass(frozen=True)
class BuildingDemand:
    """A building's demand series for the run (one entry per period unless said).

    ``net_gj`` the signed demand the plant serves (> 0 heat); ``hourly_net_gj``
    (periods x period_h) its hours with the standard-profile model, else None;
    ``outdoor_temp_c`` the period's mean outdoor temperature of the weather the
    model runs on (the degree-day model's synthetic weekly series, the measured
    weather's period means; None for the paper's profile, which has no weather);
    ``heat_peak_gj_per_h`` / ``cool_peak_gj_per_h`` the period's peak hour of
    heating / cooling (standard profiles only, else None).
    """

    net_gj: np.ndarray
    hourly_net_gj: np.ndarray | None = None
    outdoor_temp_c: np.ndarray | None = None
    heat_peak_gj_per_h: np.ndarray | None = None
    cool_peak_gj_per_h: np.ndarray | None = None


def building_demand(sc: Scenario, site: BuildingSite, weeks: int | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """The building's demand per period [GJ] and, for the standard-profile model, its hours [GJ/h].

    The second item is None for the degree-day and paper models (no hourly
    series); with ``demand.model = "standard_profiles"`` it is the
    (periods x period_h) hourly net demand the plant takes the peak share
    from (docs/demand.md).
    """
    out = building_demand_detail(sc, site, weeks)
    return out.net_gj, out.hourly_net_gj


def building_demand_detail(sc: Scenario, site: BuildingSite, weeks: int | None = None) -> BuildingDemand:
    """The building's demand with its outdoor temperature and peak hours (:class:`BuildingDemand`)."""
    d = sc.demand
    n = weeks if weeks is not None else sc.periods + sc.horizon + 1
    s = site.demand_scale
    if d.model == "paper":
        return BuildingDemand(
            dm.paper_profile(
                n, start_week=d.start_week, heat_peak_gj=d.heat_peak_gj * s, surplus_peak_gj=d.surplus_peak_gj * s
            )
        )
    if d.model == "standard_profiles":
        period_h = int(round(sc.period_h))
        weather = scenario_weather(sc, n)
        out = dm.standard_profile_demand(
            weather,
            sc.building_type(site),
            d.annual_heat_gj * s,
            periods=n,
            period_h=period_h,
            start_week=d.start_week,
            noise_rel=d.noise_rel,
            seed=site.seed,
            annual_cool_gj=site.annual_cool_gj,
        )
        return BuildingDemand(
            out.net_gj,
            out.hourly_net_gj,
            dm.period_outdoor_temp_c(weather, periods=n, period_h=period_h, start_week=d.start_week),
            out.heat_peak_gj_per_h,
            out.cool_peak_gj_per_h,
        )
    temp = dm.synthetic_outdoor_temperature_c(
        n + d.start_week,
        mean_c=d.weather_mean_c,
        amplitude_k=d.weather_amplitude_k,
        noise_k=d.weather_noise_k,
        seed=sc.seed,
    )[d.start_week :]
    return BuildingDemand(
        dm.degree_day_demand(
            temp,
            heat_gj_per_kd=d.heat_gj_per_kd * s,
            cool_gj_per_kd=d.cool_gj_per_kd * s,
            heating_base_c=d.heating_base_c,
            cooling_base_c=d.cooling_base_c,
            noise_rel=d.noise_rel,
            seed=site.seed,
        ),
        outdoor_temp_c=np.asarray(temp, dtype=float),
    )


#: generated weather years the standard-profile climatology averages besides the measured ones (docs/demand.md)
CLIMATOLOGY_YEARS = 8
#: the climatology's weather years come from their own stream of the scenario seed (never the run's weather)
_CLIMATOLOGY_STREAM = 0xC11A


def building_climatology(sc: Scenario, site: BuildingSite, weeks: int | None = None) -> np.ndarray:
    """The building's expected demand per period [GJ], what ``mpc.forecast`` = "climatology" / "blend" plan on.

    Degree days: the expected degree days of the synthetic weather's mean
    seasonal cycle with its noise (:func:`agents.demand.expected_degree_day_demand`).
    Standard profiles: the noise-free demand averaged over the measured
    weather years and :data:`CLIMATOLOGY_YEARS` generated ones drawn from
    their own stream of the seed (:func:`agents.demand.standard_profile_climatology`).
    The paper's profile has no weather: its climatology is the profile.
    Scaled by the building's ``demand_scale``, as its demand.
    """
    d = sc.demand
    n = weeks if weeks is not None else sc.periods + sc.horizon + 1
    s = site.demand_scale
    if d.model == "paper":
        return building_demand(sc, site, n)[0]
    if d.model == "standard_profiles":
        w = sc.weather
        measured = measured_weather(sc)
        seed = int(np.random.SeedSequence([sc.seed, _CLIMATOLOGY_STREAM]).generate_state(1)[0])
        years = wx.extend_years(
            measured, measured.years + CLIMATOLOGY_YEARS, seed, block_days=w.block_days, shift_days=w.shift_days
        )
        return dm.standard_profile_climatology(
            years,
            sc.building_type(site),
            d.annual_heat_gj * s,
            periods=n,
            period_h=int(round(sc.period_h)),
            start_week=d.start_week,
            annual_cool_gj=site.annual_cool_gj,
        )
    return dm.expected_degree_day_demand(
        n,
        start_week=d.start_week,
        mean_c=d.weather_mean_c,
        amplitude_k=d.weather_amplitude_k,
        noise_k=d.weather_noise_k,
        heat_gj_per_kd=d.heat_gj_per_kd * s,
        cool_gj_per_kd=d.cool_gj_per_kd * s,
        heating_base_c=d.heating_base_c,
        cooling_base_c=d.cooling_base_c,
    )


def measured_weather(sc: Scenario) -> HourlyWeather:
    """The scenario's measured hourly weather: the TRY2010 of ``weather.region`` or the CSV file."""
    w = sc.weather
    return wx.read_try2010(w.region) if w.source == "try2010" else wx.read_weather_csv(w.csv_file)


def scenario_weather(sc: Scenario, periods: int) -> HourlyWeather:
    """The area's hourly weather for ``periods`` periods: the measured years, then generated ones (seeded)."""
    w = sc.weather
    measured = measured_weather(sc)
    end_h = 24 * PERIOD0_DAY_OF_YEAR + physics.HOURS_PER_WEEK * sc.demand.start_week + periods * int(round(sc.period_h))
    years = max(measured.years, -(-end_h // HOURS_PER_YEAR))
    return wx.extend_years(measured, years, sc.seed, block_days=w.block_days, shift_days=w.shift_days)


def well_flows(
    site: BuildingSite, u_m3_per_h: float, warm_temp_c: float, cold_temp_c: float, ambient_temp_c: float
) -> list[m.WellFlow]:
    """The doublet's two well flows for a pump flow u (docs/runtime.md).

    u > 0 (charging): the cold well extracts |u| and the warm well injects
    |u| at ``warm_temp_c``; u < 0 the reverse, the cold well injecting at
    ``cold_temp_c``. An extracting well's ``inj_temp_c`` is not used by the
    aquifer; it is set to the ambient temperature.
    """
    u = float(u_m3_per_h)
    warm = m.WellFlow(
        well_id=site.warm_well_id, kind="warm", flow_m3_per_h=u, inj_temp_c=warm_temp_c if u > 0 else ambient_temp_c
    )
    cold = m.WellFlow(
        well_id=site.cold_well_id, kind="cold", flow_m3_per_h=-u, inj_temp_c=cold_temp_c if u < 0 else ambient_temp_c
    )
    return [warm, cold]


def _medians(rows: list[tuple[float, float, float]]) -> dict[str, float] | None:
    if not rows:
        return None
    a = np.median(np.asarray(rows), axis=0)
    return {
        "queue_ms": round(float(a[0]), 3),
        "outside_solver_ms": round(float(a[1]), 3),
        "publish_ms": round(float(a[2]), 3),
    }


# --------------------------------------------------------------------------- the agent


class BuildingAgent:
    """The agent's logic on a :class:`grid.runtime.bus.Bus` (Zenoh or in-process)."""

    def __init__(
        self,
        bus: Bus,
        scenario: Scenario,
        building_id: str,
        run_id: str,
        *,
        controller: Any = None,
        stats_file: str | None = None,
    ) -> None:
        self.bus = bus
        self.sc = scenario
        self.site = scenario.site(building_id)
        self.id = building_id
        self.run_id = run_id
        self.keys = m.Keys(run_id)
        self.base_params = get_preset(scenario.mpc.preset)
        self.params = self.base_params
        #: two-way coupling: the flow output model's plant uses the measured well temperatures
        self.coupled = self.base_params.output_model == "flow"
        b = scenario.buildings
        self.doublets: list[Doublet] = (
            [
                Doublet(
                    self.site.warm_well_id,
                    self.site.cold_well_id,
                    0,
                    min(self.site.existing_volume_m3) or b.design_volume_m3,
                )
            ]
            if self.site.preplaced
            else []
        )
        #: the storage year (52-period years from period 0) and the volume injected into each well in it [m³]
        self.year_periods = periods_per_year(scenario.period_h)
        self.volume_year = 0
        self.injected_m3: dict[str, float] = {}
        self.well_temps_c: dict[str, float] = {}
        self._controllers: dict[tuple[int, float], Any] = {}
        self._fixed_controller = controller is not None
        self.model_key: tuple[int, float] | None = None
        self.ctrl = controller

        #: the actual demand (what the plant serves) and the forecast the MPC plans on (docs/demand.md)
        detail = building_demand_detail(scenario, self.site)
        self.demand, self.demand_hourly = detail.net_gj, detail.hourly_net_gj
        #: the period's outdoor temperature and peak hours, carried on Applied for the views (None: not modelled)
        self.demand_detail = detail
        self.forecast_spec = ForecastSpec.of(scenario.mpc)
        #: checked once here, so a forecast made from it is finite (no NaN reaches a solver)
        self.climatology = (
            None
            if self.forecast_spec.perfect
            else require_finite_array("climatology_gj", building_climatology(scenario, self.site))
        )
        self.stats_file = stats_file
        self.events: queue.Queue = queue.Queue()
        self.q_s_gj = 0.0
        self.period = -1  # the period whose clock we last answered
        self.applied_through = -1  # last period we applied
        self.plan: m.Plan | None = None
        self.last_mpc = None
        self.coord_seen = False
        self.coord_alive = False
        self.local_mode = False
        self.local_reason = ""
        self.ended = False
        self.dropped_invalid: dict[str, int] = {}
        self.checks = MessageChecks(scenario, run_id)
        #: an early RunEnd (fewer periods than the scenario's) ends the agent only once the coordinator is gone
        self.end_pending: m.RunEnd | None = None
        self.solve_failures = 0
        self.last_coord_msg = time.monotonic()
        #: the newest valid Clock's period seen (older clocks, rounds and decisions are stale)
        self.newest_clock = -1
        #: the newest valid Decision's period seen in a batch (its clock and rounds have passed)
        self.newest_decided = -1
        self.stale_skipped = 0
        #: router-link losses when the message being handled arrived (stamped on receipt)
        self._losses_at_receipt = 0
        self.rejoins: list[dict[str, Any]] = []
        self._link_up_since: float | None = time.monotonic()
        self._losses_seen = 0
        self.timing: list[tuple[float, float, float]] = []
        a = scenario.aquifer
        self.temps = (a.warm_injection_temp_c, a.cold_injection_temp_c, a.ambient_temp_c)
        #: every flow the MPC plans injects at these temperatures: refused above the limit (Dutch rules)

        self.max_injection_temp_c = a.max_injection_temp_c
        check_injection_temps(a.warm_injection_temp_c, a.cold_injection_temp_c, a.max_injection_temp_c)
        # adoption and permits
        self.rng = np.random.default_rng(np.random.SeedSequence([scenario.seed, 0xAD07, self.site.index]))
        #: mpc.mode = "scenario": the seed of the scenario draws (agents.scenario_mpc), from the scenario's
        #: seed on a stream of its own, so the adoption draws above stay those of a deterministic run
        self.scenario_seed = int(
            np.random.SeedSequence([scenario.seed, SCENARIO_STREAM, self.site.index]).generate_state(1)[0]
        )
        self._error_model_of: tuple[int, Any] | None = None
        self._begun = -1
        self.request_no = 0
        self.pending_request: tuple[int, int] | None = None  # (request_no, period asked)
        self.denials = 0
        self.next_request_period = 0
        self.gave_up = False
        self.permit_log: list[dict[str, Any]] = []
        self.backup_history: list[tuple[float, float]] = []  # (backup + unmet, |demand|) per applied period
        self.totals = dict(
            clamped_gj=0.0,
            unmet_gj=0.0,
            ground_energy_gj=0.0,
            model_rebuilds=0,
            clamped_volume_m3=0.0,
            forecast_error_gj=0.0,
            unplanned_backup_gj=0.0,
            injection_temp_violations=0.0,
        )
        #: the building's state after its last applied period, beside the statistics file
        self.checkpoint_file = checkpoint_path(stats_file)
        self.resumed_from: int | None = None
        self._restore()
        self._update_model(max(self.applied_through + 1, 0))

    # -- the building's state across a restart
    def _state(self) -> dict[str, Any]:
        """What the building carries from period to period (all JSON)."""
        bitgen = self.rng.bit_generator.state
        return dict(
            format=CHECKPOINT_FORMAT,
            run_id=self.run_id,
            agent_id=self.id,
            applied_through=self.applied_through,
            q_s_gj=self.q_s_gj,
            doublets=[[d.warm_well_id, d.cold_well_id, d.active_from, d.volume_m3] for d in self.doublets],
            volume_year=self.volume_year,
            injected_m3=self.injected_m3,
            well_temps_c=self.well_temps_c,
            rng=bitgen,
            begun=self._begun,
            request_no=self.request_no,
            pending_request=list(self.pending_request) if self.pending_request else None,
            denials=self.denials,
            next_request_period=self.next_request_period,
            gave_up=self.gave_up,
            permit_log=self.permit_log,
            backup_history=[list(x) for x in self.backup_history],
            totals=self.totals,
        )

    def _save_checkpoint(self) -> None:
        if self.checkpoint_file is not None:
            write_stats(self.checkpoint_file, self._state())

    def _restore(self) -> None:
        """A restarted agent (``python -m agents --id ...`` again, same run and statistics file)
        resumes its building's state from the checkpoint of its last applied period."""
        path = self.checkpoint_file
        st = read_stats(path) if path is not None and path.exists() else None
        if not st:
            return
        if (
            st.get("format") not in CHECKPOINT_FORMATS_READ
            or st.get("run_id") != self.run_id
            or st.get("agent_id") != self.id
        ):
            log.warning("%s: checkpoint %s is of another run or building; starting fresh", self.id, path)
            return
        if st.get("applied_through") == self.sc.periods - 1:  # that run finished: a new run under the same id
            log.info("%s: checkpoint %s is of a finished run; starting fresh", self.id, path)
            return
        try:
            self.applied_through = int(st["applied_through"])
            self.q_s_gj = float(st["q_s_gj"])
            design = self.sc.buildings.design_volume_m3
            self.doublets = []
            for w, c, k, *v in st["doublets"]:
                volume = (None if v[0] is None else float(v[0])) if v else design
                self.doublets.append(Doublet(str(w), str(c), int(k), volume))
            self.volume_year = int(st.get("volume_year", 0))
            self.injected_m3 = {str(k): float(v) for k, v in st.get("injected_m3", {}).items()}
            self.well_temps_c = {str(k): float(v) for k, v in st["well_temps_c"].items()}
            self.rng.bit_generator.state = st["rng"]
            self._begun = int(st["begun"])
            self.request_no = int(st["request_no"])
            pending = st["pending_request"]
            self.pending_request = (int(pending[0]), int(pending[1])) if pending else None
            self.denials = int(st["denials"])
            self.next_request_period = int(st["next_request_period"])
            self.gave_up = bool(st["gave_up"])
            self.permit_log = list(st["permit_log"])
            self.backup_history = [(float(a), float(b)) for a, b in st["backup_history"]]
            self.totals.update({k: float(v) for k, v in st["totals"].items()})
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError("checkpoint", str(path), f"a readable agent checkpoint ({exc})") from None
        if not np.isfinite(self.q_s_gj):
            raise ConfigError("checkpoint q_s_gj", self.q_s_gj, "a finite number")
        self.period = self.applied_through
        self.resumed_from = self.applied_through
        log.info("%s: resumes after period %d from %s", self.id, self.applied_through, path)

    # -- the building's systems
    def active_doublets(self, k: int) -> list:
        return [d for d in self.doublets if d.active_from <= k]

    def _model_params(self, n: int, delta_t_k: float):
        """The storage model for n doublets at a measured dT (flow bounds, volumes and store scale
        with n; each well holds the scenario's design volume, ``buildings.design_volume_m3``)."""
        p = self.base_params
        if not self.coupled or n <= 0:
            return p
        volume = self.sc.buildings.design_volume_m3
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

    # -- the permits' yearly volumes
    def _volume_year(self, k: int) -> None:
        """A new storage year starts every well's count afresh."""
        year = physics.storage_year(k, self.year_periods)
        if year != self.volume_year:
            self.volume_year = year
            self.injected_m3 = {}

    def volume_left_m3(self, k: int) -> dict[str, float]:
        """What each well of the active doublets may still take in period k's storage year [m³]."""
        self._volume_year(k)
        tol = self.sc.buildings.design_volume_tolerance
        out: dict[str, float] = {}
        for d in self.active_doublets(k):
            if d.volume_m3 is None:
                continue
            limit = physics.yearly_volume_limit_m3(d.volume_m3, tol)
            for well in (d.warm_well_id, d.cold_well_id):
                out[well] = max(limit - self.injected_m3.get(well, 0.0), 0.0)
        return out

    def volume_cap(self, k: int):
        """The MPC's :class:`agents.mpc.VolumeCap` of period k (None without limited doublets).

        The building's flow is split equally over its doublets, so the doublet
        with the least left bounds the building: n times that is what all its
        warm (cold) wells may still take together."""
        active = [d for d in self.active_doublets(k) if d.volume_m3 is not None]
        if not self.coupled or not active or len(active) != len(self.active_doublets(k)):
            return None
        left = self.volume_left_m3(k)
        n = len(active)
        tol = self.sc.buildings.design_volume_tolerance
        year = min(physics.yearly_volume_limit_m3(float(d.volume_m3 or 0.0), tol) for d in active)
        return VolumeCap(
            first_year_steps=self.year_periods - k % self.year_periods,
            warm_left_m3=n * min(left[d.warm_well_id] for d in active),
            cold_left_m3=n * min(left[d.cold_well_id] for d in active),
            year_m3=n * year,
        )

    def _update_model(self, k: int) -> None:
        """Pick (or build) the MPC for the active doublets and the measured dT of period k."""
        if self._fixed_controller:
            return

        active = self.active_doublets(k)
        n = len(active)
        dt = self.base_params.delta_t_aq_k
        if self.coupled and n:
            warm_c, cold_c, amb_c = self.temps
            heating = float(self.forecast(min(k, len(self.demand) - self.sc.horizon))[0]) > 0
            measured = measured_delta_t_k(
                active, self.well_temps_c, heating, warm_c, cold_c, amb_c, self.sc.buildings.free_cooling_limit_c
            )
            dt = min(max(round(measured / DELTA_T_STEP_K) * DELTA_T_STEP_K, MIN_MODEL_DELTA_T_K), warm_c - cold_c)
        key = (n, float(dt))
        if key == self.model_key and self.ctrl is not None:
            return
        if key not in self._controllers:
            params = self._model_params(n, dt)
            kwargs: dict[str, Any] = dict(
                horizon=self.sc.horizon,
                mip_gap=self.sc.mpc.mip_gap,
                time_limit_s=self.sc.mpc.time_limit_s,
                year_periods=self.year_periods,
            )
            if self.sc.mpc.mode == "scenario":
                from agents.scenario_mpc import ScenarioMpcController, ScenarioSpec

                spec = ScenarioSpec.of(self.sc.mpc)
                self._controllers[key] = ScenarioMpcController(
                    params,
                    scenarios=spec.scenarios,
                    epsilon=spec.epsilon,
                    beta=spec.beta,
                    seed=self.scenario_seed,
                    # its first period plans deterministically while the S copies compile (seconds)
                    background_compile=True,
                    **kwargs,
                )
            else:
                self._controllers[key] = MpcController(params, **kwargs)
            self.totals["model_rebuilds"] += 1
            while len(self._controllers) > MODEL_CACHE_SIZE:  # drop the least recently used other model
                old = next(x for x in self._controllers if x != key)
                del self._controllers[old]
        else:  # most recently used last
            self._controllers[key] = self._controllers.pop(key)
        self.model_key = key
        self.ctrl = self._controllers[key]
        self.params = self.ctrl.params

    def begin_period(self, k: int) -> None:
        """Once per period before planning: built doublets join, the model follows the measured
        temperatures, and the building decides whether to ask for a (further) doublet."""
        if k <= self._begun:
            return
        self._begun = k
        draw = float(self.rng.random())  # one draw every period keeps the seeded stream aligned
        self._update_model(k)
        ad = self.sc.adoption
        if not ad.enabled or self.gave_up:
            return
        if self.pending_request is not None:
            if k - self.pending_request[1] < PERMIT_TIMEOUT_PERIODS:
                return
            log.warning("%s: permit request %d unanswered; giving it up", self.id, self.pending_request[0])
            self.pending_request = None
        if k < ad.first_period or k < self.next_request_period or len(self.doublets) >= ad.max_doublets:
            return

        b, g = self.sc.buildings, self.sc.ghg
        warm_c, cold_c, _ = self.temps
        inputs = PayBackInputs(
            ad.capex_eur_per_doublet,
            ad.gas_price_eur_per_gj,
            ad.electricity_price_eur_per_gj,
            g.boiler_efficiency,
            g.chiller_eer,
            b.design_volume_m3,
            ad.max_payback_years,
        )
        # the investment rule looks at the demand year ahead whatever the MPC's forecast (mpc.forecast is
        # the operation's foresight; the same adoption draws keep runs of different forecasts comparable)
        year = self.demand[k : k + 52]
        payback = payback_years(year, len(self.doublets) + 1, self.base_params, inputs, warm_c - cold_c)
        share = None
        W = ad.expand_window_periods
        if self.doublets and all(k - d.active_from >= W for d in self.doublets) and len(self.backup_history) >= W:
            recent = self.backup_history[-W:]
            need = sum(x[1] for x in recent)
            share = sum(x[0] for x in recent) / need if need > 0 else 0.0
        if wants_doublet(
            draw=draw,
            hazard=ad.hazard_per_period,
            payback=payback,
            max_payback_years=ad.max_payback_years,
            backup_share=share,
            expand_backup_share=ad.expand_backup_share,
            has_doublets=bool(self.doublets),
        ):
            storage_m3, recovery_m3 = expected_season_volumes_m3(
                year,
                len(self.doublets) + 1,
                self.base_params,
                physics.yearly_volume_limit_m3(b.design_volume_m3, b.design_volume_tolerance),
                warm_c - cold_c,
            )
            req = m.PermitRequest(
                **self._env(k),
                agent_id=self.id,
                request_no=self.request_no,
                design_volume_m3=b.design_volume_m3,
                storage_volume_m3=round(storage_m3, 1),
                recovery_volume_m3=round(recovery_m3, 1),
            )
            self.pending_request = (self.request_no, k)
            self.request_no += 1
            self.permit_log.append(
                dict(
                    period=k,
                    request_no=req.request_no,
                    payback_years=round(payback, 2),
                    backup_share=None if share is None else round(share, 3),
                )
            )
            self.bus.publish(self.keys.permit_request(self.id), req)
            log.info(
                "%s: asks for doublet %d in period %d (payback %.1f years)", self.id, len(self.doublets) + 1, k, payback
            )

    def on_permit_reply(self, rep: m.PermitReply) -> None:
        if self.pending_request is None or rep.request_no != self.pending_request[0]:
            log.warning("%s: permit reply to request %d not pending; ignored", self.id, rep.request_no)
            return
        k = max(self._begun, 0)
        self.pending_request = None
        entry = dict(request_no=rep.request_no, period=rep.period, granted=rep.granted, reason=rep.reason)
        if rep.granted and rep.warm_well_id and rep.cold_well_id:
            # the permit's yearly volume per well (an authority that names none: the design volume asked for)
            volume = rep.design_volume_m3 or self.sc.buildings.design_volume_m3
            self.doublets.append(Doublet(rep.warm_well_id, rep.cold_well_id, rep.active_from_period, volume))
            entry["active_from_period"] = rep.active_from_period
            entry["design_volume_m3"] = volume
            log.info(
                "%s: doublet %s/%s granted, pumps from period %d",
                self.id,
                rep.warm_well_id,
                rep.cold_well_id,
                rep.active_from_period,
            )
        else:
            self.denials += 1
            self.next_request_period = k + self.sc.adoption.retry_after_periods
            if self.denials >= self.sc.adoption.max_denials:
                self.gave_up = True
            log.info("%s: permit denied (%s)%s", self.id, rep.reason, "; gives up" if self.gave_up else "")
        self.permit_log.append(entry)

    # -- transport
    def _on_sample(self, key: str, payload: bytes) -> None:
        # stamped with the router-link losses so far: a message that arrived before a loss may be
        # all that made it through of its period (see _clock_is_current)
        self.events.put(("msg", key, payload, bus_link_losses(self.bus)))
        self._t_recv = time.perf_counter()

    def _on_coord_live(self, key: str, alive: bool) -> None:
        self.events.put(("coord", key, alive, bus_link_losses(self.bus)))

    @property
    def own_keys(self) -> tuple[str, str, str]:
        """The keys of this building's round, decision and wells: its own (``security.per_building_keys``),
        or the broadcast ones every building receives."""
        k = self.keys
        if self.sc.security.per_building_keys:
            return k.round_of(self.id), k.decision_of(self.id), k.wells_of(self.id)
        return k.round, k.decision, k.aquifer_state

    def attach(self) -> None:
        k = self.keys
        rnd, dec, wells = self.own_keys
        public = (k.decision_summary,) if self.sc.security.per_building_keys else ()
        for kx in (k.clock, rnd, dec, *public, k.run_end, wells, k.permit_reply(self.id)):
            self.bus.subscribe(kx, self._on_sample)
        self.bus.subscribe_liveliness(k.service_alive("coord"), self._on_coord_live)
        self.bus.declare_token(k.alive(self.id))

    def _env(self, period: int) -> dict[str, Any]:
        return dict(sender=self.id, run_id=self.run_id, period=period, sim_time_h=max(period, 0) * self.sc.period_h)

    def forecast(self, k: int) -> np.ndarray:
        """The demand forecast of periods k..k+N-1 made at the start of period k (``mpc.forecast``)."""
        return forecast_window(
            self.forecast_spec, k, self.sc.horizon, actual_gj=self.demand, climatology_gj=self.climatology
        )

    # -- solving
    def solve(self, k: int, rnd: int, coupling=None, fixed_modes=None, want_problem: bool = False) -> m.Plan:
        """Solve and build the plan; with ``want_problem`` the plan carries the
        period's MIQP in standard form (binaries of the last MIQP answer)."""
        d = self.forecast(k)
        if self.coupled and not self.active_doublets(k):
            res = conventional_plan(self.q_s_gj, self.sc.horizon, self.base_params.loss_a)
            self.plan = plan_message(res, self._env(k), self.id, rnd, d, self.base_params.loss_a)
            return self.plan
        self._draw_scenarios(k)
        res = solve_plan(
            self.ctrl,
            self.q_s_gj,
            d,
            coupling=coupling,
            fixed_modes=fixed_modes,
            volume_cap=None if self._fixed_controller else self.volume_cap(k),
            label=f"{self.id}: period {k} round {rnd}",
        )
        if res.failed:
            self.solve_failures += 1
        plan = plan_message(res, self._env(k), self.id, rnd, d, self.params.loss_a)
        if want_problem:
            plan = self._with_problem(plan)
        self.plan = plan
        return plan

    def _draw_scenarios(self, k: int) -> None:
        """The scenario MPC's draws of period k (the same in every round): the error model fitted
        to the residuals of the building's own forecasts so far (none yet: zero errors)."""
        new_period = getattr(self.ctrl, "new_period", None)
        if new_period is None:
            return
        from agents.scenario_mpc import ForecastErrorModel, forecast_residuals

        if self._error_model_of is None or self._error_model_of[0] != k:
            res = forecast_residuals(self.forecast, self.demand, k, ERROR_MODEL_LOOKBACK_PERIODS)
            self._error_model_of = (k, ForecastErrorModel.fit(res, self.sc.horizon))
        new_period(k, self._error_model_of[1])

    def _with_problem(self, plan: m.Plan) -> m.Plan:
        """The plan with the period's MIQP attached (standard form); unchanged if none can be made."""
        try:
            return plan.model_copy(update=dict(problem=self.ctrl.local_problem()))
        except (SolverError, ValueError) as exc:
            log.warning("%s: period %d: no local problem to ship (%s)", self.id, plan.period, exc)
            return plan

    def apply(self, k: int, u: float, local_only: bool) -> m.Applied:
        plan = self.plan if self.plan is not None and self.plan.period == k else None
        s_h = plan.s_h[0] if plan else 0
        s_n = plan.s_n[0] if plan else 0
        d = float(self.demand[k])  # the actual demand: the plant serves it, whatever was forecast
        fc = float(plan.forecast_gj[0]) if plan is not None and plan.forecast_gj else float(self.forecast(k)[0])
        warm_c, cold_c, amb_c = self.temps
        extra: dict[str, Any] = {}

        if self.coupled:
            active = self.active_doublets(k)
            b = self.sc.buildings
            out = apply_flow(
                self.params,
                self.q_s_gj,
                u,
                d,
                doublets=active,
                well_temps_c=self.well_temps_c,
                warm_inj_c=warm_c,
                cold_inj_c=cold_c,
                ambient_c=amb_c,
                backup_capacity_gj=b.backup_capacity_gj,
                heating_supply_temp_c=b.heating_supply_temp_c,
                free_cooling_limit_c=b.free_cooling_limit_c,
                chiller_eer=self.sc.ghg.chiller_eer,
                volume_left_m3=self.volume_left_m3(k),
                hourly_demand_gj=None if self.demand_hourly is None else self.demand_hourly[k],
                max_injection_temp_c=self.max_injection_temp_c,
            )
            for w in out.wells:
                if w.flow_m3_per_h > 0:
                    self.injected_m3[w.well_id] = (
                        self.injected_m3.get(w.well_id, 0.0) + w.flow_m3_per_h * self.sc.period_h
                    )
            wells = [
                m.WellFlow(
                    well_id=w.well_id,
                    kind=w.kind,
                    flow_m3_per_h=w.flow_m3_per_h,
                    inj_temp_c=w.inj_temp_c,
                    extract_temp_c=w.extract_temp_c,
                )
                for w in out.wells
            ]
            extra = dict(
                ground_energy_gj=out.ground_energy_gj,
                clamped_gj=out.clamped_gj,
                unmet_gj=out.unmet_gj,
                doublets=len(active),
                model_delta_t_k=self.params.delta_t_aq_k if active else None,
                backup_electricity_gj=out.backup_electricity_gj,
                clamped_volume_m3=out.clamped_volume_m3,
                cop=out.cop,
            )
            for name in ("clamped_gj", "unmet_gj", "ground_energy_gj", "clamped_volume_m3"):
                self.totals[name] += extra[name]
            if out.clamped_volume_m3 > 1e-6:
                log.info(
                    "%s: period %d: %.0f m3 clamped to keep the wells' yearly permit volumes",
                    self.id,
                    k,
                    out.clamped_volume_m3,
                )
            if out.clamped_gj > 1e-9:
                log.info(
                    "%s: period %d: accepted flow %.1f m3/h clamped to %.1f (%.1f GJ the building could not use)",
                    self.id,
                    k,
                    u,
                    out.u_m3_per_h,
                    out.clamped_gj,
                )
            self.backup_history.append((out.backup_gj + out.unmet_gj, abs(d)))
        else:
            out = apply_flow(self.params, self.q_s_gj, u, d, modes=(s_h, s_n))
            wells = well_flows(self.site, out.u_m3_per_h, warm_c, cold_c, amb_c)

        too_warm = injection_temp_violations(wells, self.max_injection_temp_c)
        if too_warm:
            self.totals["injection_temp_violations"] += too_warm
            log.warning(
                "%s: period %d: %d well(s) injected above the %.1f C limit (aquifer.max_injection_temp_c)",
                self.id,
                k,
                too_warm,
                self.max_injection_temp_c,
            )

        unplanned = min(out.backup_gj, unforeseen_gj(d, fc))
        self.totals["forecast_error_gj"] += abs(d - fc)
        self.totals["unplanned_backup_gj"] += unplanned
        weights = self.ctrl.weights if self.ctrl is not None else None
        cost = (
            stage_cost(weights, self.params, out.backup_gj, self.q_s_gj, out.u_m3_per_h, out.s_h)
            if weights is not None
            else None
        )
        applied = m.Applied(
            **self._env(k),
            agent_id=self.id,
            u_m3_per_h=out.u_m3_per_h,
            wells=wells,
            demand_gj=d,
            delivered_heat_gj=out.delivered_heat_gj,
            delivered_cold_gj=out.delivered_cold_gj,
            backup_gj=out.backup_gj,
            electricity_gj=out.electricity_gj,
            q_s_gj=self.q_s_gj,
            energy_in_gj=out.energy_in_gj,
            s_h=out.s_h,
            s_n=out.s_n,
            status=(plan.status if plan else "no-plan")[:64],
            solve_ms=plan.solve_ms if plan else 0.0,
            local_only=local_only,
            stage_cost=cost,
            forecast_gj=fc,
            unplanned_backup_gj=unplanned,
            **self._period_weather(k),
            **extra,
        )
        self.bus.publish(self.keys.applied(self.id), applied)
        self.q_s_gj = out.q_next_gj
        self.applied_through = k
        self._save_checkpoint()
        return applied

    def _period_weather(self, k: int) -> dict[str, Any]:
        """Period k's outdoor temperature and peak hours for the Applied message (those the model has)."""
        det = self.demand_detail
        out: dict[str, Any] = {}
        for name in ("outdoor_temp_c", "heat_peak_gj_per_h", "cool_peak_gj_per_h"):
            series = getattr(det, name)
            if series is not None and k < len(series) and math.isfinite(float(series[k])):
                out[name] = float(series[k])
        return out

    # -- message handling
    def handle(self, key: str, payload: bytes) -> None:
        try:
            msg = m.decode_on_key(key, payload, self.run_id)
        except MessageError as exc:
            self.dropped_invalid[key] = self.dropped_invalid.get(key, 0) + 1
            log.warning("%s: dropped invalid message on %s: %s", self.id, key, exc)
            self.checks.count_invalid(exc)
            return
        why = self.checks.reason(key, msg)
        if why:  # grid.protocol.checks: sender, run, period, bounds, horizon
            self.dropped_invalid[key] = self.dropped_invalid.get(key, 0) + 1
            self.checks.drop(key, why, self.id)
            return
        own = self._own_part(msg)
        if own is None:
            return
        msg = own
        if isinstance(msg, m.BuildingWells):
            self.well_temps_c.update({w.well_id: w.temp_c for w in msg.wells if w.building_id == self.id})
            return
        if isinstance(msg, m.PermitReply):
            if msg.agent_id == self.id:
                self.on_permit_reply(msg)
            return
        self.last_coord_msg = time.monotonic()
        self.coord_seen = True
        if self.local_mode:
            return
        if isinstance(msg, (m.Clock, m.BuildingRound, m.BuildingDecision)) and self._stale(msg):
            self.stale_skipped += 1  # a period that has passed: never planned or applied
            return
        if isinstance(msg, m.Clock):
            if self.id not in msg.agents or msg.period <= self.applied_through:
                return
            if self.period >= 0 and msg.period > self.period + 1:
                if not self._clock_is_current(msg):
                    self.stale_skipped += 1  # it rejoins at a clock it can trust to be current
                    return
                self._rejoin(msg.period, f"missed periods {self.period + 1}..{msg.period - 1}")
            self.period = msg.period
            self.begin_period(msg.period)
            t_handle = time.perf_counter()
            plan = self.solve(msg.period, 0, want_problem=msg.want_problem)
            t_solved = time.perf_counter()
            if self._stale(msg):  # the process was held up while solving: the period has passed
                self.stale_skipped += 1
                return
            self.bus.publish(self.keys.plan(self.id), plan)
            self._timing(t_handle, t_solved, plan.solve_ms)
        elif isinstance(msg, m.BuildingRound):
            if msg.agent_id != self.id or msg.period != self.period or self.plan is None:
                return
            plan = self.resolve(msg)
            if self._stale(msg):
                self.stale_skipped += 1
                return
            self.bus.publish(self.keys.plan(self.id), plan)
        elif isinstance(msg, m.BuildingDecision):
            if msg.period <= self.applied_through or msg.agent_id != self.id:
                return
            self.apply(msg.period, msg.accepted_u_m3_per_h, local_only=False)
            self.write_stats()
        elif isinstance(msg, m.RunEnd):
            if msg.periods_completed < self.sc.periods and self.coord_alive:
                # an early end is final once the coordinator's token is gone (a forged one is not)
                log.info("%s: early run end (%s); waiting for the coordinator to leave", self.id, msg.reason)
                self.end_pending = msg
                return
            log.info("%s: run ended (%s) after %d periods", self.id, msg.reason, msg.periods_completed)
            self.ended = True

    def _timing(self, t_handle: float, t_solved: float, solve_ms: float) -> None:
        """Agent-side time of a round outside the MPC solve (diagnostics in the stats)."""
        t_pub = time.perf_counter()
        t_recv = getattr(self, "_t_recv", t_handle)
        self.timing.append(
            ((t_handle - min(t_recv, t_handle)) * 1e3, (t_solved - t_handle) * 1e3 - solve_ms, (t_pub - t_solved) * 1e3)
        )

    def _own_part(self, msg: m.Message) -> m.Message | None:
        """A broadcast round, decision or aquifer state as this building's own part (the same cut the
        coordinator and the aquifer make for per-building keys, grid.protocol.privacy); None: nothing of
        ours (a decision without our move) or a public summary (its period is decided: see _note_clocks)."""
        if isinstance(msg, m.Round):
            return privacy.round_for(msg, self.id)
        if isinstance(msg, m.Decision):
            return privacy.decision_for(msg, self.id, {})
        if isinstance(msg, m.AquiferState):
            return privacy.wells_for(msg, self.id)
        if isinstance(msg, m.DecisionSummary):
            self.last_coord_msg = time.monotonic()
            self.coord_seen = True
            return None
        return msg

    def resolve(self, rnd: m.BuildingRound) -> m.Plan:
        """Answer a coordination round: coupling terms, or fixed binaries."""
        coupling = None
        if rnd.target_gj is not None:
            n = self.sc.horizon
            target = np.asarray(rnd.target_gj, dtype=float)
            dual = np.asarray(rnd.dual_gj if rnd.dual_gj is not None else [0.0] * n, dtype=float)
            coupling = CouplingTerms(target_gj=target, dual_gj=dual, rho=float(rnd.rho))
        fixed = None
        if rnd.fix_binaries and self.plan is not None:
            fixed = (np.asarray(self.plan.s_h, dtype=float), np.asarray(self.plan.s_n, dtype=float))
        if coupling is None and fixed is None and self.plan is not None:
            # nothing asked of this agent: repeat the plan under the new round number
            plan = self.plan.model_copy(
                update=dict(round=rnd.round, solve_ms=0.0, solver_ms=0.0, wall_time_ns=time.time_ns())
            )
            self.plan = self._with_problem(plan) if rnd.want_problem else plan
            return self.plan
        return self.solve(rnd.period, rnd.round, coupling=coupling, fixed_modes=fixed, want_problem=rnd.want_problem)

    def _stale(self, msg: m.Clock | m.BuildingRound | m.BuildingDecision) -> bool:
        """Older than the newest clock, or older than its deadline (the coordinator or the aquifer
        has gone on without us: a paused process reads its queue late). Host clocks are assumed
        to agree within the deadlines."""
        if msg.period < self.newest_clock:
            return True
        if not isinstance(msg, m.BuildingDecision) and msg.period <= self.newest_decided:
            return True  # its Decision is queued behind it (a paused process reads its queue late)
        c = self.sc.coordination
        limit_ms = c.applied_deadline_ms if isinstance(msg, m.BuildingDecision) else c.round_deadline_ms
        return (time.time_ns() - msg.wall_time_ns) / 1e6 > limit_ms

    def _clock_is_current(self, msg: m.Clock) -> bool:
        """Whether a clock after missed periods is the coordinator's current one.

        An agent that was away (paused, partitioned) reads what queued up before
        its session was dropped; what the coordinator published after that (the
        clock's Decision, newer clocks) never reached it, and its own process may
        notice the lost link only after reading the queue. So before it answers
        such a clock it makes a round trip to the router (a liveliness query for
        the coordinator's token), which brings in a lost link and anything queued
        behind the clock, and answers only if the coordinator answered, the link
        was not lost since the clock arrived, and no newer clock or decision has
        come in. Otherwise it waits for the next clock.
        """
        try:
            alive = self.bus.alive(self.keys.service_alive("coord"), timeout_s=1.0)
        except Exception:  # a failed query (each Bus raises its own errors) is no proof that the clock is current
            alive = []
        with self.events.mutex:
            queued = list(self.events.queue)
        self._note_clocks(queued)
        lost = bus_link_losses(self.bus) != self._losses_at_receipt
        return bool(alive) and not lost and not self._stale(msg)

    def _rejoin(self, k: int, why: str) -> None:
        text = f"{self.id} rejoins at period {k} ({why})"
        log.warning(text)
        self.rejoins.append(dict(period=k, why=why))
        self.bus.publish(self.keys.notice(self.id), m.Notice(**self._env(k), level="warning", text=text[:1024]))

    def _note_clocks(self, batch: list[tuple]) -> None:
        """The newest valid clock and the newest valid decision among the queued events (a forged
        one fails the checks): a period whose Decision is already queued has passed too."""
        for kind, key, value, _losses in batch:
            if kind != "msg" or key not in (self.keys.clock, self.own_keys[1], self.keys.decision_summary):
                continue
            try:
                msg = m.decode_on_key(key, value, self.run_id)
            except MessageError:
                continue
            if self.checks.reason(key, msg):
                continue
            if isinstance(msg, m.Clock):
                self.newest_clock = max(self.newest_clock, msg.period)
            elif isinstance(msg, (m.Decision, m.BuildingDecision, m.DecisionSummary)):
                self.newest_decided = max(self.newest_decided, msg.period)

    def coordinator_really_gone(self, since: float) -> bool:
        """Local control only for a coordinator that is really gone (see the module doc)."""
        now = time.monotonic()
        timeout_s = self.sc.coordination.coordinator_timeout_s
        losses = bus_link_losses(self.bus)
        if losses != self._losses_seen:  # the link was lost meanwhile: the grace starts again
            self._losses_seen, self._link_up_since = losses, now
            return False
        if not bus_connected(self.bus):
            self._link_up_since = None
            return now - since > timeout_s  # no router for that long: the building needs control
        if self._link_up_since is None:
            self._link_up_since = now
        if now - self._link_up_since < RECONNECT_GRACE_S or self.coord_alive:
            return False
        try:
            alive = self.bus.alive(self.keys.service_alive("coord"), timeout_s=1.0)
        except Exception:  # a failed query (each Bus raises its own errors) is no proof
            return False
        if alive:
            self.coord_alive = True
            self.last_coord_msg = time.monotonic()
            return False
        return True

    def go_local(self, reason: str) -> None:
        self.local_mode = True
        self.local_reason = reason
        text = f"{reason}; continuing with local MPC control (local constraints only)"
        log.warning(text)
        k = max(self.applied_through, 0)
        self.bus.publish(self.keys.notice(self.id), m.Notice(**self._env(k), level="warning", text=text))

    def local_step(self) -> bool:
        """One local period; False when the scenario's periods are done."""
        k = self.applied_through + 1
        if k >= self.sc.periods:
            return False
        self.period = k
        self.begin_period(k)
        plan = self.solve(k, 0).model_copy(update=dict(local_only=True))
        self.plan = plan
        self.bus.publish(self.keys.plan(self.id), plan)
        self.apply(k, plan.u_m3_per_h[0], local_only=True)
        self.write_stats()
        return True

    # -- main loop
    def run(self, stop: StopFlag, startup_timeout_s: float | None = None) -> dict[str, Any]:
        c = self.sc.coordination
        startup = c.startup_timeout_s + c.coordinator_timeout_s if startup_timeout_s is None else startup_timeout_s
        t_start = time.monotonic()
        coord_gone_at: float | None = None
        while not stop.is_set() and not self.ended:
            if self.local_mode:
                if not self.local_step():
                    break
                self._drain()
                continue
            try:
                first = self.events.get(timeout=0.2)
            except queue.Empty:
                first = None
            ev = first
            batch = [first] if first is not None else []
            while first is not None:  # whatever queued up meanwhile: one batch (stale periods skipped)
                try:
                    batch.append(self.events.get_nowait())
                except queue.Empty:
                    break
            self._note_clocks(batch)
            for ev in batch:
                kind, key, value, self._losses_at_receipt = ev
                if kind == "msg":
                    self.handle(key, value)
                elif kind == "coord":
                    if value:
                        self.coord_alive = self.coord_seen = True
                        self.last_coord_msg = time.monotonic()
                        coord_gone_at = None
                    elif self.coord_alive:
                        # the token and a final RunEnd travel separately: wait a moment for the latter
                        self.coord_alive = False
                        coord_gone_at = time.monotonic()
                if self.ended:
                    break
            if coord_gone_at is not None and not self.ended:
                if time.monotonic() - coord_gone_at < COORD_GONE_GRACE_S:
                    continue
                if self.applied_through >= self.sc.periods - 1 or self.end_pending is not None:
                    log.info(
                        "%s: coordinator gone after the %s; done",
                        self.id,
                        "last period" if self.end_pending is None else "run end",
                    )
                    break
                if not self.coordinator_really_gone(coord_gone_at):
                    continue
                coord_gone_at = None
                self.go_local(f"coordinator gone (liveliness token lost) after period {self.applied_through}")
                continue
            if ev is not None:
                continue
            # no event: check the coordinator's silence
            silent = time.monotonic() - self.last_coord_msg
            if not self.coord_seen and time.monotonic() - t_start > startup:
                self.go_local(f"no coordinator within {startup:.0f} s")
            elif (
                self.coord_seen
                and silent > c.coordinator_timeout_s
                and self.applied_through < self.sc.periods - 1
                and self.coordinator_really_gone(self.last_coord_msg)
            ):
                self.go_local(f"no message from the coordinator for {silent:.0f} s")
        self.write_stats()
        return self.stats()

    def _drain(self) -> None:
        while True:
            try:
                kind, key, value, self._losses_at_receipt = self.events.get_nowait()
            except queue.Empty:
                return
            if kind == "coord":
                self.coord_alive = bool(value)
            elif kind == "msg" and key == self.keys.clock and self.coord_alive:
                self._maybe_leave_local(key, value)
            elif kind == "msg" and key in (self.keys.run_end, self.own_keys[2], self.keys.permit_reply(self.id)):
                self.handle(key, value)

    def _maybe_leave_local(self, key: str, payload: bytes) -> None:
        """A live coordinator's clock of a period not applied yet: back under coordination from there."""
        try:
            msg = m.decode_on_key(key, payload, self.run_id)
        except MessageError:
            return
        if not isinstance(msg, m.Clock) or self.checks.reason(key, msg) or self.id not in msg.agents:
            return
        if msg.period <= self.applied_through:
            return
        self.local_mode = False
        self.newest_clock = max(self.newest_clock, msg.period)
        self._rejoin(msg.period, "back from local control: the coordinator is alive")
        self.handle(key, payload)

    def stats(self) -> dict[str, Any]:
        return dict(
            process=f"agent-{self.id}",
            agent=self.id,
            run_id=self.run_id,
            pid=os.getpid(),
            published=dict(self.bus.published),
            dropped_invalid=dict(self.dropped_invalid),
            dropped_by_reason=self.checks.counts(self.bus),
            applied_through=self.applied_through,
            local_mode=self.local_mode,
            local_reason=self.local_reason,
            stale_skipped=self.stale_skipped,
            rejoins=self.rejoins,
            resumed_from_period=self.resumed_from,
            solve_failures=self.solve_failures,
            q_s_gj=self.q_s_gj,
            doublets=[
                dict(warm=d.warm_well_id, cold=d.cold_well_id, active_from=d.active_from, design_volume_m3=d.volume_m3)
                for d in self.doublets
            ],
            volume_year=self.volume_year,
            injected_m3={w: round(v, 3) for w, v in self.injected_m3.items()},
            permits=self.permit_log,
            denials=self.denials,
            gave_up=self.gave_up,
            totals={k: round(v, 6) for k, v in self.totals.items()},
            round_timing_ms_median=_medians(self.timing),
            heavy_modules=sorted({n.split(".")[0] for n in list(sys.modules)} & HEAVY_MODULES),
        )

    def write_stats(self) -> None:
        write_stats(self.stats_file, self.stats())


# --------------------------------------------------------------------------- id claim


def claim_building_id(
    bus: Bus, keys: m.Keys, candidates: list[str], settle_s: float = 0.5, sleep: Callable[[float], None] = time.sleep
) -> str:
    """Pick a free building id for ``--id auto`` (scaled compose replicas).

    For each candidate that is neither alive nor already claimed, declare
    ``ates/<run>/claims/<id>/<nonce>``, wait ``settle_s`` for concurrent claims
    to propagate, and keep the id if our nonce is the smallest claim on it;
    otherwise withdraw and try the next. The winner keeps its claim token, so
    a replica that starts later skips the id.
    """
    nonce = os.urandom(6).hex()
    for cand in candidates:
        if bus.alive(keys.alive(cand), timeout_s=settle_s):
            continue
        if bus.alive(keys.claims(cand), timeout_s=settle_s):
            continue  # someone claimed it before us (the winner keeps its claim token)
        mine = keys.claim(cand, nonce)
        bus.declare_token(mine)
        sleep(settle_s)
        claims = bus.alive(keys.claims(cand), timeout_s=settle_s)
        holders = sorted(k.rsplit("/", 1)[-1] for k in claims)
        alive_now = bus.alive(keys.alive(cand), timeout_s=settle_s)
        if holders and holders[0] == nonce and not alive_now:
            log.info("claimed building id %s", cand)
            return cand
        bus.undeclare_token(mine)
    raise GridError(f"no free building id among {len(candidates)} scenario buildings")
