"""Test set-up: one BLAS thread per process, and MODFLOW 6 discovery for the tests marked ``mf6``.

MODFLOW 6 is on no package registry. When ``mf6`` / ``libmf6`` are not found
(:func:`grid.runtime.mf6_locate.locate_mf6`: ``MF6_EXE`` / ``LIBMF6``, PATH) and a
build sits in ``../shared/tools/mf6`` next to the repository, its ``bin`` goes
on PATH and its library into ``LIBMF6`` (inherited by the processes tests
start). Tests marked ``mf6`` are skipped, with the reason, when MODFLOW 6 is
still missing.
"""

from __future__ import annotations

import os

# One BLAS / OpenMP thread per test process, set before anything imports numpy: the README's
# command runs two workers on two cores already, and BLAS threads on top of them only fight
# over the cores (a 2 540-node eigendecomposition took 5.6 s with the default threads, 0.7 s
# with one). The processes the tests start inherit it, as ``grid run`` sets it for its own.
from grid.threads import one_blas_thread

one_blas_thread()

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

from grid.runtime.mf6_locate import ENV_LIB, locate_mf6  # noqa: E402

_SHARED = Path(__file__).resolve().parent.parent.parent / "shared" / "tools" / "mf6"


def _use_shared_build() -> None:
    found = locate_mf6()
    if found.exe and found.lib or not _SHARED.is_dir():
        return
    if found.exe is None and (_SHARED / "bin" / "mf6").is_file():
        os.environ["PATH"] = f"{_SHARED / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}"
    if not os.environ.get(ENV_LIB) and (_SHARED / "lib" / "libmf6.so").is_file():
        os.environ[ENV_LIB] = str(_SHARED / "lib" / "libmf6.so")


_use_shared_build()
MF6 = locate_mf6()
MF6_MISSING = "; ".join(p for p in (MF6.exe_problem, MF6.lib_problem) if p)


def pytest_collection_modifyitems(config, items):
    if not MF6_MISSING:
        return
    skip = pytest.mark.skip(reason=f"MODFLOW 6 not found: {MF6_MISSING}")
    for item in items:
        if "mf6" in item.keywords:
            item.add_marker(skip)


class SmokeRun:
    """One ``grid run smoke`` shared by every test that needs one (its folder, exit code, output)."""

    def __init__(self, out: Path, rc: int, stdout: str) -> None:
        self.out, self.rc, self.stdout = out, rc, stdout


@pytest.fixture(scope="session")
def smoke_run_once(tmp_path_factory) -> SmokeRun:
    """``grid run smoke`` once per test session (real processes on loopback, bounded, cleaned up by pid)."""
    from tests.procutil import run_grid

    out = tmp_path_factory.mktemp("smoke") / "run"
    rc, stdout = run_grid(["run", "smoke", "--out", str(out)], out, 180)
    return SmokeRun(out, rc, stdout)


@pytest.fixture()
def instant_tokens(monkeypatch):
    """For agents on an in-process hub (``grid.runtime.bus.InProcessHub``): every liveliness
    token is there at once, so the grace an agent gives the others' tokens after its start
    (``agents.process.RECONNECT_GRACE_S``, 5 s) would only wait; 0.2 s here."""
    import agents.process

    monkeypatch.setattr(agents.process, "RECONNECT_GRACE_S", 0.2)
