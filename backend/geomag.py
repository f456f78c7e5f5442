"""Magnetic declination from the World Magnetic Model (NOAA/NGA WMM, through the ``pygeomag`` port).

    declination_rad(22.54, 114.06, 50.0, datetime(2026, 3, 1, tzinfo=UTC))  # -0.0579 rad (-3.32 deg, west)

The model is chosen by the date: WMM2025 for 2025.0-2030.0 (the current one), WMM2020, WMM2015v2 and
WMM2010 for the five years after their epochs. A date outside 2010.0-2030.0 uses the nearest model with
its secular variation extrapolated (what NOAA's own software does on request; the error grows by some
0.1 deg per year beyond the span) rather than failing: a vehicle needs some declination, and the
vehicle's own (COMPASS_DEC etc.) is preferred whenever it has one.

Accuracy: WMM2025's declination error is about 0.3-0.5 deg at mid latitudes (more near the magnetic
poles, where the horizontal field is weak); pygeomag matches NOAA's published test values to 0.01 deg.

The server's rule (backend.ingest and backend.analysis): the vehicle's own declination when its link or
log has one, else this model at the first GPS fix (our NED origin, :func:`declination_at_fix`), dated by the
log's UTC at that fix when the log carries one (``FlightLog.utc``; a replay's ``UtcTime`` records), else now
(a live link, a log without GPS time): a re-run or an import of an old log gets the same declination
whatever day it runs. ``WMM_SOURCE`` names the
model as a declination's source next to the vehicle's own source names (COMPASS_DEC, SENSOR_OFFSETS,
EKF2_MAG_DECL).
"""

from __future__ import annotations

import math
import threading
from datetime import UTC, datetime

from pygeomag import GeoMag
from pygeomag.wmm.wmm_2010 import WMM_2010
from pygeomag.wmm.wmm_2015v2 import WMM_2015v2
from pygeomag.wmm.wmm_2020 import WMM_2020
from pygeomag.wmm.wmm_2025 import WMM_2025

WMM_SOURCE = "WMM"
"""The source name of a declination taken from the model."""

_MODELS = ((2010.0, WMM_2010), (2015.0, WMM_2015v2), (2020.0, WMM_2020), (2025.0, WMM_2025))  # (epoch, data)
_lock = threading.Lock()  # a GeoMag loads its coefficients on first use: one at a time
_geomag: dict[float, GeoMag] = {}


def decimal_year(when: datetime) -> float:
    """``when`` as a decimal year (2026.0 = 2026-01-01T00:00 UTC); a naive datetime is taken as UTC."""
    when = when.replace(tzinfo=UTC) if when.tzinfo is None else when.astimezone(UTC)
    start = datetime(when.year, 1, 1, tzinfo=UTC)
    end = datetime(when.year + 1, 1, 1, tzinfo=UTC)
    return when.year + (when - start) / (end - start)


def model_epoch(year: float) -> float:
    """The epoch (decimal year) of the WMM used at ``year``: the latest model whose epoch is not after
    it, or the first model before its epoch."""
    epochs = [epoch for epoch, _ in _MODELS if epoch <= year]
    return epochs[-1] if epochs else _MODELS[0][0]


def declination_rad(lat_deg: float, lon_deg: float, alt_m: float, when: datetime) -> float:
    """Magnetic declination (rad, east positive: the angle from true north to the horizontal field)
    at geodetic latitude ``lat_deg`` (deg, -90..90), longitude ``lon_deg`` (deg, -180..180, east
    positive), altitude ``alt_m`` (m above mean sea level, -1 km..850 km) on date ``when`` (module
    docstring: model per date). ValueError for a position out of those ranges or not finite."""
    lat, lon, alt_km = float(lat_deg), float(lon_deg), float(alt_m) / 1000.0
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0 and math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise ValueError(f"latitude must be in -90..90 deg and longitude in -180..180 deg, got {lat_deg}, {lon_deg}")
    if not (math.isfinite(alt_km) and -1.0 <= alt_km <= 850.0):
        raise ValueError(f"altitude must be in -1000..850000 m, got {alt_m}")
    year = decimal_year(when)
    epoch = model_epoch(year)
    with _lock:
        model = _geomag.get(epoch)
        if model is None:
            model = _geomag[epoch] = GeoMag(coefficients_data=dict(_MODELS)[epoch])
        # outside 2010-2030 only (the model is picked by the date): extrapolate, as the docstring says
        result = model.calculate(lat, lon, alt_km, year, allow_date_outside_lifespan=True)
    return math.radians(result.d)


__all__ = ["WMM_SOURCE", "decimal_year", "declination_at_fix", "declination_rad", "model_epoch"]


def declination_at_fix(lla: tuple[float, float, float] | list[float], when: datetime | None = None) -> float:
    """The model's declination (rad, east positive) at a GPS fix (lat deg, lon deg, alt m) on date ``when``
    (the fix's UTC; None: now)."""
    lat, lon, alt = lla
    return declination_rad(float(lat), float(lon), float(alt), datetime.now(UTC) if when is None else when)
