"""
Solutions as the CDR bytes of their Odometry and NavSatFix, for the node and the bag writer.

Solutions, one per IMU sample, skip the message trees of ``io.messages`` and the message
objects: ``SolutionSerializer`` writes the bytes that rclpy publishes (``Publisher.publish``
takes them as they are) and rosbag2 stores. Nothing non-finite or absurd is written:
``check_solution`` and the serializer raise ``NonFiniteSolutionError`` or
``ImplausibleSolutionError`` (both ``InvalidSolutionError``) instead.
"""

import math
import operator
import struct

from riss_kfpci.core.earth import LocalTangentPlane
from riss_kfpci.core.frames import azimuth_to_yaw, wrap_pi, yaw_to_quaternion
from riss_kfpci.core.samples import NavSolution
from riss_kfpci.io.converters import ConversionError
from riss_kfpci.io.messages import body_velocity, UNESTIMATED_VARIANCE
from riss_kfpci.io.msgtypes import (
    BASE_FRAME,
    COVARIANCE_TYPE_APPROXIMATED,
    MAP_FRAME,
    SERVICE_GPS,
    STATUS_FIX,
)

DEFAULT_YAW_RATE_STD_RADPS = math.radians(0.5)  # ADI gyro bias bound after calibration
# Beyond these a solution says nothing (a diverged filter): it is not published or written.
MAX_POSITION_STD_M = 1.0e5
MAX_SPEED_MPS = 300.0
MAX_VELOCITY_STD_MPS = 1.0e3
MAX_AZIMUTH_STD_RAD = 10.0


class InvalidSolutionError(ConversionError):
    """A navigation solution that must never be published or written."""


class NonFiniteSolutionError(InvalidSolutionError):
    """A navigation solution holds NaN or Inf."""


class ImplausibleSolutionError(InvalidSolutionError):
    """A navigation solution out of any plausible range (latitude, speed, covariance)."""


_SOLUTION_FLOATS = ('lat_rad', 'lon_rad', 'alt_m', 'v_east_mps', 'v_north_mps', 'azimuth_rad',
                    'yaw_rate_radps', 'std_east_m', 'std_north_m', 'std_velocity_mps',
                    'std_azimuth_rad')
_solution_floats = operator.attrgetter(*_SOLUTION_FLOATS)


def check_solution(solution: NavSolution) -> None:
    """
    Raise InvalidSolutionError for a solution that must not go out, naming why.

    NonFiniteSolutionError names the fields that are NaN or Inf; ImplausibleSolutionError a
    latitude beyond the poles, a speed no car drives, or a covariance that no longer
    describes a position (MAX_* above).
    """
    values = _solution_floats(solution)
    if not all(map(math.isfinite, values)):
        bad = [name for name, value in zip(_SOLUTION_FLOATS, values) if not math.isfinite(value)]
        raise NonFiniteSolutionError(
            f'solution at {solution.stamp_ns} ns has non-finite {", ".join(bad)}')
    limits = ((abs(solution.lat_rad), 0.5 * math.pi, 'latitude'),
              (math.hypot(solution.v_east_mps, solution.v_north_mps), MAX_SPEED_MPS, 'speed'),
              (max(solution.std_east_m, solution.std_north_m), MAX_POSITION_STD_M,
               'position std'),
              (solution.std_velocity_mps, MAX_VELOCITY_STD_MPS, 'velocity std'),
              (solution.std_azimuth_rad, MAX_AZIMUTH_STD_RAD, 'azimuth std'))
    bad = [f'{name} {value:.6g}' for value, limit, name in limits if value > limit]
    if bad:
        raise ImplausibleSolutionError(
            f'solution at {solution.stamp_ns} ns is implausible: {", ".join(bad)}')


_CDR_ENCAPSULATION = b'\x00\x01\x00\x00'  # plain CDR, little endian
_CDR_STAMP = struct.Struct('<iI')  # builtin_interfaces/Time (sec, nanosec), first in the body
# Odometry after its two strings: pose (position 3, orientation 4, covariance 36) and twist
# (linear 3, angular 3, covariance 36), all float64.
_CDR_ODOMETRY_TAIL = struct.Struct('<85d')
# NavSatFix after its string and status: latitude, longitude, altitude, position_covariance 9.
_CDR_FIX_DOUBLES = struct.Struct('<12d')


def _cdr_pad(body: bytearray, size: int) -> None:
    """Align the end of ``body`` to ``size`` (CDR aligns each primitive to its size)."""
    body += bytes(-len(body) % size)


def _cdr_string(body: bytearray, text: str) -> None:
    """Append a CDR string: uint32 length (with the NUL), the UTF-8 text, NUL."""
    data = text.encode() + b'\x00'
    _cdr_pad(body, 4)
    body += struct.pack('<I', len(data)) + data


def _diagonal_values(variances: tuple[float, ...]) -> list[float]:
    """A row-major n x n diagonal matrix as a flat list."""
    out = [0.0] * (len(variances) * len(variances))
    out[::len(variances) + 1] = variances
    return out


