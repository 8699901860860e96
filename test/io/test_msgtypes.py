"""Tests of the message type names: the ROS 1 form of a name becomes the ROS 2 form."""

from riss_kfpci.io.msgtypes import IMU, normalize_msgtype


def test_ros1_type_names_become_ros2_names():
    assert normalize_msgtype('sensor_msgs/Imu') == IMU == 'sensor_msgs/msg/Imu'
    assert normalize_msgtype(IMU) == IMU
