"""Tests of the WGS-84 earth model: radii of curvature, local tangent plane, distances."""

import math

import numpy as np
import pytest

from riss_kfpci.core.earth import (
    ECCENTRICITY_SQ,
    FLATTENING,
    horizontal_distance_m,
    LocalTangentPlane,
    meridian_radius_m,
    normal_radius_m,
    SEMI_MAJOR_AXIS_M,
)

A = 6378137.0
E2 = 6.69437999014e-3  # WGS-84 first eccentricity squared
KINGSTON_LAT_RAD = math.radians(44.2325)
KINGSTON_LON_RAD = math.radians(-76.4665)


def test_wgs84_constants():
    assert SEMI_MAJOR_AXIS_M == A
    assert 1.0 / FLATTENING == pytest.approx(298.257223563, rel=1e-12)
    assert ECCENTRICITY_SQ == pytest.approx(E2, rel=1e-10)


def test_radii_at_the_equator():
    assert meridian_radius_m(0.0) == pytest.approx(A * (1.0 - E2), rel=1e-10)
    assert normal_radius_m(0.0) == pytest.approx(A, rel=1e-12)
    assert meridian_radius_m(0.0) == pytest.approx(6335439.327, abs=1e-3)


def test_radii_at_the_poles():
    polar = A / math.sqrt(1.0 - E2)  # both radii equal a / sqrt(1 - e^2) = a^2 / b
    for lat in (0.5 * math.pi, -0.5 * math.pi):
        assert meridian_radius_m(lat) == pytest.approx(polar, rel=1e-10)
        assert normal_radius_m(lat) == pytest.approx(polar, rel=1e-10)
    b = A * (1.0 - FLATTENING)
    assert polar == pytest.approx(A * A / b, rel=1e-12)


def test_radii_in_between():
    lat = KINGSTON_LAT_RAD
    s2 = math.sin(lat) ** 2
    assert meridian_radius_m(lat) == pytest.approx(A * (1 - E2) / (1 - E2 * s2) ** 1.5, rel=1e-10)
    assert normal_radius_m(lat) == pytest.approx(A / math.sqrt(1 - E2 * s2), rel=1e-10)
    # R_M <= R_N everywhere, both increasing towards the pole
    lats = np.radians(np.linspace(0.0, 90.0, 19))
    r_m = np.array([meridian_radius_m(x) for x in lats])
    r_n = np.array([normal_radius_m(x) for x in lats])
    assert np.all(r_m <= r_n + 1e-6)
    assert np.all(np.diff(r_m) > 0.0) and np.all(np.diff(r_n) > 0.0)


def test_local_tangent_plane_round_trip_scalars():
    datum = LocalTangentPlane(KINGSTON_LAT_RAD, KINGSTON_LON_RAD, 75.0)
    lat, lon, alt = datum.to_geodetic(1234.5, -678.9, 12.0)
    east, north, up = datum.to_enu(lat, lon, alt)
    assert float(east) == pytest.approx(1234.5, abs=1e-9)
    assert float(north) == pytest.approx(-678.9, abs=1e-9)
    assert float(up) == pytest.approx(12.0, abs=1e-9)
    east, north, up = datum.to_enu(KINGSTON_LAT_RAD, KINGSTON_LON_RAD, 75.0)
    assert (float(east), float(north), float(up)) == (0.0, 0.0, 0.0)


def test_point_to_enu_is_to_enu_in_plain_floats():
    datum = LocalTangentPlane(KINGSTON_LAT_RAD, KINGSTON_LON_RAD, 75.0)
    lat, lon = KINGSTON_LAT_RAD + 1e-4, KINGSTON_LON_RAD - 3e-4
    point = datum.point_to_enu(lat, lon, 80.0)
    assert all(type(v) is float for v in point)
    assert point == tuple(float(v) for v in datum.to_enu(lat, lon, 80.0))


def test_local_tangent_plane_round_trip_arrays():
    rng = np.random.default_rng(11)
    datum = LocalTangentPlane(KINGSTON_LAT_RAD, KINGSTON_LON_RAD, 75.0)
    east = rng.uniform(-2e4, 2e4, 50)
    north = rng.uniform(-2e4, 2e4, 50)
    lat, lon, alt = datum.to_geodetic(east, north)
    assert np.allclose(alt, 75.0)
    east2, north2, up2 = datum.to_enu(lat, lon)
    np.testing.assert_allclose(east2, east, atol=1e-8)
    np.testing.assert_allclose(north2, north, atol=1e-8)
    assert np.all(up2 == 0.0)


def test_local_tangent_plane_scales():
    """One metre north is 1 / (R_M + h) rad of latitude; east is 1 / ((R_N + h) cos lat)."""
    h = 75.0
    datum = LocalTangentPlane(KINGSTON_LAT_RAD, KINGSTON_LON_RAD, h)
    lat, lon, _ = datum.to_geodetic(1.0, 1.0)
    assert float(lat) - KINGSTON_LAT_RAD == pytest.approx(
        1.0 / (meridian_radius_m(KINGSTON_LAT_RAD) + h), rel=1e-6)
    assert float(lon) - KINGSTON_LON_RAD == pytest.approx(
        1.0 / ((normal_radius_m(KINGSTON_LAT_RAD) + h) * math.cos(KINGSTON_LAT_RAD)), rel=1e-6)


def test_horizontal_distance_of_a_known_displacement():
    lat0, lon0 = KINGSTON_LAT_RAD, KINGSTON_LON_RAD
    north_rad = 30.0 / meridian_radius_m(lat0)
    east_rad = 40.0 / (normal_radius_m(lat0) * math.cos(lat0))
    assert horizontal_distance_m(lat0, lon0, lat0 + north_rad, lon0 + east_rad) == pytest.approx(
        50.0, rel=1e-9)
    assert horizontal_distance_m(lat0, lon0, lat0 + north_rad, lon0) == pytest.approx(
        30.0, rel=1e-9)
    assert horizontal_distance_m(lat0, lon0, lat0, lon0 - east_rad) == pytest.approx(
        40.0, rel=1e-9)
    assert horizontal_distance_m(lat0, lon0, lat0, lon0) == 0.0


def test_horizontal_distance_agrees_with_the_tangent_plane():
    datum = LocalTangentPlane(KINGSTON_LAT_RAD, KINGSTON_LON_RAD)
    east = np.array([3.0, -120.0, 500.0])
    north = np.array([-4.0, 50.0, 1200.0])
    lat, lon, _ = datum.to_geodetic(east, north)
    distance = horizontal_distance_m(KINGSTON_LAT_RAD, KINGSTON_LON_RAD, lat, lon)
    np.testing.assert_allclose(distance, np.hypot(east, north), rtol=1e-9)


def test_one_arc_minute_of_latitude_is_about_a_nautical_mile():
    arc_minute = math.radians(1.0 / 60.0)
    distance = horizontal_distance_m(math.radians(45.0), 0.0, math.radians(45.0) + arc_minute, 0.0)
    assert distance == pytest.approx(1852.0, abs=2.0)
