"""
ROS messages -> core samples, duck-typed for rosbags and rclpy message objects alike.

The converters read fields by name (``msg.header.stamp.sec``, ``msg.twist.linear.x``...), which
rosbags-deserialized messages (ROS 2 and ROS 1) and rclpy messages share.
``INPUT_CONVERTERS`` maps each input role (the field names of ``bags.TopicNames``) and message
type name to its converter; ``input_converter(role, msgtype)`` picks one. The node reads its IMU
messages as CDR bytes: ``imu_cdr_to_gyro`` takes the fields it needs straight from them.
Azimuths come from orientations through ``core.frames`` only.
"""

from dataclasses import dataclass
import math
import struct
from typing import Any, Callable, Mapping

from riss_kfpci.core.frames import quaternion_to_yaw, yaw_to_azimuth
from riss_kfpci.core.samples import (
    GnssFix,
    GnssVelocity,
    GyroSample,
    ReferencePose,
    Sample,
    SpeedSample,
    TemperatureSample,
)
from riss_kfpci.io.msgtypes import (
    COVARIANCE_TYPE_UNKNOWN,
    IMU,
    NAV_SAT_FIX,
    normalize_msgtype,
    ODOMETRY,
    TEMPERATURE,
    TWIST_STAMPED,
    TWIST_WITH_COVARIANCE_STAMPED,
)

# A rosbags or rclpy message: the converters read its fields by name, whatever its class.
RosMessage = Any


class ConversionError(ValueError):
    """A message cannot be converted (to a sample, or from a spec to a message)."""


class UnsupportedMessageTypeError(ConversionError):
    """No converter for this (role, message type)."""


@dataclass(frozen=True)
class ReferenceHeading:
    """Reference azimuth (clockwise from north) at one stamp, from a reference Odometry."""

    stamp_ns: int
    azimuth_rad: float


