"""The aquifer: one backend-neutral model description, the embedded
flow + heat-transport solver (default), the FloPy / MODFLOW 6 backend,
thermal metrics and interaction coefficients, and the aquifer process.
Depends on ``grid`` only.

Exported here (see ``__all__``), for using the aquifer model as a library:

* the model description (:mod:`aquifer.model`): :class:`AquiferSpec` and the
  types it is made of, :class:`GridSpec`, :class:`AquiferProperties`,
  :class:`BoundarySpec`, :class:`ConfiningBeds`, :class:`Well`,
  :class:`Schedule`; the builders :func:`paper_aquifer`,
  :func:`box_aquifer`, :func:`seasonal_schedule`; :data:`WELL_KINDS`;
* the embedded solver (:mod:`aquifer.embedded`): :class:`EmbeddedAquifer`
  (stepped period by period), :class:`StepResult`, :class:`AquiferMetrics`,
  :class:`WellMetrics`;
* :func:`interaction_matrix` (:mod:`aquifer.interaction`): the coefficients
  G[j, i] the coordinator bounds the well interaction with;
* MODFLOW 6: :class:`Mf6Aquifer` (:mod:`aquifer.mf6_live`, stepped like the
  embedded one), :func:`to_flopy`, :func:`run_mf6`, :func:`mf6_available`
  (:mod:`aquifer.flopy_backend`).

The exports are imported on first use (PEP 562): ``import aquifer`` loads
neither numpy nor scipy, and FloPy only when an MF6 function runs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from grid import __version__
from grid.lazy import lazy_exports

_MODEL = (
    "AquiferSpec",
    "GridSpec",
    "AquiferProperties",
    "BoundarySpec",
    "ConfiningBeds",
    "Well",
    "Schedule",
    "paper_aquifer",
    "box_aquifer",
    "seasonal_schedule",
    "WELL_KINDS",
)
_EMBEDDED = ("EmbeddedAquifer", "StepResult", "AquiferMetrics", "WellMetrics")

#: public name -> the module that defines it (imported on first access)
_EXPORTS: dict[str, str] = {
    **dict.fromkeys(_MODEL, "aquifer.model"),
    **dict.fromkeys(_EMBEDDED, "aquifer.embedded"),
    "interaction_matrix": "aquifer.interaction",
    "Mf6Aquifer": "aquifer.mf6_live",
    **dict.fromkeys(("to_flopy", "run_mf6", "mf6_available"), "aquifer.flopy_backend"),
}

__all__ = list(_EXPORTS)

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from aquifer.embedded import AquiferMetrics, EmbeddedAquifer, StepResult, WellMetrics
    from aquifer.flopy_backend import mf6_available, run_mf6, to_flopy
    from aquifer.interaction import interaction_matrix
    from aquifer.mf6_live import Mf6Aquifer
    from aquifer.model import (
        WELL_KINDS,
        AquiferProperties,
        AquiferSpec,
        BoundarySpec,
        ConfiningBeds,
        GridSpec,
        Schedule,
        Well,
        box_aquifer,
        paper_aquifer,
        seasonal_schedule,
    )


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
