"""The aquifer service's checkpoint: its whole state after a period, in one file.

The stepping model with its temperature field, history and attribution, and
the fields of :class:`~aquifer.service_state.ServiceState` named in
:data:`~aquifer.service_state.CHECKPOINTED`, pickled behind a head that names
the run and the scenario (a checkpoint of another run or scenario is refused).
The MODFLOW 6 backend cannot be checkpointed (its state lives in libmf6).
"""

from __future__ import annotations

import io
import os
import pickle
from pathlib import Path
from typing import Any

from aquifer.embedded import FlowSolver
from grid.errors import ConfigError

#: version of the checkpoint's layout
CHECKPOINT_VERSION = 1


class ModelPickler(pickle.Pickler):
    """Pickles a model whose flow solver holds a SuperLU factorisation: the solver is rebuilt from
    its geometry on load (the same factorisation, so the same numbers)."""

    def reducer_override(self, obj: Any) -> Any:
        if type(obj) is FlowSolver:
            return (FlowSolver, (obj.geom,))
        return NotImplemented


def checkpoint_head(run_id: str, scenario_sha256: str) -> dict[str, Any]:
    """The head a checkpoint of this run and scenario carries."""
    return dict(version=CHECKPOINT_VERSION, run_id=run_id, scenario_sha256=scenario_sha256)


def checkpoint_bytes(head: dict[str, Any], model: Any, fields: dict[str, Any]) -> bytes:
    """The checkpoint's bytes (raises whatever pickling the model raises, e.g. a backend holding C state)."""
    buf = io.BytesIO()
    ModelPickler(buf, protocol=pickle.HIGHEST_PROTOCOL).dump((head, model, fields))
    return buf.getvalue()


def write_atomically(path: Path, data: bytes) -> None:
    """``data`` into ``path`` through a temporary file beside it (a reader sees the old or the new file)."""
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.parent.mkdir(parents=True, exist_ok=True)
    tmp.write_bytes(data)
    os.replace(tmp, path)


def read_checkpoint(path: Path, head: dict[str, Any], run_id: str) -> tuple[Any, dict[str, Any]]:
    """The model and fields of the checkpoint at ``path`` with this ``head`` (else :class:`ConfigError`)."""
    try:
        got, model, fields = pickle.loads(path.read_bytes())
    except Exception as exc:  # unpickling a damaged or foreign file can raise anything: a bad --checkpoint
        raise ConfigError("--checkpoint", str(path), f"a readable aquifer checkpoint ({exc})") from None
    if got != head:
        raise ConfigError("--checkpoint", str(path), f"a checkpoint of run {run_id} with this scenario")
    return model, fields
