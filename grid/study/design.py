"""``grid study``: many ``grid run`` experiments over levers and uncertainties, on the EMA Workbench.

A study file (TOML, shipped ones in ``grid/study/studies/``) names a base scenario,
the levers (policies: e.g. the well-spacing factor d and coordination on/off)
and the uncertainties (at least the scenario ``seed``). The design is the
workbench's: policies from a full factorial (or Latin hypercube) over the
levers, scenarios = one per seed (``seed``, ``seed + 1``, ...), the other
uncertainties sampled by Latin hypercube from the same study seed; every
policy runs on every scenario, so policies are compared on the same seeds.

Each experiment is one real multi-process ``grid run`` (a subprocess) of the
base scenario with the lever and uncertainty values applied: the derived
scenario is written to ``experiments/<name>/scenario.toml`` and run with
``--out experiments/<name>``. Its outcomes are read back from that folder
(:mod:`grid.study.outcomes`). ``experiment.json`` in the folder marks it
finished (status ``ok`` or ``failed`` with the reason), which is what
``--resume`` skips. This module reads the study file and builds the design;
:mod:`grid.study.runner` runs it and :mod:`grid.study.report` tables it. The
study never imports the ``agents``, ``coordinator`` or ``aquifer`` packages.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import hashlib
import inspect
import json
import logging
import math
import tomllib
import warnings
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from grid.errors import ConfigError
from grid.protocol.scenario import SECTIONS, TOP, parse_scenario, scenario_path

log = logging.getLogger(__name__)

STUDY_FORMAT = 1
#: files of the study folder
STUDY_JSON = "study.json"
DESIGN_JSON = "design.json"
STOP_FILE = "interrupt.requested"
EXPERIMENTS_DIR = "experiments"
EXPERIMENT_JSON = "experiment.json"
RUN_LOG = "grid_run.log"

#: Levers and uncertainties known by name (a study file may also name any scenario key with ``key``).
#: ``map``: study value -> scenario value; ``scale``: the value multiplies the base scenario's.
KNOWN_LEVERS: dict[str, dict[str, Any]] = {
    "spacing_factor": {"key": "buildings.spacing_factor"},
    "coordination": {
        "key": "coordination.algorithm",
        "map": {"off": "accept", "admm": "admm", "centralized": "centralized"},
    },
    "interaction_limit_k": {"key": "coordination.interaction_limit_k"},
    "balance_window": {"key": "coordination.balance_window"},
    "same_kind_factor": {"key": "buildings.same_kind_factor"},
    # a permit policy: the spacing rule at d = 3, 2.25 or 1.75 R_th, or the predicted-field rule
    # (its pair of wells still drawn d = 3 R_th apart, as city-dense-predicted; docs/city.md)
    "permit_policy": {
        "key": ["buildings.spacing_factor", "buildings.permit_rule"],
        "map": {
            "d3": {"buildings.spacing_factor": 3.0, "buildings.permit_rule": "spacing"},
            "d2.25": {"buildings.spacing_factor": 2.25, "buildings.permit_rule": "spacing"},
            "d1.75": {"buildings.spacing_factor": 1.75, "buildings.permit_rule": "spacing"},
            "predicted": {"buildings.spacing_factor": 3.0, "buildings.permit_rule": "predicted"},
        },
    },
}
KNOWN_UNCERTAINTIES: dict[str, dict[str, Any]] = {
    "seed": {"key": "seed"},
    # every demand model's size keys: each model reads its own and ignores the others'
    "demand_scale": {
        "key": [
            "demand.heat_gj_per_kd",
            "demand.cool_gj_per_kd",
            "demand.annual_heat_gj",
            "demand.heat_peak_gj",
            "demand.surplus_peak_gj",
        ],
        "scale": True,
    },
    "regional_gradient": {"key": "aquifer.regional_gradient"},
    "ambient_temp_c": {"key": "aquifer.ambient_temp_c"},
    "weather_noise_k": {"key": "demand.weather_noise_k"},
    "noise_rel": {"key": "demand.noise_rel"},
}
#: the demand keys that only one demand model reads (a lever or uncertainty on none of the base's is an error)
DEMAND_MODEL_KEYS: dict[str, frozenset[str]] = {
    "degree_day": frozenset(
        f"demand.{k}"
        for k in (
            "heat_gj_per_kd",
            "cool_gj_per_kd",
            "heating_base_c",
            "cooling_base_c",
            "weather_mean_c",
            "weather_amplitude_k",
            "weather_noise_k",
        )
    ),
    "paper": frozenset({"demand.heat_peak_gj", "demand.surplus_peak_gj"}),
    "standard_profiles": frozenset({"demand.annual_heat_gj", "demand.building_types"}),
}
#: names the workbench's experiments table (and study.csv) holds itself: no lever or uncertainty may take them
RESERVED_NAMES = ("model", "policy", "scenario")
#: the lever of the paper's well-spacing policy and the coordination switch (for the Fig. 5 checks)
SPACING_LEVER = "spacing_factor"
#: the permit-policy lever (spacing factor and permit rule together; for the dense-city checks)
POLICY_LEVER = "permit_policy"
COORDINATION_LEVER = "coordination"
UNCOORDINATED = "off"


# --------------------------------------------------------------------------- the study file


class ParamSpec(BaseModel):
    """A lever or an uncertainty: scenario key(s) and either values or a range."""

    model_config = ConfigDict(extra="forbid")
    key: str | list[str] | None = None
    values: list[float | int | str | bool] | None = None
    low: float | None = None
    high: float | None = None
    integer: bool = False
    levels: int | None = Field(default=None, ge=1, le=1000)
    # study value -> one scenario value for every key, or a table of scenario key -> value
    map: dict[str, float | int | str | bool | dict[str, float | int | str | bool]] | None = None
    scale: bool = False


class QuickSpec(BaseModel):
    """What ``--quick`` changes: fewer seeds, scenario overrides, other lever values."""

    model_config = ConfigDict(extra="forbid")
    seeds: int | None = Field(default=None, ge=1, le=10_000)
    overrides: dict[str, Any] = {}
    levers: dict[str, ParamSpec] = {}
    timeout_s: float | None = Field(default=None, gt=0)


class StudySpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(min_length=1, max_length=60, pattern=r"^[A-Za-z0-9_.-]+$")
    description: str = ""
    base: str = "default"
    seed: int = Field(default=1, ge=0, le=2**32 - 10_001)
    seeds: int = Field(default=10, ge=1, le=10_000)
    timeout_s: float = Field(default=7200.0, gt=0)
    lever_design: Literal["full_factorial", "latin_hypercube"] = "full_factorial"
    lever_samples: int = Field(default=0, ge=0, le=10_000)
    overrides: dict[str, Any] = {}
    levers: dict[str, ParamSpec]
    uncertainties: dict[str, ParamSpec] = {"seed": ParamSpec()}
    quick: QuickSpec | None = None


def shipped_studies() -> list[str]:
    folder = Path(str(resources.files("grid.study") / "studies"))
    return sorted(p.stem for p in folder.glob("*.toml"))


def study_path(name_or_path: str | Path) -> Path:
    text = str(name_or_path)
    if text.endswith(".toml") or "/" in text or Path(text).is_file():
        p = Path(text)
        if not p.is_file():
            raise ConfigError(
                "study", text, "an existing .toml file or a shipped study: " + ", ".join(shipped_studies())
            )
        return p

    p = Path(str(resources.files("grid.study") / "studies" / f"{text}.toml"))
    if not p.is_file():
        raise ConfigError("study", text, "a shipped study (" + ", ".join(shipped_studies()) + ") or a .toml path")
    return p


def load_study_spec(name_or_path: str | Path = "fig5") -> tuple[StudySpec, Path]:
    """Read and validate a study file (unknown keys rejected, every error a ConfigError naming the key)."""
    path = study_path(name_or_path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError("study", str(path), f"valid TOML ({exc})") from None
    return parse_study_spec(data), path


def parse_study_spec(data: dict[str, Any]) -> StudySpec:
    try:
        return StudySpec.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(x) for x in err["loc"]) or "study"
        value = err.get("input")
        if err["type"] == "extra_forbidden":
            allowed = "unknown key"
        else:
            allowed = err["msg"]
        raise ConfigError(loc, value, allowed) from None


# --------------------------------------------------------------------------- resolving


@dataclasses.dataclass(frozen=True)
class Param:
    """A resolved lever or uncertainty."""

    name: str
    role: str  # "lever" | "uncertainty"
    keys: tuple[str, ...]
    values: tuple[Any, ...] | None  # categorical values (study side)
    low: float | None
    high: float | None
    integer: bool
    levels: int | None
    mapping: dict[str, Any] | None
    scale: bool

    @property
    def is_seed(self) -> bool:
        return self.role == "uncertainty" and self.keys == ("seed",)

    def scenario_values(self, value: Any, base: dict[str, Any]) -> dict[str, Any]:
        """Scenario key -> value for one study value."""
        out = {}
        for key in self.keys:
            v = value
            if self.mapping is not None:
                v = self.mapping.get(str(value), value)
                if isinstance(v, dict):  # a table: this key's own value
                    v = v[key]
            if self.scale:
                v = float(base_value(base, key)) * float(value)
            elif isinstance(v, float) and self.integer:
                v = int(round(v))
            out[key] = plain(v)
        return out


def plain(v: Any) -> Any:
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    return v


def field_spec(key: str) -> Any:
    """The scenario field spec of a dotted key (``seed``, ``buildings.spacing_factor``), or None."""
    if "." not in key:
        return TOP.get(key)
    sec, _, k = key.partition(".")
    return SECTIONS.get(sec, {}).get(k)


def _example_keys() -> str:
    return "seed, periods, buildings.spacing_factor, buildings.count, coordination.algorithm, demand.heat_gj_per_kd"


def base_value(base: dict[str, Any], key: str) -> Any:
    cur: Any = base
    for part in key.split("."):
        if not isinstance(cur, dict) or part not in cur:
            spec = field_spec(key)
            return None if spec is None else spec.default
        cur = cur[part]
    return cur


def set_key(raw: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    cur = raw
    for part in parts[:-1]:
        cur = cur.setdefault(part, {})
    cur[parts[-1]] = value


def _check_value(where: str, key: str, value: Any) -> None:
    spec = field_spec(key)
    try:
        spec.check(key, value)
    except ConfigError as exc:
        raise ConfigError(where, value, f"{exc.allowed} (scenario key {key})") from None


def _check_demand_model(where: str, keys: tuple[str, ...], base: dict[str, Any]) -> None:
    """A parameter whose keys are all demand keys of models other than the base's would change nothing."""
    model = str(base.get("demand", {}).get("model", "degree_day"))
    others = set().union(*(ks for m, ks in DEMAND_MODEL_KEYS.items() if m != model))
    if keys and all(k in others for k in keys):
        raise ConfigError(
            f"{where}.key",
            list(keys) if len(keys) > 1 else keys[0],
            f"a key the base scenario's demand model reads (demand.model = {model!r} ignores it; docs/demand.md)",
        )


