"""
riss_kfpci_record: record topics into an MCAP bag that survives kill -9 and a full disk.

A stand-in for ``ros2 bag record``, which the PyPI ROS wheels lack. Each topic is subscribed
(raw, no deserialization) as soon as a publisher appears in the graph, with its type taken from
the graph and a reliability matching the publishers. Messages are written with their receive
time on the node clock (sim time with ``use_sim_time``) until SIGINT/SIGTERM or ``--duration``.

The bag is split as ros2 bag splits, so that it is readable at every moment: the callbacks hand
the messages to a writer thread, which closes a complete MCAP file (summary, footer, checksums)
every ``--flush-period`` (1 s) and rewrites metadata.yaml atomically (temporary file, fsync,
rename) to list it; every ``--split-duration`` (60 s) the closed parts are merged, chunk by chunk,
into one segment file (under a temporary name until listed; then the parts are removed). So
metadata.yaml lists complete files only: after SIGKILL the bag opens with rosbags and holds what
was received up to the last flush, about a second before; on a full disk (or any write error)
the recording stops with one line and exit status 2, and every file listed stays readable.
"""

import argparse
from dataclasses import dataclass, field
import errno
import logging
import os
from pathlib import Path
import queue
import sys
import threading
import time
from typing import Sequence

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from rclpy.validate_full_topic_name import validate_full_topic_name
from rosbags.typesys import get_typestore, Stores
import yaml

from riss_kfpci.core.config import ConfigError
from riss_kfpci.io.atomic import fsync_path, replace_file
from riss_kfpci.io.mcap_files import McapContents, McapFileWriter
from riss_kfpci.io.params import load_parameters, node_topics
from riss_kfpci.ros.runtime import (
    EXIT_ERROR,
    message_type,
    MessageTypeError,
    reliable_qos,
    ros_session,
    RosArgumentsError,
    sensor_qos,
    spin_until_stopped,
    split_ros_args,
    StopRequest,
)

LOG = logging.getLogger('riss_kfpci_record')
QUEUE_DEPTH = 1000
DISCOVERY_PERIOD_S = 0.1
FLUSH_PERIOD_S = 1.0
SPLIT_DURATION_S = 60.0
NO_QOS = '[]'  # the offered QoS profiles are not recorded


class RecordingError(RuntimeError):
    """The recording cannot go on (a write failed); the message is one line."""


@dataclass(frozen=True)
class TopicEntry:
    """A recorded topic: its channel id in every file is its index in the list plus one."""

    topic: str
    msgtype: str
    definition: str
    digest: str


@dataclass
class ListedFile:
    """A complete file of the bag, as metadata.yaml lists it."""

    contents: McapContents

    @property
    def name(self) -> str:
        return self.contents.path.name


