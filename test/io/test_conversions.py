"""Tests of message <-> sample conversions on rosbags (ROS 2, ROS 1) and rclpy message objects."""

import math
import struct

import numpy as np
import pytest
from rosbags.typesys import get_typestore, Stores

from riss_kfpci.core.earth import LocalTangentPlane, meridian_radius_m
from riss_kfpci.core.frames import azimuth_to_yaw, yaw_to_quaternion
from riss_kfpci.core.samples import (GnssFix, GnssVelocity, GyroSample, NavMode, NavSolution,
                                     ReferencePose, SpeedSample)
from riss_kfpci.io import conversions as conv
from riss_kfpci.io.msgtypes import (COVARIANCE_TYPE_APPROXIMATED, COVARIANCE_TYPE_DIAGONAL_KNOWN,
                                    COVARIANCE_TYPE_UNKNOWN, IMU, NAV_SAT_FIX, ODOMETRY,
                                    STATUS_FIX, TWIST_STAMPED, TWIST_WITH_COVARIANCE_STAMPED)
from riss_kfpci.ros.runtime import message_type

LAT0 = math.radians(44.2325)
LON0 = math.radians(-76.4665)
STAMP_NS = 1_214_244_928_123_456_789

FACTORIES = {
    'rosbags_ros2': conv.rosbags_factory(get_typestore(Stores.ROS2_JAZZY)),
    'rosbags_ros1': conv.rosbags_factory(get_typestore(Stores.ROS1_NOETIC)),
    'rclpy': lambda msgtype, values: message_type(msgtype)(**values),
}


@pytest.fixture(params=sorted(FACTORIES))
def build(request):
    """Build a message from a spec with one of the three message libraries."""
    factory = FACTORIES[request.param]
    return lambda spec: conv.build_message(spec, factory)


def deserialize_rclpy(odometry_bytes: bytes, fix_bytes: bytes):
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import NavSatFix
    return deserialize_message(odometry_bytes, Odometry), deserialize_message(fix_bytes, NavSatFix)


def deserialize_rosbags(odometry_bytes: bytes, fix_bytes: bytes):
    store = get_typestore(Stores.ROS2_JAZZY)
    return (store.deserialize_cdr(odometry_bytes, ODOMETRY),
            store.deserialize_cdr(fix_bytes, NAV_SAT_FIX))


@pytest.fixture(params=[deserialize_rclpy, deserialize_rosbags], ids=['rclpy', 'rosbags'])
def fill(request):
    """The solution's output messages, as rclpy or rosbags reads the serializer's bytes."""
    def filled(sol: NavSolution, datum: LocalTangentPlane, **frames):
        return request.param(*conv.SolutionSerializer(**frames).serialize(sol, datum))
    return filled


def rclpy_messages(sol: NavSolution, datum: LocalTangentPlane):
    return deserialize_rclpy(*conv.SolutionSerializer().serialize(sol, datum))


def solution(**changes) -> NavSolution:
    values = dict(stamp_ns=STAMP_NS, lat_rad=LAT0 + 100.0 / (meridian_radius_m(LAT0) + 80.0),
                  lon_rad=LON0, alt_m=80.0, v_east_mps=0.0, v_north_mps=10.0,
                  azimuth_rad=0.0, yaw_rate_radps=0.05, std_east_m=2.0, std_north_m=3.0,
                  std_velocity_mps=0.2, std_azimuth_rad=0.01, mode=NavMode.OUTAGE)
    values.update(changes)
    return NavSolution(**values)


def test_stamp_splits_into_sec_and_nanosec(build):
    msg = build(conv.gyro_spec(GyroSample(STAMP_NS, 0.1)))
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1_214_244_928, 123_456_789)
    assert conv.header_stamp_ns(msg) == STAMP_NS


def test_imu_gyro_round_trip(build):
    msg = build(conv.gyro_spec(GyroSample(STAMP_NS, -0.25)))
    assert conv.imu_to_gyro(msg) == GyroSample(STAMP_NS, -0.25)
    assert msg.orientation_covariance[0] == -1.0


