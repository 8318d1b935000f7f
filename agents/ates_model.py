"""Control-oriented ATES model of Rostampour et al. (2016), eq. (1)-(3).

The ATES doublet is a signed thermal "battery" (paper Section 2.1):

    Q_s[k+1] = A * Q_s[k] + B * u[k]                       (1)-(3)
    B        = rho_w * c_w * dT_aq * tau                    (2)
    Q_th[k]  = (alpha * s_h[k] + s_n[k]) * Q_s[k]           (3), alpha = COP / (COP - 1)

Units (one consistent reading of the paper, see docs/mpc.md):

* energy in **GJ** (stored energy ``q_s_gj``, demand, output, electricity);
* pump flow ``u`` in **m3/h**, one period ``tau`` in hours (168 h = one week);
* so ``B`` is in **GJ per (m3/h) per period** (GJ*h/m3): rho_w c_w dT_aq tau
  = 1000 kg/m3 * 4200 J/(kg K) * 10 K * 168 h = 7.056e9 J*h/m3 = 7.056 GJ*h/m3
  (the paper's Table 2 value "7056 MJ*h/m3"). ``B * u`` is the energy a flow
  ``u`` held for one period carries through the heat exchanger.

Sign conventions:

* ``u > 0`` charges: warm season, water from the cold well through the heat
  exchanger into the warm well (cooling the building, storing its surplus);
  ``u < 0`` discharges: cold season, warm well -> heat pump -> cold well.
* ``q_s > 0``: net warm energy in store; ``q_s < 0``: net cold in store.
* demand ``Q_b > 0``: heat demand (cold season); ``Q_b < 0``: surplus heat to
  store (warm season); ``Q_b = 0``: storing mode (paper Table 1).
* ``Q_th`` carries the opposite sign of the demand it serves, so the
  tracking residual is ``Q_b + Q_th`` (paper eq. 4a); the part of the demand
  the ATES does not meet is ``backup = Q_b + Q_th`` (positive: heat from a
  boiler, negative: surplus removed by a chiller / dry cooler).

Two output models share eq. (1)-(2):

* ``"stored"`` (paper2016): eq. (3) literally, output proportional to the
  stored energy level.
* ``"flow"`` (physical): the output of a week is the energy moved through the
  heat exchanger by that week's flow, ``Q_th = B * (alpha * u_h + u_n)`` with
  ``u = u_h + u_n``, ``u_h <= 0`` while heating (``s_h = 1``) and ``u_n >= 0``
  while cooling (``s_n = 1``). This is eq. (3) with ``Q_s`` replaced by the
  period's exchanged energy ``B u``.

Everything here is a pure function of arrays and an :class:`AtesParams`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from grid import physics
from grid.errors import ConfigError, require_finite, require_range

#: Joules per gigajoule, and GJ per kWh.
J_PER_GJ = 1e9
GJ_PER_KWH = 3.6e-3

OutputModel = Literal["stored", "flow"]
ModeRule = Literal["paper", "optional"]


@dataclass(frozen=True)
class AtesParams:
    """Parameters of one building's ATES doublet and its MPC.

    Every field carries its unit in its name (or, for dimensionless ones,
    says so here). Validation runs on construction and raises
    :class:`grid.errors.ConfigError` naming the field, value and range.
    """

    name: str
    #: A, lumped loss coefficient per period, dimensionless, in [0, 1).
    loss_a: float
    #: Water density rho_w [kg/m3].
    rho_w_kg_per_m3: float = 1000.0
    #: Water specific heat capacity c_w [J/(kg K)].
    c_w_j_per_kg_k: float = 4200.0
    #: Temperature difference between warm and cold wells dT_aq [K].
    delta_t_aq_k: float = 10.0
    #: Sampling period tau [h].
    tau_h: float = physics.PERIOD_H
    #: Heat-pump coefficient of performance, dimensionless, > 1: the nominal COP the MPC plans with
    #: (alpha = COP / (COP - 1)), reached with source water at ``hp_source_temp_c`` and supply at
    #: ``hp_supply_temp_c``.
    cop: float = 4.0
    #: Nominal source temperature of the heat pump [°C]: the warm well giving back water at its
    #: injection temperature (16 °C, the middle of the 14-18 °C warm wells of Dutch practice).
    hp_source_temp_c: float = 16.0
    #: Nominal supply temperature of the heat pump [°C] (low-temperature heating).
    hp_supply_temp_c: float = physics.NOMINAL_HEATING_SUPPLY_TEMP_C
    #: Bounds on the stored energy (4d) [GJ].
    q_min_gj: float = -1000.0
    q_max_gj: float = 1000.0
    #: Bounds on the pump flow (4e) [m3/h]; u_min <= 0 <= u_max.
    u_min_m3_per_h: float = -5.0
    u_max_m3_per_h: float = 5.0
    #: Smallest |u| [m3/h] while a mode is on (semi-continuous flow); 0 = none.
    u_run_min_m3_per_h: float = 0.0
    #: Pump efficiency eta_p [kWh per m3 per m of filter screen] (paper Table 2
    #: lists it as kWh/m3 and multiplies by the screen length h_p).
    eta_p_kwh_per_m3_m: float = 0.15
    #: Length of the filter screen h_p [m].
    screen_length_m: float = 20.0
    #: Number of pumps n_p, dimensionless (informative; paper Table 2).
    n_pumps: int = 1
    #: "stored" = eq. (3) as printed; "flow" = output from the period's flow.
    output_model: OutputModel = "stored"
    #: "paper" = (4c) both ways: the demand's sign forces the mode.
    #: "optional" = only the implications s_h -> Q_b > 0 and s_n -> Q_b < 0:
    #: the pump may stay off (storing) and backup covers the demand.
    mode_rule: ModeRule = "paper"
    #: MLD constant epsilon of (4c) [GJ] (paper: 1e-6).
    eps_gj: float = 1e-6
    #: |demand| below this [GJ/period] is storing mode (never both modes on).
    demand_deadband_gj: float = 1e-3
    #: Volume each well holds when the store is balanced (Q_s = 0) [m3];
    #: None when the preset does not model volumes.
    well_volume_m3: float | None = None
    #: MPC prediction horizon N [periods].
    horizon: int = 45
    #: Leading horizon steps whose modes are binary; the rest are relaxed to
    #: [0, 1]. None = every step binary (the paper's problem).
    binary_steps: int | None = None

    def __post_init__(self) -> None:
        require_range("loss_a", self.loss_a, 0.0, 1.0, high_open=True)
        require_range("rho_w_kg_per_m3", self.rho_w_kg_per_m3, 0.0, None, low_open=True)
        require_range("c_w_j_per_kg_k", self.c_w_j_per_kg_k, 0.0, None, low_open=True)
        require_range("delta_t_aq_k", self.delta_t_aq_k, 0.0, None, low_open=True)
        require_range("tau_h", self.tau_h, 0.0, None, low_open=True)
        require_range("cop", self.cop, 1.0, None, low_open=True)
        require_finite("hp_source_temp_c", self.hp_source_temp_c)
        require_range(
            "hp_supply_temp_c",
            self.hp_supply_temp_c,
            self.hp_source_temp_c + physics.MIN_HEAT_PUMP_LIFT_K,
            200.0,
        )
        require_finite("q_max_gj", self.q_max_gj)
        require_range("q_min_gj", self.q_min_gj, None, self.q_max_gj, high_open=True)
        require_range("u_max_m3_per_h", self.u_max_m3_per_h, 0.0, None, low_open=True)
        require_range("u_min_m3_per_h", self.u_min_m3_per_h, None, 0.0)
        require_range(
            "u_run_min_m3_per_h",
            self.u_run_min_m3_per_h,
            0.0,
            min(self.u_max_m3_per_h, -self.u_min_m3_per_h),
        )
        require_range("eta_p_kwh_per_m3_m", self.eta_p_kwh_per_m3_m, 0.0, None)
        require_range("screen_length_m", self.screen_length_m, 0.0, None)
        if self.output_model not in ("stored", "flow"):
            raise ConfigError("output_model", self.output_model, "one of 'stored', 'flow'")
        if self.mode_rule not in ("paper", "optional"):
            raise ConfigError("mode_rule", self.mode_rule, "one of 'paper', 'optional'")
        if self.output_model == "stored" and self.u_run_min_m3_per_h > 0:
            raise ConfigError(
                "u_run_min_m3_per_h",
                self.u_run_min_m3_per_h,
                "allowed range [0, 0] with output_model 'stored'",
                "a minimum running flow needs the flow output model",
            )
        require_range("eps_gj", self.eps_gj, 0.0, None, low_open=True)
        require_range("demand_deadband_gj", self.demand_deadband_gj, self.eps_gj, None)
        if self.well_volume_m3 is not None:
            require_range("well_volume_m3", self.well_volume_m3, 0.0, None, low_open=True)
        require_int("horizon", self.horizon, 1)
        require_int("n_pumps", self.n_pumps, 1)
        if self.binary_steps is not None:
            require_int("binary_steps", self.binary_steps, 1)

    # -- derived quantities -------------------------------------------------
    @property
    def b_gj_h_per_m3(self) -> float:
        """B = rho_w c_w dT_aq tau [GJ per (m3/h) per period]."""
        return b_coefficient_gj_h_per_m3(self.rho_w_kg_per_m3, self.c_w_j_per_kg_k, self.delta_t_aq_k, self.tau_h)

    @property
    def alpha(self) -> float:
        """Heat-pump factor alpha = COP / (COP - 1), dimensionless."""
        return heat_pump_alpha(self.cop)

    @property
    def carnot_efficiency(self) -> float:
        """eta_c of the heat pump, fixed so that the Carnot-fraction COP equals ``cop`` at the
        nominal point (:func:`grid.physics.carnot_efficiency`), dimensionless."""
        return physics.carnot_efficiency(self.cop, self.hp_source_temp_c, self.hp_supply_temp_c)

    def heat_pump_cop(self, source_temp_c: float, supply_temp_c: float | None = None) -> float:
        """COP_heat = eta_c T_supply / (T_supply - T_source) (K) at a source (extraction) temperature
        [°C]; ``supply_temp_c`` defaults to the nominal ``hp_supply_temp_c``."""
        supply = self.hp_supply_temp_c if supply_temp_c is None else supply_temp_c
        return physics.carnot_fraction_cop(source_temp_c, supply, self.carnot_efficiency)

    @property
    def energy_per_m3_gj(self) -> float:
        """Energy one m3 carries between the wells, rho_w c_w dT_aq [GJ/m3]."""
        return self.rho_w_kg_per_m3 * self.c_w_j_per_kg_k * self.delta_t_aq_k / J_PER_GJ

    @property
    def pump_gj_per_m3_per_h(self) -> float:
        """Pump electricity per period per unit flow, eta_p h_p tau [GJ per m3/h]."""
        return self.eta_p_kwh_per_m3_m * self.screen_length_m * self.tau_h * GJ_PER_KWH

    @property
    def energy_scale_gj(self) -> float:
        """A typical energy of one period, B * max|u| [GJ] (objective scaling)."""
        return self.b_gj_h_per_m3 * max(self.u_max_m3_per_h, -self.u_min_m3_per_h)

    def replace(self, **changes: Any) -> AtesParams:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        """Fields plus the derived B and alpha, for summaries."""
        out = dataclasses.asdict(self)
        out["b_gj_h_per_m3"] = self.b_gj_h_per_m3
        out["alpha"] = self.alpha
        out["carnot_efficiency"] = self.carnot_efficiency
        return out


def require_int(field: str, value: Any, low: int) -> int:
    """``value`` as int if it is an integer >= ``low`` (bools refused), else ConfigError."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ConfigError(field, value, f"an integer >= {low}")
    return int(value)


