"""The building's plant in a two-way coupled grid: what a pump flow really delivers.

The MPC plans with its storage model (paper eq. 1-3, the nominal COP); the
plant applies the accepted flow to the building's doublets with the
temperatures their wells actually draw, as the aquifer reported them at the
end of the last period (an explicit coupling: the extraction temperature of
period k is the well's temperature at the start of k):

* heating (u < 0): every warm well extracts |u| / n at its own temperature
  T_ex, the heat pump cools it to the cold injection temperature T_in, and
  the ground gives G = rho_w c_w |Q| tau (T_ex - T_in); the heat pump's COP
  follows from T_ex and the supply temperature (a Carnot fraction,
  COP = eta_c T_supply / (T_supply - T_ex) in K, eta_c fixed so that the
  nominal source gives the preset's COP: :meth:`AtesParams.heat_pump_cop`),
  and the building gets G COP / (COP - 1) of heat for G / (COP - 1) of
  electricity. A warm well on the cold side of T_in gives nothing;
* cooling (u > 0): every cold well extracts at T_ex, the building warms it
  to the warm injection temperature T_in and gets G = rho_w c_w |Q| tau
  (T_in - T_ex) of cooling (free cooling, pump electricity only) — but only
  while T_ex is below the free-cooling limit: a cold well drawing warmer
  water is not pumped and the building's chiller takes that demand over
  (its electricity, backup / EER, is ``backup_electricity_gj``);
* the plant never delivers more than the demand and never moves energy the
  building does not have (heat it cannot use, surplus it does not have): a
  larger accepted flow — a coordinator's, a substitute or shifted plan — is
  clamped, and the clamped energy is counted;
* no well takes more than what its permit leaves it this storage year
  (``volume_left_m3``): the injecting well's flow is clamped and the
  clamped volume counted; a flow below the pump's minimum after clamping is
  off;
* with the period's hourly demand (the standard-profile model), the doublets
  deliver in each hour at most what their largest flow gives at the wells'
  temperatures (``hourly_demand_gj``): the hours' demand above that cap is
  the backup's, however much the period's mean flow could move
  (:func:`agents.demand.peak_excess_gj`; docs/demand.md);
* the rest of the demand goes to the backup boiler / chiller up to its
  capacity; what is still left is unmet;
* no well may inject above ``max_injection_temp_c`` (25 °C, the Dutch
  Besluit bodemenergiesystemen): the injection temperatures are fixed
  parameters checked when the scenario loads (:func:`check_injection_temps`),
  and the plant counts every injecting well above the limit all the same
  (``injection_temp_violations``, :func:`injection_temp_violations`).

So ``ground_energy_gj`` = rho_w c_w tau |sum_ex |Q| T_ex - sum_in Q T_in|,
which anyone can recompute from the ``Applied`` message's well flows and
temperatures. The stored energy advances as Q_s' = A Q_s + E with E the
signed ground energy (+ charging), the measured counterpart of eq. (1).

All energies in GJ per period, flows in m³/h, temperatures in °C.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

from agents import ates_model as am
from agents.ates_model import AtesParams, pump_electricity_gj
from agents.demand import peak_excess_gj
from grid import physics
from grid.errors import ConfigError
from grid.ghg import GhgFactors

__all__ = [
    "Doublet",
    "WellFlowOut",
    "PlantOutcome",
    "apply_flow",
    "model_step",
    "plant_step",
    "conventional_step",
    "measured_delta_t_k",
    "peak_capacity_gj_per_h",
    "check_injection_temps",
    "injection_temp_violations",
]


@dataclass(frozen=True)
class Doublet:
    """One permitted doublet of a building: its wells, the first period it pumps, and the volume
    its permit grants each of its wells per storage year [m³] (None: no limit)."""

    warm_well_id: str
    cold_well_id: str
    active_from: int = 0
    volume_m3: float | None = None


@dataclass(frozen=True)
class WellFlowOut:
    well_id: str
    kind: Literal["warm", "cold"]
    flow_m3_per_h: float
    inj_temp_c: float
    extract_temp_c: float | None


@dataclass(frozen=True)
class PlantOutcome:
    u_m3_per_h: float
    energy_in_gj: float
    q_next_gj: float
    s_h: int
    s_n: int
    delivered_heat_gj: float
    delivered_cold_gj: float
    backup_gj: float
    unmet_gj: float
    electricity_gj: float
    ground_energy_gj: float
    clamped_gj: float
    wells: tuple[WellFlowOut, ...] = field(default_factory=tuple)
    #: Q_th, the thermal output with the sign convention of the ATES model (opposite to the demand it
    #: serves: < 0 heat to the building, > 0 heat taken from it) [GJ]
    thermal_output_gj: float = 0.0
    #: electricity of the backup chiller for the cold demand it served (backup / EER) [GJ]; not in
    #: ``electricity_gj`` (the GHG accounting prices the backup from ``backup_gj``)
    backup_electricity_gj: float = 0.0
    #: volume the accepted move would have injected beyond the wells' yearly permits [m³]
    clamped_volume_m3: float = 0.0
    #: the heat pump's COP this period (heat / its electricity); None without heating
    cop: float | None = None
    #: wells that injected this period above the injection limit (``max_injection_temp_c``)
    injection_temp_violations: int = 0


class _Injecting(Protocol):
    @property
    def flow_m3_per_h(self) -> float: ...
    @property
    def inj_temp_c(self) -> float: ...


def injection_temp_violations(wells: Iterable[_Injecting], max_injection_temp_c: float) -> int:
    """How many of ``wells`` inject (flow > 0) water warmer than ``max_injection_temp_c`` [°C]."""
    return sum(1 for w in wells if w.flow_m3_per_h > 0 and w.inj_temp_c > max_injection_temp_c + 1e-9)


def check_injection_temps(warm_inj_c: float, cold_inj_c: float, max_injection_temp_c: float) -> None:
    """Refuse injection temperatures above the limit (ConfigError naming the key, value and range).

    The MPC plans flows, and every flow it plans injects at these fixed
    temperatures: keeping them within the limit is how no plan injects above it.
    """
    for key, value in (("aquifer.warm_injection_temp_c", warm_inj_c), ("aquifer.cold_injection_temp_c", cold_inj_c)):
        if not value <= max_injection_temp_c:
            raise ConfigError(key, value, f"allowed range [0, {max_injection_temp_c:g}] (aquifer.max_injection_temp_c)")


def _backup(need_gj: float, capacity_gj: float) -> tuple[float, float]:
    backup = min(max(need_gj, 0.0), capacity_gj)
    return backup, max(need_gj - backup, 0.0)


def conventional_step(q_s_gj: float, demand_gj: float, loss_a: float, backup_capacity_gj: float) -> PlantOutcome:
    """No ATES (yet): the conventional boiler / chiller serves the demand up to its capacity."""
    backup, unmet = _backup(abs(demand_gj), backup_capacity_gj)
    return PlantOutcome(0.0, 0.0, loss_a * q_s_gj, 0, 0, 0.0, 0.0, backup, unmet, 0.0, 0.0, 0.0)


def model_step(
    params: AtesParams, q_s_gj: float, u_m3_per_h: float, demand_gj: float, s_h: int, s_n: int
) -> PlantOutcome:
    """Apply one pump flow for one period with the ATES model itself (paper eq. 1-3).

    The plant of the single-building closed loop and of an uncoupled grid.
    With the ``flow`` output model the modes follow the flow's sign (u < 0
    heating with the heat pump, u > 0 cooling / storing surplus, 0 storing),
    so an accepted move that differs from the agent's own plan stays
    consistent; with the ``stored`` model the given modes are used. The ATES
    serves at most the demand; the rest is backup (boiler for heat, chiller
    for surplus); electricity is heat pump + groundwater pump.
    """
    u = float(u_m3_per_h)
    if params.output_model == "flow":
        s_h, s_n = (1, 0) if u < 0 else ((0, 1) if u > 0 else (0, 0))
    q_th = float(am.thermal_output(q_s_gj, u, s_h, s_n, params))
    d = float(demand_gj)
    # Q_th carries the opposite sign of the demand it serves
    served = min(abs(d), max(0.0, -(1.0 if d > 0 else -1.0) * q_th)) if d != 0 else 0.0
    backup = abs(d) - served
    elec = float(am.heat_pump_electricity_gj(q_s_gj, u, s_h, params)) + float(am.pump_electricity_gj(u, params))
    return PlantOutcome(
        u_m3_per_h=u,
        energy_in_gj=float(am.aquifer_energy_gj(u, params)),
        q_next_gj=float(am.next_state(q_s_gj, u, params)),
        s_h=int(s_h),
        s_n=int(s_n),
        delivered_heat_gj=served if d > 0 else 0.0,
        delivered_cold_gj=served if d < 0 else 0.0,
        backup_gj=backup,
        unmet_gj=0.0,
        electricity_gj=elec,
        ground_energy_gj=0.0,
        clamped_gj=0.0,
        thermal_output_gj=q_th,
    )


def apply_flow(
    params: AtesParams,
    q_s_gj: float,
    u_m3_per_h: float,
    demand_gj: float,
    *,
    modes: tuple[int, int] = (0, 0),
    doublets: list[Doublet] | None = None,
    well_temps_c: dict[str, float] | None = None,
    warm_inj_c: float = 0.0,
    cold_inj_c: float = 0.0,
    ambient_c: float = 0.0,
    backup_capacity_gj: float = float("inf"),
    heating_supply_temp_c: float | None = None,
    free_cooling_limit_c: float = physics.FREE_COOLING_LIMIT_C,
    chiller_eer: float = GhgFactors.chiller_eer,
    volume_left_m3: Mapping[str, float] | None = None,
    hourly_demand_gj: Sequence[float] | None = None,
    max_injection_temp_c: float = physics.MAX_INJECTION_TEMP_C,
) -> PlantOutcome:
    """The one plant step: the accepted flow applied for one period.

    Without ``doublets`` the plant is the ATES model itself (:func:`model_step`,
    with the plan's ``modes``); with them (a two-way coupled grid) it is
    :func:`plant_step` on the wells' measured temperatures (the remaining
    keywords are its).
    """
    if doublets is None:
        return model_step(params, q_s_gj, u_m3_per_h, demand_gj, *modes)
    return plant_step(
        params,
        doublets,
        q_s_gj,
        u_m3_per_h,
        demand_gj,
        well_temps_c or {},
        warm_inj_c=warm_inj_c,
        cold_inj_c=cold_inj_c,
        ambient_c=ambient_c,
        backup_capacity_gj=backup_capacity_gj,
        heating_supply_temp_c=heating_supply_temp_c,
        free_cooling_limit_c=free_cooling_limit_c,
        chiller_eer=chiller_eer,
        volume_left_m3=volume_left_m3,
        hourly_demand_gj=hourly_demand_gj,
        max_injection_temp_c=max_injection_temp_c,
    )


def measured_delta_t_k(
    doublets: list[Doublet],
    well_temps_c: dict[str, float],
    heating: bool,
    warm_inj_c: float,
    cold_inj_c: float,
    ambient_c: float,
    free_cooling_limit_c: float = float("inf"),
) -> float:
    """Mean usable temperature difference over the doublets [K] (heating: T_warm - T_cold,inj;
    cooling: T_warm,inj - T_cold, 0 for a cold well at or above the free-cooling limit); a well the
    aquifer has not reported yet is at ambient."""
    if not doublets:
        return 0.0
    if heating:
        vals = [well_temps_c.get(d.warm_well_id, ambient_c) - cold_inj_c for d in doublets]
    else:
        temps = [well_temps_c.get(d.cold_well_id, ambient_c) for d in doublets]
        vals = [warm_inj_c - t if t < free_cooling_limit_c else 0.0 for t in temps]
    return max(0.0, sum(vals) / len(vals))


def peak_capacity_gj_per_h(
    params: AtesParams, heating: bool, flows: Sequence[float], dts: Sequence[float], gains: Sequence[float]
) -> float:
    """What the doublets deliver to the building in one hour at their largest flow [GJ/h].

    Each doublet that can deliver this period (``flows[i] > 0``) at its share
    of the building's largest flow (|u_min| heating, u_max cooling, split
    equally), with its usable temperature difference ``dts[i]`` and the heat
    delivered per GJ of ground heat ``gains[i]``.
    """
    n = len(flows)
    if n == 0:
        return 0.0
    cap_m3_per_h = (abs(params.u_min_m3_per_h) if heating else params.u_max_m3_per_h) / n
    c_w = physics.WATER_HEAT_CAPACITY_J_PER_M3_K / physics.J_PER_GJ  # GJ per m³ K
    return sum(c_w * cap_m3_per_h * dt * g for q, dt, g in zip(flows, dts, gains) if q > 0)


@dataclass(frozen=True)
class _DoubletTerms:
    """Per doublet of a period: the extraction temperature [°C], usable dT [K], heat delivered per GJ
    of ground heat, heat-pump electricity per GJ of ground heat, and the flow it may take [m³/h]."""

    t_ex_c: list[float]
    dts_k: list[float]
    gains: list[float]
    hp_per_gj: list[float]
    flows_m3_per_h: list[float]


def _doublet_terms(
    params: AtesParams,
    doublets: list[Doublet],
    u: float,
    well_temps_c: dict[str, float],
    *,
    warm_inj_c: float,
    cold_inj_c: float,
    ambient_c: float,
    supply_c: float,
    free_cooling_limit_c: float,
) -> _DoubletTerms:
    """What each doublet draws and gives for the flow u split equally (unusable wells get no flow)."""
    heating = u < 0
    q_each = abs(u) / len(doublets)
    out = _DoubletTerms([], [], [], [], [])
    for db in doublets:
        if heating:
            t = well_temps_c.get(db.warm_well_id, ambient_c)
            dt = t - cold_inj_c
            usable = dt > 0.0  # the heat pump cools the water to the cold injection temperature
            cop = params.heat_pump_cop(t, supply_c)
            out.gains.append(cop / (cop - 1.0))
            out.hp_per_gj.append(1.0 / (cop - 1.0))
        else:
            t = well_temps_c.get(db.cold_well_id, ambient_c)
            dt = warm_inj_c - t
            usable = dt > 0.0 and t < free_cooling_limit_c  # free cooling only with cold enough water
            out.gains.append(1.0)
            out.hp_per_gj.append(0.0)
        out.t_ex_c.append(t)
        out.dts_k.append(dt)
        out.flows_m3_per_h.append(q_each if usable and u != 0 else 0.0)
    return out


def _ground_gj(flows: list[float], dts: list[float], tau_h: float) -> list[float]:
    """The ground heat each doublet moves at its flow [GJ]."""
    c_w = physics.WATER_HEAT_CAPACITY_J_PER_M3_K / physics.J_PER_GJ  # GJ per m³ K
    return [c_w * q * tau_h * dt if q > 0 else 0.0 for q, dt in zip(flows, dts)]


def _clamp_to_demand(
    params: AtesParams,
    terms: _DoubletTerms,
    heating: bool,
    demand_gj: float,
    hourly_demand_gj: Sequence[float] | None,
) -> tuple[list[float], float]:
    """The flows scaled to what the building can take (heat up to its heat demand, cold up to its
    surplus, the hours' share above the doublets' capacity excepted) and the ground energy clamped [GJ]."""
    flows, dts, gains = terms.flows_m3_per_h, terms.dts_k, terms.gains
    ground = _ground_gj(flows, dts, params.tau_h)
    useful = sum(g * a for g, a in zip(ground, gains))
    room = max(demand_gj, 0.0) if heating else max(-demand_gj, 0.0)
    if hourly_demand_gj is not None and room > 0:
        room = max(
            0.0,
            room
            - peak_excess_gj(hourly_demand_gj, peak_capacity_gj_per_h(params, heating, flows, dts, gains), heating),
        )
    scale = 1.0 if useful <= room or useful == 0 else room / useful
    return [q * scale for q in flows], sum(ground) * (1.0 - scale)


def _clamp_to_permit(
    doublets: list[Doublet], flows: list[float], heating: bool, volume_left_m3: Mapping[str, float], tau_h: float
) -> tuple[list[float], float]:
    """The flows with no injecting well taking more than its yearly volume leaves, and the volume clamped [m³]."""
    flows = list(flows)
    clamped_m3 = 0.0
    for i, db in enumerate(doublets):
        inj = db.cold_well_id if heating else db.warm_well_id
        if flows[i] > 0 and inj in volume_left_m3:
            cap = max(float(volume_left_m3[inj]), 0.0) / tau_h
            if flows[i] > cap:
                clamped_m3 += (flows[i] - cap) * tau_h
                flows[i] = cap
    return flows, clamped_m3


def _wells_out(
    doublets: list[Doublet],
    t_ex: list[float],
    flows: list[float],
    heating: bool,
    *,
    warm_inj_c: float,
    cold_inj_c: float,
    ambient_c: float,
) -> tuple[WellFlowOut, ...]:
    """The two wells of every doublet at its applied flow (an extracting well's inj_temp_c is ambient)."""
    wells = []
    for db, t, q in zip(doublets, t_ex, flows):
        if heating:
            wells.append(WellFlowOut(db.warm_well_id, "warm", -q, ambient_c, t if q else None))
            wells.append(WellFlowOut(db.cold_well_id, "cold", q, cold_inj_c if q else ambient_c, None))
        else:
            wells.append(WellFlowOut(db.warm_well_id, "warm", q, warm_inj_c if q else ambient_c, None))
            wells.append(WellFlowOut(db.cold_well_id, "cold", -q, ambient_c, t if q else None))
    return tuple(wells)


def _pump_off(params: AtesParams, flows: list[float], ground: list[float]) -> tuple[list[float], list[float], float]:
    """The flows and ground energies with the pump off below its minimum running flow (that ground
    energy clamped [GJ]) or when the flows move no ground energy."""
    n, off_gj = len(flows), 0.0
    if 0 < sum(flows) < params.u_run_min_m3_per_h - 1e-9:
        off_gj = sum(ground)
        flows, ground = [0.0] * n, [0.0] * n
    if sum(ground) <= 0.0:
        flows, ground = [0.0] * n, [0.0] * n
    return flows, ground, off_gj


@dataclass(frozen=True)
class _Delivered:
    """The modes, heat and cold delivered [GJ], heat-pump electricity [GJ], COP and signed ground energy [GJ]."""

    s_h: int
    s_n: int
    heat_gj: float
    cold_gj: float
    hp_elec_gj: float
    cop: float | None
    energy_in_gj: float


def _delivered(heating: bool, ground: list[float], terms: _DoubletTerms) -> _Delivered:
    """What the ground energy of the applied flows gives the building (heat through the heat pump,
    cold as free cooling)."""
    g_total = sum(ground)
    if heating and g_total > 0:
        heat = sum(g * a for g, a in zip(ground, terms.gains))
        hp_elec = sum(g * e for g, e in zip(ground, terms.hp_per_gj))
        return _Delivered(1, 0, heat, 0.0, hp_elec, heat / hp_elec, -g_total)
    if g_total > 0:
        return _Delivered(0, 1, 0.0, g_total, 0.0, None, g_total)
    return _Delivered(0, 0, 0.0, 0.0, 0.0, None, 0.0)


def plant_step(
    params: AtesParams,
    doublets: list[Doublet],
    q_s_gj: float,
    u_m3_per_h: float,
    demand_gj: float,
    well_temps_c: dict[str, float],
    *,
    warm_inj_c: float,
    cold_inj_c: float,
    ambient_c: float,
    backup_capacity_gj: float = float("inf"),
    heating_supply_temp_c: float | None = None,
    free_cooling_limit_c: float = physics.FREE_COOLING_LIMIT_C,
    chiller_eer: float = GhgFactors.chiller_eer,
    volume_left_m3: Mapping[str, float] | None = None,
    hourly_demand_gj: Sequence[float] | None = None,
    max_injection_temp_c: float = physics.MAX_INJECTION_TEMP_C,
) -> PlantOutcome:
    """Apply one accepted pump flow for one period (see the module doc).

    ``params`` are the building's storage-model parameters (flow bounds for
    all its doublets together, the heat pump's nominal point); ``doublets``
    the active ones; ``well_temps_c`` the last reported well temperatures.
    ``heating_supply_temp_c`` (default: the preset's nominal supply) sets the
    heat pump's COP with each warm well's temperature; ``free_cooling_limit_c``
    is the highest temperature a cold well may draw and still cool;
    ``chiller_eer`` prices the backup chiller's electricity;
    ``volume_left_m3`` is what each well may still take this storage year
    (an injecting well not in it has no limit); ``hourly_demand_gj`` the
    period's hourly net demand (signed like ``demand_gj``), whose share above
    the doublets' hourly capacity goes to the backup; every well injecting
    above ``max_injection_temp_c`` is counted (``injection_temp_violations``).
    """
    n = len(doublets)
    if n == 0:
        out = conventional_step(q_s_gj, demand_gj, params.loss_a, backup_capacity_gj)
        return _with_chiller(out, demand_gj, chiller_eer)
    u = min(max(float(u_m3_per_h), params.u_min_m3_per_h), params.u_max_m3_per_h)
    d, tau_h, heating = float(demand_gj), params.tau_h, u < 0
    supply_c = params.hp_supply_temp_c if heating_supply_temp_c is None else float(heating_supply_temp_c)
    temps = dict(warm_inj_c=warm_inj_c, cold_inj_c=cold_inj_c, ambient_c=ambient_c)
    terms = _doublet_terms(
        params, doublets, u, well_temps_c, **temps, supply_c=supply_c, free_cooling_limit_c=free_cooling_limit_c
    )
    flows, clamped = _clamp_to_demand(params, terms, heating, d, hourly_demand_gj)
    clamped_m3 = 0.0
    if volume_left_m3 is not None:  # the permit: no well takes more than its yearly volume
        flows, clamped_m3 = _clamp_to_permit(doublets, flows, heating, volume_left_m3, tau_h)
    flows, ground, off_gj = _pump_off(params, flows, _ground_gj(flows, terms.dts_k, tau_h))
    clamped += off_gj
    g_total = sum(ground)
    u_applied = -sum(flows) if heating else sum(flows)
    wells = _wells_out(doublets, terms.t_ex_c, flows, heating, **temps)
    got = _delivered(heating, ground, terms)
    served = got.heat_gj if d > 0 else got.cold_gj
    backup, unmet = _backup(abs(d) - served, backup_capacity_gj)
    return PlantOutcome(
        u_m3_per_h=u_applied,
        energy_in_gj=got.energy_in_gj,
        q_next_gj=params.loss_a * q_s_gj + got.energy_in_gj,
        s_h=got.s_h,
        s_n=got.s_n,
        delivered_heat_gj=got.heat_gj,
        delivered_cold_gj=got.cold_gj,
        backup_gj=backup,
        unmet_gj=unmet,
        electricity_gj=got.hp_elec_gj + float(pump_electricity_gj(u_applied, params)),
        ground_energy_gj=g_total,
        clamped_gj=clamped,
        wells=wells,
        thermal_output_gj=-got.heat_gj if heating else got.cold_gj,
        backup_electricity_gj=backup / chiller_eer if d < 0 else 0.0,
        clamped_volume_m3=clamped_m3,
        cop=got.cop,
        injection_temp_violations=injection_temp_violations(wells, max_injection_temp_c),
    )


def _with_chiller(out: PlantOutcome, demand_gj: float, chiller_eer: float) -> PlantOutcome:
    """The outcome with the backup chiller's electricity of a cold demand filled in."""
    return dataclasses.replace(out, backup_electricity_gj=out.backup_gj / chiller_eer if demand_gj < 0 else 0.0)
