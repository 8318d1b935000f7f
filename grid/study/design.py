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
``--resume`` skips. This module never imports the ``agents``,
``coordinator`` or ``aquifer`` packages.
"""

from __future__ import annotations

import copy
import ctypes
import dataclasses
import hashlib
import json
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import tomllib
import uuid
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from grid.errors import ConfigError
from grid.study.outcomes import SCALAR_OUTCOMES, SERIES_OUTCOMES, STATUS_OUTCOMES, empty_outcomes, read_outcomes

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

#: memory of one agent process and of the rest of a run [MB] (docs/runtime.md), for the default --jobs
AGENT_RSS_MB = 170.0
RUN_BASE_RSS_MB = 400.0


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
    from importlib import resources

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
    from importlib import resources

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
            out[key] = _plain(v)
        return out


def _plain(v: Any) -> Any:
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    return v


def field_spec(key: str) -> Any:
    """The scenario field spec of a dotted key (``seed``, ``buildings.spacing_factor``), or None."""
    from grid.protocol.scenario import SECTIONS, TOP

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
    from grid.protocol.scenario import parse_scenario, scenario_path

    if seeds is not None and (isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1):
        raise ConfigError("--seeds", seeds, "an integer >= 1")
    if quick and spec.quick is None:
        raise ConfigError("--quick", True, f"a study with a [quick] table (study {spec.name!r} has none)")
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
    for key, value in overrides.items():
        where = f"{'quick.' if key in (spec.quick.overrides if quick and spec.quick else {}) else ''}overrides.{key}"
        if field_spec(key) is None:
            raise ConfigError(where, value, f"a scenario key such as {_example_keys()}")
        _check_value(where, key, value)
        set_key(base_raw, key, value)
    if not lever_specs:
        raise ConfigError("levers", {}, "at least one lever (e.g. [levers.spacing_factor])")
    levers = [_resolve_param(n, p, "lever", base_raw) for n, p in lever_specs.items()]
    uncertainties = [_resolve_param(n, p, "uncertainty", base_raw) for n, p in spec.uncertainties.items()]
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


# --------------------------------------------------------------------------- the design


def _safe(text: str) -> str:
    return "".join(c if c.isalnum() or c in "_.-" else "_" for c in text)


def _fmt_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def canon(values: dict[str, Any]) -> str:
    """A stable text key of lever and uncertainty values (the design lookup)."""
    return json.dumps({k: _plain(v) for k, v in sorted(values.items())}, sort_keys=True)


def _workbench():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import ema_workbench  # noqa: F401
        from ema_workbench.em_framework import samplers
    return ema_workbench, samplers


def fixed_values(study: Study) -> dict[str, Any]:
    """Levers and uncertainties with a single value: workbench constants, not parameters."""
    return {
        p.name: _plain(p.values[0])
        for p in study.levers + study.uncertainties
        if p.values is not None and len(p.values) == 1
    }


def workbench_parameters(study: Study) -> tuple[list[Any], list[Any]]:
    """(uncertainties, levers) as ema_workbench parameters (single-valued ones excluded)."""
    ema, _ = _workbench()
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
    ema, samplers = _workbench()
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
        values = {n: (fixed[n] if n in fixed else _plain(pol[n])) for n in lever_names}
        label = "-".join(_fmt_value(values[n]) for n in lever_names)
        policies.append({"name": _safe(f"p{j:02d}-{label}"), "levers": values})
    scenarios: list[dict[str, Any]] = []
    for i in range(study.seeds):
        values = {seed_param.name: study.spec.seed + i}
        design = other_designs[i]
        for n in unc_names:
            if n != seed_param.name:
                values[n] = fixed[n] if n in fixed else _plain(design[n])
        name = f"seed{study.spec.seed + i}" if len(unc_names) == 1 else f"s{i:03d}-seed{study.spec.seed + i}"
        scenarios.append({"name": _safe(name), "uncertainties": values})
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


# --------------------------------------------------------------------------- one experiment


_design_cache: dict[str, tuple[float, dict[str, Any], dict[str, dict[str, Any]]]] = {}


def _load_design(study_dir: Path) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    path = study_dir / DESIGN_JSON
    mtime = path.stat().st_mtime
    hit = _design_cache.get(str(path))
    if hit is None or hit[0] != mtime:
        design = json.loads(path.read_text())
        hit = (mtime, design, {e["key"]: e for e in design["experiments"]})
        _design_cache[str(path)] = hit
    return hit[1], hit[2]


def _write_json_atomic(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, default=_json_default, allow_nan=False) + "\n")
    os.replace(tmp, path)


def _json_default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return [None if not math.isfinite(v) else float(v) for v in x.tolist()]
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return _plain(x)
    return str(x)


def _finite_or_none(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (v if isinstance(v, (int, float)) and math.isfinite(v) else None) for k, v in d.items()}


def _set_parent_death_signal() -> None:  # pragma: no cover - runs in the child before exec
    """Linux: the grid run gets SIGTERM (a clean stop) when the process that started it dies."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def run_experiment(study_dir: str, session: str, main_pid: int, **values: Any) -> dict[str, Any]:
    """The workbench model function: one ``grid run`` for these lever and uncertainty values.

    Never raises for a failed run: the failure is recorded in the experiment's
    ``experiment.json`` (status ``failed``, ``reason``) and its outcomes are NaN
    (``ok`` = 0). An experiment already finished (by an earlier session) is read
    back, not run again. When the study is being interrupted the experiment is
    not started (or its run is stopped) and nothing is recorded for it.
    """
    if os.getpid() != main_pid and threading.current_thread() is threading.main_thread():
        # a worker process: the main process handles SIGINT (it asks the workers to stop through a file)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    sdir = Path(study_dir)
    design, by_key = _load_design(sdir)
    periods = int(design["periods"])
    exp = by_key.get(canon(values))
    if exp is None:  # values the design does not hold: not ours
        log.error("experiment %s is not in the study design", canon(values))
        return empty_outcomes(periods)
    folder = sdir / EXPERIMENTS_DIR / exp["folder"]
    record = _read_record(folder)
    if record is not None:
        return _outcomes_of(folder, record, periods)
    if (sdir / STOP_FILE).exists():
        return empty_outcomes(periods)
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    t0 = time.monotonic()
    started = time.time()
    try:
        status, reason, exit_code, run_s = _execute(sdir, folder, exp, design)
    except Exception as exc:  # noqa: BLE001 - recorded as this experiment's failure; the study goes on
        log.exception("experiment %s", exp["folder"])
        status, reason, exit_code, run_s = "failed", f"{type(exc).__name__}: {exc}", None, None
    wall_s = time.monotonic() - t0
    if status == "interrupted":
        return empty_outcomes(periods)
    outcomes, sources = read_outcomes(folder, periods)
    if status == "ok" and not (outcomes["periods_completed"] == periods):
        status, reason = "failed", f"summary.json: periods_completed = {outcomes['periods_completed']} of {periods}"
    record = {
        "folder": exp["folder"],
        "policy": exp["policy"],
        "scenario": exp["scenario"],
        "levers": exp["levers"],
        "uncertainties": exp["uncertainties"],
        "scenario_values": exp["scenario_values"],
        "status": status,
        "reason": reason,
        "exit_code": exit_code,
        "wall_s": round(wall_s, 3),
        "subprocess_wall_s": run_s,
        "started_unix": round(started, 3),
        "session": session,
        "pid": os.getpid(),
        "scalars": _finite_or_none({k: outcomes[k] for k in SCALAR_OUTCOMES + ("periods_completed", "run_wall_s")}),
        "sources": sources,
    }
    _write_json_atomic(folder / EXPERIMENT_JSON, record)
    return _outcomes_of(folder, record, periods, outcomes)