@dataclass
class SegmentedBag:
    """
    The bag folder: complete MCAP files listed in metadata.yaml, the open part, its merging.

    Called from one thread (the writer thread). Raises OSError from the file system.
    """

    path: Path
    split_duration_s: float = SPLIT_DURATION_S
    topics: list[TopicEntry] = field(default_factory=list)
    segments: list[ListedFile] = field(default_factory=list)   # merged
    parts: list[ListedFile] = field(default_factory=list)      # closed, not merged yet
    _open: McapFileWriter | None = None
    _segment_started: float = field(default_factory=time.monotonic)

    def __post_init__(self) -> None:
        self.path.mkdir()
        self.write_metadata()

    def add_topic(self, entry: TopicEntry) -> int:
        """Register a topic (from now on in every file); its channel id."""
        self.topics.append(entry)
        if self._open is not None:
            self._register(self._open, entry)
        return len(self.topics)

    def _register(self, file: McapFileWriter, entry: TopicEntry) -> None:
        schema_id = file.add_schema(entry.msgtype, 'ros2msg', entry.definition)
        file.add_channel(entry.topic, schema_id, NO_QOS)

    def _new_file(self, name: str) -> McapFileWriter:
        file = McapFileWriter(self.path / name, compress=False)
        for entry in self.topics:
            self._register(file, entry)
        return file

    def write(self, channel_id: int, time_ns: int, data: bytes) -> None:
        """Add a message to the open part."""
        if self._open is None:
            self._open = self._new_file(f'{self.path.name}_{len(self.segments)}.'
                                        f'{len(self.parts)}.mcap')
        self._open.write(channel_id, time_ns, data)

    def flush(self) -> None:
        """Close the open part (if it holds messages) and list it."""
        file, self._open = self._open, None
        if file is None:
            return
        try:
            contents = file.finish()
            fsync_path(contents.path)
        except BaseException:
            file.abort()
            file.path.unlink(missing_ok=True)
            raise
        self.parts.append(ListedFile(contents))
        self.write_metadata()

    def merge_due(self, now: float) -> bool:
        return bool(self.parts) and now - self._segment_started >= self.split_duration_s

    def merge(self) -> None:
        """Merge the closed parts into one segment file; list it instead of them."""
        self.flush()
        self._segment_started = time.monotonic()
        if len(self.parts) < 2:
            self.segments += self.parts  # one part is a segment already
            self.parts = []
            return
        name = f'{self.path.name}_{len(self.segments)}.mcap'
        staging = self.path / f'.{name}.partial'
        staging.unlink(missing_ok=True)
        file = McapFileWriter(staging, compress=False)
        try:
            for entry in self.topics:
                self._register(file, entry)
            for part in self.parts:
                file.copy_chunks(part.contents)
            contents = file.finish()
            fsync_path(staging)
            os.replace(staging, self.path / name)
        except BaseException:
            file.abort()
            staging.unlink(missing_ok=True)
            raise
        merged, self.parts = self.parts, []
        self.segments.append(ListedFile(McapContents(
            self.path / name, contents.chunks, contents.channel_counts, contents.message_count,
            contents.start_ns, contents.end_ns)))
        self.write_metadata()
        for part in merged:
            part.contents.path.unlink(missing_ok=True)

    def abandon_open_part(self) -> None:
        """After a write error: drop the open part (never listed) to free its space."""
        file, self._open = self._open, None
        if file is not None:
            file.abort()
            file.path.unlink(missing_ok=True)

    @property
    def listed(self) -> list[ListedFile]:
        return self.segments + self.parts

    def message_counts(self) -> dict[str, int]:
        """Messages listed per topic."""
        counts = dict.fromkeys((t.topic for t in self.topics), 0)
        for listed in self.listed:
            for channel_id, count in listed.contents.channel_counts.items():
                counts[self.topics[channel_id - 1].topic] += count
        return counts

    def write_metadata(self) -> None:
        """Rewrite metadata.yaml (atomically) to list the complete files."""
        files = [f.contents for f in self.listed if f.contents.message_count]
        count = sum(f.message_count for f in files)
        start_ns = min((f.start_ns for f in files), default=0)
        end_ns = max((f.end_ns for f in files), default=0)
        counts = self.message_counts()
        info = {
            'version': 9, 'storage_identifier': 'mcap',
            'relative_file_paths': [f.path.name for f in files],
            'duration': {'nanoseconds': end_ns - start_ns},
            'starting_time': {'nanoseconds_since_epoch': start_ns},
            'message_count': count,
            'topics_with_message_count': [
                {'topic_metadata': {'name': t.topic, 'type': t.msgtype,
                                    'serialization_format': 'cdr',
                                    'offered_qos_profiles': [],
                                    'type_description_hash': t.digest},
                 'message_count': counts[t.topic]} for t in self.topics],
            'compression_format': '', 'compression_mode': '',
            'files': [{'path': f.path.name,
                       'starting_time': {'nanoseconds_since_epoch': f.start_ns},
                       'duration': {'nanoseconds': f.end_ns - f.start_ns},
                       'message_count': f.message_count} for f in files],
            'custom_data': None, 'ros_distro': 'jazzy'}
        text = yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False)
        replace_file(self.path / 'metadata.yaml', text.encode())


class BagWriterThread(threading.Thread):
    """
    Writes what the callbacks queue into the bag; closes a part every flush period.

    Queue items: a TopicEntry (a new topic), (channel id, receive time ns, CDR bytes), or None
    (the end: everything is flushed and merged). A write error stops the thread, keeps it in
    ``error`` and requests the stop of the process.
    """

    def __init__(self, bag: SegmentedBag, flush_period_s: float, stop: StopRequest) -> None:
        super().__init__(name='riss_kfpci_record writer', daemon=True)
        self.bag = bag
        self.flush_period_s = flush_period_s
        self.stop = stop
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        self.error: OSError | None = None

    def run(self) -> None:
        bag, get = self.bag, self.queue.get
        next_flush = time.monotonic() + self.flush_period_s
        try:
            while True:
                try:
                    item = get(timeout=max(0.0, next_flush - time.monotonic()))
                except queue.Empty:
                    item = ()
                if item is None:
                    break
                if isinstance(item, TopicEntry):
                    bag.add_topic(item)
                elif item:
                    bag.write(*item)
                now = time.monotonic()
                if now >= next_flush:
                    if bag.merge_due(now):
                        bag.merge()
                    else:
                        bag.flush()
                    next_flush = now + self.flush_period_s
            bag.merge()
        except OSError as err:
            self.error = err
            bag.abandon_open_part()
            self.stop.event.set()

    def finish(self) -> None:
        """Write what is queued, close and merge; wait for it."""
        self.queue.put(None)
        self.join()


class RecorderNode(Node):
    """Subscribes to topics once they are published and queues their raw CDR for the writer."""

    def __init__(self, sink: queue.SimpleQueue, topics: Sequence[str]) -> None:
        super().__init__('riss_kfpci_record')
        self._sink = sink
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._pending = list(dict.fromkeys(topics))
        self._raw_subscriptions: list = []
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
        definition, _ = self._typestore.generate_msgdef(msgtype, ros_version=2)
        self.counts[topic] = 0
        channel_id = len(self.counts)
        self._sink.put(TopicEntry(topic, msgtype, definition,
                                  self._typestore.hash_rihs01(msgtype)))
        clock, put, counts = self.get_clock(), self._sink.put, self.counts

        def record(raw: bytes) -> None:
            put((channel_id, clock.now().nanoseconds, raw))
            counts[topic] += 1

        self._raw_subscriptions.append(
            self.create_subscription(msg_class, topic, record, qos, raw=True))
        self.get_logger().info(f'recording {topic} ({msgtype}, '
                               f'{"best effort" if best_effort else "reliable"})')


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float('nan')
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f'expected a number of seconds > 0, got {text!r}')
    return value


