"""GHG accounting: the emission factors and the one conversion every report uses.

The conventional reference serves heat with a gas boiler and cold with an
electric chiller; the ATES system emits for its electricity (heat pump and
pumps) and for the backup energy, served by that boiler (heat) or chiller
(cold). ``kpis.csv``, the study outcomes and the Rerun views all call
:func:`ghg_t`; the scenario's ``[ghg]`` section takes its defaults from
:class:`GhgFactors`.

Default factors (scenario parameters by design): natural gas 0.185 kg
CO2/kWh (0.18-0.20 for natural gas), the Dutch electricity grid 0.35 kg
CO2/kWh (0.3-0.45), a condensing boiler's efficiency 0.92 and a chiller's
energy efficiency ratio 3.5.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Protocol

from grid.physics import KWH_PER_GJ

__all__ = ["GhgFactors", "EmissionFactors", "ghg_t", "ghg_kg"]


class EmissionFactors(Protocol):
    """Anything with the four factors (:class:`GhgFactors`, the scenario's ``ghg`` section)."""

    @property
    def gas_kg_co2_per_kwh(self) -> float: ...
    @property
    def electricity_kg_co2_per_kwh(self) -> float: ...
    @property
    def boiler_efficiency(self) -> float: ...
    @property
    def chiller_eer(self) -> float: ...


@dataclass(frozen=True)
class GhgFactors:
    """Emission factors and efficiencies of the accounting (the scenario's ``[ghg]`` section)."""

    gas_kg_co2_per_kwh: float = 0.185
    electricity_kg_co2_per_kwh: float = 0.35
    boiler_efficiency: float = 0.92
    chiller_eer: float = 3.5

    @classmethod
    def from_mapping(cls, values: dict[str, Any]) -> GhgFactors:
        names = {f.name for f in fields(cls)}
        return cls(**{k: float(v) for k, v in values.items() if k in names})

    @classmethod
    def from_run_dir(cls, folder: str | Path) -> GhgFactors:
        """The ``ghg`` section of ``folder/scenario.json`` if present and readable, else the defaults."""
        path = Path(folder) / "scenario.json"
        try:
            section = json.loads(path.read_text()).get("ghg") or {}
            return cls.from_mapping(section)
        except (OSError, ValueError, TypeError, AttributeError):
            return cls()


def ghg_t(
    demand_gj: float, backup_gj: float, electricity_gj: float, factors: EmissionFactors = GhgFactors()
) -> tuple[float, float]:
    """(ATES system, conventional reference) tonnes CO2 of one agent-period.

    ``demand_gj`` > 0 is heat demand (backup and reference: the gas boiler),
    < 0 cold demand (backup and reference: the electric chiller).
    """
    el = factors.electricity_kg_co2_per_kwh
    gas = factors.gas_kg_co2_per_kwh
    if demand_gj > 0:
        backup_kg = backup_gj * KWH_PER_GJ / factors.boiler_efficiency * gas
        ref_kg = demand_gj * KWH_PER_GJ / factors.boiler_efficiency * gas
    else:
        backup_kg = backup_gj * KWH_PER_GJ / factors.chiller_eer * el
        ref_kg = -demand_gj * KWH_PER_GJ / factors.chiller_eer * el
    emitted = electricity_gj * KWH_PER_GJ * el + backup_kg
    return emitted / 1000.0, ref_kg / 1000.0


def ghg_kg(
    demand_gj: float, backup_gj: float, electricity_gj: float, factors: EmissionFactors = GhgFactors()
) -> tuple[float, float]:
    """:func:`ghg_t` in kg CO2."""
    emitted_t, reference_t = ghg_t(demand_gj, backup_gj, electricity_gj, factors)
    return emitted_t * 1000.0, reference_t * 1000.0