def _resolve_param(name: str, spec: ParamSpec, role: str, base: dict[str, Any]) -> Param:
    section = "levers" if role == "lever" else "uncertainties"
    where = f"{section}.{name}"
    if name in RESERVED_NAMES:
        raise ConfigError(where, name, "a name other than " + ", ".join(RESERVED_NAMES) + " (the workbench's columns)")
    known = (KNOWN_LEVERS if role == "lever" else KNOWN_UNCERTAINTIES).get(name, {})
    given = spec.model_dump(exclude_unset=True)
    merged = {**known, **given}
    if "key" not in merged or merged["key"] is None:
        names = ", ".join(KNOWN_LEVERS if role == "lever" else KNOWN_UNCERTAINTIES)
        raise ConfigError(where, name, f"unknown {role} name: one of {names}, or a table with key = <scenario key>")
    keys = (merged["key"],) if isinstance(merged["key"], str) else tuple(merged["key"])
    if not keys:
        raise ConfigError(f"{where}.key", [], "at least one scenario key")
    for key in keys:
        if field_spec(key) is None:
            raise ConfigError(f"{where}.key", key, f"a scenario key such as {_example_keys()}")
    _check_demand_model(where, keys, base)
    values = merged.get("values")
    low, high = merged.get("low"), merged.get("high")
    mapping = merged.get("map")
    for label, target in (mapping or {}).items():
        if isinstance(target, dict) and set(target) != set(keys):
            raise ConfigError(f"{where}.map.{label}", sorted(target), "a table of exactly the keys " + ", ".join(keys))
    scale = bool(merged.get("scale", False))
    integer = bool(merged.get("integer", False)) or all(field_spec(k).kind is int for k in keys)
    levels = merged.get("levels")
    if keys == ("seed",):
        if role != "uncertainty":
            raise ConfigError(where, name, "the seed is an uncertainty (uncertainties.seed), not a lever")
        if values is not None or low is not None or high is not None:
            raise ConfigError(
                where,
                values if values is not None else [low, high],
                "no values or range: the seeds are seed, seed + 1, ... (study seed and --seeds)",
            )
        return Param(name, role, keys, None, None, None, True, None, None, False)
    if values is not None:
        if low is not None or high is not None:
            raise ConfigError(f"{where}.values", values, "either values or low/high, not both")
        if len(values) == 0:
            raise ConfigError(f"{where}.values", values, "a non-empty list (empty range)")
        if len({json.dumps(v) for v in values}) != len(values):
            raise ConfigError(f"{where}.values", values, "distinct values")
        if mapping is not None:
            unknown = [v for v in values if str(v) not in mapping]
            if unknown:
                raise ConfigError(f"{where}.values", unknown[0], "one of " + ", ".join(map(str, mapping)))
        p = Param(name, role, keys, tuple(values), None, None, integer, None, mapping, scale)
        for i, v in enumerate(values):
            for key, sv in p.scenario_values(v, base).items():
                _check_value(f"{where}.values[{i}]", key, sv)
        return p
    if low is None or high is None:
        raise ConfigError(where, given or name, "values = [...] or both low and high")
    if not (math.isfinite(low) and math.isfinite(high)) or not high > low:
        raise ConfigError(f"{where}.high", high, f"a number above low = {low:g} (empty range)")
    if role == "lever" and levels is None:
        levels = None  # set from the design below
    p = Param(name, role, keys, None, float(low), float(high), integer, levels, None, scale)
    for end, v in (("low", low), ("high", high)):
        for key, sv in p.scenario_values(v, base).items():
            _check_value(f"{where}.{end}", key, sv)
    return p


