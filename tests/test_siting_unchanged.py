"""Moving the spacing rule into :mod:`grid.siting` moved no site: the random placements and the
permit authority's answers are those recorded before (``tests/siting_figures.py``)."""

from __future__ import annotations

import json

from tests.siting_figures import BASELINE, permits, placements


def test_random_placements_unchanged():
    assert placements() == json.loads(BASELINE.read_text())["placements"]


def test_permit_answers_unchanged():
    want = json.loads(BASELINE.read_text())["permits"]
    got = json.loads(json.dumps(permits()))
    assert [r for r in got if r["granted"]] and [r for r in got if not r["granted"]]
    assert got == want
