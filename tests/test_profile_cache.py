"""The disk cache of demandlib's BDEW year profiles (agents.profile_cache): a profile read back
is the one computed, a broken or unusable cache costs a computation and nothing else."""

from __future__ import annotations

import numpy as np
import pytest

from agents import demand as dm
from agents import profile_cache as pc
from grid.weather import read_try2010


@pytest.fixture()
def year_temp() -> bytes:
    return np.ascontiguousarray(read_try2010(1).year(0).temp_c, dtype=float).tobytes()


def profile(temp: bytes) -> tuple[np.ndarray, float]:
    dm._bdew_year.cache_clear()  # past the in-memory cache, to the disk
    return dm._bdew_year("GKO", 0, 2010, temp)


def count_demandlib_calls(monkeypatch) -> list[int]:
    """A counter of demandlib's profile computations."""
    calls = [0]
    from demandlib import bdew

    original = bdew.HeatBuilding

    def counting(*a, **k):
        calls[0] += 1
        return original(*a, **k)

    monkeypatch.setattr(bdew, "HeatBuilding", counting)
    return calls


def test_a_profile_read_back_is_the_one_computed(tmp_path, monkeypatch, year_temp):
    monkeypatch.setenv(pc.CACHE_ENV, str(tmp_path / "cache"))
    calls = count_demandlib_calls(monkeypatch)
    first, first_sum = profile(year_temp)
    assert calls[0] == 1 and any((tmp_path / "cache").rglob("output.pkl"))
    again, again_sum = profile(year_temp)
    assert calls[0] == 1  # read, not computed
    assert np.array_equal(first, again) and first_sum == again_sum
    monkeypatch.setenv(pc.CACHE_ENV, "off")
    fresh, fresh_sum = profile(year_temp)
    assert calls[0] == 2 and np.array_equal(first, fresh) and first_sum == fresh_sum
    # other temperatures are another entry
    monkeypatch.setenv(pc.CACHE_ENV, str(tmp_path / "cache"))
    warmer = np.frombuffer(year_temp, dtype=float) + 1.0
    other, _ = profile(warmer.tobytes())
    assert calls[0] == 3 and not np.array_equal(other, first)


def test_a_broken_entry_is_computed_again(tmp_path, monkeypatch, year_temp):
    monkeypatch.setenv(pc.CACHE_ENV, str(tmp_path / "cache"))
    first, first_sum = profile(year_temp)
    for entry in (tmp_path / "cache").rglob("output.pkl"):
        entry.write_bytes(b"not a pickle")
    calls = count_demandlib_calls(monkeypatch)
    again, again_sum = profile(year_temp)
    assert calls[0] == 1 and np.array_equal(first, again) and first_sum == again_sum


def test_an_unusable_folder_computes_without_a_cache(tmp_path, monkeypatch, year_temp):
    blocker = tmp_path / "a-file"
    blocker.write_text("a file where the folder would be")
    monkeypatch.setenv(pc.CACHE_ENV, str(blocker / "cache"))
    got, got_sum = profile(year_temp)
    monkeypatch.setenv(pc.CACHE_ENV, "off")
    want, want_sum = profile(year_temp)
    assert np.array_equal(got, want) and got_sum == want_sum


def test_off_and_the_default_folder(tmp_path, monkeypatch):
    monkeypatch.setenv(pc.CACHE_ENV, "off")
    assert pc.cache_dir() is None
    pc.trim()  # nothing to trim, no error
    monkeypatch.delenv(pc.CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert pc.cache_dir() == tmp_path / "ates-grid"
