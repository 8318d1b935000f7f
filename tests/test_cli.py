"""The ``grid`` command's plumbing: sub-command discovery and error handling."""

from __future__ import annotations

import pytest

from grid.cli.main import build_parser
from grid.errors import ConfigError, require_range


def test_parser_has_registered_commands():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert "mpc" in sub.choices
    assert "aquifer" in sub.choices


@pytest.mark.parametrize(
    "value, low, high, kw, text",
    [
        (1.2, 0, 1, {"high_open": True}, "A = 1.2: allowed range [0, 1)"),
        (-1, 0, None, {}, "A = -1: allowed range [0, inf)"),
        (float("nan"), 0, 1, {}, "A = nan: a finite number"),
    ],
)
def test_require_range_names_field_value_and_range(value, low, high, kw, text):
    with pytest.raises(ConfigError) as info:
        require_range("A", value, low, high, **kw)
    assert str(info.value) == text


def test_require_range_accepts_inside():
    assert require_range("A", 0.65, 0, 1, high_open=True) == 0.65
