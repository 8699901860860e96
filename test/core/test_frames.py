"""Tests of the heading conventions: azimuth (clockwise from north) <-> ROS yaw, quaternions."""

import math

import numpy as np
import pytest

from riss_kfpci.core.frames import (
    azimuth_from_velocity,
    azimuth_to_yaw,
    body_to_enu,
    quaternion_to_yaw,
    wrap_pi,
    wrap_two_pi,
    yaw_to_azimuth,
    yaw_to_quaternion,
)

PI = math.pi


@pytest.mark.parametrize('azimuth_deg, yaw_deg', [
    (0.0, 90.0),      # north
    (90.0, 0.0),      # east
    (180.0, -90.0),   # south
    (270.0, -180.0),  # west: yaw in [-pi, pi)
    (45.0, 45.0),     # north-east
    (315.0, 135.0),   # north-west
])
def test_azimuth_to_yaw_cardinal_directions(azimuth_deg, yaw_deg):
    assert azimuth_to_yaw(math.radians(azimuth_deg)) == pytest.approx(math.radians(yaw_deg),
                                                                      abs=1e-12)
    assert yaw_to_azimuth(math.radians(yaw_deg)) == pytest.approx(
        math.radians(azimuth_deg), abs=1e-12)


def test_azimuth_yaw_round_trip_and_ranges():
    rng = np.random.default_rng(5)
    for azimuth in rng.uniform(-10.0, 10.0, 200):
        yaw = azimuth_to_yaw(azimuth)
        assert -PI <= yaw < PI
        back = yaw_to_azimuth(yaw)
        assert 0.0 <= back < 2.0 * PI
        assert math.remainder(back - azimuth, 2.0 * PI) == pytest.approx(0.0, abs=1e-12)


def test_clockwise_azimuth_is_counter_clockwise_yaw_negated():
    """Turning right increases the azimuth and decreases the yaw by the same angle."""
    azimuth = math.radians(30.0)
    turn = math.radians(10.0)
    assert azimuth_to_yaw(azimuth + turn) - azimuth_to_yaw(azimuth) == pytest.approx(-turn)


def test_wrap_pi():
    assert wrap_pi(0.0) == 0.0
    assert wrap_pi(PI) == pytest.approx(-PI)  # [-pi, pi)
    assert wrap_pi(-PI) == pytest.approx(-PI)
    assert wrap_pi(3.0 * PI / 2.0) == pytest.approx(-PI / 2.0)
    assert wrap_pi(-3.0 * PI / 2.0) == pytest.approx(PI / 2.0)
    assert wrap_pi(7.0 * 2.0 * PI + 0.25) == pytest.approx(0.25)
    for angle in np.linspace(-20.0, 20.0, 101):
        wrapped = wrap_pi(angle)
        assert -PI <= wrapped < PI
        assert math.remainder(wrapped - angle, 2.0 * PI) == pytest.approx(0.0, abs=1e-12)


def test_wrap_two_pi():
    assert wrap_two_pi(0.0) == 0.0
    assert wrap_two_pi(2.0 * PI) == pytest.approx(0.0)
    assert wrap_two_pi(-0.5 * PI) == pytest.approx(1.5 * PI)
    assert wrap_two_pi(5.0 * PI) == pytest.approx(PI)
    for angle in np.linspace(-20.0, 20.0, 101):
        wrapped = wrap_two_pi(angle)
        assert 0.0 <= wrapped < 2.0 * PI
        assert math.remainder(wrapped - angle, 2.0 * PI) == pytest.approx(0.0, abs=1e-12)


def test_quaternion_of_a_planar_yaw():
    assert yaw_to_quaternion(0.0) == (0.0, 0.0, 0.0, 1.0)
    x, y, z, w = yaw_to_quaternion(0.5 * PI)
    assert (x, y) == (0.0, 0.0)
    assert z == pytest.approx(math.sqrt(0.5)) and w == pytest.approx(math.sqrt(0.5))
    for yaw in np.linspace(-PI, PI, 37):
        q = yaw_to_quaternion(yaw)
        assert math.fsum(c * c for c in q) == pytest.approx(1.0)


def test_quaternion_round_trip():
    for yaw in np.linspace(-PI + 1e-9, PI - 1e-9, 73):
        assert quaternion_to_yaw(*yaw_to_quaternion(yaw)) == pytest.approx(yaw, abs=1e-12)
    # q and -q are the same rotation
    x, y, z, w = yaw_to_quaternion(1.0)
    assert quaternion_to_yaw(-x, -y, -z, -w) == pytest.approx(1.0)
    # yaw beyond pi comes back wrapped
    assert quaternion_to_yaw(*yaw_to_quaternion(1.5 * PI)) == pytest.approx(-0.5 * PI)


def test_quaternion_azimuth_chain():
    """Azimuth -> yaw -> quaternion -> yaw -> azimuth returns the azimuth."""
    for azimuth in np.radians([0.0, 1.0, 89.0, 90.0, 179.0, 181.0, 270.0, 359.0]):
        quaternion = yaw_to_quaternion(azimuth_to_yaw(azimuth))
        back = yaw_to_azimuth(quaternion_to_yaw(*quaternion))
        assert math.remainder(back - azimuth, 2.0 * PI) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize('v_east, v_north, azimuth_deg', [
    (0.0, 10.0, 0.0),      # north
    (10.0, 10.0, 45.0),    # north-east: quadrant I
    (10.0, 0.0, 90.0),     # east
    (10.0, -10.0, 135.0),  # south-east: quadrant II (clockwise)
    (0.0, -10.0, 180.0),   # south
    (-10.0, -10.0, 225.0),  # south-west
    (-10.0, 0.0, 270.0),   # west
    (-10.0, 10.0, 315.0),  # north-west
    (1.0, math.sqrt(3.0), 30.0),
    (-1.0, math.sqrt(3.0), 330.0),
])
def test_azimuth_from_velocity_quadrants(v_east, v_north, azimuth_deg):
    """Eq. (11): A = atan2(V_e, V_n), clockwise from north, in [0, 2 pi)."""
    azimuth = azimuth_from_velocity(v_east, v_north)
    assert 0.0 <= azimuth < 2.0 * PI
    assert azimuth == pytest.approx(math.radians(azimuth_deg), abs=1e-12)
    speed = math.hypot(v_east, v_north)
    assert speed * math.sin(azimuth) == pytest.approx(v_east, abs=1e-12)
    assert speed * math.cos(azimuth) == pytest.approx(v_north, abs=1e-12)


@pytest.mark.parametrize('azimuth_deg, forward_enu, left_enu', [
    (0.0, (0.0, 1.0), (-1.0, 0.0)),    # facing north: left is west
    (90.0, (1.0, 0.0), (0.0, 1.0)),    # facing east: left is north
    (180.0, (0.0, -1.0), (1.0, 0.0)),  # facing south: left is east
])
def test_body_to_enu_turns_forward_and_left_by_the_azimuth(azimuth_deg, forward_enu,
                                                            left_enu):
    azimuth = math.radians(azimuth_deg)
    assert body_to_enu(1.0, 0.0, azimuth) == pytest.approx(forward_enu, abs=1e-12)
    assert body_to_enu(0.0, 1.0, azimuth) == pytest.approx(left_enu, abs=1e-12)