def build_parser() -> argparse.ArgumentParser:
    """Build the command-line interface."""
    parser = argparse.ArgumentParser(
        prog='riss_kfpci_record',
        description='Record topics into a rosbag2 MCAP bag until SIGINT/SIGTERM or --duration. '
                    'Topic types are taken from the ROS graph; a topic is subscribed as soon '
                    'as a publisher appears. The bag is readable at every moment (complete '
                    'files listed in metadata.yaml, one closed every --flush-period): after '
                    'kill -9 it holds what arrived up to about a second before. ROS arguments '
                    'go after --ros-args.',
        epilog='example: riss_kfpci_record out_bag /riss_kfpci/odometry /diagnostics '
               '--duration 60')
    parser.add_argument('out_bag', type=Path, help='output bag directory (must not exist)')
    parser.add_argument('topics', nargs='*', metavar='TOPIC', help='topics to record')
    parser.add_argument('--params', type=Path, default=None, metavar='FILE',
                        help="the node's parameter file: record its inputs and outputs too")
    parser.add_argument('--duration', type=_positive, default=None, metavar='S',
                        help='stop after S wall-clock seconds (default: until stopped)')
    parser.add_argument('--flush-period', type=_positive, default=FLUSH_PERIOD_S, metavar='S',
                        help='close a complete file and list it every S seconds: what a kill '
                             f'can lose (default {FLUSH_PERIOD_S:g})')
    parser.add_argument('--split-duration', type=_positive, default=SPLIT_DURATION_S,
                        metavar='S', help='merge the closed files into one of about S seconds '
                        f'(default {SPLIT_DURATION_S:g})')
    return parser


def _topic_names(names: Sequence[str]) -> list[str]:
    """Absolute topic names; RecordingError naming an invalid one."""
    topics = [name if name.startswith('/') else f'/{name}' for name in names]
    for topic in topics:
        try:
            validate_full_topic_name(topic)
        except Exception as err:  # rclpy's InvalidTopicNameException and its kin
            reason = str(err).splitlines()[0].rstrip(':').removeprefix('Invalid topic name: ')
            raise RecordingError(f'invalid topic name {topic!r}: {reason}') from None
    return topics


def _error(message: str) -> int:
    sys.stderr.write(f'riss_kfpci_record: error: {message}\n')
    return EXIT_ERROR


def _write_error(err: OSError, bag: SegmentedBag) -> str:
    reason = err.strerror or str(err)
    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        reason = 'no space left on the device'
    counts = bag.message_counts()
    return (f'cannot write {err.filename or bag.path}: {reason}; recording stopped: '
            f'{bag.path} keeps {sum(counts.values())} messages ({len(bag.listed)} complete '
            f'file(s), readable)')


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``riss_kfpci_record``: exit status 0, or 2 with one line on an error."""
    logging.basicConfig(level=logging.INFO, format='[%(name)s] %(levelname)s: %(message)s')
    try:
        own_args, ros_argv = split_ros_args(argv)
    except RosArgumentsError as err:
        return _error(str(err))
    args = build_parser().parse_args(own_args)
    try:
        topics = _topic_names(args.topics)
        if args.params is not None:
            inputs, outputs = node_topics(load_parameters(args.params).node)
            topics = list(dict.fromkeys(topics + _topic_names(inputs + outputs)))
    except (RecordingError, ConfigError) as err:
        return _error(str(err))
    if not topics:
        return _error('name the topics to record, or --params')
    if args.out_bag.exists():
        return _error(f'{str(args.out_bag)!r} exists already; refusing to overwrite it')
    if not args.out_bag.parent.is_dir():
        return _error(f'the folder of {str(args.out_bag)!r} does not exist')
    try:
        bag = SegmentedBag(args.out_bag, args.split_duration)
    except OSError as err:
        return _error(f'cannot create {args.out_bag}: {err.strerror or err}')
    with ros_session(ros_argv) as stop:
        writer = BagWriterThread(bag, args.flush_period, stop)
        writer.start()
        node = RecorderNode(writer.queue, topics)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        try:
            spin_until_stopped(
                node, stop, None if deadline is None else lambda: time.monotonic() >= deadline)
        finally:
            node.destroy_node()
            writer.finish()
    if writer.error is not None:
        return _error(_write_error(writer.error, bag))
    written = bag.message_counts()
    for topic in topics:
        LOG.info('%s: %s', topic, written[topic] if topic in written else 'never published')
    LOG.info('wrote %s (%d file(s))', args.out_bag, len(bag.listed))
    return 0


if __name__ == '__main__':
    sys.exit(main())