def test_full_imu_spec_keeps_all_axes(build):
    msg = build(conv.imu_spec(STAMP_NS, (0.1, 0.2, 0.3), (1.0, 2.0, 9.8)))
    assert (msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z) == (
        0.1, 0.2, 0.3)
    assert msg.linear_acceleration.z == 9.8
    assert msg.linear_acceleration_covariance[0] == 0.0


@pytest.mark.parametrize('msgtype', [TWIST_STAMPED, TWIST_WITH_COVARIANCE_STAMPED,
                                     ODOMETRY])
def test_speed_round_trip_for_each_type(build, msgtype):
    msg = build(conv.speed_spec(SpeedSample(STAMP_NS, 12.5), msgtype))
    assert conv.input_converter('speed', msgtype)(msg) == SpeedSample(STAMP_NS, 12.5)


def test_navsatfix_degrees_and_enu_covariance(build):
    fix = GnssFix(STAMP_NS, LAT0, LON0, 74.0, 0, std_east_m=1.5, std_north_m=2.5)
    msg = build(conv.fix_spec(fix, std_up_m=4.0))
    assert msg.latitude == pytest.approx(44.2325, abs=1e-12)
    assert msg.longitude == pytest.approx(-76.4665, abs=1e-12)
    assert msg.position_covariance_type == COVARIANCE_TYPE_DIAGONAL_KNOWN
    assert list(msg.position_covariance[[0, 4, 8]]) == [2.25, 6.25, 16.0]
    back = conv.navsatfix_to_fix(msg)
    assert back.std_east_m == 1.5 and back.std_north_m == 2.5 and back.status == 0
    assert back.lat_rad == pytest.approx(LAT0, abs=1e-15)
    assert back.lon_rad == pytest.approx(LON0, abs=1e-15)


def test_navsatfix_unknown_or_bad_covariance_gives_nan_std(build):
    msg = build(conv.fix_spec(GnssFix(STAMP_NS, LAT0, LON0, 74.0, -1)))
    assert msg.position_covariance_type == COVARIANCE_TYPE_UNKNOWN
    back = conv.navsatfix_to_fix(msg)
    assert math.isnan(back.std_east_m) and math.isnan(back.std_north_m)
    assert back.status == -1
    msg.position_covariance_type = COVARIANCE_TYPE_DIAGONAL_KNOWN
    msg.position_covariance[0] = -1.0
    msg.position_covariance[4] = math.inf
    back = conv.navsatfix_to_fix(msg)
    assert math.isnan(back.std_east_m) and math.isnan(back.std_north_m)
    msg.position_covariance[4] = 9.0
    assert conv.navsatfix_to_fix(msg).std_north_m == 3.0


def test_unknown_vertical_std_is_approximated_not_known(build):
    msg = build(conv.fix_spec(GnssFix(STAMP_NS, LAT0, LON0, 74.0, 0, 1.0, 1.0)))
    assert msg.position_covariance_type == COVARIANCE_TYPE_APPROXIMATED
    assert msg.position_covariance[8] == conv.UNESTIMATED_VARIANCE


def test_gnss_velocity_round_trips(build):
    sample = GnssVelocity(STAMP_NS, 3.0, -4.0, 0.1)
    msg = build(conv.gnss_velocity_spec(sample))
    assert conv.twist_with_covariance_to_gnss_velocity(msg) == sample
    unknown = build(conv.gnss_velocity_spec(GnssVelocity(STAMP_NS, 3.0, -4.0)))
    assert math.isnan(conv.twist_with_covariance_to_gnss_velocity(unknown).std_mps)
    plain = build(conv.gnss_velocity_spec(sample, TWIST_STAMPED))
    back = conv.twist_stamped_to_gnss_velocity(plain)
    assert (back.v_east_mps, back.v_north_mps) == (3.0, -4.0) and math.isnan(back.std_mps)


