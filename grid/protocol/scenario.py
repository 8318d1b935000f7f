"""Scenario files (TOML): what a run simulates.

A scenario is one TOML file (shipped ones live in ``grid/protocol/scenarios/`` and are
addressed by name, e.g. ``default`` or ``smoke``). Loading it

* rejects every unknown key (a typo is an error naming the key),
* range-checks every value; every error is a :class:`grid.errors.ConfigError`
  of the form ``section.key = value: allowed range [lo, hi]``,
* derives everything random from the one ``seed``: the doublet positions
  (``layout = "random"``), each building's demand scale, the weather series
  and the demand noise. The same file gives the same run.

Every process of a run loads the same scenario (by name, or by path on one
host), so they agree on the buildings, wells and timing without exchanging
them. See ``docs/runtime.md`` for the field list with units.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from grid import physics
from grid.errors import ConfigError, require_range

#: MPC presets the agents know (validated again by the agent against agents.ates_model).
MPC_PRESETS = ("paper2016", "physical")
DEMAND_MODELS = ("degree_day", "paper")
AQUIFER_BACKENDS = ("embedded", "mf6")
ALGORITHMS = ("accept", "admm", "centralized")
#: balancing windows: "custom" = balance_window_periods; "year"; "legal" = 5 years (Dutch law)
BALANCE_WINDOWS = ("custom", "year", "legal")
BALANCE_SCOPES = ("area", "building")
#: "random" / "explicit": doublets placed before the run; "plots": every building owns a plot
#: and starts conventional; doublets come from permits during the run ([adoption])
LAYOUTS = ("random", "explicit", "plots")

AQUIFER_SIZE_M = 1000.0  # the paper's 1000 m x 1000 m domain (Section 3)


# --------------------------------------------------------------------------- field specs


@dataclass(frozen=True)
class _F:
    """One scalar field: type, default, allowed range or choices."""

    kind: type
    default: Any
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    low_open: bool = False

    def check(self, key: str, value: Any) -> Any:
        if self.kind is str:
            if not isinstance(value, str):
                raise ConfigError(key, value, "a string")
            if self.choices is not None and value not in self.choices:
                raise ConfigError(key, value, "one of " + ", ".join(self.choices))
            if len(value) > 200:
                raise ConfigError(key, value[:40] + "...", "at most 200 characters")
            return value
        if self.kind is bool:
            if not isinstance(value, bool):
                raise ConfigError(key, value, "true or false")
            return value
        if self.kind is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(key, value, f"an integer in [{_fmt(self.low)}, {_fmt(self.high)}]")
            require_range(key, value, self.low, self.high)
            return int(value)
        # float: ints are accepted
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(key, value, f"a number in {_interval(self)}")
        return require_range(key, value, self.low, self.high, low_open=self.low_open)


def _fmt(x: float | None) -> str:
    return "-inf" if x is None else f"{x:g}"


def _interval(f: _F) -> str:
    left = "(" if f.low_open or f.low is None else "["
    return f"{left}{_fmt(f.low)}, {_fmt(f.high) if f.high is not None else 'inf'}]"


TOP = {
    "name": _F(str, "unnamed"),
    "description": _F(str, ""),
    "seed": _F(int, 0, 0, 2**32 - 1),
    "periods": _F(int, 180, 1, 5000),
    "period_h": _F(float, 168.0, 0.0, 8760.0, low_open=True),
    "horizon": _F(int, 45, 1, 260),
}

SECTIONS: dict[str, dict[str, _F]] = {
    "mpc": {
        "preset": _F(str, "physical", choices=MPC_PRESETS),
        "time_limit_s": _F(float, 10.0, 0.0, 600.0, low_open=True),
        "mip_gap": _F(float, 1e-3, 0.0, 1.0),
    },
    "demand": {
        "model": _F(str, "degree_day", choices=DEMAND_MODELS),
        # degree-day model [GJ per K*day]; each building draws a scale in [scale_min, scale_max]
        "heat_gj_per_kd": _F(float, 2.5, 0.0, 1000.0),
        "cool_gj_per_kd": _F(float, 6.0, 0.0, 1000.0),
        "heating_base_c": _F(float, 14.0, -30.0, 40.0),
        "cooling_base_c": _F(float, 16.0, -30.0, 40.0),
        # paper profile [GJ per week]
        "heat_peak_gj": _F(float, 200.0, 0.0, 1e5),
        "surplus_peak_gj": _F(float, 150.0, 0.0, 1e5),
        "scale_min": _F(float, 0.7, 0.0, 100.0),
        "scale_max": _F(float, 1.3, 0.0, 100.0),
        "noise_rel": _F(float, 0.05, 0.0, 1.0),
        "weather_mean_c": _F(float, 10.5, -30.0, 40.0),
        "weather_amplitude_k": _F(float, 7.5, 0.0, 40.0),
        "weather_noise_k": _F(float, 1.5, 0.0, 20.0),
        "start_week": _F(int, 0, 0, 51),
    },
    "buildings": {
        "count": _F(int, 10, 1, 200),
        "layout": _F(str, "random", choices=LAYOUTS),
        # minimum distance between wells of opposite type, in design thermal radii (paper: 2.25, 2.75, 3)
        "spacing_factor": _F(float, 3.0, 0.5, 10.0),
        # minimum distance between wells of the same type of different buildings [R_th]
        "same_kind_factor": _F(float, 1.0, 0.0, 10.0),
        # stored volume per well and season used for the design thermal radius [m3]
        "design_volume_m3": _F(float, 100_000.0, 1.0, 1e8),
        "margin_m": _F(float, 60.0, 0.0, 400.0),
        # layout "plots": columns of the plot grid (0 = ceil(sqrt(count)))
        "plot_columns": _F(int, 0, 0, 200),
        # heat the backup boiler / chiller of a building can supply per period [GJ]; the rest is unmet
        "backup_capacity_gj": _F(float, 1e6, 0.0, 1e9),
    },
    "adoption": {
        # buildings adopt ATES (and add doublets) during the run; needs buildings.layout = "plots"
        "enabled": _F(bool, False),
        # per-period probability that a building whose payback rule says yes asks for a permit
        "hazard_per_period": _F(float, 0.05, 0.0, 1.0),
        # no decisions before this period
        "first_period": _F(int, 0, 0, 5000),
        # investment per doublet [EUR] and energy prices [EUR/GJ] of the payback rule
        "capex_eur_per_doublet": _F(float, 400_000.0, 0.0, 1e9),
        "gas_price_eur_per_gj": _F(float, 30.0, 0.0, 1e4),
        "electricity_price_eur_per_gj": _F(float, 60.0, 0.0, 1e4),
        "max_payback_years": _F(float, 15.0, 0.0, 200.0),
        # periods from the grant until the doublet pumps
        "construction_delay_periods": _F(int, 4, 0, 520),
        "max_doublets": _F(int, 3, 1, 20),
        # a building with this share of its demand (last expand_window_periods) on backup asks for another doublet
        "expand_backup_share": _F(float, 0.3, 0.0, 1.0),
        "expand_window_periods": _F(int, 26, 1, 520),
        # denials a building accepts before it gives up, and the wait before it asks again
        "max_denials": _F(int, 3, 0, 100),
        "retry_after_periods": _F(int, 8, 1, 520),
        # random sites the permit authority tries inside the plot (K)
        "site_tries": _F(int, 40, 1, 10_000),
    },
    "aquifer": {
        "backend": _F(str, "embedded", choices=AQUIFER_BACKENDS),
        "cell_size_m": _F(float, 10.0, 2.0, 250.0),
        "field_every": _F(int, 4, 1, 10_000),
        "warm_injection_temp_c": _F(float, 16.0, 0.0, 100.0),
        "cold_injection_temp_c": _F(float, 8.0, 0.0, 100.0),
        "ambient_temp_c": _F(float, 12.0, 0.0, 100.0),
        "regional_gradient": _F(float, 0.0, 0.0, 0.1),
        # aquifer thickness (= well screen length) and the solid's properties (heat capacity c_aq)
        "thickness_m": _F(float, 20.0, 1.0, 500.0),
        "porosity": _F(float, 0.3, 0.01, 0.9),
        "solid_density_kg_per_m3": _F(float, 2640.0, 500.0, 5000.0),
        "solid_heat_capacity_j_per_kg_k": _F(float, 710.0, 100.0, 5000.0),
    },
    "coordination": {
        "algorithm": _F(str, "accept", choices=ALGORITHMS),
        "max_rounds": _F(int, 10, 0, 1000),
        "round_deadline_ms": _F(float, 20_000.0, 10.0, 600_000.0),
        "applied_deadline_ms": _F(float, 5_000.0, 10.0, 600_000.0),
        "aquifer_deadline_ms": _F(float, 60_000.0, 10.0, 3_600_000.0),
        "startup_timeout_s": _F(float, 120.0, 0.1, 3600.0),
        # agents switch to local control after this long without the coordinator
        "coordinator_timeout_s": _F(float, 60.0, 0.1, 3600.0),
        # coupling limits (docs/coordination.md): dT_max at every well from other buildings'
        # opposite wells [K], and the net-zero balance over each balancing window [GJ]
        "interaction_limit_k": _F(float, 0.5, 0.0, 100.0, low_open=True),
        "balance_window": _F(str, "custom", choices=BALANCE_WINDOWS),
        "balance_window_periods": _F(int, 52, 1, 5000),
        "balance_tolerance_gj": _F(float, 100.0, 0.0, 1e9),
        "balance_scope": _F(str, "area", choices=BALANCE_SCOPES),
        "enforce_interaction": _F(bool, True),
        "enforce_balance": _F(bool, True),
        # ADMM: initial penalty [cost units per GJ^2], rounds with the MIQP before the binaries are fixed
        "rho": _F(float, 0.02, 0.0, 1e6, low_open=True),
        "fix_binaries_after": _F(int, 8, 1, 1000),
        # centralized mode: the joint MIQP's relative gap and time limit per period
        "central_mip_gap": _F(float, 1e-3, 0.0, 1.0),
        "central_time_limit_s": _F(float, 20.0, 0.0, 3600.0, low_open=True),
        # ADMM also solves each period's centralized MIQP from the same state (the optimality gap)
        "compare_centralized": _F(bool, False),
        # the ADMM finish tries agents' other binaries one by one only up to this many agents
        "finish_greedy_max_agents": _F(int, 12, 0, 1000),
    },
    "security": {
        # TLS on every link (mutual where the role has a certificate), user/password per role and a
        # default-deny access-control policy generated from the roles (docs/security.md)
        "enabled": _F(bool, False),
        "tls": _F(bool, True),
        "auth": _F(bool, True),
        "access_control": _F(bool, True),
        # an existing folder made by `grid certs` (CA, role certificates, credentials.txt);
        # "" = `grid run` makes a fresh set in the run folder
        "certs_dir": _F(str, ""),
    },
    "ghg": {
        # emission factors (natural gas 0.18-0.20, Dutch grid 0.3-0.45 kg CO2/kWh); scenario parameters by design
        "gas_kg_co2_per_kwh": _F(float, 0.185, 0.0, 2.0),
        "electricity_kg_co2_per_kwh": _F(float, 0.35, 0.0, 2.0),
        "boiler_efficiency": _F(float, 0.92, 0.0, 1.0, low_open=True),
        "chiller_eer": _F(float, 3.5, 0.0, 50.0, low_open=True),
    },
}

SITE = {
    "id": _F(str, ""),
    "warm_xy_m": None,  # [x, y]
    "cold_xy_m": None,
    "demand_scale": _F(float, 1.0, 0.0, 100.0),
}


# --------------------------------------------------------------------------- result types


@dataclass(frozen=True)
class Section:
    """Values of one section as attributes (frozen)."""

    values: dict[str, Any]

    def __getattr__(self, name: str) -> Any:
        try:
            return self.__dict__["values"][name]
        except KeyError:
            raise AttributeError(name) from None


@dataclass(frozen=True)
class BuildingSite:
    """One building: its pre-placed doublet or its plot (positions in the aquifer's coordinates).

    ``warm_xy_m`` / ``cold_xy_m`` are set for the pre-placed layouts
    ("random", "explicit"; the doublet exists from period 0) and None for
    "plots", where the building starts conventional and ``plot_m``
    (x_min, x_max, y_min, y_max) is where its permitted wells may go.
    """

    building_id: str
    index: int
    warm_xy_m: tuple[float, float] | None
    cold_xy_m: tuple[float, float] | None
    demand_scale: float
    seed: int
    plot_m: tuple[float, float, float, float] | None = None

    @property
    def preplaced(self) -> bool:
        return self.warm_xy_m is not None and self.cold_xy_m is not None

    @property
    def warm_well_id(self) -> str:
        return f"{self.building_id}-warm"

    @property
    def cold_well_id(self) -> str:
        return f"{self.building_id}-cold"


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    seed: int
    periods: int
    period_h: float
    horizon: int
    mpc: Section
    demand: Section
    buildings: Section
    aquifer: Section
    coordination: Section
    ghg: Section
    adoption: Section
    security: Section
    sites: tuple[BuildingSite, ...]
    source: str = ""
    sha256: str = ""

    @property
    def building_ids(self) -> list[str]:
        return [s.building_id for s in self.sites]

    def site(self, building_id: str) -> BuildingSite:
        for s in self.sites:
            if s.building_id == building_id:
                return s
        raise ConfigError("building id", building_id, "one of " + ", ".join(self.building_ids))

    @property
    def aquifer_heat_capacity_j_per_m3_k(self) -> float:
        a = self.aquifer
        return physics.aquifer_heat_capacity_j_per_m3_k(a.porosity, a.solid_density_kg_per_m3,
                                                        a.solid_heat_capacity_j_per_kg_k)

    def thermal_radius_m(self, volume_m3: float) -> float:
        """R_th of a stored volume in this scenario's aquifer (:func:`grid.physics.thermal_radius_m`)."""
        return physics.thermal_radius_m(volume_m3, self.aquifer.thickness_m, self.aquifer_heat_capacity_j_per_m3_k)

    @property
    def design_radius_m(self) -> float:
        """R_th of ``buildings.design_volume_m3``, the radius the spacing policy is stated in."""
        return self.thermal_radius_m(self.buildings.design_volume_m3)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {k: getattr(self, k) for k in TOP}
        for sec in SECTIONS:
            out[sec] = dict(getattr(self, sec).values)
        out["sites"] = [dataclasses.asdict(s) for s in self.sites]
        out["source"] = self.source
        out["sha256"] = self.sha256
        return out


# --------------------------------------------------------------------------- physics helpers


def building_id(index: int, count: int) -> str:
    width = max(2, len(str(count)))
    return f"b{index + 1:0{width}d}"


# --------------------------------------------------------------------------- loading


def scenario_path(name_or_path: str | Path) -> Path:
    """A shipped scenario's file (by name) or the given file path."""
    text = str(name_or_path)
    if text.endswith(".toml") or "/" in text or Path(text).exists():
        p = Path(text)
        if not p.is_file():
            raise ConfigError("scenario", text, "an existing .toml file or a shipped scenario name: "
                              + ", ".join(shipped_scenarios()))
        return p
    p = Path(str(resources.files("grid.protocol") / "scenarios" / f"{text}.toml"))
    if not p.is_file():
        raise ConfigError("scenario", text, "a shipped scenario name (" + ", ".join(shipped_scenarios())
                          + ") or a path to a .toml file")
    return p


def shipped_scenarios() -> list[str]:
    folder = Path(str(resources.files("grid.protocol") / "scenarios"))
    return sorted(p.stem for p in folder.glob("*.toml"))


def load_scenario(name_or_path: str | Path = "default") -> Scenario:
    """Read, validate and expand a scenario (see module doc)."""
    path = scenario_path(name_or_path)
    raw_bytes = path.read_bytes()
    try:
        data = tomllib.loads(raw_bytes.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError("scenario", str(path), f"valid TOML ({exc})") from None
    sc = parse_scenario(data)
    return dataclasses.replace(sc, source=str(name_or_path), sha256=hashlib.sha256(raw_bytes).hexdigest())


def parse_scenario(data: dict[str, Any]) -> Scenario:
    """Validate a parsed TOML document (a dict) into a :class:`Scenario`."""
    if not isinstance(data, dict):
        raise ConfigError("scenario", type(data).__name__, "a TOML table")
    allowed = set(TOP) | set(SECTIONS)
    for key in data:
        if key not in allowed:
            raise ConfigError(key, data[key], "unknown key; allowed: " + ", ".join(sorted(allowed)))
    top = {k: f.check(k, data.get(k, f.default)) for k, f in TOP.items()}
    sections: dict[str, Section] = {}
    raw_sites: list[Any] = []
    for sec, fields in SECTIONS.items():
        raw = data.get(sec, {})
        if not isinstance(raw, dict):
            raise ConfigError(sec, raw, "a table [" + sec + "]")
        extra = {"site"} if sec == "buildings" else set()
        for key in raw:
            if key not in fields and key not in extra:
                raise ConfigError(f"{sec}.{key}", raw[key],
                                  "unknown key; allowed: " + ", ".join(sorted(set(fields) | extra)))
        values = {k: f.check(f"{sec}.{k}", raw.get(k, f.default)) for k, f in fields.items()}
        sections[sec] = Section(values)
        if sec == "buildings":
            raw_sites = raw.get("site", [])
    c = sections["coordination"]
    if "central_time_limit_s" not in data.get("coordination", {}):
        # default: 20 s, at most a third of the agents' patience with a silent coordinator
        c = Section(dict(c.values, central_time_limit_s=min(c.central_time_limit_s, c.coordinator_timeout_s / 3)))
    sections["coordination"] = c
    _cross_checks(top, sections)
    sections["coordination"] = _resolve_window(top, sections["coordination"])
    sites = _sites(top, sections, raw_sites)
    return Scenario(**top, **sections, sites=tuple(sites))


def _cross_checks(top: dict[str, Any], s: dict[str, Section]) -> None:
    d = s["demand"]
    if d.scale_max < d.scale_min:
        raise ConfigError("demand.scale_max", d.scale_max, f"allowed range [{d.scale_min:g}, 100] (>= demand.scale_min)")
    if d.cooling_base_c < d.heating_base_c:
        raise ConfigError("demand.cooling_base_c", d.cooling_base_c,
                          f"allowed range [{d.heating_base_c:g}, 40] (>= demand.heating_base_c)")
    a = s["aquifer"]
    n = AQUIFER_SIZE_M / a.cell_size_m
    if abs(n - round(n)) > 1e-9 or round(n) < 3:
        raise ConfigError("aquifer.cell_size_m", a.cell_size_m, "a divisor of 1000 m (e.g. 5, 10, 20, 25, 50)")
    if a.warm_injection_temp_c <= a.ambient_temp_c:
        raise ConfigError("aquifer.warm_injection_temp_c", a.warm_injection_temp_c,
                          f"allowed range ({a.ambient_temp_c:g}, 100] (above aquifer.ambient_temp_c)")
    if a.cold_injection_temp_c >= a.ambient_temp_c:
        raise ConfigError("aquifer.cold_injection_temp_c", a.cold_injection_temp_c,
                          f"allowed range [0, {a.ambient_temp_c:g}) (below aquifer.ambient_temp_c)")
    c = s["coordination"]
    need_s = (c.round_deadline_ms + c.applied_deadline_ms) / 1000.0
    if c.coordinator_timeout_s < need_s:
        raise ConfigError("coordination.coordinator_timeout_s", c.coordinator_timeout_s,
                          f"allowed range [{need_s:g}, 3600] (at least round + applied deadline, or agents "
                          "would give up on a coordinator that is only waiting for a slow agent)")
    # a joint MIQP (centralized mode, and its least-violating stages) must end well before the
    # agents give up on a silent coordinator
    if 3 * c.central_time_limit_s > c.coordinator_timeout_s:
        raise ConfigError("coordination.central_time_limit_s", c.central_time_limit_s,
                          f"allowed range (0, {c.coordinator_timeout_s / 3:g}] (a third of "
                          "coordination.coordinator_timeout_s: the agents would go local during a long solve)")
    b = s["buildings"]
    if b.margin_m < a.cell_size_m:
        raise ConfigError("buildings.margin_m", b.margin_m,
                          f"allowed range [{a.cell_size_m:g}, 400] (at least one cell: wells may not sit on the boundary)")
    if s["adoption"].enabled and b.layout != "plots":
        raise ConfigError("adoption.enabled", True, 'false unless buildings.layout = "plots" '
                          "(pre-placed doublets exist from the start)")
    if b.layout == "plots" and not s["adoption"].enabled:
        raise ConfigError("buildings.layout", "plots", '"random" or "explicit" unless adoption.enabled = true '
                          "(buildings on plots get their wells only through permits)")


def periods_per_year(period_h: float) -> int:
    """Whole periods in a year of 8760 h (52 for weeks)."""
    return max(1, int(8760.0 // period_h))


def _resolve_window(top: dict[str, Any], c: Section) -> Section:
    """``balance_window = "year" | "legal"`` sets ``balance_window_periods`` (1 or 5 years)."""
    years = {"year": 1, "legal": 5}.get(c.balance_window)
    if years is None:
        return c
    return Section(dict(c.values, balance_window_periods=years * periods_per_year(top["period_h"])))


def _sites(top: dict[str, Any], s: dict[str, Section], raw_sites: Any) -> list[BuildingSite]:
    b = s["buildings"]
    count = b.count
    seed = top["seed"]
    if b.layout == "explicit":
        if not isinstance(raw_sites, list) or len(raw_sites) != count:
            n = len(raw_sites) if isinstance(raw_sites, list) else 0
            raise ConfigError("buildings.site", f"{n} entries", f"exactly buildings.count = {count} [[buildings.site]] tables")
        sites = []
        for i, raw in enumerate(raw_sites):
            sites.append(_explicit_site(i, raw, count, seed, s))
        ids = [x.building_id for x in sites]
        if len(set(ids)) != len(ids):
            raise ConfigError("buildings.site.id", ids, "unique ids")
    else:
        if raw_sites:
            raise ConfigError("buildings.site", f"{len(raw_sites)} entries", 'only with buildings.layout = "explicit"')
        sites = _plot_sites(count, seed, s) if b.layout == "plots" else _random_sites(count, seed, s)
    _check_spacing(sites, s)
    return sites


def _design_radius(s: dict[str, Section]) -> float:
    a = s["aquifer"]
    c_aq = physics.aquifer_heat_capacity_j_per_m3_k(a.porosity, a.solid_density_kg_per_m3, a.solid_heat_capacity_j_per_kg_k)
    return physics.thermal_radius_m(s["buildings"].design_volume_m3, a.thickness_m, c_aq)


def _plot_sites(count: int, seed: int, s: dict[str, Section]) -> list[BuildingSite]:
    """Buildings on a regular grid of plots over the aquifer (inside the margin), no wells yet.

    ``plot_columns`` columns (0: ceil(sqrt(count))), as many rows as needed;
    plots are filled row by row from the south-west; each building's demand
    scale is drawn from the scenario seed.
    """
    b, d = s["buildings"], s["demand"]
    cols = b.plot_columns or math.ceil(math.sqrt(count))
    rows = math.ceil(count / cols)
    lo, hi = b.margin_m, AQUIFER_SIZE_M - b.margin_m
    w, h = (hi - lo) / cols, (hi - lo) / rows
    r_th = _design_radius(s)
    if min(w, h) < b.spacing_factor * r_th:
        raise ConfigError("buildings.plot_columns", b.plot_columns,
                          f"plots of {w:.0f} m x {h:.0f} m: a doublet needs {b.spacing_factor * r_th:.0f} m "
                          f"(spacing_factor x R_th) along a side; use fewer columns or buildings")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xB10C]))
    sites = []
    for i in range(count):
        r, c = divmod(i, cols)
        plot = (round(lo + c * w, 3), round(lo + (c + 1) * w, 3), round(lo + r * h, 3), round(lo + (r + 1) * h, 3))
        scale = float(rng.uniform(d.scale_min, d.scale_max))
        sites.append(BuildingSite(building_id=building_id(i, count), index=i, warm_xy_m=None, cold_xy_m=None,
                                  demand_scale=round(scale, 4), seed=_building_seed(seed, i), plot_m=plot))
    return sites


def _building_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def _point(key: str, value: Any, lo: float, hi: float) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        raise ConfigError(key, value, "a list [x, y] in metres")
    x = require_range(key + "[0]", value[0], lo, hi)
    y = require_range(key + "[1]", value[1], lo, hi)
    return (x, y)


def _explicit_site(i: int, raw: Any, count: int, seed: int, s: dict[str, Section]) -> BuildingSite:
    key = f"buildings.site[{i}]"
    if not isinstance(raw, dict):
        raise ConfigError(key, raw, "a table with id, warm_xy_m, cold_xy_m")
    for k in raw:
        if k not in SITE:
            raise ConfigError(f"{key}.{k}", raw[k], "unknown key; allowed: " + ", ".join(SITE))
    lo = s["buildings"].margin_m
    hi = AQUIFER_SIZE_M - lo
    bid = SITE["id"].check(f"{key}.id", raw.get("id", building_id(i, count)))
    if not bid or not all(c.isalnum() or c in "_.-" for c in bid) or len(bid) > 40:
        raise ConfigError(f"{key}.id", bid, "1-40 letters, digits, '_', '.', '-'")
    return BuildingSite(
        building_id=bid,
        index=i,
        warm_xy_m=_point(f"{key}.warm_xy_m", raw.get("warm_xy_m"), lo, hi),
        cold_xy_m=_point(f"{key}.cold_xy_m", raw.get("cold_xy_m"), lo, hi),
        demand_scale=SITE["demand_scale"].check(f"{key}.demand_scale", raw.get("demand_scale", 1.0)),
        seed=_building_seed(seed, i),
    )


def _random_sites(count: int, seed: int, s: dict[str, Section]) -> list[BuildingSite]:
    """Place doublets uniformly at random under the spacing policy (seeded).

    Each doublet's warm and cold wells are ``d * R_th`` to ``1.5 d * R_th``
    apart; every pair of opposite wells (any buildings) is at least
    ``d * R_th`` apart and same-kind wells of different buildings at least
    ``same_kind_factor * R_th``. Rejection sampling with a bounded number of
    tries; a policy that does not fit is a ConfigError.
    """
    b = s["buildings"]
    d = s["demand"]
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xA7E5]))
    r_th = _design_radius(s)
    opp = b.spacing_factor * r_th
    same = b.same_kind_factor * r_th
    lo, hi = b.margin_m, AQUIFER_SIZE_M - b.margin_m
    warm: list[np.ndarray] = []
    cold: list[np.ndarray] = []
    sites = []
    for i in range(count):
        found = None
        for _batch in range(10):  # up to 10 x 2000 candidate doublets per building
            w = rng.uniform(lo, hi, size=(2000, 2))
            ang = rng.uniform(0.0, 2 * math.pi, size=2000)
            dist = rng.uniform(opp, 1.5 * opp, size=2000)
            c = w + dist[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
            ok = np.all((c >= lo) & (c <= hi), axis=1)
            for own, others, limit in ((w, cold, opp), (c, warm, opp), (w, warm, same), (c, cold, same)):
                if others:
                    o = np.asarray(others)
                    dmin = np.min(np.hypot(own[:, None, 0] - o[None, :, 0], own[:, None, 1] - o[None, :, 1]), axis=1)
                    ok &= dmin >= limit
            idx = np.flatnonzero(ok)
            if idx.size:
                found = (w[idx[0]], c[idx[0]])
                break
        if found is None:
            raise ConfigError("buildings.count", count,
                              f"at most {i} doublets fit with spacing_factor {b.spacing_factor:g} "
                              f"(R_th = {r_th:.1f} m) in this seed's random placement")
        w, c = found
        warm.append(w)
        cold.append(c)
        scale = float(rng.uniform(d.scale_min, d.scale_max))
        sites.append(BuildingSite(
            building_id=building_id(i, count), index=i,
            warm_xy_m=(round(float(w[0]), 2), round(float(w[1]), 2)),
            cold_xy_m=(round(float(c[0]), 2), round(float(c[1]), 2)),
            demand_scale=round(scale, 4), seed=_building_seed(seed, i),
        ))
    return sites


def _check_spacing(sites: list[BuildingSite], s: dict[str, Section]) -> None:
    """Explicit layouts must also respect the minimum cell distance between wells."""
    cell = s["aquifer"].cell_size_m
    placed = [x for x in sites if x.preplaced]
    pts = [(x.building_id, "warm", x.warm_xy_m) for x in placed] + [(x.building_id, "cold", x.cold_xy_m) for x in placed]
    for i in range(len(pts)):
        for j in range(i + 1, len(pts)):
            dist = math.dist(pts[i][2], pts[j][2])
            if dist < 2 * cell:
                raise ConfigError(f"buildings.site[{pts[j][0]}].{pts[j][1]}_xy_m", list(pts[j][2]),
                                  f"at least {2 * cell:g} m (two cells) from well {pts[i][0]}-{pts[i][1]}")