@dataclasses.dataclass
class Study:
    """A validated study: everything needed to run it, before anything runs."""

    spec: StudySpec
    name: str
    quick: bool
    seeds: int
    timeout_s: float
    base_name: str
    base_sha256: str
    base_raw: dict[str, Any]  # base scenario with the study's fixed overrides applied
    periods: int
    buildings: int
    levers: list[Param]
    uncertainties: list[Param]
    lever_design: str
    lever_samples: int

    @property
    def identity(self) -> dict[str, Any]:
        """What makes two studies the same (stored in study.json, compared on --resume)."""
        return {
            "format": STUDY_FORMAT,
            "name": self.name,
            "quick": self.quick,
            "seed": self.spec.seed,
            "seeds": self.seeds,
            "base_sha256": self.base_sha256,
            "base_raw": self.base_raw,
            "levers": [dataclasses.asdict(p) for p in self.levers],
            "uncertainties": [dataclasses.asdict(p) for p in self.uncertainties],
            "lever_design": self.lever_design,
            "lever_samples": self.lever_samples,
        }

    @property
    def identity_sha256(self) -> str:
        return hashlib.sha256(json.dumps(self.identity, sort_keys=True, default=str).encode()).hexdigest()


def resolve_study(
    spec: StudySpec, *, spec_path: Path | None = None, seeds: int | None = None, quick: bool = False
) -> Study:
    """Check every lever, uncertainty and override against the scenario schema (ConfigError naming the key)."""
    if seeds is not None and (isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1):
        raise ConfigError("--seeds", seeds, "an integer >= 1")
    if quick and spec.quick is None:
        raise ConfigError("--quick", True, f"a study with a [quick] table (study {spec.name!r} has none)")
    base_raw, raw_bytes = _read_base(spec, spec_path)
    overrides = dict(spec.overrides)
    lever_specs = dict(spec.levers)
    timeout_s = spec.timeout_s
    n_seeds = spec.seeds
    quick_spec = spec.quick if quick else None  # present when quick (checked above)
    if quick_spec is not None:
        overrides.update(quick_spec.overrides)
        lever_specs.update(quick_spec.levers)
        timeout_s = quick_spec.timeout_s or timeout_s
        n_seeds = quick_spec.seeds or n_seeds
    if seeds is not None:
        n_seeds = seeds
    quick_keys = spec.quick.overrides if quick and spec.quick else {}
    for key, value in overrides.items():
        where = f"{'quick.' if key in quick_keys else ''}overrides.{key}"
        if field_spec(key) is None:
            raise ConfigError(where, value, f"a scenario key such as {_example_keys()}")
        _check_value(where, key, value)
        set_key(base_raw, key, value)
    if not lever_specs:
        raise ConfigError("levers", {}, "at least one lever (e.g. [levers.spacing_factor])")
    levers = [_resolve_param(n, p, "lever", base_raw) for n, p in lever_specs.items()]
    uncertainties = [_resolve_param(n, p, "uncertainty", base_raw) for n, p in spec.uncertainties.items()]
    _check_params(spec, levers, uncertainties)
    try:
        sc = parse_scenario(copy.deepcopy(base_raw))
    except ConfigError as exc:
        raise ConfigError(f"base ({spec.base} with the overrides): {exc.field}", exc.value, exc.allowed) from None
    return Study(
        spec=spec,
        name=spec.name + ("-quick" if quick else ""),
        quick=quick,
        seeds=n_seeds,
        timeout_s=timeout_s,
        base_name=spec.base,
        base_sha256=hashlib.sha256(raw_bytes).hexdigest(),
        base_raw=base_raw,
        periods=sc.periods,
        buildings=sc.buildings.count,
        levers=levers,
        uncertainties=uncertainties,
        lever_design=spec.lever_design,
        lever_samples=spec.lever_samples,
    )


