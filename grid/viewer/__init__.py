"""The Rerun views of a run: entity catalogue, colour maps, the blueprint,
replay of an MCAP log into Rerun and the live view that follows a running grid.

Exported here (see ``__all__``; imported on first use, so ``import
grid.viewer`` loads no Rerun): :func:`replay_to_rerun` and
:class:`ReplayResult` (:mod:`grid.viewer.replay`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from grid.lazy import lazy_exports

#: public name -> the module that defines it (imported on first access)
_EXPORTS: dict[str, str] = dict.fromkeys(("replay_to_rerun", "ReplayResult"), "grid.viewer.replay")

__all__ = list(_EXPORTS)

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from grid.viewer.replay import ReplayResult, replay_to_rerun


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
