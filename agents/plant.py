"""The building's plant in a two-way coupled grid: what a pump flow really delivers.

The MPC plans with its storage model (paper eq. 1-3); the plant applies the
accepted flow to the building's doublets with the temperatures their wells
actually draw, as the aquifer reported them at the end of the last period
(an explicit coupling: the extraction temperature of period k is the well's
temperature at the start of k):

* heating (u < 0): every warm well extracts |u| / n at its own temperature
  T_ex, the heat pump cools it to the cold injection temperature T_in, and
  the ground gives G = rho_w c_w |Q| tau (T_ex - T_in); the building gets
  alpha G of heat (alpha = COP / (COP - 1)) for G / (COP - 1) of electricity;
* cooling (u > 0): every cold well extracts at T_ex, the building warms it
  to the warm injection temperature T_in and gets G = rho_w c_w |Q| tau
  (T_in - T_ex) of cooling (free cooling, pump electricity only);
* a doublet whose extraction temperature is on the wrong side of its
  injection temperature is not pumped (it has nothing to give);
* the plant never delivers more than the demand and never moves energy the
  building does not have (heat it cannot use, surplus it does not have): a
  larger accepted flow — a coordinator's, a substitute or shifted plan — is
  clamped, and the clamped energy is counted; a flow below the pump's
  minimum after clamping is off;
* the rest of the demand goes to the backup boiler / chiller up to its
  capacity; what is still left is unmet.

So ``ground_energy_gj`` = rho_w c_w tau |sum_ex |Q| T_ex - sum_in Q T_in|,
which anyone can recompute from the ``Applied`` message's well flows and
temperatures. The stored energy advances as Q_s' = A Q_s + E with E the
signed ground energy (+ charging), the measured counterpart of eq. (1).

All energies in GJ per period, flows in m³/h, temperatures in °C.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from agents import ates_model as am
from agents.ates_model import AtesParams, pump_electricity_gj
from grid import physics

__all__ = [
    "Doublet",
    "WellFlowOut",
    "PlantOutcome",
    "apply_flow",
    "model_step",
    "plant_step",
    "conventional_step",
    "measured_delta_t_k",
]

#: A doublet whose usable temperature difference is below this is not pumped [K].
MIN_DELTA_T_K = 0.1


@dataclass(frozen=True)
class Doublet:
    """One permitted doublet of a building."""

    warm_well_id: str
    cold_well_id: str
    active_from: int = 0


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
) -> PlantOutcome:
    """The one plant step: the accepted flow applied for one period.

    Without ``doublets`` the plant is the ATES model itself (:func:`model_step`,
    with the plan's ``modes``); with them (a two-way coupled grid) it is
    :func:`plant_step` on the wells' measured temperatures.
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
    )


def measured_delta_t_k(
    doublets: list[Doublet],
    well_temps_c: dict[str, float],
    heating: bool,
    warm_inj_c: float,
    cold_inj_c: float,
    ambient_c: float,
) -> float:
    """Mean usable temperature difference over the doublets [K] (heating: T_warm - T_cold,inj;
    cooling: T_warm,inj - T_cold); a well the aquifer has not reported yet is at ambient."""
    if not doublets:
        return 0.0
    if heating:
        vals = [well_temps_c.get(d.warm_well_id, ambient_c) - cold_inj_c for d in doublets]
    else:
        vals = [warm_inj_c - well_temps_c.get(d.cold_well_id, ambient_c) for d in doublets]
    return max(0.0, sum(vals) / len(vals))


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
) -> PlantOutcome:
    """Apply one accepted pump flow for one period (see the module doc).

    ``params`` are the building's storage-model parameters (flow bounds for
    all its doublets together); ``doublets`` the active ones; ``well_temps_c``
    the last reported well temperatures.
    """
    n = len(doublets)
    if n == 0:
        return conventional_step(q_s_gj, demand_gj, params.loss_a, backup_capacity_gj)
    u = min(max(float(u_m3_per_h), params.u_min_m3_per_h), params.u_max_m3_per_h)
    d = float(demand_gj)
    tau_h = params.tau_h
    c_w = physics.WATER_HEAT_CAPACITY_J_PER_M3_K / physics.J_PER_GJ  # GJ per m³ K
    heating = u < 0
    # per doublet: usable ΔT at its extracting well
    dts = []
    for db in doublets:
        if heating:
            t_ex = well_temps_c.get(db.warm_well_id, ambient_c)
            dts.append((t_ex, t_ex - cold_inj_c))
        else:
            t_ex = well_temps_c.get(db.cold_well_id, ambient_c)
            dts.append((t_ex, warm_inj_c - t_ex))
    q_each = abs(u) / n
    pumped = [dt >= MIN_DELTA_T_K for _, dt in dts] if u != 0 else [False] * n
    ground = sum(c_w * q_each * tau_h * dt for (_, dt), on in zip(dts, pumped) if on)
    alpha = params.alpha
    # what the building can take: heat up to its heat demand, cold up to its surplus
    if heating:
        room = max(d, 0.0) / alpha
    else:
        room = max(-d, 0.0)
    scale = 1.0 if ground <= room or ground == 0 else room / ground
    clamped = ground * (1.0 - scale)
    q_each *= scale
    ground *= scale
    if any(pumped) and q_each * sum(pumped) < params.u_run_min_m3_per_h - 1e-9:
        clamped += ground  # below the pump's minimum running flow: off
        q_each, ground = 0.0, 0.0
    if ground <= 0.0:
        pumped = [False] * n
        q_each = 0.0
        ground = 0.0
    u_applied = -q_each * sum(pumped) if heating else q_each * sum(pumped)
    wells = []
    for db, (t_ex, _), on in zip(doublets, dts, pumped):
        q = q_each if on else 0.0
        if heating:
            wells.append(WellFlowOut(db.warm_well_id, "warm", -q, ambient_c, t_ex if q else None))
            wells.append(WellFlowOut(db.cold_well_id, "cold", q, cold_inj_c if q else ambient_c, None))
        else:
            wells.append(WellFlowOut(db.warm_well_id, "warm", q, warm_inj_c if q else ambient_c, None))
            wells.append(WellFlowOut(db.cold_well_id, "cold", -q, ambient_c, t_ex if q else None))
    if heating and ground > 0:
        s_h, s_n = 1, 0
        heat, cold = alpha * ground, 0.0
        hp_elec = ground / (params.cop - 1.0)
        energy_in = -ground
    elif ground > 0:
        s_h, s_n = 0, 1
        heat, cold = 0.0, ground
        hp_elec = 0.0
        energy_in = ground
    else:
        s_h = s_n = 0
        heat = cold = hp_elec = energy_in = 0.0
    served = heat if d > 0 else cold
    backup, unmet = _backup(abs(d) - served, backup_capacity_gj)
    elec = hp_elec + float(pump_electricity_gj(u_applied, params))
    return PlantOutcome(
        u_m3_per_h=u_applied,
        energy_in_gj=energy_in,
        q_next_gj=params.loss_a * q_s_gj + energy_in,
        s_h=s_h,
        s_n=s_n,
        delivered_heat_gj=heat,
        delivered_cold_gj=cold,
        backup_gj=backup,
        unmet_gj=unmet,
        electricity_gj=elec,
        ground_energy_gj=ground,
        clamped_gj=clamped,
        wells=tuple(wells),
        thermal_output_gj=-heat if heating else cold,
    )
