"""Fixtures of the io tests: a message built from a spec by each of the message libraries."""

import pytest
from rosbags.typesys import get_typestore, Stores

from riss_kfpci.io.messages import build_message, rosbags_factory
from riss_kfpci.ros.runtime import message_type

FACTORIES = {
    'rosbags_ros2': rosbags_factory(get_typestore(Stores.ROS2_JAZZY)),
    'rosbags_ros1': rosbags_factory(get_typestore(Stores.ROS1_NOETIC)),
    'rclpy': lambda msgtype, values: message_type(msgtype)(**values),
}


@pytest.fixture(params=sorted(FACTORIES))
def build(request):
    """Build a message from a spec with one of the three message libraries."""
    factory = FACTORIES[request.param]
    return lambda spec: build_message(spec, factory)


@pytest.fixture
def build_rclpy():
    """Build an rclpy message from a spec."""
    return lambda spec: build_message(spec, FACTORIES['rclpy'])
