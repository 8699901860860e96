"""
Heading conventions: the one place where the paper's azimuth meets ROS yaw.

Azimuth A: clockwise from north (the paper, eq. 11). ROS yaw (REP-103): counter-clockwise from
east about z up. yaw = pi/2 - A. A z-up gyro reads positive for a counter-clockwise turn, so the
azimuth rate is minus the (earth- and transport-rate compensated) gyro rate.
"""

import math

TWO_PI = 2.0 * math.pi


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle_rad + math.pi) % TWO_PI - math.pi


def wrap_two_pi(angle_rad: float) -> float:
    """Wrap an angle to [0, 2 pi)."""
    return angle_rad % TWO_PI


def azimuth_to_yaw(azimuth_rad: float) -> float:
    """Azimuth (clockwise from north) -> ROS yaw (counter-clockwise from east), in [-pi, pi)."""
    return wrap_pi(0.5 * math.pi - azimuth_rad)


def yaw_to_azimuth(yaw_rad: float) -> float:
    """ROS yaw -> azimuth in [0, 2 pi)."""
    return wrap_two_pi(0.5 * math.pi - yaw_rad)


def azimuth_from_velocity(v_east_mps: float, v_north_mps: float) -> float:
    """A = atan2(V_e, V_n) (paper eq. 11), in [0, 2 pi)."""
    return wrap_two_pi(math.atan2(v_east_mps, v_north_mps))


def body_to_enu(forward: float, left: float, azimuth_rad: float) -> tuple[float, float]:
    """A vehicle-frame vector (forward, left) in (east, north) at azimuth A."""
    sin_a, cos_a = math.sin(azimuth_rad), math.cos(azimuth_rad)
    return forward * sin_a - left * cos_a, forward * cos_a + left * sin_a


def yaw_to_quaternion(yaw_rad: float) -> tuple[float, float, float, float]:
    """Planar yaw -> quaternion (x, y, z, w)."""
    half = 0.5 * yaw_rad
    return 0.0, 0.0, math.sin(half), math.cos(half)


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Quaternion (x, y, z, w) -> yaw about z (ZYX convention)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