def stamp_to_ns(stamp: RosMessage) -> int:
    """builtin_interfaces/Time (sec, nanosec) -> int nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def header_stamp_ns(msg: RosMessage) -> int:
    """Return the header stamp of a stamped message in int nanoseconds."""
    return stamp_to_ns(msg.header.stamp)


def _std_from_variance(variance: float) -> float:
    variance = float(variance)
    return math.sqrt(variance) if math.isfinite(variance) and variance > 0.0 else math.nan


NOT_PROVIDED = -1.0  # covariance[0] of an Imu field the IMU does not provide (Imu.msg)


def _gyro_sample(stamp_ns: int, rate_x: float, rate_y: float, rate_z: float,
                 rate_covariance_0: float, accel_x: float, accel_y: float, accel_z: float,
                 accel_covariance_0: float) -> GyroSample:
    if rate_covariance_0 == NOT_PROVIDED:  # no angular velocity: rejected (non_finite_gyro)
        rate_x = rate_y = rate_z = math.nan
    if accel_covariance_0 == NOT_PROVIDED or accel_x == accel_y == accel_z == 0.0:
        return GyroSample(stamp_ns, rate_z, rate_x, rate_y)  # no specific force: NaN
    return GyroSample(stamp_ns, rate_z, rate_x, rate_y, accel_x, accel_y, accel_z)


def imu_to_gyro(msg: RosMessage) -> GyroSample:
    """
    sensor_msgs/Imu -> GyroSample: angular_velocity and linear_acceleration, IMU frame.

    The specific force is NaN when not provided (covariance[0] = -1, or all zero); the rates
    are NaN when the angular velocity is not provided (covariance[0] = -1), which the engine's
    input gate rejects as ``non_finite_gyro``: an IMU that says it has no gyro is not read as
    one that does not turn.
    """
    rate, accel = msg.angular_velocity, msg.linear_acceleration
    return _gyro_sample(header_stamp_ns(msg), float(rate.x), float(rate.y), float(rate.z),
                        float(msg.angular_velocity_covariance[0]),
                        float(accel.x), float(accel.y), float(accel.z),
                        float(msg.linear_acceleration_covariance[0]))


def imu_frame_id(msg: RosMessage) -> str:
    """The frame of an Imu message (the IMU's mount is base_link <- this frame)."""
    return str(msg.header.frame_id)


# CDR encapsulation kind (first two bytes) -> (stamp + string length, the float64 fields from
# angular_velocity to linear_acceleration_covariance[0]) of that byte order.
_CDR_READERS = {b'\x00\x01': (struct.Struct('<iII'), struct.Struct('<16d')),  # CDR_LE
                b'\x00\x00': (struct.Struct('>iII'), struct.Struct('>16d'))}  # CDR_BE
_IMU_DOUBLES_BEFORE_RATE = 4 + 9  # orientation and its covariance


def imu_cdr_to_gyro(data: bytes) -> GyroSample:
    """
    Serialized sensor_msgs/Imu (CDR, as a raw subscription gives it) -> GyroSample.

    Reads the stamp, angular_velocity and linear_acceleration (with their covariance[0]) in one
    unpack (rclpy's full deserialization of an Imu costs about 45 us). Layout after the 4-byte
    encapsulation header: int32 sec, uint32 nanosec, frame_id (uint32 length with the NUL, then
    the text), then float64 fields aligned to 8 from the start of the body: orientation (4),
    orientation_covariance (9), angular_velocity (3), its covariance (9),
    linear_acceleration (3), its covariance (9).

    :raises ConversionError: not plain CDR (another encapsulation) or too short.
    """
    readers = _CDR_READERS.get(bytes(data[:2]))
    if readers is None:
        raise ConversionError(f'Imu: CDR encapsulation {bytes(data[:2]).hex()} not supported')
    head, doubles = readers
    try:
        sec, nanosec, length = head.unpack_from(data, 4)
        body_offset = 12 + length
        body_offset += -body_offset % 8
        values = doubles.unpack_from(data, 4 + body_offset + 8 * _IMU_DOUBLES_BEFORE_RATE)
    except struct.error as err:
        raise ConversionError(f'Imu: {len(data)} bytes is too short ({err})') from None
    return _gyro_sample(sec * 1_000_000_000 + nanosec, values[0], values[1], values[2],
                        values[3], values[12], values[13], values[14], values[15])


_ROS1_STAMP = struct.Struct('<II')  # std_msgs/Header (ROS 1): after its uint32 seq, secs, nsecs


def serialized_stamp_ns(data: bytes | memoryview, ros1: bool = False) -> int:
    """
    The header stamp of a serialized stamped message, without deserializing it.

    Every input message type begins with a std_msgs/Header: in CDR (rosbag2, rclpy) its stamp
    comes right after the 4-byte encapsulation header, in the ROS 1 serialization after the
    uint32 ``seq``. The stamp is the one the converters read (``header_stamp_ns``).

    :raises ConversionError: not plain CDR (another encapsulation) or too short.
    """
    try:
        if ros1:
            sec, nanosec = _ROS1_STAMP.unpack_from(data, 4)
        else:
            readers = _CDR_READERS.get(bytes(data[:2]))
            if readers is None:
                raise ConversionError(
                    f'CDR encapsulation {bytes(data[:2]).hex()} not supported')
            sec, nanosec, _ = readers[0].unpack_from(data, 4)
    except struct.error as err:
        raise ConversionError(f'{len(data)} bytes is too short for a header ({err})') from None
    return sec * 1_000_000_000 + nanosec


def imu_cdr_frame_id(data: bytes) -> str:
    """The header.frame_id of a serialized Imu (plain CDR); ConversionError if not readable."""
    readers = _CDR_READERS.get(bytes(data[:2]))
    if readers is None:
        raise ConversionError(f'Imu: CDR encapsulation {bytes(data[:2]).hex()} not supported')
    try:
        _, _, length = readers[0].unpack_from(data, 4)
    except struct.error as err:
        raise ConversionError(f'Imu: {len(data)} bytes is too short ({err})') from None
    return bytes(data[16:16 + max(length - 1, 0)]).decode('utf-8', 'replace')


def twist_stamped_to_speed(msg: RosMessage) -> SpeedSample:
    """geometry_msgs/TwistStamped -> forward speed (twist.linear.x)."""
    return SpeedSample(header_stamp_ns(msg), float(msg.twist.linear.x))


def twist_with_covariance_to_speed(msg: RosMessage) -> SpeedSample:
    """geometry_msgs/TwistWithCovarianceStamped -> forward speed (twist.twist.linear.x)."""
    return SpeedSample(header_stamp_ns(msg), float(msg.twist.twist.linear.x))


def odometry_to_speed(msg: RosMessage) -> SpeedSample:
    """nav_msgs/Odometry -> forward speed (twist.twist.linear.x, child frame)."""
    return SpeedSample(header_stamp_ns(msg), float(msg.twist.twist.linear.x))


def navsatfix_to_fix(msg: RosMessage) -> GnssFix:
    """
    sensor_msgs/NavSatFix -> GnssFix.

    Degrees -> radians; stds from the ENU covariance diagonal (east var at [0], north var at
    [4]); NaN std when the covariance type is unknown or the variance is not positive and finite.
    """
    covariance = msg.position_covariance
    known = int(msg.position_covariance_type) != COVARIANCE_TYPE_UNKNOWN
    return GnssFix(
        stamp_ns=header_stamp_ns(msg),
        lat_rad=math.radians(float(msg.latitude)),
        lon_rad=math.radians(float(msg.longitude)),
        alt_m=float(msg.altitude),
        status=int(msg.status.status),
        std_east_m=_std_from_variance(covariance[0]) if known else math.nan,
        std_north_m=_std_from_variance(covariance[4]) if known else math.nan,
    )


def twist_with_covariance_to_gnss_velocity(msg: RosMessage) -> GnssVelocity:
    """Convert TwistWithCovarianceStamped (ENU, as ublox_gps); std from covariance[0]."""
    linear = msg.twist.twist.linear
    return GnssVelocity(header_stamp_ns(msg), float(linear.x), float(linear.y),
                        _std_from_variance(msg.twist.covariance[0]))


def twist_stamped_to_gnss_velocity(msg: RosMessage) -> GnssVelocity:
    """Convert TwistStamped (ENU, as nmea_navsat_driver) to GnssVelocity, std unknown."""
    linear = msg.twist.linear
    return GnssVelocity(header_stamp_ns(msg), float(linear.x), float(linear.y))


def temperature_to_sample(msg: RosMessage) -> TemperatureSample:
    """sensor_msgs/Temperature (the IMU's, deg C) -> TemperatureSample."""
    return TemperatureSample(header_stamp_ns(msg), float(msg.temperature))


def navsatfix_to_reference(msg: RosMessage) -> ReferencePose:
    """Convert a reference sensor_msgs/NavSatFix to ReferencePose (azimuth unknown)."""
    return ReferencePose(header_stamp_ns(msg), math.radians(float(msg.latitude)),
                         math.radians(float(msg.longitude)), float(msg.altitude))


def odometry_azimuth_rad(msg: RosMessage) -> float:
    """Return the azimuth (clockwise from north) of an Odometry's orientation."""
    q = msg.pose.pose.orientation
    return yaw_to_azimuth(quaternion_to_yaw(float(q.x), float(q.y), float(q.z), float(q.w)))


def odometry_to_heading(msg: RosMessage) -> ReferenceHeading:
    """Convert a reference nav_msgs/Odometry to its stamp and azimuth."""
    return ReferenceHeading(header_stamp_ns(msg), odometry_azimuth_rad(msg))


Converted = Sample | ReferencePose | ReferenceHeading  # an input sample or a reference
Converter = Callable[[RosMessage], Converted]

INPUT_CONVERTERS: Mapping[str, Mapping[str, Converter]] = {
    'imu': {IMU: imu_to_gyro},
    'speed': {
        TWIST_STAMPED: twist_stamped_to_speed,
        TWIST_WITH_COVARIANCE_STAMPED: twist_with_covariance_to_speed,
        ODOMETRY: odometry_to_speed,
    },
    'gps_fix': {NAV_SAT_FIX: navsatfix_to_fix},
    'gps_vel': {
        TWIST_WITH_COVARIANCE_STAMPED: twist_with_covariance_to_gnss_velocity,
        TWIST_STAMPED: twist_stamped_to_gnss_velocity,
    },
    'temperature': {TEMPERATURE: temperature_to_sample},
    'reference_fix': {NAV_SAT_FIX: navsatfix_to_reference},
    'reference_odometry': {ODOMETRY: odometry_to_heading},
}


def input_converter(role: str, msgtype: str) -> Converter:
    """Return the converter for an input role ('imu', 'speed', ...) and message type."""
    if role not in INPUT_CONVERTERS:
        raise UnsupportedMessageTypeError(
            f'unknown input role {role!r}; known: {", ".join(INPUT_CONVERTERS)}')
    by_type = INPUT_CONVERTERS[role]
    converter = by_type.get(normalize_msgtype(msgtype))
    if converter is None:
        raise UnsupportedMessageTypeError(
            f'{role}: message type {msgtype!r} is not supported; expected one of '
            f'{", ".join(by_type)}')
    return converter
