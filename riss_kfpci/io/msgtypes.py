"""
ROS message type names and the constants of their definitions, for the io modules and the node.

Type names in the ROS 2 form ``pkg/msg/Type`` (``normalize_msgtype`` turns the ROS 1 form
``pkg/Type`` into it); the NavSatFix and NavSatStatus constants; the REP-105 frames of the
outputs.
"""

IMU = 'sensor_msgs/msg/Imu'
NAV_SAT_FIX = 'sensor_msgs/msg/NavSatFix'
ODOMETRY = 'nav_msgs/msg/Odometry'
TWIST_STAMPED = 'geometry_msgs/msg/TwistStamped'
TWIST_WITH_COVARIANCE_STAMPED = 'geometry_msgs/msg/TwistWithCovarianceStamped'
TEMPERATURE = 'sensor_msgs/msg/Temperature'

# The node's speed_msg_type and gps_vel_msg_type parameters: short name -> type.
SPEED_MSG_TYPES = {'TwistStamped': TWIST_STAMPED,
                   'TwistWithCovarianceStamped': TWIST_WITH_COVARIANCE_STAMPED,
                   'Odometry': ODOMETRY}
GPS_VEL_MSG_TYPES = {'TwistWithCovarianceStamped': TWIST_WITH_COVARIANCE_STAMPED,
                     'TwistStamped': TWIST_STAMPED}

# sensor_msgs/NavSatFix and NavSatStatus constants.
COVARIANCE_TYPE_UNKNOWN = 0
COVARIANCE_TYPE_APPROXIMATED = 1
COVARIANCE_TYPE_DIAGONAL_KNOWN = 2
STATUS_FIX = 0
SERVICE_GPS = 1

MAP_FRAME = 'map'
BASE_FRAME = 'base_link'


def normalize_msgtype(msgtype: str) -> str:
    """'sensor_msgs/Imu' or 'sensor_msgs/msg/Imu' -> 'sensor_msgs/msg/Imu'."""
    parts = msgtype.split('/')
    if len(parts) == 2:
        return f'{parts[0]}/msg/{parts[1]}'
    return msgtype
