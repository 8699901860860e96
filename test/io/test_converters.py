"""Tests of the message -> sample converters on rosbags (ROS 2, ROS 1) and rclpy messages."""

import math
import struct

import pytest
from rosbags.typesys import get_typestore, Stores

from riss_kfpci.core.earth import LocalTangentPlane
from riss_kfpci.core.samples import (
    GnssFix,
    GnssVelocity,
    GyroSample,
    ReferencePose,
    SpeedSample,
    TemperatureSample,
)
from riss_kfpci.io.converters import (
    ConversionError,
    header_stamp_ns,
    imu_cdr_frame_id,
    imu_cdr_to_gyro,
    imu_frame_id,
    imu_to_gyro,
    input_converter,
    navsatfix_to_fix,
    navsatfix_to_reference,
    odometry_azimuth_rad,
    odometry_to_heading,
    ReferenceHeading,
    serialized_stamp_ns,
    temperature_to_sample,
    twist_stamped_to_gnss_velocity,
    twist_with_covariance_to_gnss_velocity,
    UnsupportedMessageTypeError,
)
from riss_kfpci.io.messages import (
    body_velocity,
    build_message,
    fix_spec,
    gnss_velocity_spec,
    gyro_spec,
    reference_fix_spec,
    reference_odometry_spec,
    rosbags_factory,
    speed_spec,
    temperature_spec,
)
from riss_kfpci.io.msgtypes import (
    COVARIANCE_TYPE_DIAGONAL_KNOWN,
    COVARIANCE_TYPE_UNKNOWN,
    IMU,
    ODOMETRY,
    TWIST_STAMPED,
    TWIST_WITH_COVARIANCE_STAMPED,
)

LAT0 = math.radians(44.2325)
LON0 = math.radians(-76.4665)
STAMP_NS = 1_214_244_928_123_456_789


def test_stamp_splits_into_sec_and_nanosec(build):
    msg = build(gyro_spec(GyroSample(STAMP_NS, 0.1)))
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1_214_244_928, 123_456_789)
    assert header_stamp_ns(msg) == STAMP_NS


def test_imu_gyro_round_trip(build):
    msg = build(gyro_spec(GyroSample(STAMP_NS, -0.25)))
    assert imu_to_gyro(msg) == GyroSample(STAMP_NS, -0.25)
    assert msg.orientation_covariance[0] == -1.0


@pytest.mark.parametrize('msgtype', [TWIST_STAMPED, TWIST_WITH_COVARIANCE_STAMPED,
                                     ODOMETRY])
def test_speed_round_trip_for_each_type(build, msgtype):
    msg = build(speed_spec(SpeedSample(STAMP_NS, 12.5), msgtype))
    assert input_converter('speed', msgtype)(msg) == SpeedSample(STAMP_NS, 12.5)


def test_navsatfix_degrees_and_enu_covariance(build):
    fix = GnssFix(STAMP_NS, LAT0, LON0, 74.0, 0, std_east_m=1.5, std_north_m=2.5)
    msg = build(fix_spec(fix, std_up_m=4.0))
    assert msg.latitude == pytest.approx(44.2325, abs=1e-12)
    assert msg.longitude == pytest.approx(-76.4665, abs=1e-12)
    assert msg.position_covariance_type == COVARIANCE_TYPE_DIAGONAL_KNOWN
    assert list(msg.position_covariance[[0, 4, 8]]) == [2.25, 6.25, 16.0]
    back = navsatfix_to_fix(msg)
    assert back.std_east_m == 1.5 and back.std_north_m == 2.5 and back.status == 0
    assert back.lat_rad == pytest.approx(LAT0, abs=1e-15)
    assert back.lon_rad == pytest.approx(LON0, abs=1e-15)


