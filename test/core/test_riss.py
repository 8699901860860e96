"""Tests of the 2D RISS mechanization: straight drives, turns, Earth rate, heading hold."""

import math

import pytest

from riss_kfpci.core import riss
from riss_kfpci.core.earth import EARTH_RATE_RADPS, meridian_radius_m, normal_radius_m
from riss_kfpci.core.frames import wrap_two_pi

LAT0_RAD = math.radians(44.2325)
LON0_RAD = math.radians(-76.4665)
ALT_M = 75.0
DT_S = 0.01


def run(state, rate_radps, speed_mps, duration_s, dt_s=DT_S, hold_heading=False):
    """Step ``duration_s``; ``rate_radps`` is a number or a function of the state."""
    for _ in range(int(round(duration_s / dt_s))):
        rate = rate_radps(state) if callable(rate_radps) else rate_radps
        state = riss.step(state, rate, speed_mps, dt_s, hold_heading=hold_heading)
    return state


def earth_rate(lat_rad):
    return EARTH_RATE_RADPS * math.sin(lat_rad)


def angle_difference(a, b):
    return math.remainder(a - b, 2.0 * math.pi)


def test_straight_drive_north():
    """10 m/s north for 100 s, the gyro sensing only the Earth rate: 1000 m along the meridian."""
    start = riss.RissState(LAT0_RAD, LON0_RAD, ALT_M, 0.0)
    end = run(start, lambda state: earth_rate(state.lat_rad), 10.0, 100.0)
    assert angle_difference(end.azimuth_rad, 0.0) == pytest.approx(0.0, abs=1e-12)
    mid_lat = 0.5 * (LAT0_RAD + end.lat_rad)
    north_m = (end.lat_rad - LAT0_RAD) * (meridian_radius_m(mid_lat) + ALT_M)
    assert north_m == pytest.approx(1000.0, abs=1e-3)
    east_m = (end.lon_rad - LON0_RAD) * (normal_radius_m(mid_lat) + ALT_M) * math.cos(mid_lat)
    assert east_m == pytest.approx(0.0, abs=1e-3)
    assert end.v_north_mps == pytest.approx(10.0)
    assert end.v_east_mps == pytest.approx(0.0, abs=1e-6)
    assert end.alt_m == ALT_M


def test_straight_drive_east():
    """East at 10 m/s: the gyro also senses the transport rate V_e tan(lat) / (R_N + h)."""
    transport = 10.0 * math.tan(LAT0_RAD) / (normal_radius_m(LAT0_RAD) + ALT_M)
    start = riss.RissState(LAT0_RAD, LON0_RAD, ALT_M, 0.5 * math.pi, 10.0, 0.0)
    end = run(start, earth_rate(LAT0_RAD) + transport, 10.0, 100.0)
    assert angle_difference(end.azimuth_rad, 0.5 * math.pi) == pytest.approx(0.0, abs=1e-7)
    east_m = (end.lon_rad - LON0_RAD) * (normal_radius_m(LAT0_RAD) + ALT_M) * math.cos(LAT0_RAD)
    assert east_m == pytest.approx(1000.0, abs=1e-2)
    north_m = (end.lat_rad - LAT0_RAD) * (meridian_radius_m(LAT0_RAD) + ALT_M)
    assert abs(north_m) < 1e-2


def test_constant_turn_counter_clockwise_decreases_the_azimuth():
    """A CCW rate r on top of the Earth rate: A(t) = A0 - r t (stationary: no transport rate)."""
    turn_rate = math.radians(5.0)
    start = riss.RissState(LAT0_RAD, LON0_RAD, ALT_M, math.radians(100.0))
    end = run(start, turn_rate + earth_rate(LAT0_RAD), 0.0, 10.0)
    expected = wrap_two_pi(math.radians(100.0) - turn_rate * 10.0)
    assert end.azimuth_rad == pytest.approx(expected, abs=1e-12)
    assert end.lat_rad == LAT0_RAD and end.lon_rad == LON0_RAD


def test_earth_rate_term_is_removed():
    """A reading r without the Earth rate in it turns the azimuth by -(r - w_ie sin lat) t."""
    turn_rate = math.radians(-3.0)  # clockwise: azimuth increases
    start = riss.RissState(LAT0_RAD, LON0_RAD, ALT_M, math.radians(10.0))
    end = run(start, turn_rate, 0.0, 10.0)
    expected = math.radians(10.0) - (turn_rate - earth_rate(LAT0_RAD)) * 10.0
    assert angle_difference(end.azimuth_rad, expected) == pytest.approx(0.0, abs=1e-10)
    assert angle_difference(end.azimuth_rad, math.radians(10.0)) > 0.0


def test_constant_turn_while_moving_is_a_circle():
    """10 m/s at a heading rate of 0.1 rad/s: a circle of radius 100 m, closed after 2 pi / 0.1."""
    speed, turn_rate = 10.0, 0.1
    start = riss.RissState(LAT0_RAD, LON0_RAD, ALT_M, 0.0, 0.0, speed)
    state = start
    period_s = 2.0 * math.pi / turn_rate
    steps = 6283
    dt_s = period_s / steps
    max_offset_m = 0.0
    for _ in range(steps):
        transport = state.v_east_mps * math.tan(state.lat_rad) / (
            normal_radius_m(state.lat_rad) + ALT_M)
        state = riss.step(state, turn_rate + earth_rate(state.lat_rad) + transport, speed, dt_s)
        north = (state.lat_rad - LAT0_RAD) * (meridian_radius_m(LAT0_RAD) + ALT_M)
        east = (state.lon_rad - LON0_RAD) * (normal_radius_m(LAT0_RAD) + ALT_M) * math.cos(
            LAT0_RAD)
        max_offset_m = max(max_offset_m, math.hypot(east, north))
    # counter-clockwise from heading north: the circle centre is 100 m west
    assert max_offset_m == pytest.approx(200.0, abs=0.05)
    assert angle_difference(state.azimuth_rad, 0.0) == pytest.approx(0.0, abs=1e-9)
    assert math.hypot(east, north) < 0.05


