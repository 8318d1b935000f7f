"""Recording and reading back: the MCAP recorder and reader, replay back
onto Zenoh, ``grid inspect`` and the KPI tables (replay into Rerun is
:mod:`grid.viewer.replay`, a layer up).

Exported here (see ``__all__``; imported on first use, so ``import
grid.record`` loads neither MCAP, Zenoh nor Rerun):

* reading a log (:mod:`grid.record.mcap_reader`): :func:`read_mcap` (raw
  messages, damage counted in a :class:`ReadStatus`), :func:`decode_raw`,
  :func:`check_mcap`, :class:`RawMessage`, :func:`iter_messages`,
  :func:`count_messages`, :func:`read_metadata`;
* the writer :class:`McapLog` (:mod:`grid.record.recorder`);
* :func:`inspect_mcap`, :func:`format_report`, :class:`LogReport`
  (:mod:`grid.record.inspect`);
* :func:`kpi_rows`, :func:`write_kpis` (:mod:`grid.record.kpis`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from grid.lazy import lazy_exports

#: public name -> the module that defines it (imported on first access)
_EXPORTS: dict[str, str] = {
    **dict.fromkeys(
        (
            "read_mcap",
            "decode_raw",
            "check_mcap",
            "RawMessage",
            "ReadStatus",
            "iter_messages",
            "count_messages",
            "read_metadata",
        ),
        "grid.record.mcap_reader",
    ),
    "McapLog": "grid.record.recorder",
    **dict.fromkeys(("inspect_mcap", "format_report", "LogReport"), "grid.record.inspect"),
    **dict.fromkeys(("kpi_rows", "write_kpis"), "grid.record.kpis"),
}

__all__ = list(_EXPORTS)

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from grid.record.inspect import LogReport, format_report, inspect_mcap
    from grid.record.kpis import kpi_rows, write_kpis
    from grid.record.mcap_reader import (
        RawMessage,
        ReadStatus,
        check_mcap,
        count_messages,
        decode_raw,
        iter_messages,
        read_mcap,
        read_metadata,
    )
    from grid.record.recorder import McapLog


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