class SolutionSerializer:
    """
    A solution's Odometry and NavSatFix as CDR bytes.

    For rclpy's ``Publisher.publish(bytes)`` and rosbag2 storage.

    Odometry (REP-105): ENU pose around the datum in ``frame_id``, yaw =
    azimuth_to_yaw(azimuth), twist (forward and left speed, yaw rate counter-clockwise) in
    ``child_frame_id``; pose covariance from the east, north and azimuth stds, twist covariance
    from the velocity std and ``yaw_rate_std_radps``, ``UNESTIMATED_VARIANCE`` on the axes a 2D
    solution does not estimate. NavSatFix in ``child_frame_id``: status STATUS_FIX in every
    mode (the covariance, not the status, says how good it is), covariance APPROXIMATED (the
    east/north stds, vertical unestimated).

    The node publishes both for every IMU sample; filling rclpy messages and letting rclpy
    convert and serialize them cost about 65 us per solution, this about a fifth of it. The
    bytes are those rclpy makes of the same messages (tested by a round trip): CDR,
    each primitive aligned to its size from the start of the body (after the 4-byte
    encapsulation header), strings as in ``_cdr_string``. The frame ids are fixed per
    serializer, so only the stamp and the fixed-size fields after the strings change; the
    constant status fields are written once.
    """

    def __init__(self, frame_id: str = MAP_FRAME, child_frame_id: str = BASE_FRAME,
                 yaw_rate_std_radps: float = DEFAULT_YAW_RATE_STD_RADPS):
        self.yaw_rate_std_radps = yaw_rate_std_radps
        body = bytearray(_CDR_STAMP.size)
        _cdr_string(body, frame_id)
        _cdr_string(body, child_frame_id)
        _cdr_pad(body, 8)
        self._odometry_tail_at = len(_CDR_ENCAPSULATION) + len(body)
        self._odometry = bytearray(_CDR_ENCAPSULATION + body + bytes(_CDR_ODOMETRY_TAIL.size))
        body = bytearray(_CDR_STAMP.size)
        _cdr_string(body, child_frame_id)
        body += struct.pack('<b', STATUS_FIX)
        _cdr_pad(body, 2)
        body += struct.pack('<H', SERVICE_GPS)
        _cdr_pad(body, 8)
        self._fix_doubles_at = len(_CDR_ENCAPSULATION) + len(body)
        body += bytes(_CDR_FIX_DOUBLES.size) + struct.pack('<B', COVARIANCE_TYPE_APPROXIMATED)
        self._fix = bytearray(_CDR_ENCAPSULATION + body)

    def serialize(self, solution: NavSolution, datum: LocalTangentPlane) -> tuple[bytes, bytes]:
        """
        (Odometry, NavSatFix) bytes of a solution.

        The NavSatFix longitude is wrapped to [-180, 180) deg.

        :raises InvalidSolutionError: when the solution, or a value derived from it, is NaN
            or Inf (NonFiniteSolutionError), or implausible (ImplausibleSolutionError).
        """
        check_solution(solution)
        east, north, up = datum.point_to_enu(solution.lat_rad, solution.lon_rad, solution.alt_m)
        forward, left = body_velocity(solution.v_east_mps, solution.v_north_mps,
                                      solution.azimuth_rad)
        big = UNESTIMATED_VARIANCE
        # x * x, not x ** 2: a huge std squares to inf (refused below) instead of raising.
        var_east = solution.std_east_m * solution.std_east_m
        var_north = solution.std_north_m * solution.std_north_m
        var_velocity = solution.std_velocity_mps * solution.std_velocity_mps
        pose_variances = (var_east, var_north, big, big, big,
                          solution.std_azimuth_rad * solution.std_azimuth_rad)
        twist_variances = (var_velocity, var_velocity, big, big, big,
                           self.yaw_rate_std_radps * self.yaw_rate_std_radps)
        if not all(map(math.isfinite, (east, north, up) + pose_variances + twist_variances)):
            raise NonFiniteSolutionError(
                f'solution at {solution.stamp_ns} ns gives a non-finite output value')
        sec, nanosec = divmod(solution.stamp_ns, 1_000_000_000)
        at = len(_CDR_ENCAPSULATION)
        _CDR_STAMP.pack_into(self._odometry, at, sec, nanosec)
        _CDR_ODOMETRY_TAIL.pack_into(
            self._odometry, self._odometry_tail_at, east, north, up,
            *yaw_to_quaternion(azimuth_to_yaw(solution.azimuth_rad)),
            *_diagonal_values(pose_variances), forward, left, 0.0,
            0.0, 0.0, solution.yaw_rate_radps, *_diagonal_values(twist_variances))
        _CDR_STAMP.pack_into(self._fix, at, sec, nanosec)
        _CDR_FIX_DOUBLES.pack_into(
            self._fix, self._fix_doubles_at, math.degrees(solution.lat_rad),
            math.degrees(wrap_pi(solution.lon_rad)), solution.alt_m,
            *_diagonal_values((var_east, var_north, big)))
        return bytes(self._odometry), bytes(self._fix)
