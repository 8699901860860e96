"""
Core samples and reference poses -> ROS messages, for writing bags (``io.converters`` reads them).

The ``*_spec`` functions describe a message as a ``MessageSpec`` tree (type name plus field
values) without touching any message library; ``build_message(spec, factory)`` turns the tree
into real objects, with ``rosbags_factory(typestore)`` for bag writing. Solutions skip the
trees: ``io.serializer`` writes their messages as CDR bytes.
Conventions, shared with the serializer: ENU positions around a datum, frame ``map`` and child
``base_link`` for odometry (REP-105), twist in the child frame, yaw via ``core.frames`` only,
and a large variance (``UNESTIMATED_VARIANCE``) on the axes a 2D solution does not estimate.
"""

from dataclasses import dataclass, field
import math
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike
from rosbags.interfaces import Nodetype
from rosbags.typesys.store import Typestore

from riss_kfpci.core.earth import LocalTangentPlane
from riss_kfpci.core.frames import azimuth_to_yaw, yaw_to_quaternion
from riss_kfpci.core.samples import (
    GnssFix,
    GnssVelocity,
    GyroSample,
    ReferencePose,
    SpeedSample,
    TemperatureSample,
)
from riss_kfpci.io.converters import ConversionError, INPUT_CONVERTERS, UnsupportedMessageTypeError
from riss_kfpci.io.msgtypes import (
    BASE_FRAME,
    COVARIANCE_TYPE_APPROXIMATED,
    COVARIANCE_TYPE_DIAGONAL_KNOWN,
    COVARIANCE_TYPE_UNKNOWN,
    IMU,
    MAP_FRAME,
    NAV_SAT_FIX,
    normalize_msgtype,
    ODOMETRY,
    SERVICE_GPS,
    STATUS_FIX,
    TEMPERATURE,
    TWIST_STAMPED,
    TWIST_WITH_COVARIANCE_STAMPED,
)

UNESTIMATED_VARIANCE = 1.0e6  # variance of an axis the 2D solution does not estimate


@dataclass(frozen=True)
class MessageSpec:
    """A message to build: its type name and field values (nested specs for sub-messages)."""

    msgtype: str
    fields: Mapping[str, Any] = field(default_factory=dict)


# (type name, field values) -> a message object of some library (rosbags, rclpy).
MessageFactory = Callable[[str, dict[str, Any]], Any]
Vector3 = Sequence[float] | np.ndarray  # (x, y, z)


# ---------------------------------------------------------------------------------------------
# Specs: samples and references -> field trees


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


def _diagonal(variances: ArrayLike) -> np.ndarray:
    return np.diag(np.asarray(variances, dtype=np.float64)).ravel()


def body_velocity(v_east_mps: float, v_north_mps: float,
                  azimuth_rad: float) -> tuple[float, float]:
    """ENU velocity -> (forward, left) in a body frame heading ``azimuth_rad`` (x fwd, y left)."""
    s, c = math.sin(azimuth_rad), math.cos(azimuth_rad)
    return v_east_mps * s + v_north_mps * c, -v_east_mps * c + v_north_mps * s


def imu_spec(stamp_ns: int, angular_velocity_radps: Vector3,
             linear_acceleration_mps2: Vector3 | None = None,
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
    """Describe a GyroSample as sensor_msgs/Imu (linear_acceleration where it has one)."""
    accel = (sample.accel_x_mps2, sample.accel_y_mps2, sample.accel_z_mps2)
    return imu_spec(sample.stamp_ns,
                    (sample.rate_x_radps, sample.rate_y_radps, sample.rate_z_radps),
                    accel if all(math.isfinite(a) for a in accel) else None, frame_id)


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


def temperature_spec(sample: TemperatureSample, frame_id: str = BASE_FRAME) -> MessageSpec:
    """
    Describe a TemperatureSample as sensor_msgs/Temperature (variance 0: unknown).

    The frame, as ``gyro_spec``'s, is the IMU's: base_link for the IMUs written here.
    """
    return MessageSpec(TEMPERATURE, {'header': header_spec(sample.stamp_ns, frame_id),
                                     'temperature': float(sample.temperature_c),
                                     'variance': 0.0})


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


def odometry_spec(stamp_ns: int, position_enu_m: tuple[float, float, float], azimuth_rad: float,
                  twist_body: tuple[float, float, float],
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


# ---------------------------------------------------------------------------------------------
# Builders: MessageSpec -> message objects


def build_message(spec: MessageSpec, factory: MessageFactory) -> Any:
    """Build a message object from ``spec``, nested specs first, with ``factory``."""
    def value_of(value: Any) -> Any:
        if isinstance(value, MessageSpec):
            return build_message(value, factory)
        if isinstance(value, list):
            return [value_of(v) for v in value]
        return value
    return factory(spec.msgtype, {name: value_of(v) for name, v in spec.fields.items()})


_BASE_DEFAULTS = {'string': '', 'bool': False, 'float32': 0.0, 'float64': 0.0}


def rosbags_factory(typestore: Typestore) -> MessageFactory:
    """
    Return a factory that builds rosbags typestore classes.

    Primitive fields missing from a spec (ROS 1 ``Header.seq``) get zero values, so one spec
    serves ROS 2 and ROS 1 typestores; a missing sub-message raises ConversionError.
    """
    classes: dict[str, tuple[type, dict[str, Any]]] = {}

    def make(msgtype: str, values: dict[str, Any]) -> Any:
        entry = classes.get(msgtype)
        if entry is None:
            _, fielddefs = typestore.fielddefs[msgtype]
            # A primitive field's description is (BASE, (type name, string bound)).
            defaults = {name: _BASE_DEFAULTS.get(desc[1][0], 0)
                        for name, desc in fielddefs if desc[0] == Nodetype.BASE}
            entry = classes[msgtype] = (typestore.types[msgtype], defaults)
        cls, defaults = entry
        try:
            return cls(**{**defaults, **values})
        except TypeError as err:
            raise ConversionError(f'{msgtype}: {err}') from None
    return make
