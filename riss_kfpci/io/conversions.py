"""
Core samples and solutions -> ROS messages (the converters, ``io.converters``, go the other way).

The ``*_spec`` functions describe a message as a ``MessageSpec`` tree (type name plus
field values) without touching any message library; ``build_message(spec, factory)`` turns the
tree into real objects, with ``rosbags_factory(typestore)`` for bag writing. Solutions, one
per IMU sample, skip the tree and the message objects: ``SolutionSerializer`` writes their
Odometry and NavSatFix as CDR bytes, which the node publishes and the bag writer stores as
they are.
Conventions: ENU positions around a datum, frame ``map`` and child ``base_link`` for odometry
(REP-105), twist in the child frame, yaw via ``core.frames`` only, covariance from the
solution's standard deviations, and a large variance (``UNESTIMATED_VARIANCE``) on the axes a
2D solution does not estimate.
"""

from dataclasses import dataclass, field
import math
import operator
import struct
from typing import Any, Callable, Mapping

import numpy as np

from riss_kfpci.core.earth import LocalTangentPlane
from riss_kfpci.core.frames import azimuth_to_yaw, yaw_to_quaternion
from riss_kfpci.core.samples import (GnssFix, GnssVelocity, GyroSample, NavSolution,
                                     ReferencePose, SpeedSample)
from riss_kfpci.io.converters import (ConversionError, INPUT_CONVERTERS,
                                      UnsupportedMessageTypeError)
from riss_kfpci.io.msgtypes import (BASE_FRAME, COVARIANCE_TYPE_APPROXIMATED,
                                    COVARIANCE_TYPE_DIAGONAL_KNOWN, COVARIANCE_TYPE_UNKNOWN, IMU,
                                    MAP_FRAME, NAV_SAT_FIX, normalize_msgtype, ODOMETRY,
                                    SERVICE_GPS, STATUS_FIX, TWIST_STAMPED,
                                    TWIST_WITH_COVARIANCE_STAMPED)

UNESTIMATED_VARIANCE = 1.0e6  # variance of an axis the 2D solution does not estimate
DEFAULT_YAW_RATE_STD_RADPS = math.radians(0.5)  # ADI gyro bias bound after calibration


class NonFiniteSolutionError(ConversionError):
    """A navigation solution holds NaN or Inf: it must never be published or written."""


@dataclass(frozen=True)
class MessageSpec:
    """A message to build: its type name and field values (nested specs for sub-messages)."""

    msgtype: str
    fields: Mapping[str, Any] = field(default_factory=dict)


MessageFactory = Callable[[str, dict], Any]


# ---------------------------------------------------------------------------------------------
# Outputs: field trees and builders


def _time_spec(stamp_ns: int) -> MessageSpec:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return MessageSpec('builtin_interfaces/msg/Time', {'sec': sec, 'nanosec': nanosec})


def header_spec(stamp_ns: int, frame_id: str) -> MessageSpec:
    """std_msgs/Header with the stamp split into sec and nanosec."""
    return MessageSpec('std_msgs/msg/Header',
                       {'stamp': _time_spec(stamp_ns), 'frame_id': frame_id})


