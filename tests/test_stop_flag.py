"""``grid.runtime.proc.StopFlag.ignore_late``: a SIGTERM while the interpreter tears down.

The launcher gives the recorder a few seconds to end by itself after the run, then sends
SIGTERM. Python resets the handlers it installed to the default action at its
finalisation, so a SIGTERM that came then ended a recorder whose log was complete with
exit status -15 (seen in a loaded test run). The child below sends itself SIGTERM from an
object destroyed during that teardown: without ``ignore_late`` the signal ends it, with it
the process exits 0.
"""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest

CHILD = """
import os, signal, sys
from grid.runtime.proc import StopFlag

stop = StopFlag().install()
if sys.argv[1] == "ignore_late":
    stop.ignore_late()


class Late:
    def __del__(self):  # runs while the interpreter clears its modules
        os.kill(os.getpid(), signal.SIGTERM)


late = Late()
"""


@pytest.mark.parametrize("mode, want", [("installed", -signal.SIGTERM), ("ignore_late", 0)])
def test_a_sigterm_during_teardown_ends_the_process_only_without_ignore_late(mode, want):
    p = subprocess.run([sys.executable, "-c", CHILD, mode], capture_output=True, text=True, timeout=60)
    assert p.returncode == want, p.stderr


def test_before_ignore_late_a_sigterm_only_sets_the_flag():
    code = CHILD.replace("late = Late()", "os.kill(os.getpid(), signal.SIGTERM)\nprint(stop.wait(5), stop.signal)")
    p = subprocess.run([sys.executable, "-c", code, "installed"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.split() == ["True", str(int(signal.SIGTERM))], (p.returncode, p.stdout)