# -- presets ------------------------------------------------------------------

#: Paper Table 2 and Section 2.3. Q bounds: the paper prints +-1e6 "J"; read
#: as +-1e6 MJ = +-1000 GJ (the only reading under which B in MJ*h/m3 and the
#: bounds are in the same unit family; the bound never binds with A = 0.65 and
#: |u| <= 5 m3/h, where |Q_s| <= B*5/(1-A) ~ 101 GJ). See docs/mpc.md.
PAPER2016 = AtesParams(
    name="paper2016",
    loss_a=0.65,
    rho_w_kg_per_m3=1000.0,
    c_w_j_per_kg_k=4200.0,
    delta_t_aq_k=10.0,
    tau_h=physics.PERIOD_H,
    cop=4.0,
    q_min_gj=-1000.0,
    q_max_gj=1000.0,
    u_min_m3_per_h=-5.0,
    u_max_m3_per_h=5.0,
    u_run_min_m3_per_h=0.0,
    eta_p_kwh_per_m3_m=0.15,
    screen_length_m=20.0,
    n_pumps=1,
    output_model="stored",
    mode_rule="paper",
    horizon=45,
    binary_steps=None,
)

#: A physically consistent doublet for grid scenarios (Bloemendal & Hartog 2018: Dutch
#: low-temperature ATES, warm 14-18 C / cold 6-9 C, yearly 1e5 m3 per well,
#: flows up to ~100-150 m3/h per doublet). dT_aq = 8 K, so one m3 carries
#: 4.18 MJ/(m3 K) * 8 K = 0.0334 GJ and B = 5.618 GJ per (m3/h) per week (the
#: platform's one water heat capacity, grid.physics; the paper2016 preset keeps
#: the paper's 4200 J/(kg K) of Table 2).
#: Each well holds 100 000 m3 when balanced, so |Q_s| <= 1e5 * 0.03344 = 3344 GJ
#: (one well full, the other empty). A = 0.99 per week: 0.99**26 ~ 0.77 after a
#: half-year of storage, within the recovery efficiencies reported for Dutch
#: systems (Bloemendal & Hartog 2018). The pump runs at 10..100 m3/h or not at
#: all. Pump energy 0.005 kWh/(m3 m) * 30 m screen = 0.15 kWh/m3.
PHYSICAL = AtesParams(
    name="physical",
    loss_a=0.99,
    rho_w_kg_per_m3=physics.WATER_DENSITY_KG_PER_M3,
    c_w_j_per_kg_k=physics.WATER_SPECIFIC_HEAT_J_PER_KG_K,
    delta_t_aq_k=8.0,
    tau_h=physics.PERIOD_H,
    cop=4.0,
    q_min_gj=-3344.0,
    q_max_gj=3344.0,
    u_min_m3_per_h=-100.0,
    u_max_m3_per_h=100.0,
    u_run_min_m3_per_h=10.0,
    eta_p_kwh_per_m3_m=0.005,
    screen_length_m=30.0,
    n_pumps=1,
    output_model="flow",
    mode_rule="optional",
    demand_deadband_gj=0.1,
    well_volume_m3=100_000.0,
    horizon=45,
    binary_steps=4,
)

