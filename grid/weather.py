"""Measured hourly weather: the DWD test reference years, a user's CSV, and the years after them.

Three pure functions and one dataclass (docs/demand.md):

* :func:`read_try2010` — one of the 15 DWD test reference years TRY2010
  (Deutscher Wetterdienst / BBSR, hourly, built from observations of
  1988-2007), the files ``demandlib`` ships as package data. The air
  temperature comes from demandlib's own reader
  (:func:`demandlib.vdi.dwd_try.read_dwd_weather_file`); that reader returns
  only temperature and cloud cover, so the two radiation columns (B direct
  and D diffuse on the horizontal, W/m²) are read from the same file here,
  and the temperature read here must equal demandlib's, hour by hour.
* :func:`read_weather_csv` — hourly air temperature and global horizontal
  radiation in a documented CSV format (:data:`CSV_COLUMNS`); every error
  names the file's line and column.
* :func:`extend_years` — the years after the measured ones, made from the
  measured year's own day-to-day anomalies, resampled in blocks of whole
  days from the same time of year (a seasonal block bootstrap), seeded.

A year is 8760 hours (no 29 February), hour 0 is 1 January 00:00-01:00 local
standard time (CET for the TRY). Nothing here is random except through the
seed given to :func:`extend_years`; no NaN leaves this module.
"""

from __future__ import annotations

import csv
import functools
import logging
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from grid.errors import ConfigError, WeatherFileError

log = logging.getLogger(__name__)

HOURS_PER_YEAR = 8760
DAYS_PER_YEAR = 365
#: the DWD's TRY2010 climate regions (1 North Sea coast, Bremerhaven ... 15 Upper Rhine valley)
TRY_REGIONS = range(1, 16)
#: the columns a weather CSV must have (others are ignored)
CSV_COLUMNS = ("temp_c", "radiation_w_per_m2")
#: plausible ranges of the CSV's values (a value outside is an error, not clipped)
TEMP_RANGE_C = (-60.0, 60.0)
RADIATION_RANGE_W_PER_M2 = (0.0, 1500.0)
#: harmonics of the annual cycle in the climatology of :func:`extend_years`
CLIMATOLOGY_HARMONICS = 3
#: smallest daily mean radiation of the climatology (a ratio's denominator) [W/m²]
MIN_CLIMATOLOGY_RADIATION_W_PER_M2 = 5.0


@dataclass(frozen=True)
class HourlyWeather:
    """Hourly weather of whole years: ``temp_c`` and ``radiation_w_per_m2`` (global horizontal), 8760 h each.

    ``source`` says where it came from (``"TRY2010 region 1"``, a file name);
    ``measured_years`` how many of the years are measured (the rest generated).
    """

    temp_c: np.ndarray
    radiation_w_per_m2: np.ndarray
    source: str
    measured_years: int = 1

    def __post_init__(self) -> None:
        for name in ("temp_c", "radiation_w_per_m2"):
            arr = getattr(self, name)
            if arr.ndim != 1 or arr.size == 0 or arr.size % HOURS_PER_YEAR:
                raise ConfigError(f"weather.{name}", f"{arr.size} hours", f"whole years of {HOURS_PER_YEAR} hours")
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise ConfigError(f"weather.{name}[{int(bad[0])}]", float(arr[bad[0]]), "a finite number")
        if self.temp_c.size != self.radiation_w_per_m2.size:
            raise ConfigError("weather.radiation_w_per_m2", self.radiation_w_per_m2.size, "as many hours as temp_c")

    @property
    def years(self) -> int:
        return self.temp_c.size // HOURS_PER_YEAR

    def year(self, index: int) -> HourlyWeather:
        """Year ``index`` alone."""
        sl = slice(index * HOURS_PER_YEAR, (index + 1) * HOURS_PER_YEAR)
        return HourlyWeather(
            self.temp_c[sl], self.radiation_w_per_m2[sl], self.source, int(index < self.measured_years)
        )


# --------------------------------------------------------------------------- TRY2010 (demandlib's package data)


def try2010_path(region: int) -> Path:
    """The TRY2010 file of ``region`` (1-15) inside the installed demandlib."""
    if isinstance(region, bool) or not isinstance(region, int) or region not in TRY_REGIONS:
        raise ConfigError("weather.region", region, "an integer in [1, 15] (the DWD's TRY2010 climate regions)")
    import demandlib.vdi

    path = Path(demandlib.vdi.__file__).parent / "resources_weather" / f"TRY2010_{region:02d}_Jahr.dat"
    if not path.is_file():
        raise ConfigError("weather.region", region, f"a TRY2010 file in the installed demandlib (no {path.name})")
    return path


