"""backend.geomag: the World Magnetic Model's declination against NOAA's published WMM2025 test values."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta, timezone

import pytest

from backend.geomag import decimal_year, declination_rad, model_epoch

# NOAA NCEI WMM2025_TEST_VALUES.txt (WMM2025 report, 2024-12): decimal year, altitude km, geodetic
# latitude deg, longitude deg, declination deg (rounded to 0.01 deg).
NOAA_WMM2025 = [
    (2025.0, 28, 89, -121, -99.77), (2025.0, 65, 43, 93, 0.50), (2025.0, 51, -33, 109, -5.49),
    (2025.0, 18, 0, 21, 1.29), (2025.5, 50, -70, -133, 57.21), (2027.0, 67, -47, -32, -13.52),
    (2025.0, 0, 80, 0, 1.28), (2025.0, 0, 0, 120, -0.16), (2025.0, 0, -80, -120, 68.78),
    (2025.0, 100, 80, 0, 0.85), (2027.5, 0, 80, 0, 2.59), (2027.5, 100, -80, -120, 67.93),
]


def date_of(year: float) -> datetime:
    """The UTC instant of a decimal year."""
    start, end = datetime(int(year), 1, 1, tzinfo=UTC), datetime(int(year) + 1, 1, 1, tzinfo=UTC)
    return start + (year - int(year)) * (end - start)


@pytest.mark.parametrize(("year", "alt_km", "lat", "lon", "expected_deg"), NOAA_WMM2025)
def test_matches_noaa_test_values(year: float, alt_km: float, lat: float, lon: float, expected_deg: float) -> None:
    got = math.degrees(declination_rad(lat, lon, alt_km * 1000.0, date_of(year)))
    assert got == pytest.approx(expected_deg, abs=0.01)


def test_decimal_year_and_time_zones() -> None:
    assert decimal_year(datetime(2026, 1, 1, tzinfo=UTC)) == 2026.0
    assert decimal_year(datetime(2026, 7, 2, 12, tzinfo=UTC)) == pytest.approx(2026.5, abs=1e-9)
    assert decimal_year(datetime(2026, 7, 2, 12)) == decimal_year(datetime(2026, 7, 2, 12, tzinfo=UTC))  # naive: UTC
    east = timezone(timedelta(hours=8))
    assert decimal_year(datetime(2026, 1, 1, 8, tzinfo=east)) == 2026.0


def test_model_by_date_and_outside_the_models() -> None:
    assert [model_epoch(y) for y in (2005.0, 2012.0, 2019.9, 2020.0, 2026.0, 2031.0)] == [
        2010.0, 2010.0, 2015.0, 2020.0, 2025.0, 2025.0]
    shenzhen = (22.54, 114.06, 50.0)
    now = math.degrees(declination_rad(*shenzhen, datetime(2026, 3, 1, tzinfo=UTC)))
    assert now == pytest.approx(-3.32, abs=0.02)
    # beyond 2030 WMM2025 is extrapolated (no error): slowly drifting, still near today's value
    later = math.degrees(declination_rad(*shenzhen, datetime(2031, 3, 1, tzinfo=UTC)))
    assert later != now and abs(later - now) < 0.5
    # before 2010 WMM2010 is extrapolated back
    assert abs(math.degrees(declination_rad(*shenzhen, datetime(2008, 3, 1, tzinfo=UTC))) - now) < 2.0


@pytest.mark.parametrize(("lat", "lon", "alt"), [(91.0, 0.0, 0.0), (0.0, 181.0, 0.0), (math.nan, 0.0, 0.0),
                                                 (0.0, 0.0, -2000.0), (0.0, 0.0, math.inf)])
def test_bad_position_is_refused(lat: float, lon: float, alt: float) -> None:
    with pytest.raises(ValueError):
        declination_rad(lat, lon, alt, datetime(2026, 1, 1, tzinfo=UTC))
