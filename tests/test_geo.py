"""protocols.geo: flat-earth NED <-> geodetic about a home origin."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols.errors import InputError
from protocols.geo import DEFAULT_HOME, METRES_PER_DEG_LAT, geodetic_to_ned, ned_to_geodetic

HOME = DEFAULT_HOME


def test_home_is_the_origin_and_alt_is_minus_depth():
    assert ned_to_geodetic(*HOME, 0.0, 0.0, 0.0) == (HOME[0], HOME[1], HOME[2])
    lat, lon, alt = ned_to_geodetic(20.0, -109.0, 5.0, 0.0, 0.0, 12.0)
    assert alt == 5.0 - 12.0                                    # ArduSub: alt negative below the surface


def test_scales_match_ardupilot_location_scaling():
    # ArduPilot LOCATION_SCALING_FACTOR: 0.011131884502145034 m per 1e-7 degree
    assert math.isclose(METRES_PER_DEG_LAT * 1e-7, 0.011131884502145034, rel_tol=1e-12)
    lat, lon, _ = ned_to_geodetic(60.0, 10.0, 0.0, 1000.0, 1000.0, 0.0)
    assert math.isclose((lat - 60.0) * METRES_PER_DEG_LAT, 1000.0)
    assert math.isclose((lon - 10.0) * METRES_PER_DEG_LAT * 0.5, 1000.0, rel_tol=1e-9)   # cos 60 = 0.5


def test_one_degree_of_latitude_is_about_111_km():
    x, y, z = geodetic_to_ned(0.0, 0.0, 0.0, 1.0, 0.0, -3.0)
    assert abs(x - 111_318.8) < 1.0 and y == 0.0 and z == 3.0


@settings(max_examples=200, deadline=None)
@given(st.floats(-80, 80), st.floats(-180, 180), st.floats(-5000, 100),
       st.floats(-5000, 5000), st.floats(-5000, 5000), st.floats(-10, 6000))
def test_round_trip(lat0, lon0, alt0, x, y, z):
    lat, lon, alt = ned_to_geodetic(lat0, lon0, alt0, x, y, z)
    x2, y2, z2 = geodetic_to_ned(lat0, lon0, alt0, lat, lon, alt)
    assert abs(x2 - x) < 1e-6 and abs(y2 - y) < 1e-6 and abs(z2 - z) < 1e-6


def test_antimeridian_wraps():
    lat, lon, _ = ned_to_geodetic(0.0, 179.9999, 0.0, 0.0, 100.0, 0.0)
    assert -180.0 <= lon < -179.99
    x, y, _ = geodetic_to_ned(0.0, 179.9999, 0.0, lat, lon, 0.0)
    assert abs(y - 100.0) < 1e-6


def test_arrays_are_element_wise():
    x = np.array([0.0, 10.0, 20.0])
    lat, lon, alt = ned_to_geodetic(*HOME, x, -x, x)
    assert lat.shape == (3,) and np.all(np.diff(lat) > 0) and np.all(np.diff(lon) < 0)
    xb, yb, zb = geodetic_to_ned(*HOME, lat, lon, alt)
    assert np.allclose(xb, x) and np.allclose(yb, -x) and np.allclose(zb, x)


@pytest.mark.parametrize("args, field", [
    ((95.0, 0.0, 0.0), "home_lat"), ((0.0, 200.0, 0.0), "home_lon"), ((math.nan, 0.0, 0.0), "home_lat"),
    ((0.0, 0.0, math.inf), "home_alt"),
])
def test_bad_home_is_an_input_error(args, field):
    with pytest.raises(InputError, match=field):
        ned_to_geodetic(*args, 0.0, 0.0, 0.0)


def test_bad_coordinates_are_input_errors():
    with pytest.raises(InputError, match="lat"):
        geodetic_to_ned(*HOME, 91.0, 0.0, 0.0)
    with pytest.raises(InputError, match="lon"):
        geodetic_to_ned(*HOME, 0.0, math.nan, 0.0)
