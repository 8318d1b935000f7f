"""The Dutch ATES rules checked on a run (summary.json ``rules``; docs/city.md).

:func:`rules_figures` counts the well-periods injected above the legal
temperature and each system's energy balance over the legal window
(:class:`SystemBalance`, :func:`system_balance`), from a run's :class:`Trace`.
"""

from __future__ import annotations

import collections
import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from grid.physics import LEGAL_BALANCE_YEARS, storage_year
from grid.protocol.scenario import Scenario, periods_per_year
from grid.record.trace import Trace


@dataclass(frozen=True)
class SystemBalance:
    """One system's (building's) energy balance over the 5 years from its first injection.

    The net energy is the sum of the building's applied ``energy_in_gj`` over
    the window (heat stored in the warm wells, > 0, less heat extracted from
    them); the tolerance is ``tolerance_frac`` times the larger of the heat
    stored and the heat extracted over the window. ``partial``: the run ended
    before the window did (the figures are those of the periods it has).
    """

    building_id: str
    first_injection_period: int | None
    window_periods: int
    periods_covered: int
    partial: bool
    heat_stored_gj: float
    heat_extracted_gj: float
    net_energy_gj: float
    tolerance_gj: float
    #: |net| <= tolerance (None: the system never injected)
    within_tolerance: bool | None


def system_balance(
    building_id: str,
    energy_in_gj: Mapping[int, float],
    first_injection_period: int | None,
    last_period: int,
    window_periods: int,
    tolerance_frac: float,
) -> SystemBalance:
    """The energy balance of one system from its per-period energies (pure; docs/city.md).

    ``energy_in_gj``: period -> applied energy into the ground (> 0 heat
    stored); the window is ``window_periods`` periods from
    ``first_injection_period``, cut at ``last_period`` (the run's last).
    """
    if first_injection_period is None:
        return SystemBalance(building_id, None, window_periods, 0, True, 0.0, 0.0, 0.0, 0.0, None)
    end = min(first_injection_period + window_periods - 1, last_period)
    inside = [e for p, e in energy_in_gj.items() if first_injection_period <= p <= end]
    stored = float(sum(e for e in inside if e > 0))
    extracted = float(-sum(e for e in inside if e < 0))
    net = stored - extracted
    tol = tolerance_frac * max(stored, extracted)
    covered = max(0, end - first_injection_period + 1)
    return SystemBalance(
        building_id=building_id,
        first_injection_period=first_injection_period,
        window_periods=window_periods,
        periods_covered=covered,
        partial=covered < window_periods,
        heat_stored_gj=stored,
        heat_extracted_gj=extracted,
        net_energy_gj=net,
        tolerance_gj=tol,
        within_tolerance=abs(net) <= tol + 1e-9,
    )


def rules_figures(trace: Trace, scenario: Scenario, volume_violations: int) -> dict[str, Any]:
    """The Dutch ATES rules checked on a run (summary.json ``rules``; docs/city.md).

    * ``injection_temp_violations``: well-periods that injected (flow > 0)
      above ``aquifer.max_injection_temp_c``, from the ``Applied`` messages'
      well flows;
    * ``volume_violations``: well-years over their permit's yearly volume
      (``city.well_years_over_volume``, given);
    * ``systems``: each building's :class:`SystemBalance` over the 5 years
      (:data:`grid.physics.LEGAL_BALANCE_YEARS`) from its first injection;
      ``balance_violations`` the systems whose complete window is out of
      tolerance, ``balance_violations_partial`` those whose window so far is
      (runs shorter than the window);
    * ``area_yearly_balance_gj``: the area's net energy per storage year.
    """
    ppy = periods_per_year(scenario.period_h)
    window = LEGAL_BALANCE_YEARS * ppy
    frac = scenario.buildings.system_balance_tolerance_frac
    limit_c = scenario.aquifer.max_injection_temp_c
    energies: dict[str, dict[int, float]] = collections.defaultdict(dict)
    first: dict[str, int] = {}
    yearly: dict[int, float] = collections.defaultdict(float)
    too_warm = 0
    last = max(trace.applied, default=-1)
    for k in sorted(trace.applied):
        for a in trace.applied[k]:
            energies[a.agent_id][k] = energies[a.agent_id].get(k, 0.0) + a.energy_in_gj
            yearly[storage_year(k, ppy)] += a.energy_in_gj
            injects = [w for w in a.wells if w.flow_m3_per_h > 0]
            if injects and a.agent_id not in first:
                first[a.agent_id] = k
            too_warm += sum(1 for w in injects if w.inj_temp_c > limit_c + 1e-9)
    systems = [system_balance(b, energies[b], first.get(b), last, window, frac) for b in sorted(energies)]
    out_of = [s for s in systems if s.within_tolerance is False]
    return dict(
        max_injection_temp_c=limit_c,
        injection_temp_violations=too_warm,
        volume_violations=int(volume_violations),
        balance_window_periods=window,
        balance_tolerance_frac=frac,
        balance_violations=sum(1 for s in out_of if not s.partial),
        balance_violations_partial=sum(1 for s in out_of if s.partial),
        balance_partial_systems=sum(1 for s in systems if s.partial and s.first_injection_period is not None),
        systems=[dataclasses.asdict(s) for s in systems],
        area_yearly_balance_gj={str(y): v for y, v in sorted(yearly.items())},
    )
