"""
Launch riss_kfpci_node beside a typical driver stack (a ROS 2 install with launch and launch_ros).

::

    ros2 launch riss_kfpci riss_kfpci.launch.py [params_file:=FILE] [namespace:=car1]
        [use_sim_time:=true]

The default parameters are ``params/typical_stack.yaml``: a ublox_gps or nmea_navsat_driver GPS
(``fix``, ``fix_velocity``), an IMU driver (``imu/data``), wheel odometry (``odom``,
nav_msgs/Odometry, publishing odom -> base_link), and TF map -> odom from the node. Topic names
are relative: ``namespace`` moves them all.
"""

from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    """The node with its parameter file, namespace and sim-time switch as launch arguments."""
    default_params = PathJoinSubstitution(
        [FindPackageShare('riss_kfpci'), 'params', 'typical_stack.yaml'])
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='riss_kfpci_node parameter file (ROS form)'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the node and its relative topics'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='true when playing a bag with /clock'),
        Node(package='riss_kfpci', executable='riss_kfpci_node', name='riss_kfpci_node',
             namespace=LaunchConfiguration('namespace'), output='screen',
             parameters=[LaunchConfiguration('params_file'),
                         {'use_sim_time': LaunchConfiguration('use_sim_time')}]),
    ])