def _vector3(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> MessageSpec:
    return MessageSpec('geometry_msgs/msg/Vector3', {'x': float(x), 'y': float(y), 'z': float(z)})


def _twist(vx: float = 0.0, vy: float = 0.0, wz: float = 0.0) -> MessageSpec:
    return MessageSpec('geometry_msgs/msg/Twist',
                       {'linear': _vector3(vx, vy), 'angular': _vector3(0.0, 0.0, wz)})


def _quaternion_from_azimuth(azimuth_rad: float) -> MessageSpec:
    x, y, z, w = yaw_to_quaternion(azimuth_to_yaw(azimuth_rad))
    return MessageSpec('geometry_msgs/msg/Quaternion', {'x': x, 'y': y, 'z': z, 'w': w})


def _diagonal(variances) -> np.ndarray:
    return np.diag(np.asarray(variances, dtype=np.float64)).ravel()


def body_velocity(v_east_mps: float, v_north_mps: float,
                  azimuth_rad: float) -> tuple[float, float]:
    """ENU velocity -> (forward, left) in a body frame heading ``azimuth_rad`` (x fwd, y left)."""
    s, c = math.sin(azimuth_rad), math.cos(azimuth_rad)
    return v_east_mps * s + v_north_mps * c, -v_east_mps * c + v_north_mps * s


def imu_spec(stamp_ns: int, angular_velocity_radps, linear_acceleration_mps2=None,
             frame_id: str = BASE_FRAME) -> MessageSpec:
    """
    sensor_msgs/Imu without orientation (orientation_covariance[0] = -1).

    :param angular_velocity_radps: (x, y, z) body rates, REP-103 (x forward, y left, z up).
    :param linear_acceleration_mps2: (x, y, z) specific force, or None (covariance[0] = -1).
    """
    not_provided = np.zeros(9)
    not_provided[0] = -1.0
    accel = (0.0, 0.0, 0.0) if linear_acceleration_mps2 is None else linear_acceleration_mps2
    return MessageSpec(IMU, {
        'header': header_spec(stamp_ns, frame_id),
        'orientation': MessageSpec('geometry_msgs/msg/Quaternion',
                                   {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}),
        'orientation_covariance': not_provided,
        'angular_velocity': _vector3(*angular_velocity_radps),
        'angular_velocity_covariance': np.zeros(9),
        'linear_acceleration': _vector3(*accel),
        'linear_acceleration_covariance': (not_provided if linear_acceleration_mps2 is None
                                           else np.zeros(9)),
    })


def gyro_spec(sample: GyroSample, frame_id: str = BASE_FRAME) -> MessageSpec:
    """Describe a GyroSample as sensor_msgs/Imu (only angular_velocity.z set)."""
    return imu_spec(sample.stamp_ns, (0.0, 0.0, sample.rate_z_radps), None, frame_id)


def speed_spec(sample: SpeedSample, msgtype: str = TWIST_STAMPED,
               frame_id: str = BASE_FRAME) -> MessageSpec:
    """Describe a SpeedSample as TwistStamped, TwistWithCovarianceStamped or Odometry."""
    msgtype = normalize_msgtype(msgtype)
    header = header_spec(sample.stamp_ns, frame_id)
    twist = _twist(sample.speed_mps)
    if msgtype == TWIST_STAMPED:
        return MessageSpec(msgtype, {'header': header, 'twist': twist})
    with_cov = MessageSpec('geometry_msgs/msg/TwistWithCovariance',
                           {'twist': twist, 'covariance': np.zeros(36)})
    if msgtype == TWIST_WITH_COVARIANCE_STAMPED:
        return MessageSpec(msgtype, {'header': header, 'twist': with_cov})
    if msgtype == ODOMETRY:
        pose = _pose_with_covariance(0.0, 0.0, 0.0, math.nan, np.zeros(36))
        return MessageSpec(msgtype, {'header': header_spec(sample.stamp_ns, 'odom'),
                                     'child_frame_id': frame_id, 'pose': pose,
                                     'twist': with_cov})
    raise UnsupportedMessageTypeError(
        f'speed: cannot write {msgtype!r}; expected one of {", ".join(INPUT_CONVERTERS["speed"])}')


def navsatfix_spec(stamp_ns: int, lat_rad: float, lon_rad: float, alt_m: float,
                   status: int = STATUS_FIX, std_east_m: float = math.nan,
                   std_north_m: float = math.nan, std_up_m: float = math.nan,
                   frame_id: str = BASE_FRAME) -> MessageSpec:
    """
    sensor_msgs/NavSatFix in degrees with an ENU diagonal covariance.

    Both horizontal stds known: DIAGONAL_KNOWN when ``std_up_m`` is known too, else
    APPROXIMATED with ``UNESTIMATED_VARIANCE`` vertically. Otherwise UNKNOWN (all zeros).
    """
    if math.isfinite(std_east_m) and math.isfinite(std_north_m):
        up_known = math.isfinite(std_up_m)
        covariance = _diagonal([std_east_m ** 2, std_north_m ** 2,
                                std_up_m ** 2 if up_known else UNESTIMATED_VARIANCE])
        covariance_type = (COVARIANCE_TYPE_DIAGONAL_KNOWN if up_known
                           else COVARIANCE_TYPE_APPROXIMATED)
    else:
        covariance = np.zeros(9)
        covariance_type = COVARIANCE_TYPE_UNKNOWN
    return MessageSpec(NAV_SAT_FIX, {
        'header': header_spec(stamp_ns, frame_id),
        'status': MessageSpec('sensor_msgs/msg/NavSatStatus',
                              {'status': int(status), 'service': SERVICE_GPS}),
        'latitude': math.degrees(lat_rad),
        'longitude': math.degrees(lon_rad),
        'altitude': float(alt_m),
        'position_covariance': covariance,
        'position_covariance_type': covariance_type,
    })


def fix_spec(fix: GnssFix, std_up_m: float = math.nan,
             frame_id: str = BASE_FRAME) -> MessageSpec:
    """Describe a GnssFix as sensor_msgs/NavSatFix."""
    return navsatfix_spec(fix.stamp_ns, fix.lat_rad, fix.lon_rad, fix.alt_m, fix.status,
                          fix.std_east_m, fix.std_north_m, std_up_m, frame_id)


def gnss_velocity_spec(sample: GnssVelocity, msgtype: str = TWIST_WITH_COVARIANCE_STAMPED,
                       frame_id: str = BASE_FRAME) -> MessageSpec:
    """
    Describe a GnssVelocity as TwistWithCovarianceStamped or TwistStamped (ENU linear x, y).

    The covariance holds the std on vx and vy, ``UNESTIMATED_VARIANCE`` on the rest; all zeros
    (unknown) when the std is NaN.
    """
    msgtype = normalize_msgtype(msgtype)
    header = header_spec(sample.stamp_ns, frame_id)
    twist = MessageSpec('geometry_msgs/msg/Twist', {
        'linear': _vector3(sample.v_east_mps, sample.v_north_mps), 'angular': _vector3()})
    if msgtype == TWIST_STAMPED:
        return MessageSpec(msgtype, {'header': header, 'twist': twist})
    if msgtype != TWIST_WITH_COVARIANCE_STAMPED:
        raise UnsupportedMessageTypeError(
            f'gps_vel: cannot write {msgtype!r}; expected one of '
            f'{", ".join(INPUT_CONVERTERS["gps_vel"])}')
    if math.isfinite(sample.std_mps):
        variance = sample.std_mps ** 2
        covariance = _diagonal([variance, variance] + [UNESTIMATED_VARIANCE] * 4)
    else:
        covariance = np.zeros(36)
    return MessageSpec(msgtype, {'header': header, 'twist': MessageSpec(
        'geometry_msgs/msg/TwistWithCovariance', {'twist': twist, 'covariance': covariance})})


def _pose_with_covariance(east_m: float, north_m: float, up_m: float, azimuth_rad: float,
                          covariance: np.ndarray) -> MessageSpec:
    orientation = (_quaternion_from_azimuth(azimuth_rad) if math.isfinite(azimuth_rad) else
                   MessageSpec('geometry_msgs/msg/Quaternion',
                               {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}))
    pose = MessageSpec('geometry_msgs/msg/Pose', {
        'position': MessageSpec('geometry_msgs/msg/Point',
                                {'x': float(east_m), 'y': float(north_m), 'z': float(up_m)}),
        'orientation': orientation})
    return MessageSpec('geometry_msgs/msg/PoseWithCovariance',
                       {'pose': pose, 'covariance': covariance})


def odometry_spec(stamp_ns: int, position_enu_m, azimuth_rad: float, twist_body,
                  pose_covariance: np.ndarray, twist_covariance: np.ndarray,
                  frame_id: str = MAP_FRAME, child_frame_id: str = BASE_FRAME) -> MessageSpec:
    """
    nav_msgs/Odometry (REP-105): ENU pose in ``frame_id``, twist in ``child_frame_id``.

    :param position_enu_m: (east, north, up) around the datum of ``frame_id``.
    :param twist_body: (forward_mps, left_mps, yaw_rate_radps), yaw rate counter-clockwise.
    :param pose_covariance: row-major 6x6 (36 values); zeros mean unknown.
    """
    forward, left, yaw_rate = twist_body
    pose = _pose_with_covariance(*position_enu_m, azimuth_rad,
                                 np.asarray(pose_covariance, dtype=np.float64))
    twist = MessageSpec('geometry_msgs/msg/TwistWithCovariance', {
        'twist': _twist(forward, left, yaw_rate),
        'covariance': np.asarray(twist_covariance, dtype=np.float64)})
    return MessageSpec(ODOMETRY, {'header': header_spec(stamp_ns, frame_id),
                                  'child_frame_id': child_frame_id, 'pose': pose,
                                  'twist': twist})


def reference_fix_spec(reference: ReferencePose, frame_id: str = BASE_FRAME) -> MessageSpec:
    """Describe a ReferencePose as sensor_msgs/NavSatFix (covariance unknown)."""
    return navsatfix_spec(reference.stamp_ns, reference.lat_rad, reference.lon_rad,
                          reference.alt_m, frame_id=frame_id)


def reference_odometry_spec(reference: ReferencePose, datum: LocalTangentPlane,
                            v_east_mps: float = math.nan,
                            v_north_mps: float = math.nan) -> MessageSpec:
    """
    Describe a ReferencePose (with a finite azimuth) as nav_msgs/Odometry around ``datum``.

    The twist is the ENU velocity rotated into the body frame (zero when no velocity is given);
    covariances are all zero (unknown).
    """
    if not math.isfinite(reference.azimuth_rad):
        raise ConversionError(f'reference at {reference.stamp_ns} ns has no azimuth')
    east, north, up = datum.to_enu(reference.lat_rad, reference.lon_rad, reference.alt_m)
    if math.isfinite(v_east_mps) and math.isfinite(v_north_mps):
        forward, left = body_velocity(v_east_mps, v_north_mps, reference.azimuth_rad)
    else:
        forward = left = 0.0
    return odometry_spec(reference.stamp_ns, (float(east), float(north), float(up)),
                         reference.azimuth_rad, (forward, left, 0.0), np.zeros(36),
                         np.zeros(36))


_SOLUTION_FLOATS = ('lat_rad', 'lon_rad', 'alt_m', 'v_east_mps', 'v_north_mps', 'azimuth_rad',
                    'yaw_rate_radps', 'std_east_m', 'std_north_m', 'std_velocity_mps',
                    'std_azimuth_rad')
_solution_floats = operator.attrgetter(*_SOLUTION_FLOATS)


def check_solution_finite(solution: NavSolution) -> None:
    """Raise NonFiniteSolutionError naming the fields of ``solution`` that are NaN or Inf."""
    values = _solution_floats(solution)
    if not all(map(math.isfinite, values)):
        bad = [name for name, value in zip(_SOLUTION_FLOATS, values) if not math.isfinite(value)]
        raise NonFiniteSolutionError(
            f'solution at {solution.stamp_ns} ns has non-finite {", ".join(bad)}')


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
    A solution's Odometry and NavSatFix as CDR bytes, for rclpy's ``Publisher.publish(bytes)``
    and rosbag2 storage.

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

        :raises NonFiniteSolutionError: when the solution, or a value derived from it, is NaN
            or Inf.
        """
        check_solution_finite(solution)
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
            math.degrees(solution.lon_rad), solution.alt_m,
            *_diagonal_values((var_east, var_north, big)))
        return bytes(self._odometry), bytes(self._fix)


# ---------------------------------------------------------------------------------------------
# Builders: MessageSpec -> message objects


def build_message(spec: MessageSpec, factory: MessageFactory):
    """Build a message object from ``spec``, nested specs first, with ``factory``."""
    def value_of(value):
        if isinstance(value, MessageSpec):
            return build_message(value, factory)
        if isinstance(value, list):
            return [value_of(v) for v in value]
        return value
    return factory(spec.msgtype, {name: value_of(v) for name, v in spec.fields.items()})


_BASE_DEFAULTS = {'string': '', 'bool': False, 'float32': 0.0, 'float64': 0.0}


def rosbags_factory(typestore) -> MessageFactory:
    """
    Return a factory that builds rosbags typestore classes.

    Primitive fields missing from a spec (ROS 1 ``Header.seq``) get zero values, so one spec
    serves ROS 2 and ROS 1 typestores; a missing sub-message raises ConversionError.
    """
    classes: dict[str, tuple[type, dict]] = {}

    def make(msgtype: str, values: dict):
        entry = classes.get(msgtype)
        if entry is None:
            _, fielddefs = typestore.fielddefs[msgtype]
            defaults = {name: _BASE_DEFAULTS.get(detail[0], 0)
                        for name, (node_type, detail) in fielddefs
                        if getattr(node_type, 'name', '') == 'BASE'}
            entry = classes[msgtype] = (typestore.types[msgtype], defaults)
        cls, defaults = entry
        try:
            return cls(**{**defaults, **values})
        except TypeError as err:
            raise ConversionError(f'{msgtype}: {err}') from None
    return make