def test_navsatfix_unknown_or_bad_covariance_gives_nan_std(build):
    msg = build(fix_spec(GnssFix(STAMP_NS, LAT0, LON0, 74.0, -1)))
    assert msg.position_covariance_type == COVARIANCE_TYPE_UNKNOWN
    back = navsatfix_to_fix(msg)
    assert math.isnan(back.std_east_m) and math.isnan(back.std_north_m)
    assert back.status == -1
    msg.position_covariance_type = COVARIANCE_TYPE_DIAGONAL_KNOWN
    msg.position_covariance[0] = -1.0
    msg.position_covariance[4] = math.inf
    back = navsatfix_to_fix(msg)
    assert math.isnan(back.std_east_m) and math.isnan(back.std_north_m)
    msg.position_covariance[4] = 9.0
    assert navsatfix_to_fix(msg).std_north_m == 3.0


def test_gnss_velocity_round_trips(build):
    sample = GnssVelocity(STAMP_NS, 3.0, -4.0, 0.1)
    msg = build(gnss_velocity_spec(sample))
    assert twist_with_covariance_to_gnss_velocity(msg) == sample
    unknown = build(gnss_velocity_spec(GnssVelocity(STAMP_NS, 3.0, -4.0)))
    assert math.isnan(twist_with_covariance_to_gnss_velocity(unknown).std_mps)
    plain = build(gnss_velocity_spec(sample, TWIST_STAMPED))
    back = twist_stamped_to_gnss_velocity(plain)
    assert (back.v_east_mps, back.v_north_mps) == (3.0, -4.0) and math.isnan(back.std_mps)


def test_temperature_round_trips(build):
    msg = build(temperature_spec(TemperatureSample(STAMP_NS, 41.25)))
    assert (msg.temperature, msg.variance, msg.header.frame_id) == (41.25, 0.0, 'base_link')
    assert temperature_to_sample(msg) == TemperatureSample(STAMP_NS, 41.25)
    assert input_converter('temperature', 'sensor_msgs/Temperature') is temperature_to_sample


def test_registry_accepts_ros1_names_and_rejects_others():
    assert input_converter('imu', 'sensor_msgs/Imu') is imu_to_gyro
    assert (input_converter('gps_vel', 'geometry_msgs/msg/TwistStamped')
            is twist_stamped_to_gnss_velocity)
    with pytest.raises(UnsupportedMessageTypeError, match='TwistStamped') as err:
        input_converter('speed', 'std_msgs/msg/Float64')
    assert 'nav_msgs/msg/Odometry' in str(err.value)
    with pytest.raises(UnsupportedMessageTypeError, match='unknown input role'):
        input_converter('lidar', IMU)