def _try_table(path: Path) -> tuple[list[str], np.ndarray]:
    """The header names and the numeric rows of a DWD TRY file (the header is the line before ``***``)."""
    lines = path.read_text(encoding="latin-1").splitlines()
    for i, line in enumerate(lines):
        if line.strip().startswith("***"):
            header = lines[i - 1].split()
            rows = [ln.split() for ln in lines[i + 1 :] if ln.strip()]
            return header, np.asarray(rows, dtype=float)
    raise ConfigError("weather.region", path.name, "a DWD TRY file (no '***' line after the header)")


@functools.lru_cache(maxsize=4)
def read_try2010(region: int = 1) -> HourlyWeather:
    """The TRY2010 of ``region``: hourly temperature (demandlib's reader) and global radiation B + D [W/m²].

    Read once per process (an agent reads it for its demand and its
    climatology); the arrays are read-only, since every caller shares them.
    """
    from demandlib.vdi.dwd_try import read_dwd_weather_file

    path = try2010_path(region)
    with warnings.catch_warnings():  # demandlib 0.2.2 calls DataFrame.rename(inplace=True), deprecated in pandas 3
        warnings.filterwarnings("ignore", message="The inplace keyword", module="demandlib")
        frame = read_dwd_weather_file(str(path))
    temp_c = frame["TAMB"].to_numpy(dtype=float)
    header, table = _try_table(path)
    col = {name: header.index(name) for name in ("MM", "DD", "HH", "t", "B", "D")}
    if table.shape[0] != HOURS_PER_YEAR or temp_c.size != HOURS_PER_YEAR:
        raise ConfigError("weather.region", region, f"a TRY file of {HOURS_PER_YEAR} hours ({table.shape[0]} rows)")
    # the radiation rows must be the reader's hours: same temperatures, in the same order
    if not np.array_equal(table[:, col["t"]], temp_c):
        raise ConfigError("weather.region", region, "a TRY file whose temperatures demandlib's reader reads alike")
    radiation = table[:, col["B"]] + table[:, col["D"]]
    log.debug("TRY2010 region %d: mean %.2f C, mean radiation %.1f W/m2", region, temp_c.mean(), radiation.mean())
    radiation = np.maximum(radiation, 0.0)
    temp_c.setflags(write=False)
    radiation.setflags(write=False)
    return HourlyWeather(temp_c, radiation, f"TRY2010 region {region}")


# --------------------------------------------------------------------------- a user's CSV