PRESETS: dict[str, AtesParams] = {p.name: p for p in (PAPER2016, PHYSICAL)}


def get_preset(name: str) -> AtesParams:
    """The named preset, or :class:`ConfigError` listing the known names."""
    try:
        return PRESETS[name]
    except (KeyError, TypeError):
        raise ConfigError("preset", name, "one of " + ", ".join(sorted(PRESETS))) from None


# -- pure functions -------------------------------------------------------------


def b_coefficient_gj_h_per_m3(
    rho_w_kg_per_m3: float, c_w_j_per_kg_k: float, delta_t_aq_k: float, tau_h: float
) -> float:
    """Eq. (2): B = rho_w c_w dT_aq tau, returned in GJ*h/m3."""
    return rho_w_kg_per_m3 * c_w_j_per_kg_k * delta_t_aq_k * tau_h / J_PER_GJ


def heat_pump_alpha(cop: float) -> float:
    """alpha = COP / (COP - 1): heat delivered per unit heat drawn from the well."""
    return cop / (cop - 1.0)


def aquifer_energy_gj(u_m3_per_h: ArrayLike, params: AtesParams) -> NDArray[np.float64]:
    """Eq. (2): Q_aq = B u, the energy a period's flow puts into storage [GJ]."""
    return params.b_gj_h_per_m3 * np.asarray(u_m3_per_h, dtype=np.float64)


