"""
riss_kfpci_record: write what arrives on some topics into an MCAP bag until stopped.

A stand-in for ``ros2 bag record``, which the PyPI ROS wheels lack. Each topic is subscribed
(raw, no deserialization) as soon as a publisher appears in the graph, with its type taken from
the graph and a reliability matching the publishers. Messages are written with their receive
time on the node clock (sim time with ``use_sim_time``) until SIGINT/SIGTERM or ``--duration``.
"""

import argparse
import logging
from pathlib import Path
import sys
import time
from typing import Sequence

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

from riss_kfpci.core.config import ConfigError
from riss_kfpci.io.params import load_parameters, node_topics
from riss_kfpci.ros.runtime import (
    message_type,
    MessageTypeError,
    reliable_qos,
    ros_session,
    sensor_qos,
    spin_until_stopped,
    split_ros_args,
)

LOG = logging.getLogger('riss_kfpci_record')
QUEUE_DEPTH = 1000
DISCOVERY_PERIOD_S = 0.1


class RecorderNode(Node):
    """Subscribes to topics once they are published and writes their raw CDR to a bag."""

    def __init__(self, writer: Writer, topics: Sequence[str]) -> None:
        super().__init__('riss_kfpci_record')
        self._writer = writer
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._pending = list(dict.fromkeys(topics))
        self._raw_subscriptions = []
        self.counts: dict[str, int] = {}
        self._discover()
        self._timer = self.create_timer(DISCOVERY_PERIOD_S, self._discover)

    def _discover(self) -> None:
        """Subscribe to every pending topic that now has a publisher."""
        if not self._pending:
            return
        graph = dict(self.get_topic_names_and_types())
        for topic in list(self._pending):
            publishers = self.get_publishers_info_by_topic(topic)
            if topic not in graph or not publishers:
                continue
            self._pending.remove(topic)
            msgtype = graph[topic][0]
            if len(graph[topic]) > 1:
                self.get_logger().warning(f'{topic} has several types {graph[topic]}; '
                                          f'recording {msgtype}')
            try:
                self._subscribe(topic, msgtype, publishers)
            except (MessageTypeError, KeyError) as err:
                self.get_logger().error(f'cannot record {topic} ({msgtype}): {err}')

    def _subscribe(self, topic: str, msgtype: str, publishers) -> None:
        if msgtype not in self._typestore.fielddefs:
            raise KeyError(f'no message definition for {msgtype} in the Jazzy typestore')
        msg_class = message_type(msgtype)
        best_effort = any(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                          for p in publishers)
        qos = sensor_qos(QUEUE_DEPTH) if best_effort else reliable_qos(QUEUE_DEPTH)
        if all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publishers):
            qos.durability = DurabilityPolicy.TRANSIENT_LOCAL  # latched topics (e.g. /tf_static)
        connection = self._writer.add_connection(topic, msgtype, typestore=self._typestore)
        self.counts[topic] = 0

        def write(raw: bytes) -> None:
            self._writer.write(connection, self.get_clock().now().nanoseconds, raw)
            self.counts[topic] += 1

        self._raw_subscriptions.append(
            self.create_subscription(msg_class, topic, write, qos, raw=True))
        self.get_logger().info(f'recording {topic} ({msgtype}, '
                               f'{"best effort" if best_effort else "reliable"})')


def build_parser() -> argparse.ArgumentParser:
    """Build the command-line interface."""
    parser = argparse.ArgumentParser(
        prog='riss_kfpci_record',
        description='Record topics into a rosbag2 MCAP bag until SIGINT/SIGTERM or --duration. '
                    'Topic types are taken from the ROS graph; a topic is subscribed as soon '
                    'as a publisher appears. ROS arguments go after --ros-args.',
        epilog='example: riss_kfpci_record out_bag /riss_kfpci/odometry /diagnostics '
               '--duration 60')
    parser.add_argument('out_bag', type=Path, help='output bag directory (must not exist)')
    parser.add_argument('topics', nargs='*', metavar='TOPIC', help='topics to record')
    parser.add_argument('--params', type=Path, default=None, metavar='FILE',
                        help="the node's parameter file: record its inputs and outputs too")
    parser.add_argument('--duration', type=float, default=None, metavar='S',
                        help='stop after S wall-clock seconds (default: until stopped)')
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``riss_kfpci_record``."""
    logging.basicConfig(level=logging.INFO, format='[%(name)s] %(levelname)s: %(message)s')
    own_args, ros_argv = split_ros_args(argv)
    parser = build_parser()
    args = parser.parse_args(own_args)
    if args.duration is not None and not args.duration > 0.0:
        parser.error('--duration must be > 0')
    if args.out_bag.exists():
        parser.exit(1, f'riss_kfpci_record: error: {str(args.out_bag)!r} exists already; '
                       'refusing to overwrite it\n')
    topics = [t if t.startswith('/') else f'/{t}' for t in args.topics]
    if args.params is not None:
        try:
            inputs, outputs = node_topics(load_parameters(args.params).node)
        except ConfigError as err:
            parser.exit(1, f'riss_kfpci_record: error: {err}\n')
        topics = list(dict.fromkeys(topics + inputs + outputs))
    if not topics:
        parser.error('name the topics to record, or --params')
    writer = Writer(args.out_bag, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        with ros_session(ros_argv) as stop:
            node = RecorderNode(writer, topics)
            deadline = None if args.duration is None else time.monotonic() + args.duration
            try:
                spin_until_stopped(
                    node, stop, None if deadline is None else lambda: time.monotonic() >= deadline)
            finally:
                node.destroy_node()
    finally:
        writer.close()
    for topic in topics:
        LOG.info('%s: %s', topic, node.counts.get(topic, 'never published'))
    LOG.info('wrote %s', args.out_bag)
    return 0


if __name__ == '__main__':
    sys.exit(main())
