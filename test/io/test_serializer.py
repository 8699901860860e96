"""Tests of the solution serializer: its bytes as rclpy and rosbags read and write them."""

import math

import numpy as np
import pytest
from rosbags.typesys import get_typestore, Stores

from riss_kfpci.core.earth import LocalTangentPlane, meridian_radius_m
from riss_kfpci.core.frames import azimuth_to_yaw, yaw_to_quaternion
from riss_kfpci.core.samples import NavMode, NavSolution
from riss_kfpci.io.converters import odometry_azimuth_rad
from riss_kfpci.io.messages import UNESTIMATED_VARIANCE
from riss_kfpci.io.msgtypes import COVARIANCE_TYPE_APPROXIMATED, NAV_SAT_FIX, ODOMETRY, STATUS_FIX
from riss_kfpci.io.serializer import (
    DEFAULT_YAW_RATE_STD_RADPS,
    ImplausibleSolutionError,
    NonFiniteSolutionError,
    SolutionSerializer,
)

LAT0 = math.radians(44.2325)
LON0 = math.radians(-76.4665)
STAMP_NS = 1_214_244_928_123_456_789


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
        return request.param(*SolutionSerializer(**frames).serialize(sol, datum))
    return filled


def rclpy_messages(sol: NavSolution, datum: LocalTangentPlane):
    return deserialize_rclpy(*SolutionSerializer().serialize(sol, datum))


def solution(**changes) -> NavSolution:
    values = dict(stamp_ns=STAMP_NS, lat_rad=LAT0 + 100.0 / (meridian_radius_m(LAT0) + 80.0),
                  lon_rad=LON0, alt_m=80.0, v_east_mps=0.0, v_north_mps=10.0,
                  azimuth_rad=0.0, yaw_rate_radps=0.05, std_east_m=2.0, std_north_m=3.0,
                  std_velocity_mps=0.2, std_azimuth_rad=0.01, mode=NavMode.OUTAGE)
    values.update(changes)
    return NavSolution(**values)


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
                                                  DEFAULT_YAW_RATE_STD_RADPS ** 2])
    assert odometry_azimuth_rad(msg) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize('azimuth_deg', [0.0, 45.0, 135.0, 200.0, 359.0])
def test_odometry_azimuth_round_trip(azimuth_deg):
    datum = LocalTangentPlane(LAT0, LON0, 80.0)
    azimuth = math.radians(azimuth_deg)
    speed = 7.0
    sol = solution(azimuth_rad=azimuth, v_east_mps=speed * math.sin(azimuth),
                   v_north_mps=speed * math.cos(azimuth))
    msg, _ = rclpy_messages(sol, datum)
    back = odometry_azimuth_rad(msg)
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
                                             UNESTIMATED_VARIANCE]
    assert math.radians(msg.latitude) == pytest.approx(solution().lat_rad, abs=1e-15)
    assert msg.altitude == 80.0


def test_a_reused_serializer_gives_the_bytes_of_a_fresh_one():
    datum = LocalTangentPlane(LAT0, LON0, 80.0)
    second = solution(stamp_ns=STAMP_NS + 10_000_000, azimuth_rad=2.0, std_east_m=5.0,
                      yaw_rate_radps=-0.2)
    serializer = SolutionSerializer('odom', 'car')
    serializer.serialize(solution(), datum)
    with pytest.raises(NonFiniteSolutionError):
        serializer.serialize(solution(lat_rad=math.nan), datum)
    assert serializer.serialize(second, datum) == SolutionSerializer(
        'odom', 'car').serialize(second, datum)


@pytest.mark.parametrize('field', ['lat_rad', 'azimuth_rad', 'std_east_m', 'yaw_rate_radps'])
def test_non_finite_solution_is_refused_naming_the_field(field):
    with pytest.raises(NonFiniteSolutionError, match=field):
        SolutionSerializer().serialize(solution(**{field: math.nan}),
                                       LocalTangentPlane(LAT0, LON0))


@pytest.mark.parametrize('frame_id, child_frame_id', [
    ('map', 'base_link'), ('', 'x'), ('odom_frame', ''), ('\u00fc', 'abcdefg')])
def test_serialized_solution_is_what_rclpy_and_rosbags_serialize(frame_id, child_frame_id):
    """Every string length (CDR padding): rosbags reads the bytes and writes them back."""
    from rclpy.serialization import serialize_message

    datum = LocalTangentPlane(LAT0, LON0, 75.0)
    serializer = SolutionSerializer(frame_id, child_frame_id)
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
                bytes(store.serialize_cdr(bag_fix, NAV_SAT_FIX))) == (odometry_bytes, fix_bytes)
        # rclpy read the same values: its messages, serialized again and rewritten by rosbags
        # (which zeroes the padding), are the same bytes
        assert tuple(bytes(store.serialize_cdr(store.deserialize_cdr(serialize_message(msg),
                                                                     msgtype), msgtype))
                     for msg, msgtype in ((odometry, ODOMETRY), (fix, NAV_SAT_FIX))
                     ) == (odometry_bytes, fix_bytes)
        assert (odometry.header.frame_id, odometry.child_frame_id) == (frame_id, child_frame_id)


def test_serializer_refuses_non_finite_solutions():
    serializer = SolutionSerializer()
    datum = LocalTangentPlane(LAT0, LON0)
    with pytest.raises(NonFiniteSolutionError, match='std_azimuth_rad'):
        serializer.serialize(solution(std_azimuth_rad=math.inf), datum)
    with pytest.raises(ImplausibleSolutionError, match='position std'):
        serializer.serialize(solution(std_north_m=1e200), datum)  # its square is inf
    with pytest.raises(NonFiniteSolutionError, match='non-finite output'):
        serializer.serialize(solution(alt_m=1e308), LocalTangentPlane(LAT0, LON0, -1e308))


@pytest.mark.parametrize('changes, what', [
    ({'lat_rad': 1.6}, 'latitude'),
    ({'v_east_mps': 400.0}, 'speed'),
    ({'std_north_m': 319e3}, 'position std'),  # the 319 km of a filter broken by a clock step
    ({'std_velocity_mps': 2e3}, 'velocity std'),
    ({'std_azimuth_rad': 20.0}, 'azimuth std'),
])
def test_implausible_solutions_are_refused_naming_what(changes, what):
    with pytest.raises(ImplausibleSolutionError, match=what):
        SolutionSerializer().serialize(solution(**changes), LocalTangentPlane(LAT0, LON0, 80.0))


def test_the_fix_longitude_is_wrapped_to_180_degrees():
    past_the_date_line = solution(lon_rad=math.radians(181.0))
    _, fix = rclpy_messages(past_the_date_line, LocalTangentPlane(
        past_the_date_line.lat_rad, past_the_date_line.lon_rad, 0.0))
    assert fix.longitude == pytest.approx(-179.0)