def next_state(q_s_gj: ArrayLike, u_m3_per_h: ArrayLike, params: AtesParams) -> NDArray[np.float64]:
    """Eq. (1)/(3a): Q_s[k+1] = A Q_s[k] + B u[k] [GJ]."""
    return params.loss_a * np.asarray(q_s_gj, dtype=np.float64) + aquifer_energy_gj(u_m3_per_h, params)


def simulate(q_s0_gj: float, u_m3_per_h: ArrayLike, params: AtesParams) -> np.ndarray:
    """Stored energy over a flow sequence: array of len(u) + 1 starting at q_s0."""
    u = np.asarray(u_m3_per_h, dtype=np.float64).ravel()
    q = np.empty(u.size + 1)
    q[0] = q_s0_gj
    for k, uk in enumerate(u):
        q[k + 1] = next_state(q[k], uk, params)
    return q


def thermal_output(
    q_s_gj: ArrayLike, u_m3_per_h: ArrayLike, s_h: ArrayLike, s_n: ArrayLike, params: AtesParams
) -> NDArray[np.float64]:
    """Eq. (3b): the period's output Q_th [GJ] (sign opposite to the demand).

    ``"stored"``: (alpha s_h + s_n) Q_s. ``"flow"``: (alpha s_h + s_n) B u.
    """
    gain = params.alpha * np.asarray(s_h, dtype=np.float64) + np.asarray(s_n, dtype=np.float64)
    if params.output_model == "stored":
        return gain * np.asarray(q_s_gj, dtype=np.float64)
    return gain * aquifer_energy_gj(u_m3_per_h, params)