def test_registry_accepts_ros1_names_and_rejects_others():
    assert conv.input_converter('imu', 'sensor_msgs/Imu') is conv.imu_to_gyro
    assert (conv.input_converter('gps_vel', 'geometry_msgs/msg/TwistStamped')
            is conv.twist_stamped_to_gnss_velocity)
    with pytest.raises(conv.UnsupportedMessageTypeError, match='TwistStamped') as err:
        conv.input_converter('speed', 'std_msgs/msg/Float64')
    assert 'nav_msgs/msg/Odometry' in str(err.value)
    with pytest.raises(conv.UnsupportedMessageTypeError, match='unknown input role'):
        conv.input_converter('lidar', IMU)


def test_body_velocity_closed_form():
    forward, left = conv.body_velocity(10.0, 1.0, math.pi / 2)  # heading east, drifting north
    assert forward == pytest.approx(10.0) and left == pytest.approx(1.0)
    forward, left = conv.body_velocity(0.0, -5.0, 0.0)  # heading north, reversing
    assert forward == pytest.approx(-5.0) and left == pytest.approx(0.0)


def test_solution_odometry_pose_twist_and_covariance(fill):
    datum = LocalTangentPlane(LAT0, LON0, 80.0)
    msg, _ = fill(solution(), datum)
    assert (msg.header.frame_id, msg.child_frame_id) == ('map', 'base_link')
    p = msg.pose.pose.position
    assert (p.x, p.y, p.z) == pytest.approx((0.0, 100.0, 0.0), abs=1e-6)
    q = msg.pose.pose.orientation
    assert (q.x, q.y, q.z, q.w) == pytest.approx(yaw_to_quaternion(math.pi / 2))
    assert msg.twist.twist.linear.x == pytest.approx(10.0)
    assert msg.twist.twist.linear.y == pytest.approx(0.0, abs=1e-12)
    assert msg.twist.twist.angular.z == 0.05
    pose_cov = np.asarray(msg.pose.covariance).reshape(6, 6)
    assert np.diag(pose_cov) == pytest.approx([4.0, 9.0, 1e6, 1e6, 1e6, 1e-4])
    assert np.count_nonzero(pose_cov - np.diag(np.diag(pose_cov))) == 0
    twist_cov = np.diag(np.asarray(msg.twist.covariance).reshape(6, 6))
    assert twist_cov[[0, 1, 5]] == pytest.approx([0.04, 0.04,
                                                  conv.DEFAULT_YAW_RATE_STD_RADPS ** 2])
    assert conv.odometry_azimuth_rad(msg) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize('azimuth_deg', [0.0, 45.0, 135.0, 200.0, 359.0])
