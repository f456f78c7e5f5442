"""WGS84 geodetic <-> local NED about an origin, and barometric height.

Geodetic positions are (lat deg, lon deg, alt m above the ellipsoid or MSL - whichever the source
gives, used consistently). Local NED is metres north, east, down of the origin on the tangent plane
at the origin (exact ECEF rotation, not a flat-earth small-angle shortcut), so it stays accurate over
the few kilometres a flight covers.
"""

from __future__ import annotations

import numpy as np

FloatArray = np.ndarray

WGS84_A = 6378137.0  # semi-major axis, m
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared

ISA_P0 = 101325.0  # sea-level standard pressure, Pa
ISA_T0 = 288.15  # sea-level standard temperature, K
ISA_LAPSE = 0.0065  # temperature lapse rate, K/m
ISA_EXPONENT = 0.190263  # R * L / (g * M)


def lla_to_ecef(lla: FloatArray) -> FloatArray:
    """Geodetic (lat deg, lon deg, alt m), (3,) or (N, 3), to ECEF metres."""
    lla = np.asarray(lla, dtype=np.float64)
    lat, lon, alt = np.radians(lla[..., 0]), np.radians(lla[..., 1]), lla[..., 2]
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    x = (n + alt) * np.cos(lat) * np.cos(lon)
    y = (n + alt) * np.cos(lat) * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + alt) * np.sin(lat)
    return np.stack([x, y, z], axis=-1)


def _ecef_to_ned_matrix(lat_deg: float, lon_deg: float) -> FloatArray:
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    return np.array([[-sl * co, -sl * so, cl], [-so, co, 0.0], [-cl * co, -cl * so, -sl]])


def lla_to_ned(lla: FloatArray, origin: FloatArray) -> FloatArray:
    """Geodetic points (3,) or (N, 3) to local NED metres about ``origin`` (lat deg, lon deg, alt m)."""
    origin = np.asarray(origin, dtype=np.float64)
    d = lla_to_ecef(lla) - lla_to_ecef(origin)
    return d @ _ecef_to_ned_matrix(origin[0], origin[1]).T


def ned_to_lla(ned: FloatArray, origin: FloatArray) -> FloatArray:
    """Local NED metres (3,) or (N, 3) about ``origin`` back to geodetic (lat deg, lon deg, alt m)."""
    origin = np.asarray(origin, dtype=np.float64)
    ecef = np.asarray(ned, dtype=np.float64) @ _ecef_to_ned_matrix(origin[0], origin[1]) + lla_to_ecef(origin)
    x, y, z = ecef[..., 0], ecef[..., 1], ecef[..., 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - WGS84_E2))
    for _ in range(5):  # Bowring-style fixed point; converges to < 1e-9 m in a few rounds
        n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
        alt = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + alt)))
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    alt = p / np.cos(lat) - n
    return np.stack([np.degrees(lat), np.degrees(lon), alt], axis=-1)


def pressure_altitude(pressure_pa: FloatArray, reference_pa: float = ISA_P0) -> FloatArray:
    """Height in m above the level where the pressure is ``reference_pa`` (ISA troposphere model)."""
    ratio = np.asarray(pressure_pa, dtype=np.float64) / reference_pa
    return ISA_T0 / ISA_LAPSE * (1.0 - ratio**ISA_EXPONENT)


def altitude_pressure(height_m: FloatArray, reference_pa: float = ISA_P0) -> FloatArray:
    """Inverse of :func:`pressure_altitude`: static pressure in Pa at ``height_m`` above the reference."""
    h = np.asarray(height_m, dtype=np.float64)
    return reference_pa * (1.0 - ISA_LAPSE * h / ISA_T0) ** (1.0 / ISA_EXPONENT)
