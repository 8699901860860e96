"""
riss_kfpci_play: publish a bag's messages on their topics with the original timing.

A stand-in for ``ros2 bag play``, which the PyPI ROS wheels lack. Reads rosbag2 (MCAP, sqlite3)
and ROS 1 bags with rosbags and publishes the serialized CDR directly (no deserialization when
the bag's message definition has the installed wire format; ROS 1 and differing definitions
are migrated). Timing follows the bag's log time scaled by ``--rate``; ``--clock`` publishes the
bag time on ``/clock`` for nodes with ``use_sim_time``; ``--drop`` withholds messages of a
topic in windows, to simulate GPS outages live.
"""

import argparse
from dataclasses import dataclass, field
import logging
from pathlib import Path
import sys
import time
from typing import Callable, Iterator, Sequence

from builtin_interfaces.msg import Time
from rclpy.duration import Duration
from rclpy.node import Node
from rosbags.convert.converter import is_same_wireformat, migrate_bytes
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores
from rosgraph_msgs.msg import Clock

from riss_kfpci.core.config import ConfigError
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.io.bags import BagError, verify_bag
from riss_kfpci.io.params import load_parameters, node_topics
from riss_kfpci.ros.runtime import (
    EXIT_ERROR,
    message_type,
    MessageTypeError,
    reliable_qos,
    ros_session,
    RosArgumentsError,
    split_ros_args,
    StopRequest,
)

LOG = logging.getLogger('riss_kfpci_play')
QUEUE_DEPTH = 10000
MAX_SLEEP_S = 0.05
DEFAULT_CLOCK_HZ = 40.0


class PlayerError(RuntimeError):
    """The bag cannot be opened or does not hold what was asked for."""


@dataclass(frozen=True)
class DropWindow:
    """Messages of ``topic`` in [start_s, start_s + duration_s) after the bag's first message."""

    topic: str
    start_s: float
    duration_s: float

    def contains(self, topic: str, offset_ns: int) -> bool:
        start_ns = round(self.start_s * NS_PER_S)
        return (topic == self.topic
                and start_ns <= offset_ns < start_ns + round(self.duration_s * NS_PER_S))


def parse_drop(text: str) -> DropWindow:
    """Parse ``TOPIC:START_S:DURATION_S`` (argparse type)."""
    topic, sep1, rest = text.rpartition(':')
    topic, sep2, start = topic.rpartition(':')
    try:
        start_s, duration_s = float(start), float(rest)
    except ValueError:
        start_s = duration_s = float('nan')
    if not (sep1 and sep2 and topic and start_s >= 0.0 and duration_s > 0.0):
        raise argparse.ArgumentTypeError(
            f'expected TOPIC:START_S:DURATION_S with START_S >= 0 and DURATION_S > 0, '
            f'got {text!r}')
    return DropWindow(topic, start_s, duration_s)


@dataclass
class TopicPlan:
    """How one bag topic is published."""

    topic: str
    msgtype: str
    to_cdr: Callable[[bytes], bytes]
    connections: list = field(default_factory=list)
    published: int = 0
    dropped: int = 0


def _cdr_converter(reader: AnyReader, target, msgtype: str) -> Callable[[bytes], bytes]:
    """Bag bytes -> CDR bytes of the installed definition of ``msgtype``."""
    if msgtype not in target.fielddefs:
        if not reader.is2:
            raise MessageTypeError(f'{msgtype}: unknown ROS 2 definition for a ROS 1 message')
        return bytes
    if is_same_wireformat(reader.typestore, target, msgtype, msgtype):
        if reader.is2:
            return bytes
        return lambda raw: bytes(target.ros1_to_cdr(raw, msgtype))
    cache: dict = {}

    def migrate(raw: bytes) -> bytes:
        return bytes(migrate_bytes(reader.typestore, target, msgtype, msgtype, cache, raw,
                                   src_is2=reader.is2, dst_is2=True))
    return migrate


def open_bag(path: Path) -> AnyReader:
    """
    Open a rosbag2 directory, an MCAP/db3 file or a ROS 1 ``.bag``, with a clear error.

    MCAP files are checked first (``io.bags.verify_bag``): a damaged bag is refused.
    """
    if not path.exists():
        raise PlayerError(f'bag {str(path)!r} does not exist')
    try:
        verify_bag(path)
    except BagError as err:
        raise PlayerError(str(err)) from None
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY))
        reader.open()
    except Exception as err:  # rosbags raises several unrelated types for unreadable bags
        raise PlayerError(f'cannot read bag {str(path)!r}: {err}') from None
    return reader


def params_topics(params: Path | None, reader: AnyReader) -> list[str]:
    """The bag's topics that a node parameter file names as inputs, and /reference/*."""
    if params is None:
        return []
    try:
        inputs, _ = node_topics(load_parameters(params).node)
    except ConfigError as err:
        raise PlayerError(str(err)) from None
    selected = [t for t in reader.topics if t in inputs or t.startswith('/reference/')]
    if not selected:
        raise PlayerError(f'the bag has none of the inputs {", ".join(inputs)} of {params}')
    return selected


