"""Flat-earth conversion between local NED metres and geodetic latitude/longitude/altitude about a home origin.

Pure functions, no I/O. The local frame is North-East-Down with its origin at the home point; ``z`` is depth
(positive down), so altitude is ``home_alt - z`` (ArduSub reports altitude negative below the surface).

The scaling follows ArduPilot's ``Location`` class (a sphere of ArduPilot's RADIUS_OF_EARTH 6378100 m, longitude
scaled by the cosine of the home latitude), so positions agree with what ArduPilot tools compute over the
few-kilometre extent of a survey site. Both functions take floats or numpy arrays (element-wise).
"""

from __future__ import annotations

import math

import numpy as np

from protocols.errors import InputError

# Parameters (ArduPilot AP_Common/Location.h)
EARTH_RADIUS_M = 6378100.0                                   # ArduPilot RADIUS_OF_EARTH (AP_Math)
METRES_PER_DEG_LAT = EARTH_RADIUS_M * math.pi / 180.0        # = LOCATION_SCALING_FACTOR * 1e7
MIN_LONGITUDE_SCALE = 0.01                                   # ArduPilot clamps cos(lat) near the poles

DEFAULT_HOME = (20.83, -109.10, 0.0)   # lat, lon (deg), alt (m): a vent field off the Pacific coast of Mexico


def _check_home(home_lat: float, home_lon: float, home_alt: float) -> None:
    for name, value, limit in (("home_lat", home_lat, 90.0), ("home_lon", home_lon, 180.0)):
        if not math.isfinite(value) or abs(value) > limit:
            raise InputError("geo", None, name, f"must be a finite angle within +-{limit:g} deg, got {value!r}")
    if not math.isfinite(home_alt):
        raise InputError("geo", None, "home_alt", f"must be finite, got {home_alt!r}")


def longitude_scale(lat_deg: float) -> float:
    """cos(latitude), clamped away from zero like ArduPilot's ``Location::longitude_scale``."""
    return max(math.cos(math.radians(lat_deg)), MIN_LONGITUDE_SCALE)


def ned_to_geodetic(home_lat: float, home_lon: float, home_alt: float, x, y, z):
    """Local NED (m north, m east, m depth) -> (lat deg, lon deg, alt m); alt = home_alt - z."""
    _check_home(home_lat, home_lon, home_alt)
    lat = home_lat + np.asarray(x, dtype=float) / METRES_PER_DEG_LAT
    lon = home_lon + np.asarray(y, dtype=float) / (METRES_PER_DEG_LAT * longitude_scale(home_lat))
    lon = (lon + 180.0) % 360.0 - 180.0
    alt = home_alt - np.asarray(z, dtype=float)
    return _scalar_or_array(lat), _scalar_or_array(lon), _scalar_or_array(alt)


def geodetic_to_ned(home_lat: float, home_lon: float, home_alt: float, lat, lon, alt):
    """(lat deg, lon deg, alt m) -> local NED (x north m, y east m, z depth m) about home.

    Longitude differences are wrapped to +-180 deg, so a site straddling the antimeridian works.
    """
    _check_home(home_lat, home_lon, home_alt)
    lat_a = np.asarray(lat, dtype=float)
    lon_a = np.asarray(lon, dtype=float)
    if np.any(~np.isfinite(lat_a)) or np.any(np.abs(lat_a) > 90.0):
        raise InputError("geo", None, "lat", "must be finite and within +-90 deg")
    if np.any(~np.isfinite(lon_a)) or np.any(np.abs(lon_a) > 180.0):
        raise InputError("geo", None, "lon", "must be finite and within +-180 deg")
    dlon = (lon_a - home_lon + 180.0) % 360.0 - 180.0
    x = (lat_a - home_lat) * METRES_PER_DEG_LAT
    y = dlon * METRES_PER_DEG_LAT * longitude_scale(home_lat)
    z = home_alt - np.asarray(alt, dtype=float)
    return _scalar_or_array(x), _scalar_or_array(y), _scalar_or_array(z)


def _scalar_or_array(a: np.ndarray):
    return float(a) if a.ndim == 0 else a