def _read_record(folder: Path) -> dict[str, Any] | None:
    try:
        rec = json.loads((folder / EXPERIMENT_JSON).read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and rec.get("status") in ("ok", "failed") else None


def _outcomes_of(
    folder: Path, record: dict[str, Any], periods: int, outcomes: dict[str, Any] | None = None
) -> dict[str, Any]:
    if outcomes is None:
        outcomes, _ = read_outcomes(folder, periods)
    outcomes = dict(outcomes)
    outcomes["ok"] = 1.0 if record["status"] == "ok" else 0.0
    return outcomes


def _execute(
    sdir: Path, folder: Path, exp: dict[str, Any], design: dict[str, Any]
) -> tuple[str, str, int | None, float | None]:
    """Write the derived scenario and run it; (status, reason, exit code, subprocess wall s)."""
    import tomli_w

    from grid.protocol.scenario import parse_scenario

    raw = copy.deepcopy(design["base_raw"])
    for key, value in exp["scenario_values"].items():
        set_key(raw, key, value)
    toml_path = folder / "scenario.toml"
    toml_path.write_text(
        f"# experiment {exp['folder']} of study {design['study']}: the base scenario with\n"
        f"# {json.dumps(exp['scenario_values'])}\n" + tomli_w.dumps(raw)
    )
    try:
        parse_scenario(copy.deepcopy(raw))
    except ConfigError as exc:
        return "failed", f"invalid scenario: {exc}", None, None
    run_id = _safe(f"{design['study']}-{exp['folder']}")[:80]
    cmd = [
        sys.executable,
        "-m",
        "grid",
        "--log-level",
        "WARNING",
        "run",
        str(toml_path),
        "--out",
        str(folder),
        "--no-live-view",
        "--run-id",
        run_id,
    ]
    timeout_s = float(design["timeout_s"])
    stop = sdir / STOP_FILE
    t0 = time.monotonic()
    with open(folder / RUN_LOG, "wb") as logf:
        try:
            proc = subprocess.Popen(
                cmd,
                stdout=logf,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
                preexec_fn=_set_parent_death_signal if sys.platform.startswith("linux") else None,
            )
        except OSError as exc:
            return "failed", f"could not start grid run: {exc}", None, None
        why = ""
        while True:
            try:
                code = proc.wait(timeout=0.2)
                break
            except subprocess.TimeoutExpired:
                pass
            if stop.exists() and not why:
                why = "interrupted"
            elif time.monotonic() - t0 > timeout_s and not why:
                why = f"timeout: still running after {timeout_s:g} s"
            if why:
                code = _stop(proc)
                break
    run_s = round(time.monotonic() - t0, 3)
    if why == "interrupted":
        return "interrupted", why, code, run_s
    if why:
        return "failed", why, code, run_s
    if code == 0:
        return "ok", "", code, run_s
    tail = _last_line(folder / RUN_LOG)
    from grid.launch.launcher import EXIT_STATUS

    # a run that lost physics, messages or coordination fails its experiment: its outcomes
    # would mix coordinated and uncoordinated periods, or miss data (docs/runtime.md)
    meanings = {status: kind.replace("_", " ") for kind, status in EXIT_STATUS.items()}
    meanings.update({1: "the run ended early", 2: "invalid scenario"})
    meaning = meanings.get(code) or (f"ended by signal {code - 128}" if code is not None and code > 128 else "error")
    return "failed", f"grid run exit {code} ({meaning}): {tail}", code, run_s


def _stop(proc: subprocess.Popen) -> int:
    """SIGINT (grid run stops every process in order), then SIGKILL of its process group after 60 s."""
    try:
        proc.send_signal(signal.SIGINT)
        return proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except OSError:
            proc.kill()
        return proc.wait(timeout=30)


def _last_line(path: Path) -> str:
    try:
        lines = [x for x in path.read_text(errors="replace").splitlines() if x.strip()]
    except OSError:
        return ""
    return lines[-1][-300:] if lines else ""


# --------------------------------------------------------------------------- the study run


@dataclasses.dataclass
class StudyOptions:
    out: Path
    jobs: int
    resume: bool = False
    evaluator: str = "auto"  # auto | sequential | multiprocessing | mpi
    progress: Callable[[str], None] = print


def default_jobs(buildings: int, cores: int | None = None, available_mb: float | None = None) -> int:
    """One job per core, at most what fits in 80 % of the available memory.

    A grid run keeps about one core busy on average (its processes take turns
    within each period: measured CPU time ≈ wall time), so one run per core.
    """
    if cores is None:
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:  # pragma: no cover - not Linux
            cores = os.cpu_count() or 1
    if available_mb is None:
        import psutil

        available_mb = psutil.virtual_memory().available / 2**20
    per_run_mb = RUN_BASE_RSS_MB + AGENT_RSS_MB * buildings
    return max(1, min(int(cores), int(0.8 * available_mb // per_run_mb)))


def prepare_folder(study: Study, out: Path, resume: bool) -> tuple[dict[str, Any], int]:
    """Check the output folder, write study.json and design.json; (design, experiments already finished)."""
    out = Path(out)
    sj = out / STUDY_JSON
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", str(out), "a folder (this is a file)")
    if sj.is_file():
        try:
            held = json.loads(sj.read_text())
        except ValueError:
            held = {}
        if held.get("identity_sha256") != study.identity_sha256:
            raise ConfigError(
                "--out",
                str(out),
                f"a new folder or one holding this same study: it holds another study "
                f"({held.get('name', '?')!r}, {held.get('seeds', '?')} seeds"
                f"{', quick' if held.get('quick') else ''})",
            )
        if not resume:
            raise ConfigError(
                "--resume",
                False,
                f"given to continue the study in {out} (it holds this study already), or another --out",
            )
        design = json.loads((out / DESIGN_JSON).read_text())
    else:
        if out.is_dir() and any(out.iterdir()):
            raise ConfigError(
                "--out",
                str(out),
                "a new or empty folder, or one holding this same study (it holds other files and no study.json)",
            )
        out.mkdir(parents=True, exist_ok=True)
        design = build_design(study)
        _write_json_atomic(out / DESIGN_JSON, design)
        _write_json_atomic(
            sj,
            {
                "name": study.name,
                "description": study.spec.description,
                "quick": study.quick,
                "seeds": study.seeds,
                "seed": study.spec.seed,
                "base": study.base_name,
                "identity_sha256": study.identity_sha256,
                "identity": study.identity,
                "experiments": len(design["experiments"]),
            },
        )
    (out / STOP_FILE).unlink(missing_ok=True)
    done = sum(1 for e in design["experiments"] if _read_record(out / EXPERIMENTS_DIR / e["folder"]) is not None)
    return design, done


def workbench_model(study: Study, out: Path, session: str) -> Any:
    ema, _ = _workbench()
    model = ema.Model("gridstudy", function=run_experiment)
    unc, lev = workbench_parameters(study)
    model.uncertainties = unc
    model.levers = lev
    model.constants = [
        ema.Constant("study_dir", str(Path(out).resolve())),
        ema.Constant("session", session),
        ema.Constant("main_pid", os.getpid()),
    ]
    model.constants += [ema.Constant(n, v) for n, v in fixed_values(study).items()]
    outs = [ema.ScalarOutcome(n) for n in SCALAR_OUTCOMES + STATUS_OUTCOMES]
    outs += [ema.TimeSeriesOutcome(n) for n in SERIES_OUTCOMES]
    model.outcomes = outs
    return model


def _progress_callback(
    out: Path, design: dict[str, Any], fixed: dict[str, Any], session: str, jobs: int, progress: Callable[[str], None]
):
    from ema_workbench.em_framework.callbacks import DefaultCallback

    by_key = {e["key"]: e for e in design["experiments"]}
    total = len(design["experiments"])
    names = design["lever_names"] + design["uncertainty_names"]

    class Progress(DefaultCallback):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            kwargs["log_progress"] = True  # no tqdm bar: one line per experiment
            super().__init__(*args, **kwargs)
            self.run_walls: list[float] = []
            self.reused = 0
            self.t0 = time.monotonic()
            self.not_run = 0

        def __call__(self, experiment: Any, outcomes: dict[str, Any]) -> None:
            self.i += 1
            self._store_case(experiment)
            self._store_outcomes(experiment.experiment_id, outcomes)
            values = {
                n: (
                    fixed[n]
                    if n in fixed
                    else experiment.policy[n]
                    if n in design["lever_names"]
                    else experiment.scenario[n]
                )
                for n in names
            }
            exp = by_key.get(canon(values))
            rec = _read_record(out / EXPERIMENTS_DIR / exp["folder"]) if exp else None
            label = ", ".join(f"{n}={_fmt_value(_plain(values[n]))}" for n in names)
            if rec is None:
                self.not_run += 1
                return
            if rec.get("session") != session:
                self.reused += 1
                progress(f"[{self.i}/{total}] {label}: {rec['status']} (finished earlier, kept)")
                return
            self.run_walls.append(float(rec.get("wall_s") or 0.0))
            left = total - self.i
            eta = left * float(np.mean(self.run_walls)) / max(1, jobs)
            what = "ok" if rec["status"] == "ok" else f"FAILED: {rec.get('reason', '')}"
            progress(
                f"[{self.i}/{total}] {label}: {what} in {rec['wall_s']:.1f} s; {left} left, "
                f"about {_fmt_duration(eta)} to go"
            )

    return Progress


def _fmt_duration(s: float) -> str:
    s = max(0.0, s)
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


def _mpi_worker_init(models: Any) -> None:
    """MPI worker: the workbench's experiment runner for its ``run_experiment_mpi`` (no log forwarding)."""
    _workbench()  # imports it without its "ipyparallel not installed" warning
    from ema_workbench.em_framework import futures_mpi
    from ema_workbench.em_framework.experiment_runner import ExperimentRunner
    from ema_workbench.em_framework.model import AbstractModel
    from ema_workbench.em_framework.util import NamedObjectMap

    msis = NamedObjectMap(AbstractModel)
    msis.extend(models)
    futures_mpi.experiment_runner = ExperimentRunner(msis)


def _mpi_evaluator_class() -> type:
    """The workbench's MPIEvaluator without its log-forwarding server.

    ema-workbench 2.5 forwards the workers' log records through an
    ``MPI.Publish_name`` / ``Accept`` server thread. With mpi4py 4 the call
    has another argument order (a TypeError, then a hang), and with MPICH a
    blocking ``Accept`` in one thread dead-locks the ``MPI_Comm_spawn`` of the
    pool in another. This subclass starts the same ``MPIPoolExecutor`` and
    runs the experiments with the workbench's own ``run_experiment_mpi``
    (``evaluate_experiments`` is inherited); the workers' logs go to their
    stderr, which mpiexec forwards.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from ema_workbench.em_framework.futures_mpi import MPIEvaluator

    class GridMPIEvaluator(MPIEvaluator):
        def initialize(self):
            from mpi4py.futures import MPIPoolExecutor

            # main=False: the workers do not import `python -m grid`'s __main__ (it would run the CLI)
            self._pool = MPIPoolExecutor(
                max_workers=self.n_processes, main=False, initializer=_mpi_worker_init, initargs=(self._msis,)
            )
            log.info("MPI pool with %s workers", getattr(self._pool, "_max_workers", self.n_processes))
            return self

        def finalize(self):
            self._pool.shutdown()

    return GridMPIEvaluator


def make_evaluator(kind: str, model: Any, jobs: int) -> Any:
    ema, _ = _workbench()
    if kind == "auto":
        kind = "sequential" if jobs <= 1 else "multiprocessing"
    if kind == "sequential":
        return ema.SequentialEvaluator(model)
    if kind == "multiprocessing":
        return ema.MultiprocessingEvaluator(model, n_processes=jobs)
    if kind == "mpi":
        import importlib.util

        if importlib.util.find_spec("mpi4py") is None:
            raise ConfigError("--evaluator", "mpi", "needs mpi4py and an MPI library (pip install -e '.[mpi]')")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # "the MPIEvaluator is experimental"
            return _mpi_evaluator_class()(model, n_processes=jobs)
    raise ConfigError("--evaluator", kind, "one of auto, sequential, multiprocessing, mpi")


def run_study(study: Study, opts: StudyOptions) -> int:
    """Run (or resume) a study; write results.tar.gz, study.csv, summary.json, fig5.png, tradeoff.png.

    Returns 0 (all experiments ok), 1 (finished, some failed), 130 (interrupted;
    the finished experiments are kept and ``--resume`` runs the rest).
    """
    from grid.study import report as study_report

    out = Path(opts.out)
    design, done = prepare_folder(study, out, opts.resume)
    ema, _ = _workbench()
    if not log.isEnabledFor(logging.DEBUG):
        logging.getLogger("EMA").setLevel(logging.WARNING)  # the workbench's own progress lines
    session = uuid.uuid4().hex
    total = len(design["experiments"])
    kind = opts.evaluator if opts.evaluator != "auto" else ("sequential" if opts.jobs <= 1 else "multiprocessing")
    opts.progress(
        f"study {study.name}: {len(design['policies'])} policies x {len(design['scenarios'])} scenarios = "
        f"{total} experiments ({done} finished earlier, {total - done} to run) of {study.base_name} "
        f"({study.buildings} buildings, {study.periods} periods); evaluator {kind}"
        f"{f' with {opts.jobs} jobs' if kind == 'multiprocessing' else ''}; folder {out}"
    )
    model = workbench_model(study, out, session)
    fixed = fixed_values(study)
    scenarios = [
        ema.Scenario(s["name"], **{k: v for k, v in s["uncertainties"].items() if k not in fixed})
        for s in design["scenarios"]
    ]
    policies = [
        ema.Policy(p["name"], **{k: v for k, v in p["levers"].items() if k not in fixed}) for p in design["policies"]
    ]
    interrupted = threading.Event()
    old = None

    def on_sigint(signum: int, frame: Any) -> None:  # noqa: ARG001
        if interrupted.is_set():
            raise KeyboardInterrupt
        interrupted.set()
        (out / STOP_FILE).write_text(f"{time.time()}\n")
        opts.progress(
            "interrupt: stopping the running experiments (again to abort at once); "
            "the finished ones are kept, --resume runs the rest"
        )

    if threading.current_thread() is threading.main_thread():
        old = signal.signal(signal.SIGINT, on_sigint)
    t0 = time.monotonic()
    try:
        evaluator = make_evaluator(opts.evaluator, model, opts.jobs)
        callback = _progress_callback(out, design, fixed, session, opts.jobs, opts.progress)
        with evaluator:
            results = evaluator.perform_experiments(scenarios=scenarios, policies=policies, callback=callback)
    finally:
        if old is not None:
            signal.signal(signal.SIGINT, old)
    wall_s = time.monotonic() - t0
    rows = study_report.collect_rows(out, design)
    study_report.write_csv(rows, design, out / "study.csv")
    n_ok = sum(r["status"] == "ok" for r in rows)
    n_failed = sum(r["status"] == "failed" for r in rows)
    n_missing = total - n_ok - n_failed
    if n_missing:
        (out / STOP_FILE).unlink(missing_ok=True)
        opts.progress(
            f"interrupted: {n_ok + n_failed} of {total} experiments finished ({n_failed} failed) in "
            f"{wall_s:.0f} s; study.csv written; `grid study ... --out {out} --resume` runs the "
            f"other {n_missing}"
        )
        return 130
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "still to be tested" of TimeSeriesOutcome.to_disk
        ema.save_results(results, str(out / "results.tar.gz"))
    summary = study_report.summarize(rows, design, study, wall_s=wall_s, evaluator=kind, jobs=opts.jobs)
    _write_json_atomic(out / "summary.json", summary)
    study_report.plot_fig5(out, design, rows, results, out / "fig5.png")
    study_report.plot_tradeoff(rows, design, out / "tradeoff.png")
    for line in study_report.summary_lines(summary):
        opts.progress(line)
    opts.progress(
        f"study {study.name}: {total} experiments ({n_ok} ok, {n_failed} failed) in {wall_s:.0f} s; "
        f"outputs: {out}/results.tar.gz, study.csv, summary.json, fig5.png, tradeoff.png"
    )
    return 0 if n_failed == 0 else 1