def plan_topics(reader: AnyReader, topics: Sequence[str]) -> dict[str, TopicPlan]:
    """Select the bag topics to play (all when ``topics`` is empty) and their converters."""
    available = {}
    for connection in reader.connections:
        available.setdefault(connection.topic, []).append(connection)
    missing = sorted(set(topics) - set(available))
    if missing:
        listing = ', '.join(f'{t} ({c[0].msgtype})' for t, c in sorted(available.items()))
        raise PlayerError(f'topic(s) not in the bag: {", ".join(missing)}; '
                          f'the bag has: {listing or "no topics"}')
    target = get_typestore(Stores.ROS2_JAZZY)
    plans = {}
    for topic, connections in sorted(available.items()):
        if topics and topic not in topics:
            continue
        msgtype = connections[0].msgtype
        try:
            message_type(msgtype)
            plans[topic] = TopicPlan(topic, msgtype, _cdr_converter(reader, target, msgtype),
                                     connections)
        except MessageTypeError as err:
            LOG.warning('skipping %s: %s', topic, err)
    if not plans:
        raise PlayerError('nothing to play: no playable topics selected')
    return plans


def _read_messages(reader: AnyReader, connections: list) -> Iterator[tuple]:
    """The reader's messages; PlayerError when the bag turns out damaged on the way."""
    count = 0
    try:
        for message in reader.messages(connections=connections):
            yield message
            count += 1
    except (GeneratorExit, KeyboardInterrupt):
        raise
    except Exception as err:  # zstd, checksum, truncation: rosbags raises several types
        raise PlayerError(f'cannot read the bag after {count} messages (damaged?): '
                          f'{type(err).__name__}: {err}') from None