def _read_base(spec: StudySpec, spec_path: Path | None) -> tuple[dict[str, Any], bytes]:
    """The study's base scenario as raw TOML data (its area file made absolute), and its bytes.

    A base given as a path is looked up beside the study file first.
    """
    base_ref = spec.base
    if spec_path is not None and (base_ref.endswith(".toml") or "/" in base_ref):
        candidate = spec_path.parent / base_ref
        base_ref = str(candidate) if candidate.is_file() else base_ref
    try:
        bpath = scenario_path(base_ref)
    except ConfigError as exc:
        raise ConfigError("base", spec.base, exc.allowed) from None
    raw_bytes = bpath.read_bytes()
    try:
        base_raw = tomllib.loads(raw_bytes.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError("base", spec.base, f"a valid TOML scenario ({exc})") from None
    area = base_raw.get("buildings", {}).get("area") if isinstance(base_raw.get("buildings"), dict) else None
    if isinstance(area, str) and area and not Path(area).is_absolute():  # the experiments' files live elsewhere
        base_raw["buildings"]["area"] = str((bpath.parent / area).resolve())
    return base_raw, raw_bytes


def _check_params(spec: StudySpec, levers: list[Param], uncertainties: list[Param]) -> None:
    """One seed uncertainty, no scenario key set twice, and what the lever design needs of the levers."""
    if sum(p.is_seed for p in uncertainties) != 1:
        raise ConfigError(
            "uncertainties", list(spec.uncertainties), "exactly one seed uncertainty ([uncertainties.seed])"
        )
    seen: dict[str, str] = {}
    for p in levers + uncertainties:
        for key in p.keys:
            if key in seen:
                raise ConfigError(
                    f"{'levers' if p.role == 'lever' else 'uncertainties'}.{p.name}.key",
                    key,
                    f"a key no other lever or uncertainty sets (also set by {seen[key]})",
                )
            seen[key] = p.name
    if spec.lever_design == "latin_hypercube":
        if spec.lever_samples < 1:
            raise ConfigError(
                "lever_samples", spec.lever_samples, "an integer >= 1 with lever_design = latin_hypercube"
            )
    else:
        for p in levers:
            if p.values is None and p.levels is None:
                raise ConfigError(
                    f"levers.{p.name}.levels",
                    None,
                    "an integer >= 1 for a range lever in a full factorial design (or give values)",
                )


# --------------------------------------------------------------------------- the design


def safe_name(text: str) -> str:
    return "".join(c if c.isalnum() or c in "_.-" else "_" for c in text)


def fmt_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def canon(values: dict[str, Any]) -> str:
    """A stable text key of lever and uncertainty values (the design lookup)."""
    return json.dumps({k: plain(v) for k, v in sorted(values.items())}, sort_keys=True)


@contextlib.contextmanager
def _outer_frames_without_source() -> Any:
    """``inspect.getouterframes`` without reading each frame's source lines, while it is in force.

    EMA Workbench 2.5's ``method_logger`` decorator takes the name of the class it
    decorates from ``inspect.getouterframes(inspect.currentframe())[1][3]`` when its
    modules are imported. With the default one line of context, every frame on the
    stack has its source looked up, and each lookup walks ``sys.modules``: 0.6-1.2 s
    more for the import in a process that holds many modules (a test worker; measured
    in benchmarks/RESULTS.md). The name (index 3) needs no source, so the frames are taken with
    ``context=0``; the decorator gets the same class name.
    """
    original = inspect.getouterframes

    def without_source(frame: Any, context: int = 1) -> Any:
        return original(frame, 0)

    inspect.getouterframes = without_source
    try:
        yield
    finally:
        inspect.getouterframes = original


def workbench() -> tuple[Any, Any]:
    """ema_workbench and its samplers, imported without the workbench's import-time warnings and source reads."""
    with warnings.catch_warnings(), _outer_frames_without_source():
        warnings.simplefilter("ignore")
        import ema_workbench  # noqa: F401
        from ema_workbench.em_framework import samplers
    return ema_workbench, samplers


def fixed_values(study: Study) -> dict[str, Any]:
    """Levers and uncertainties with a single value: workbench constants, not parameters."""
    return {
        p.name: plain(p.values[0])
        for p in study.levers + study.uncertainties
        if p.values is not None and len(p.values) == 1
    }


def workbench_parameters(study: Study) -> tuple[list[Any], list[Any]]:
    """(uncertainties, levers) as ema_workbench parameters (single-valued ones excluded)."""
    ema, _ = workbench()
    fixed = fixed_values(study)

    def make(p: Param) -> Any:
        if p.is_seed:
            # the bounds are metadata; the values are the explicit scenarios' seeds
            return ema.IntegerParameter(p.name, study.spec.seed, study.spec.seed + max(study.seeds - 1, 1))
        if p.values is not None:
            return ema.CategoricalParameter(p.name, list(p.values))
        if p.low is None or p.high is None:
            raise ConfigError(p.name, None, "a range (low, high) or a list of values")
        if p.integer:
            return ema.IntegerParameter(p.name, int(p.low), int(p.high))
        return ema.RealParameter(p.name, p.low, p.high)

    return (
        [make(p) for p in study.uncertainties if p.name not in fixed],
        [make(p) for p in study.levers if p.name not in fixed],
    )


def build_design(study: Study) -> dict[str, Any]:
    """Policies x scenarios, each experiment with its folder and scenario values (deterministic in the seed)."""
    ema, samplers = workbench()
    unc_params, lever_params = workbench_parameters(study)
    fixed = fixed_values(study)
    seed_name = next(p.name for p in study.uncertainties if p.is_seed)
    state = np.random.get_state()
    np.random.seed(study.spec.seed % 2**32)  # the workbench's samplers draw from numpy's global generator
    try:
        lever_designs: list[Any]
        if not lever_params:
            lever_designs = [{}]
        elif study.lever_design == "latin_hypercube":
            lever_designs = list(
                samplers.sample_parameters(lever_params, study.lever_samples, samplers.LHSSampler(), ema.Policy)
            )
        else:
            levels = max([p.levels or 1 for p in study.levers])
            lever_designs = list(
                samplers.sample_parameters(lever_params, levels, samplers.FullFactorialSampler(), ema.Policy)
            )
        others = [u for u in unc_params if u.name != seed_name]
        other_designs = (
            list(samplers.sample_parameters(others, study.seeds, samplers.LHSSampler(), ema.Scenario))
            if others
            else [{} for _ in range(study.seeds)]
        )
    finally:
        np.random.set_state(state)
    seed_param = next(p for p in study.uncertainties if p.is_seed)
    lever_names = [p.name for p in study.levers]
    unc_names = [p.name for p in study.uncertainties]
    policies: list[dict[str, Any]] = []
    for j, pol in enumerate(lever_designs):
        values = {n: (fixed[n] if n in fixed else plain(pol[n])) for n in lever_names}
        label = "-".join(fmt_value(values[n]) for n in lever_names)
        policies.append({"name": safe_name(f"p{j:02d}-{label}"), "levers": values})
    scenarios: list[dict[str, Any]] = []
    for i in range(study.seeds):
        values = {seed_param.name: study.spec.seed + i}
        design = other_designs[i]
        for n in unc_names:
            if n != seed_param.name:
                values[n] = fixed[n] if n in fixed else plain(design[n])
        name = f"seed{study.spec.seed + i}" if len(unc_names) == 1 else f"s{i:03d}-seed{study.spec.seed + i}"
        scenarios.append({"name": safe_name(name), "uncertainties": values})
    params = {p.name: p for p in study.levers + study.uncertainties}
    experiments = []
    for pol in policies:
        for scn in scenarios:
            values = {**pol["levers"], **scn["uncertainties"]}
            scenario_values: dict[str, Any] = {}
            for n, v in values.items():
                scenario_values.update(params[n].scenario_values(v, study.base_raw))
            experiments.append(
                {
                    "folder": f"{pol['name']}_{scn['name']}",
                    "policy": pol["name"],
                    "scenario": scn["name"],
                    "levers": pol["levers"],
                    "uncertainties": scn["uncertainties"],
                    "scenario_values": scenario_values,
                    "key": canon(values),
                }
            )
    return {
        "format": STUDY_FORMAT,
        "study": study.name,
        "identity_sha256": study.identity_sha256,
        "periods": study.periods,
        "timeout_s": study.timeout_s,
        "lever_names": lever_names,
        "uncertainty_names": unc_names,
        "base_raw": study.base_raw,
        "policies": policies,
        "scenarios": scenarios,
        "experiments": experiments,
    }