@pytest.mark.parametrize('frame_id', ['', 'a', 'imu_link', 'abcdefghijk'])
def test_serialized_imu_gives_the_gyro_sample_of_the_message(build_rclpy, frame_id):
    """The rate's offset follows the frame id's length (CDR alignment)."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Imu

    msg = build_rclpy(gyro_spec(GyroSample(STAMP_NS, -0.123), frame_id))
    msg.angular_velocity.y = 7.0
    msg.orientation_covariance[8] = 5.0
    data = serialize_message(msg)
    assert isinstance(msg, Imu)
    assert imu_cdr_to_gyro(data) == imu_to_gyro(msg) == GyroSample(STAMP_NS, -0.123, 0.0, 7.0)
    assert imu_cdr_frame_id(data) == imu_frame_id(msg) == frame_id
    msg.linear_acceleration.y = 9.8  # a specific force: the covariance no longer says none
    msg.linear_acceleration_covariance[0] = 0.01
    with_force = GyroSample(STAMP_NS, -0.123, 0.0, 7.0, 0.0, 9.8, 0.0)
    assert imu_cdr_to_gyro(serialize_message(msg)) == imu_to_gyro(msg) == with_force
    big_endian = b'\x00\x00\x00\x00' + struct.pack('>iII', 5, 6, 1) + bytes(4 + 8 * 13)
    big_endian += struct.pack('>3d', 0.1, 0.2, 0.5) + bytes(8 * 9)
    big_endian += struct.pack('>4d', 1.0, 2.0, 9.0, 0.0) + bytes(8 * 8)
    assert imu_cdr_to_gyro(big_endian) == GyroSample(5_000_000_006, 0.5, 0.1, 0.2, 1.0, 2.0, 9.0)
    msg.angular_velocity_covariance[0] = -1.0  # Imu.msg: no angular velocity provided
    for no_rate in (imu_cdr_to_gyro(serialize_message(msg)), imu_to_gyro(msg)):
        assert math.isnan(no_rate.rate_z_radps) and math.isnan(no_rate.rate_x_radps)
        assert no_rate.accel_y_mps2 == 9.8  # the specific force stays
    with pytest.raises(ConversionError, match='0007'):
        imu_cdr_to_gyro(b'\x00\x07' + data[2:])  # XCDR2
    with pytest.raises(ConversionError, match='too short'):
        imu_cdr_to_gyro(data[:40])


def _input_specs():
    """A spec of every input message type (the speed as each of its types)."""
    fix = GnssFix(STAMP_NS, LAT0, LON0, 70.0, 0, 1.0, 2.0)
    velocity = GnssVelocity(STAMP_NS, 1.0, 2.0, 0.1)
    speed = SpeedSample(STAMP_NS, 3.0)
    return [gyro_spec(GyroSample(STAMP_NS, 0.1), 'imu_link'), fix_spec(fix),
            gnss_velocity_spec(velocity, TWIST_WITH_COVARIANCE_STAMPED),
            gnss_velocity_spec(velocity, TWIST_STAMPED), speed_spec(speed, TWIST_STAMPED),
            speed_spec(speed, TWIST_WITH_COVARIANCE_STAMPED), speed_spec(speed, ODOMETRY),
            temperature_spec(TemperatureSample(STAMP_NS, 21.5))]


@pytest.mark.parametrize('store', [Stores.ROS2_JAZZY, Stores.ROS1_NOETIC])
def test_serialized_stamp_is_the_header_stamp_of_every_input_type(store):
    typestore = get_typestore(store)
    factory = rosbags_factory(typestore)
    ros1 = store is Stores.ROS1_NOETIC
    for spec in _input_specs():
        msg = build_message(spec, factory)
        data = (typestore.serialize_ros1(msg, spec.msgtype) if ros1
                else typestore.serialize_cdr(msg, spec.msgtype))
        assert serialized_stamp_ns(data, ros1) == header_stamp_ns(msg) == STAMP_NS, spec.msgtype
    big_endian = b'\x00\x00\x00\x00' + struct.pack('>iII', 5, 6, 1) + bytes(4)
    assert serialized_stamp_ns(big_endian) == 5_000_000_006
    with pytest.raises(ConversionError, match='0007'):
        serialized_stamp_ns(b'\x00\x07' + big_endian[2:])
    with pytest.raises(ConversionError, match='too short'):
        serialized_stamp_ns(big_endian[:10])


def test_reference_odometry_to_reference_pose(build):
    datum = LocalTangentPlane(LAT0, LON0, 70.0)
    ref = ReferencePose(STAMP_NS, LAT0 + 1e-4, LON0 - 2e-4, 72.0, math.radians(250.0))
    msg = build(reference_odometry_spec(ref, datum, 3.0, 4.0))
    p = msg.pose.pose.position
    assert header_stamp_ns(msg) == STAMP_NS
    assert datum.to_geodetic(p.x, p.y, p.z) == pytest.approx(
        (ref.lat_rad, ref.lon_rad, ref.alt_m), abs=1e-12)
    azimuth = odometry_azimuth_rad(msg)
    assert azimuth == pytest.approx(ref.azimuth_rad, abs=1e-12)
    forward, left = body_velocity(3.0, 4.0, ref.azimuth_rad)
    assert (msg.twist.twist.linear.x, msg.twist.twist.linear.y) == pytest.approx(
        (forward, left))
    assert odometry_to_heading(msg) == ReferenceHeading(STAMP_NS, azimuth)
    ref_fix = build(reference_fix_spec(ref))
    assert navsatfix_to_reference(ref_fix).lat_rad == pytest.approx(ref.lat_rad, abs=1e-15)