def heat_pump_electricity_gj(
    q_s_gj: ArrayLike, u_m3_per_h: ArrayLike, s_h: ArrayLike, params: AtesParams
) -> NDArray[np.float64]:
    """P_hp = (heat drawn from the aquifer) / (COP - 1) while heating [GJ], >= 0.

    ``"stored"``: |Q_s| s_h / (COP - 1) (paper); ``"flow"``: |B u| s_h / (COP - 1).
    """
    drawn = q_s_gj if params.output_model == "stored" else aquifer_energy_gj(u_m3_per_h, params)
    magnitude: NDArray[np.float64] = np.abs(np.asarray(drawn, dtype=np.float64))
    return magnitude * np.asarray(s_h, dtype=np.float64) / (params.cop - 1.0)


def pump_electricity_gj(u_m3_per_h: ArrayLike, params: AtesParams) -> NDArray[np.float64]:
    """P_s = eta_p h_p tau |u| [GJ per period], >= 0 (paper Section 2.2)."""
    magnitude: NDArray[np.float64] = np.abs(np.asarray(u_m3_per_h, dtype=np.float64))
    return params.pump_gj_per_m3_per_h * magnitude


def storing_mask(demand_gj: ArrayLike, params: AtesParams) -> np.ndarray:
    """True where |demand| is below the dead band: storing mode (Table 1)."""
    d = np.asarray(demand_gj, dtype=np.float64)
    mask: np.ndarray = np.abs(d) < params.demand_deadband_gj
    return mask


def modes_from_demand(demand_gj: ArrayLike, params: AtesParams) -> tuple[np.ndarray, np.ndarray]:
    """Table 1: (s_h, s_n) as 0/1 floats from the demand's sign.

    Heat demand above the dead band -> s_h = 1; surplus below minus the dead
    band -> s_n = 1; otherwise storing (both 0). Never both at once.
    """
    d = np.asarray(demand_gj, dtype=np.float64)
    band = params.demand_deadband_gj
    return (d >= band).astype(float), (d <= -band).astype(float)


def stored_volume_m3(q_s_gj: ArrayLike, params: AtesParams) -> NDArray[np.float64]:
    """Net volume-equivalent of the stored energy, Q_s / (rho_w c_w dT_aq) [m3].

    Positive: that much more water sits in the warm well than at balance;
    negative: in the cold well.
    """
    return np.asarray(q_s_gj, dtype=np.float64) / params.energy_per_m3_gj


def well_volumes_m3(q_s_gj: ArrayLike, params: AtesParams) -> tuple[np.ndarray, np.ndarray]:
    """(warm, cold) well volumes [m3] for stored energy Q_s.

    A doublet moves water between its wells, so warm + cold stays
    2 * ``well_volume_m3``; at Q_s = 0 both hold ``well_volume_m3``. The loss
    factor A is read as the stored volume's heat fading, which this
    volume-equivalent view folds into the same signed state.
    """
    if params.well_volume_m3 is None:
        raise ConfigError("well_volume_m3", None, "a positive volume in m3", f"preset {params.name!r} has none")
    v = stored_volume_m3(q_s_gj, params)
    return params.well_volume_m3 + v, params.well_volume_m3 - v


def steady_state_gj(u_m3_per_h: float, params: AtesParams) -> float:
    """Fixed point of eq. (1) under a constant flow: B u / (1 - A) [GJ]."""
    return params.b_gj_h_per_m3 * u_m3_per_h / (1.0 - params.loss_a)


__all__ = [
    "AtesParams",
    "PRESETS",
    "PAPER2016",
    "PHYSICAL",
    "get_preset",
    "b_coefficient_gj_h_per_m3",
    "heat_pump_alpha",
    "aquifer_energy_gj",
    "next_state",
    "simulate",
    "thermal_output",
    "heat_pump_electricity_gj",
    "pump_electricity_gj",
    "storing_mask",
    "modes_from_demand",
    "stored_volume_m3",
    "well_volumes_m3",
    "require_int",
    "steady_state_gj",
]