def test_turn_direction_of_the_track():
    """CCW heading rate (left turn) from north bends the track to the west."""
    start = riss.RissState(LAT0_RAD, LON0_RAD, ALT_M, 0.0, 0.0, 10.0)
    end = run(start, 0.1 + earth_rate(LAT0_RAD), 10.0, 5.0)
    assert end.lon_rad < LON0_RAD
    assert end.v_east_mps < 0.0


def test_stationary_earth_rate_reading_keeps_the_azimuth():
    start = riss.RissState(LAT0_RAD, LON0_RAD, ALT_M, math.radians(237.0))
    end = run(start, earth_rate(LAT0_RAD), 0.0, 3600.0, dt_s=0.1)
    assert end.azimuth_rad == pytest.approx(math.radians(237.0), abs=1e-12)
    # without the compensation the azimuth would drift by 10.5 deg/h at this latitude
    assert math.degrees(earth_rate(LAT0_RAD) * 3600.0) == pytest.approx(10.49, abs=0.01)


def test_azimuth_rate():
    transport = 12.0 * math.tan(LAT0_RAD) / (normal_radius_m(LAT0_RAD) + ALT_M)
    rate = riss.azimuth_rate_radps(0.2, LAT0_RAD, ALT_M, 12.0)
    assert rate == pytest.approx(-(0.2 - earth_rate(LAT0_RAD) - transport), rel=1e-12)
    assert riss.azimuth_rate_radps(earth_rate(0.3), 0.3, 0.0, 0.0) == pytest.approx(0.0)


def test_hold_heading_ignores_the_gyro_but_not_the_speed():
    start = riss.RissState(LAT0_RAD, LON0_RAD, ALT_M, math.radians(45.0))
    end = run(start, 0.3, 2.0, 10.0, hold_heading=True)
    assert end.azimuth_rad == pytest.approx(math.radians(45.0), abs=1e-15)
    travelled = math.hypot(
        (end.lat_rad - LAT0_RAD) * (meridian_radius_m(LAT0_RAD) + ALT_M),
        (end.lon_rad - LON0_RAD) * (normal_radius_m(LAT0_RAD) + ALT_M) * math.cos(LAT0_RAD))
    assert travelled == pytest.approx(20.0, rel=1e-6)
    free = run(start, 0.3, 0.0, 10.0)
    assert angle_difference(free.azimuth_rad, start.azimuth_rad) == pytest.approx(
        -(0.3 - earth_rate(LAT0_RAD)) * 10.0, abs=1e-12)


def test_velocity_follows_speed_and_azimuth():
    start = riss.RissState(LAT0_RAD, LON0_RAD, ALT_M, math.radians(210.0))
    end = riss.step(start, earth_rate(LAT0_RAD), 7.0, 0.1)
    assert end.v_east_mps == pytest.approx(7.0 * math.sin(math.radians(210.0)))
    assert end.v_north_mps == pytest.approx(7.0 * math.cos(math.radians(210.0)))


def test_corrected_removes_the_given_errors():
    truth = riss.RissState(LAT0_RAD, LON0_RAD, ALT_M, math.radians(30.0),
                           8.0 * math.sin(math.radians(30.0)), 8.0 * math.cos(math.radians(30.0)))
    north_error_m, east_error_m, azimuth_error_rad = 12.0, -7.5, math.radians(-4.0)
    north_scale = meridian_radius_m(LAT0_RAD) + ALT_M
    east_scale = (normal_radius_m(LAT0_RAD) + ALT_M) * math.cos(LAT0_RAD)
    azimuth = truth.azimuth_rad + azimuth_error_rad
    mechanized = riss.RissState(truth.lat_rad + north_error_m / north_scale,
                                truth.lon_rad + east_error_m / east_scale, ALT_M,
                                wrap_two_pi(azimuth), 8.0 * math.sin(azimuth),
                                8.0 * math.cos(azimuth))
    fixed = riss.corrected(mechanized, north_error_m, east_error_m, azimuth_error_rad)
    # the east scale is taken at the mechanized latitude, 12 m north of the truth: a relative
    # difference of tan(lat) * 12 m / R_M = 1.8e-6, 14 micrometres of the 7.5 m east error
    assert (fixed.lat_rad - truth.lat_rad) * north_scale == pytest.approx(0.0, abs=1e-6)
    assert (fixed.lon_rad - truth.lon_rad) * east_scale == pytest.approx(0.0, abs=3e-5)
    assert fixed.azimuth_rad == pytest.approx(truth.azimuth_rad, abs=1e-12)
    assert fixed.v_east_mps == pytest.approx(truth.v_east_mps, abs=1e-12)
    assert fixed.v_north_mps == pytest.approx(truth.v_north_mps, abs=1e-12)
    assert fixed.alt_m == ALT_M


def test_corrected_wraps_the_azimuth():
    state = riss.RissState(LAT0_RAD, LON0_RAD, ALT_M, math.radians(1.0))
    fixed = riss.corrected(state, 0.0, 0.0, math.radians(3.0))
    assert fixed.azimuth_rad == pytest.approx(math.radians(358.0), abs=1e-12)
    assert fixed.lat_rad == LAT0_RAD and fixed.lon_rad == LON0_RAD