def test_odometry_azimuth_round_trip(azimuth_deg):
    datum = LocalTangentPlane(LAT0, LON0, 80.0)
    azimuth = math.radians(azimuth_deg)
    speed = 7.0
    sol = solution(azimuth_rad=azimuth, v_east_mps=speed * math.sin(azimuth),
                   v_north_mps=speed * math.cos(azimuth))
    msg, _ = rclpy_messages(sol, datum)
    back = conv.odometry_azimuth_rad(msg)
    assert math.remainder(back - azimuth, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
    q = msg.pose.pose.orientation
    yaw = 2 * math.atan2(q.z, q.w)
    assert math.remainder(yaw - azimuth_to_yaw(azimuth), 2 * math.pi) == pytest.approx(
        0.0, abs=1e-12)
    assert msg.twist.twist.linear.x == pytest.approx(speed)


def test_solution_fix_status_and_covariance(fill):
    _, msg = fill(solution(), LocalTangentPlane(LAT0, LON0))
    assert msg.header.frame_id == 'base_link'
    assert msg.status.status == STATUS_FIX
    assert msg.position_covariance_type == COVARIANCE_TYPE_APPROXIMATED
    assert list(msg.position_covariance) == [4.0, 0, 0, 0, 9.0, 0, 0, 0,
                                             conv.UNESTIMATED_VARIANCE]
    assert math.radians(msg.latitude) == pytest.approx(solution().lat_rad, abs=1e-15)
    assert msg.altitude == 80.0


def test_a_reused_serializer_gives_the_bytes_of_a_fresh_one():
    datum = LocalTangentPlane(LAT0, LON0, 80.0)
    second = solution(stamp_ns=STAMP_NS + 10_000_000, azimuth_rad=2.0, std_east_m=5.0,
                      yaw_rate_radps=-0.2)
    serializer = conv.SolutionSerializer('odom', 'car')
    serializer.serialize(solution(), datum)
    with pytest.raises(conv.NonFiniteSolutionError):
        serializer.serialize(solution(lat_rad=math.nan), datum)
    assert serializer.serialize(second, datum) == conv.SolutionSerializer(
        'odom', 'car').serialize(second, datum)


@pytest.mark.parametrize('field', ['lat_rad', 'azimuth_rad', 'std_east_m', 'yaw_rate_radps'])
def test_non_finite_solution_is_refused_naming_the_field(field):
    with pytest.raises(conv.NonFiniteSolutionError, match=field):
        conv.SolutionSerializer().serialize(solution(**{field: math.nan}),
                                            LocalTangentPlane(LAT0, LON0))


@pytest.mark.parametrize('frame_id', ['', 'a', 'imu_link', 'abcdefghijk'])
def test_serialized_imu_gives_the_gyro_sample_of_the_message(frame_id):
    """The rate's offset follows the frame id's length (CDR alignment)."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Imu

    msg = conv.build_message(conv.gyro_spec(GyroSample(STAMP_NS, -0.123), frame_id),
                             FACTORIES['rclpy'])
    msg.angular_velocity.y = 7.0
    msg.orientation_covariance[8] = 5.0
    data = serialize_message(msg)
    assert isinstance(msg, Imu)
    assert conv.imu_cdr_to_gyro(data) == conv.imu_to_gyro(msg) == GyroSample(STAMP_NS, -0.123)
    big_endian = b'\x00\x00\x00\x00' + struct.pack('>iII', 5, 6, 1) + bytes(4 + 8 * 15)
    big_endian += struct.pack('>d', 0.5)
    assert conv.imu_cdr_to_gyro(big_endian) == GyroSample(5_000_000_006, 0.5)
    with pytest.raises(conv.ConversionError, match='0007'):
        conv.imu_cdr_to_gyro(b'\x00\x07' + data[2:])  # XCDR2
    with pytest.raises(conv.ConversionError, match='too short'):
        conv.imu_cdr_to_gyro(data[:40])


@pytest.mark.parametrize('frame_id, child_frame_id', [
    ('map', 'base_link'), ('', 'x'), ('odom_frame', ''), ('\u00fc', 'abcdefg')])
def test_serialized_solution_is_what_rclpy_and_rosbags_serialize(frame_id, child_frame_id):
    """Every string length (CDR padding): rosbags reads the bytes and writes them back."""
    from rclpy.serialization import serialize_message

    datum = LocalTangentPlane(LAT0, LON0, 75.0)
    serializer = conv.SolutionSerializer(frame_id, child_frame_id)
    store = get_typestore(Stores.ROS2_JAZZY)
    for sol in (solution(), solution(stamp_ns=STAMP_NS + 10**7, azimuth_rad=4.0, v_east_mps=-3.0,
                                     yaw_rate_radps=-0.2, std_east_m=0.1, alt_m=-12.5)):
        odometry_bytes, fix_bytes = serializer.serialize(sol, datum)
        odometry, fix = deserialize_rclpy(odometry_bytes, fix_bytes)
        # (rclpy leaves its padding bytes uninitialized: the same sizes, not the same bytes)
        assert (len(serialize_message(odometry)), len(serialize_message(fix))) == (
            len(odometry_bytes), len(fix_bytes))
        bag_odometry, bag_fix = deserialize_rosbags(odometry_bytes, fix_bytes)
        assert (bytes(store.serialize_cdr(bag_odometry, ODOMETRY)),
                bytes(store.serialize_cdr(bag_fix, NAV_SAT_FIX))) == (odometry_bytes,
                                                                          fix_bytes)
        # rclpy read the same values: its messages, serialized again and rewritten by rosbags
        # (which zeroes the padding), are the same bytes
        assert tuple(bytes(store.serialize_cdr(store.deserialize_cdr(serialize_message(msg),
                                                                     msgtype), msgtype))
                     for msg, msgtype in ((odometry, ODOMETRY), (fix, NAV_SAT_FIX))
                     ) == (odometry_bytes, fix_bytes)
        assert (odometry.header.frame_id, odometry.child_frame_id) == (frame_id, child_frame_id)


def test_serializer_refuses_non_finite_solutions():
    serializer = conv.SolutionSerializer()
    datum = LocalTangentPlane(LAT0, LON0)
    with pytest.raises(conv.NonFiniteSolutionError, match='std_azimuth_rad'):
        serializer.serialize(solution(std_azimuth_rad=math.inf), datum)
    with pytest.raises(conv.NonFiniteSolutionError, match='non-finite output'):
        serializer.serialize(solution(std_north_m=1e200), datum)


def test_reference_odometry_to_reference_pose(build):
    datum = LocalTangentPlane(LAT0, LON0, 70.0)
    ref = ReferencePose(STAMP_NS, LAT0 + 1e-4, LON0 - 2e-4, 72.0, math.radians(250.0))
    msg = build(conv.reference_odometry_spec(ref, datum, 3.0, 4.0))
    p = msg.pose.pose.position
    assert conv.header_stamp_ns(msg) == STAMP_NS
    assert datum.to_geodetic(p.x, p.y, p.z) == pytest.approx(
        (ref.lat_rad, ref.lon_rad, ref.alt_m), abs=1e-12)
    azimuth = conv.odometry_azimuth_rad(msg)
    assert azimuth == pytest.approx(ref.azimuth_rad, abs=1e-12)
    forward, left = conv.body_velocity(3.0, 4.0, ref.azimuth_rad)
    assert (msg.twist.twist.linear.x, msg.twist.twist.linear.y) == pytest.approx(
        (forward, left))
    assert conv.odometry_to_heading(msg) == conv.ReferenceHeading(STAMP_NS, azimuth)
    ref_fix = build(conv.reference_fix_spec(ref))
    assert conv.navsatfix_to_reference(ref_fix).lat_rad == pytest.approx(ref.lat_rad, abs=1e-15)


def test_reference_without_azimuth_cannot_be_odometry():
    with pytest.raises(conv.ConversionError, match='no azimuth'):
        conv.reference_odometry_spec(ReferencePose(STAMP_NS, LAT0, LON0),
                                     LocalTangentPlane(LAT0, LON0))


def test_rosbags_factory_names_a_missing_nested_field():
    factory = FACTORIES['rosbags_ros2']
    spec = conv.MessageSpec('geometry_msgs/msg/TwistStamped',
                            {'header': conv.header_spec(STAMP_NS, 'x')})
    with pytest.raises(conv.ConversionError, match='twist'):
        conv.build_message(spec, factory)


def test_message_lists_are_built_as_lists(build):
    key_value = conv.MessageSpec('diagnostic_msgs/msg/KeyValue', {'key': 'mode', 'value': 'gnss'})
    status = conv.MessageSpec('diagnostic_msgs/msg/DiagnosticStatus', {
        'level': 1, 'name': 'riss', 'message': 'ok', 'hardware_id': '',
        'values': [key_value, key_value]})
    spec = conv.MessageSpec('diagnostic_msgs/msg/DiagnosticArray', {
        'header': conv.header_spec(STAMP_NS, ''), 'status': [status]})
    msg = build(spec)
    assert [kv.value for kv in msg.status[0].values] == ['gnss', 'gnss']
    assert conv.header_stamp_ns(msg) == STAMP_NS and msg.status[0].name == 'riss'