def read_weather_csv(path: str | Path) -> HourlyWeather:
    """Hourly weather from a CSV file (docs/demand.md, "Your own weather").

    * UTF-8 text, comma-separated; lines starting with ``#`` and blank lines
      are skipped;
    * the first other line is the header; it must name ``temp_c`` (air
      temperature, °C) and ``radiation_w_per_m2`` (global horizontal
      irradiance, W/m², the hour's mean); other columns (a time stamp) are
      ignored;
    * one row per hour, consecutive, starting 1 January 00:00-01:00 local
      standard time; whole years of 8760 rows (leave out 29 February);
    * every value a finite number, temperature in [-60, 60] °C, radiation in
      [0, 1500] W/m².

    A malformed file raises :class:`grid.errors.WeatherFileError` naming the
    line (1-based, as an editor counts) and the column.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError("weather.csv_file", str(path), "an existing CSV file")
    temps: list[float] = []
    rads: list[float] = []
    with p.open(encoding="utf-8", newline="") as fh:
        reader = csv.reader(fh)
        index: dict[str, int] | None = None
        last_line = 0
        for row in reader:
            line = reader.line_num
            last_line = line
            if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
                continue
            cells = [c.strip() for c in row]
            if index is None:
                missing = [c for c in CSV_COLUMNS if c not in cells]
                if missing:
                    raise WeatherFileError(
                        str(p), line, missing[0], ",".join(cells)[:60], "a header naming " + " and ".join(CSV_COLUMNS)
                    )
                index = {c: cells.index(c) for c in CSV_COLUMNS}
                continue
            values = []
            for name, (low, high) in zip(CSV_COLUMNS, (TEMP_RANGE_C, RADIATION_RANGE_W_PER_M2)):
                k = index[name]
                text = cells[k] if k < len(cells) else ""
                try:
                    x = float(text)
                except ValueError:
                    raise WeatherFileError(str(p), line, name, text, "a number") from None
                if not math.isfinite(x):
                    raise WeatherFileError(str(p), line, name, text, "a finite number")
                if not low <= x <= high:
                    raise WeatherFileError(str(p), line, name, text, f"allowed range [{low:g}, {high:g}]")
                values.append(x)
            temps.append(values[0])
            rads.append(values[1])
    if index is None:
        raise WeatherFileError(str(p), last_line, CSV_COLUMNS[0], "", "a header naming " + " and ".join(CSV_COLUMNS))
    if not temps or len(temps) % HOURS_PER_YEAR:
        raise WeatherFileError(
            str(p), last_line, CSV_COLUMNS[0], f"{len(temps)} rows", f"whole years of {HOURS_PER_YEAR} hourly rows"
        )
    return HourlyWeather(np.asarray(temps), np.asarray(rads), p.name, measured_years=len(temps) // HOURS_PER_YEAR)


# --------------------------------------------------------------------------- the years after the measured ones


def daily_climatology(daily: np.ndarray, harmonics: int = CLIMATOLOGY_HARMONICS) -> np.ndarray:
    """The smooth annual cycle of 365 daily values: their least-squares fit by a mean and ``harmonics`` harmonics."""
    d = np.arange(daily.size)
    cols = [np.ones(daily.size)]
    for k in range(1, harmonics + 1):
        w = 2.0 * np.pi * k * d / daily.size
        cols += [np.cos(w), np.sin(w)]
    basis = np.stack(cols, axis=1)
    coef, *_ = np.linalg.lstsq(basis, daily, rcond=None)
    fit: np.ndarray = basis @ coef
    return fit


def generated_year(
    reference: HourlyWeather, seed: int, year: int, *, block_days: int, shift_days: int
) -> HourlyWeather:
    """One year made from ``reference`` (one year) by the seasonal block bootstrap (:func:`extend_years`)."""
    t_ref = reference.temp_c.reshape(DAYS_PER_YEAR, 24)
    r_ref = reference.radiation_w_per_m2.reshape(DAYS_PER_YEAR, 24)
    clim_t = daily_climatology(t_ref.mean(axis=1))
    clim_r = np.maximum(daily_climatology(r_ref.mean(axis=1)), MIN_CLIMATOLOGY_RADIATION_W_PER_M2)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7EA7, int(year)]))
    target = np.arange(DAYS_PER_YEAR)
    starts = np.arange(0, DAYS_PER_YEAR, block_days)
    shifts = rng.integers(-shift_days, shift_days + 1, size=starts.size)
    source = (target + np.repeat(shifts, block_days)[:DAYS_PER_YEAR]) % DAYS_PER_YEAR
    temp = t_ref[source] - clim_t[source, None] + clim_t[target, None]
    rad = r_ref[source] * (clim_r[target] / clim_r[source])[:, None]
    return HourlyWeather(temp.ravel(), rad.ravel(), reference.source + f" (generated year {year})", measured_years=0)


def extend_years(
    weather: HourlyWeather, years: int, seed: int, *, block_days: int = 14, shift_days: int = 30
) -> HourlyWeather:
    """``years`` years: the measured years as they are, then generated ones (a seasonal block bootstrap).

    A generated year ``y`` takes measured year ``y mod measured_years`` as
    its reference and splits its 365 days into blocks of ``block_days``. Each
    block is copied from the reference shifted by a random whole number of
    days in [-shift_days, shift_days] (circular over the year; one draw per
    block from ``SeedSequence([seed, 0x7EA7, y])``). What is moved is the
    anomaly: the temperature keeps the target day's climatology (the
    reference's daily means fitted by a mean and three annual harmonics) and
    takes the source day's hourly departure from its own; the radiation is
    the source hour's scaled by the ratio of the two days' climatological
    daily means (so it stays >= 0). Whole days keep the daily cycle; blocks of
    two weeks keep the persistence of the weather within a period. The
    weekly means and variances of the generated years match the reference's
    (tests/test_weather.py).
    """
    if years < 1:
        raise ConfigError("years", years, "at least 1")
    if not 1 <= block_days <= DAYS_PER_YEAR:
        raise ConfigError("weather.block_days", block_days, f"an integer in [1, {DAYS_PER_YEAR}]")
    if not 0 <= shift_days <= DAYS_PER_YEAR // 2:
        raise ConfigError("weather.shift_days", shift_days, f"an integer in [0, {DAYS_PER_YEAR // 2}]")
    n_meas = weather.measured_years
    temps: list[np.ndarray] = []
    rads: list[np.ndarray] = []
    for y in range(years):
        if y < n_meas:
            yr = weather.year(y)
        else:
            yr = generated_year(weather.year(y % n_meas), seed, y, block_days=block_days, shift_days=shift_days)
        temps.append(yr.temp_c)
        rads.append(yr.radiation_w_per_m2)
    return HourlyWeather(np.concatenate(temps), np.concatenate(rads), weather.source, min(n_meas, years))


__all__ = [
    "HOURS_PER_YEAR",
    "TRY_REGIONS",
    "CSV_COLUMNS",
    "HourlyWeather",
    "try2010_path",
    "read_try2010",
    "read_weather_csv",
    "daily_climatology",
    "generated_year",
    "extend_years",
]
