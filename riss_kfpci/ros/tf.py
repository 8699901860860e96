"""
TF for the node, where tf2_ros is importable (a ROS install; the PyPI wheels have none).

``TfBridge`` broadcasts the solution (``frame_id -> child_frame_id``, or ``frame_id ->
odom_frame_id`` for a stack whose wheel odometry publishes ``odom -> base_link``: then
T_map_odom = T_map_base T_odom_base^-1) and looks up static transforms such as the IMU mount
(``base_link <- imu``). ``tf2_ros_available`` says whether it can be made.
"""

import importlib.util
import math
from typing import Any

from geometry_msgs.msg import TransformStamped
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.time import Time

from riss_kfpci.core.constants import NS_PER_S

Quaternion = tuple[float, float, float, float]  # (x, y, z, w)
Vector = tuple[float, float, float]


def tf2_ros_available() -> bool:
    """Whether tf2_ros can be imported (without importing it)."""
    return importlib.util.find_spec('tf2_ros') is not None


def quaternion_multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    """The Hamilton product a b (rotation b, then a)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def rotate(q: Quaternion, v: Vector) -> Vector:
    """The vector v rotated by the unit quaternion q."""
    x, y, z, _ = quaternion_multiply(quaternion_multiply(q, (v[0], v[1], v[2], 0.0)),
                                     (-q[0], -q[1], -q[2], q[3]))
    return x, y, z


def compose_inverse(parent: tuple[Vector, Quaternion],
                    child: tuple[Vector, Quaternion]) -> tuple[Vector, Quaternion]:
    """T_a_c = T_a_b T_c_b^-1 from T_a_b (parent) and T_c_b (child), as (translation, rotation)."""
    (tp, qp), (tc, qc) = parent, child
    qc_inverse = (-qc[0], -qc[1], -qc[2], qc[3])
    q = quaternion_multiply(qp, qc_inverse)
    moved = rotate(q, tc)
    return (tp[0] - moved[0], tp[1] - moved[1], tp[2] - moved[2]), q


class TfBridge:
    """A TF buffer, listener and broadcaster of the node (tf2_ros must be importable)."""

    def __init__(self, node: Node) -> None:
        import tf2_ros  # a ROS install only
        self._node = node
        self._tf2 = tf2_ros
        self._buffer = tf2_ros.Buffer()
        self._listener = tf2_ros.TransformListener(self._buffer, node)
        self._broadcaster = tf2_ros.TransformBroadcaster(node)

    def lookup(self, target: str, source: str, stamp_ns: int | None = None
               ) -> tuple[Vector, Quaternion] | None:
        """T_target_source at ``stamp_ns`` (None: the latest), or None when TF cannot tell."""
        when = Time() if stamp_ns is None else Time(nanoseconds=stamp_ns)
        try:
            transform = self._buffer.lookup_transform(target, source, when, Duration())
        except (self._tf2.LookupException, self._tf2.ConnectivityException,
                self._tf2.ExtrapolationException):
            if stamp_ns is None:
                return None
            return self.lookup(target, source)  # the latest, when the stamp is not there yet
        t, r = transform.transform.translation, transform.transform.rotation
        return (t.x, t.y, t.z), (r.x, r.y, r.z, r.w)

    def send(self, stamp_ns: int, parent: str, child: str, translation: Vector,
             rotation: Quaternion) -> None:
        """Broadcast T_parent_child."""
        message = TransformStamped()
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp_ns, NS_PER_S)
        message.header.frame_id = parent
        message.child_frame_id = child
        t, r = message.transform.translation, message.transform.rotation
        t.x, t.y, t.z = translation
        r.x, r.y, r.z, r.w = rotation
        self._broadcaster.sendTransform(message)

    def send_pose(self, stamp_ns: int, frames: dict[str, Any], east_m: float, north_m: float,
                  up_m: float, yaw_rad: float) -> bool:
        """
        Broadcast the solution's pose; False when map -> odom waits for odom -> base_link.

        :param frames: the node's ``frame_id``, ``child_frame_id`` and ``odom_frame_id``.
        """
        rotation = (0.0, 0.0, math.sin(0.5 * yaw_rad), math.cos(0.5 * yaw_rad))
        pose = ((east_m, north_m, up_m), rotation)
        odom = frames.get('odom_frame_id')
        if not odom:
            self.send(stamp_ns, frames['frame_id'], frames['child_frame_id'], *pose)
            return True
        odom_base = self.lookup(odom, frames['child_frame_id'], stamp_ns)
        if odom_base is None:
            return False
        self.send(stamp_ns, frames['frame_id'], odom, *compose_inverse(pose, odom_base))
        return True
