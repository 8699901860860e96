"""Tests of the message specs and builders on rosbags (ROS 2, ROS 1) and rclpy messages."""

import math

import pytest
from rosbags.typesys import get_typestore, Stores

from riss_kfpci.core.earth import LocalTangentPlane
from riss_kfpci.core.samples import GnssFix, ReferencePose
from riss_kfpci.io.converters import ConversionError, header_stamp_ns
from riss_kfpci.io.messages import (
    body_velocity,
    build_message,
    fix_spec,
    header_spec,
    imu_spec,
    MessageSpec,
    reference_odometry_spec,
    rosbags_factory,
    UNESTIMATED_VARIANCE,
)
from riss_kfpci.io.msgtypes import COVARIANCE_TYPE_APPROXIMATED

LAT0 = math.radians(44.2325)
LON0 = math.radians(-76.4665)
STAMP_NS = 1_214_244_928_123_456_789


def test_full_imu_spec_keeps_all_axes(build):
    msg = build(imu_spec(STAMP_NS, (0.1, 0.2, 0.3), (1.0, 2.0, 9.8)))
    assert (msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z) == (
        0.1, 0.2, 0.3)
    assert msg.linear_acceleration.z == 9.8
    assert msg.linear_acceleration_covariance[0] == 0.0


def test_unknown_vertical_std_is_approximated_not_known(build):
    msg = build(fix_spec(GnssFix(STAMP_NS, LAT0, LON0, 74.0, 0, 1.0, 1.0)))
    assert msg.position_covariance_type == COVARIANCE_TYPE_APPROXIMATED
    assert msg.position_covariance[8] == UNESTIMATED_VARIANCE


def test_body_velocity_closed_form():
    forward, left = body_velocity(10.0, 1.0, math.pi / 2)  # heading east, drifting north
    assert forward == pytest.approx(10.0) and left == pytest.approx(1.0)
    forward, left = body_velocity(0.0, -5.0, 0.0)  # heading north, reversing
    assert forward == pytest.approx(-5.0) and left == pytest.approx(0.0)


def test_reference_without_azimuth_cannot_be_odometry():
    with pytest.raises(ConversionError, match='no azimuth'):
        reference_odometry_spec(ReferencePose(STAMP_NS, LAT0, LON0), LocalTangentPlane(LAT0, LON0))


def test_rosbags_factory_names_a_missing_nested_field():
    factory = rosbags_factory(get_typestore(Stores.ROS2_JAZZY))
    spec = MessageSpec('geometry_msgs/msg/TwistStamped', {'header': header_spec(STAMP_NS, 'x')})
    with pytest.raises(ConversionError, match='twist'):
        build_message(spec, factory)


def test_message_lists_are_built_as_lists(build):
    key_value = MessageSpec('diagnostic_msgs/msg/KeyValue', {'key': 'mode', 'value': 'gnss'})
    status = MessageSpec('diagnostic_msgs/msg/DiagnosticStatus', {
        'level': 1, 'name': 'riss', 'message': 'ok', 'hardware_id': '',
        'values': [key_value, key_value]})
    spec = MessageSpec('diagnostic_msgs/msg/DiagnosticArray', {
        'header': header_spec(STAMP_NS, ''), 'status': [status]})
    msg = build(spec)
    assert [kv.value for kv in msg.status[0].values] == ['gnss', 'gnss']
    assert header_stamp_ns(msg) == STAMP_NS and msg.status[0].name == 'riss'