class BagPlayer:
    """Publishes the planned topics of an open bag from a node, paced by a wall clock."""

    def __init__(self, node: Node, reader: AnyReader, plans: dict[str, TopicPlan],
                 rate: float = 1.0, clock_hz: float | None = None,
                 drops: Sequence[DropWindow] = ()) -> None:
        self._reader = reader
        self._plans = plans
        self._rate = rate
        self._clock_period_s = 1.0 / clock_hz if clock_hz else None
        self._drops = tuple(drops)
        self._publishers = {
            topic: node.create_publisher(message_type(plan.msgtype), topic,
                                         reliable_qos(QUEUE_DEPTH))
            for topic, plan in plans.items()}
        self._clock_pub = (node.create_publisher(Clock, '/clock', reliable_qos(10))
                           if clock_hz else None)
        self._first_ns: int | None = None
        self._start_wall = self._next_clock_wall = 0.0

    def wait_for_subscribers(self, count: int, timeout_s: float, stop: StopRequest) -> bool:
        """Wait until every played topic has ``count`` subscribers; False on timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            lacking = [topic for topic, publisher in self._publishers.items()
                       if publisher.get_subscription_count() < count]
            if not lacking:
                return True
            if time.monotonic() >= deadline or stop.wait(MAX_SLEEP_S):
                LOG.warning('playing without %d subscriber(s) on: %s', count,
                            ', '.join(lacking))
                return False

    def _publish_clock(self, stamp_ns: int) -> None:
        sec, nanosec = divmod(stamp_ns, NS_PER_S)
        self._clock_pub.publish(Clock(clock=Time(sec=sec, nanosec=nanosec)))

    def _bag_ns_at(self, wall: float) -> int:
        """Return the bag time being played at monotonic wall time ``wall``."""
        return self._first_ns + round((wall - self._start_wall) * self._rate * NS_PER_S)

    def _sleep_until(self, due_wall: float, stop: StopRequest) -> None:
        """Sleep until ``due_wall`` (monotonic s), ticking /clock on the way."""
        while not stop.requested:
            now = time.monotonic()
            if self._clock_pub is not None and now >= self._next_clock_wall:
                self._publish_clock(self._bag_ns_at(min(now, due_wall)))
                self._next_clock_wall = max(self._next_clock_wall + self._clock_period_s, now)
            if now >= due_wall:
                return
            wake = due_wall if self._clock_pub is None else min(due_wall, self._next_clock_wall)
            stop.wait(min(MAX_SLEEP_S, max(0.0, wake - now)))

    def play(self, stop: StopRequest, ack_timeout_s: float = 0.0) -> float:
        """
        Publish everything (or until stopped); returns the wall time taken (s).

        :param ack_timeout_s: then wait up to this long for reliable subscribers to acknowledge
            the last messages.
        """
        connections = [c for plan in self._plans.values() for c in plan.connections]
        bag_start_ns = self._reader.start_time
        self._first_ns = last_ns = None
        self._start_wall = time.monotonic()
        for connection, stamp_ns, raw in _read_messages(self._reader, connections):
            if stop.requested:
                break
            if self._first_ns is None:
                self._first_ns = stamp_ns
                self._start_wall = self._next_clock_wall = time.monotonic()
            self._sleep_until(
                self._start_wall + (stamp_ns - self._first_ns) / (self._rate * NS_PER_S), stop)
            plan = self._plans[connection.topic]
            if any(w.contains(plan.topic, stamp_ns - bag_start_ns) for w in self._drops):
                plan.dropped += 1
                continue
            self._publishers[plan.topic].publish(plan.to_cdr(raw))
            plan.published += 1
            last_ns = stamp_ns
        if self._clock_pub is not None and last_ns is not None and not stop.requested:
            self._publish_clock(last_ns)
        wall_s = time.monotonic() - self._start_wall
        deadline = time.monotonic() + ack_timeout_s
        for publisher in self._publishers.values():
            remaining_s = deadline - time.monotonic()
            if remaining_s <= 0.0 or not publisher.wait_for_all_acked(
                    Duration(nanoseconds=round(remaining_s * NS_PER_S))):
                break
        return wall_s


def build_parser() -> argparse.ArgumentParser:
    """Build the command-line interface."""
    parser = argparse.ArgumentParser(
        prog='riss_kfpci_play',
        description='Publish the messages of a rosbag2 (MCAP/sqlite3) or ROS 1 bag on their '
                    'topics with their original timing (log time) scaled by --rate. '
                    'ROS arguments go after --ros-args (e.g. topic remapping with -r).',
        epilog='example: riss_kfpci_play bags/sim_urban --rate 5 --clock '
               '--drop /gps/fix:120:60 --drop /gps/vel:120:60')
    parser.add_argument('bag', type=Path, help='bag directory, .mcap/.db3 file or ROS 1 .bag')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='playback speed factor (default 1.0)')
    parser.add_argument('--clock', type=float, nargs='?', const=DEFAULT_CLOCK_HZ, default=None,
                        metavar='HZ', help='publish the bag time on /clock at HZ wall-clock '
                        f'ticks per second (default {DEFAULT_CLOCK_HZ:g} when given)')
    parser.add_argument('--topics', nargs='+', default=[], metavar='TOPIC',
                        help='play only these topics (default: all)')
    parser.add_argument('--params', type=Path, default=None, metavar='FILE',
                        help="the node's parameter file: without --topics, play the inputs it "
                             'names (and /reference/*) that the bag has')
    parser.add_argument('--drop', type=parse_drop, action='append', default=[],
                        metavar='TOPIC:START_S:DURATION_S',
                        help='leave out messages of TOPIC from START_S for DURATION_S seconds '
                             "after the bag's first message; repeatable")
    parser.add_argument('--wait-for-subscribers', type=int, default=0, metavar='N',
                        help='before playing, wait until every played topic has N subscribers')
    parser.add_argument('--wait-timeout', type=float, default=30.0, metavar='S',
                        help='give up waiting for subscribers after S seconds and play anyway '
                             '(default 30)')
    parser.add_argument('--start-delay', type=float, default=0.0, metavar='S',
                        help='wall-clock seconds to wait before the first message (default 0)')
    parser.add_argument('--wait-for-acks', type=float, default=1.0, metavar='S',
                        help='at the end, wait up to S seconds for reliable subscribers to '
                             'acknowledge the last messages (default 1)')
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``riss_kfpci_play``: exit status 0, or 2 with one line on an error."""
    logging.basicConfig(level=logging.INFO, format='[%(name)s] %(levelname)s: %(message)s')
    try:
        own_args, ros_argv = split_ros_args(argv)
    except RosArgumentsError as err:
        sys.stderr.write(f'riss_kfpci_play: error: {err}\n')
        return EXIT_ERROR
    parser = build_parser()
    args = parser.parse_args(own_args)
    if not args.rate > 0.0:
        parser.error('--rate must be > 0')
    if args.clock is not None and not args.clock > 0.0:
        parser.error('--clock HZ must be > 0')
    try:
        reader = open_bag(args.bag)
    except PlayerError as err:
        parser.exit(EXIT_ERROR, f'riss_kfpci_play: error: {err}\n')
    try:
        topics = args.topics or params_topics(args.params, reader)
        plans = plan_topics(reader, topics)
        unknown_drops = sorted({w.topic for w in args.drop} - set(plans))
        if unknown_drops:
            raise PlayerError(f'--drop topic(s) not played: {", ".join(unknown_drops)}')
        with ros_session(ros_argv) as stop:
            node = Node('riss_kfpci_play')
            try:
                player = BagPlayer(node, reader, plans, args.rate, args.clock, args.drop)
                if args.wait_for_subscribers > 0:
                    player.wait_for_subscribers(args.wait_for_subscribers, args.wait_timeout,
                                                stop)
                if args.start_delay > 0.0:
                    stop.wait(args.start_delay)
                wall_s = player.play(stop, args.wait_for_acks)
            finally:
                node.destroy_node()
        for plan in plans.values():
            LOG.info('%s: published %d, dropped %d', plan.topic, plan.published, plan.dropped)
        LOG.info('played %d messages in %.2f s%s', sum(p.published for p in plans.values()),
                 wall_s, f' (stopped by {stop.signal_name})' if stop.requested else '')
    except PlayerError as err:
        parser.exit(EXIT_ERROR, f'riss_kfpci_play: error: {err}\n')
    finally:
        reader.close()
    return 0


if __name__ == '__main__':
    sys.exit(main())
