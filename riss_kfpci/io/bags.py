"""
Read input samples from rosbag2 (MCAP, sqlite3) and ROS 1 bags; write input and output bags.

Reading: ``read_bag(path, topics)`` detects each topic's message type from the bag, converts with
``converters.INPUT_CONVERTERS`` and returns the input samples in the bag's (log time) order, none
dropped, as a subscriber receives them: validation and stamp order are the engine's and the
replay's, as in the node. Writing: ``write_records`` writes
``MessageSpec`` trees to any of the three formats (log time = header stamp); the sample and
solution writers are built on it. MCAP output uses zstd chunk compression.
"""

from collections import Counter
from contextlib import contextmanager, ExitStack, suppress
from dataclasses import dataclass, fields
import enum
import logging
import math
import operator
from pathlib import Path, PurePath
from types import TracebackType
from typing import Callable, Iterable, Iterator, Mapping, Sequence

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import get_typestore, Stores
import yaml

from riss_kfpci.core.earth import LocalTangentPlane
from riss_kfpci.core.ordering import ClockStart
from riss_kfpci.core.samples import (
    GnssFix,
    GnssVelocity,
    GyroSample,
    NavSolution,
    ReferencePose,
    Sample,
    SpeedSample,
    TemperatureSample,
)
from riss_kfpci.io.atomic import atomic_path
from riss_kfpci.io.converters import (
    Converted,
    Converter,
    imu_cdr_to_gyro,
    input_converter,
    ReferenceHeading,
    RosMessage,
    serialized_stamp_ns,
    UnsupportedMessageTypeError,
)
from riss_kfpci.io.mcap_files import ChecksummedMcapStorage, McapDamageError, verify_mcap
from riss_kfpci.io.messages import (
    build_message,
    fix_spec,
    gnss_velocity_spec,
    gyro_spec,
    MessageSpec,
    reference_fix_spec,
    reference_odometry_spec,
    rosbags_factory,
    speed_spec,
    temperature_spec,
)
from riss_kfpci.io.msgtypes import (
    IMU,
    NAV_SAT_FIX,
    normalize_msgtype,
    ODOMETRY,
    TWIST_STAMPED,
    TWIST_WITH_COVARIANCE_STAMPED,
)
from riss_kfpci.io.serializer import InvalidSolutionError, SolutionSerializer

_LOG = logging.getLogger(__name__)

REQUIRED_ROLES = ('imu', 'speed', 'gps_fix')
OUTPUT_FIX_TOPIC = '/riss_kfpci/fix'
OUTPUT_ODOMETRY_TOPIC = '/riss_kfpci/odometry'
HEADING_MATCH_TOLERANCE_NS = 50_000_000  # reference odometry within 50 ms of a reference fix


class BagError(Exception):
    """A bag cannot be read or written, or lacks what is needed."""


class BagFormat(enum.Enum):
    """Storage of a written bag."""

    MCAP = 'mcap'        # rosbag2 directory, MCAP storage
    SQLITE3 = 'sqlite3'  # rosbag2 directory, sqlite3 storage
    ROS1 = 'ros1'        # ROS 1 .bag file


@dataclass(frozen=True)
class TopicNames:
    """Topic of each input role (the field names are the roles of INPUT_CONVERTERS)."""

    imu: str = '/imu/data'
    speed: str = '/vehicle/speed'
    gps_fix: str = '/gps/fix'
    gps_vel: str = '/gps/vel'
    temperature: str = '/imu/temperature'
    reference_fix: str = '/reference/fix'
    reference_odometry: str = '/reference/odometry'

    def items(self) -> list[tuple[str, str]]:
        """(role, topic) pairs in declaration order."""
        return [(f.name, getattr(self, f.name)) for f in fields(self)]


@dataclass(frozen=True)
class BagData:
    """
    What ``read_bag`` found.

    ``samples`` are in the bag's (log time) order, none dropped; ``start_ns`` is the start of
    their clock (the first stamp but a glitch, ``core.ordering.ClockStart``), ``end_ns`` their
    last stamp. ``topic_types`` and ``message_counts`` cover the topics that
    were read.
    """

    path: Path
    samples: list[Sample]
    reference: list[ReferencePose]
    start_ns: int
    topic_types: dict[str, str]
    message_counts: dict[str, int]

    @property
    def end_ns(self) -> int:
        """Stamp of the last input sample."""
        return max(sample.stamp_ns for sample in self.samples)


@dataclass(frozen=True)
class BagRecord:
    """One message to write: topic, the message as a spec, and its log time (ns)."""

    topic: str
    spec: MessageSpec
    log_time_ns: int


@dataclass(frozen=True)
class SolutionWriteSummary:
    """What ``write_solutions`` wrote."""

    solutions_written: int
    skipped_invalid: int  # non-finite or implausible solutions, not written


# ---------------------------------------------------------------------------------------------
# Reading


def _bag_location(path: Path | str) -> tuple[Path, bool]:
    """(path to hand to AnyReader, is_rosbag2) for a bag directory, a storage file or a .bag."""
    bag = Path(path)
    if not bag.exists():
        raise BagError(f'no bag at {bag}')
    if bag.is_file() and bag.suffix == '.bag':
        return bag, False
    if bag.is_file() and (bag.parent / 'metadata.yaml').exists():
        return bag.parent, True
    if bag.is_dir() and (bag / 'metadata.yaml').exists():
        return bag, True
    if bag.is_file() and bag.suffix in ('.mcap', '.db3'):
        return bag, True  # a storage file on its own (its metadata.yaml lost): rosbags reads it
    raise BagError(f'{bag} is neither a rosbag2 directory (with metadata.yaml), a rosbag2 '
                   f'storage file (.mcap, .db3) nor a ROS 1 .bag file')


def storage_files(path: Path | str) -> list[Path]:
    """The storage files of a bag: those metadata.yaml lists, or the file itself."""
    bare = Path(path)
    if bare.is_file() and not (bare.parent / 'metadata.yaml').exists():
        return [bare]  # a storage file on its own (rosbags reads .mcap and .db3 files alone)
    location, is_rosbag2 = _bag_location(path)
    if not is_rosbag2:
        return [location]
    try:
        metadata = yaml.safe_load((location / 'metadata.yaml').read_text(encoding='utf-8'))
        names = metadata['rosbag2_bagfile_information']['relative_file_paths']
        return [location / PurePath(str(name)).name for name in names]
    except (OSError, yaml.YAMLError, KeyError, TypeError) as err:
        raise BagError(f'{location}: unreadable metadata.yaml ({err})') from None


def verify_bag(path: Path | str) -> None:
    """
    Check the checksums and structure of a bag's MCAP files (those that carry checksums).

    :raises BagError: a file is damaged or truncated, naming it.
    """
    for file in storage_files(path):
        if file.suffix != '.mcap' or not file.is_file():
            continue  # sqlite3 and ROS 1 storage have no checksums; rosbags reports the missing
        try:
            verify_mcap(file)
        except McapDamageError as err:
            raise BagError(f'damaged bag: {err}') from None
        except OSError as err:
            raise BagError(f'cannot read {file}: {err.strerror}') from None


@contextmanager
def open_reader(path: Path | str, verify: bool = True) -> Iterator[AnyReader]:
    """
    Context manager yielding an open AnyReader; BagError when the bag is unreadable.

    :param verify: check the MCAP checksums first (``verify_bag``).
    """
    location, is_rosbag2 = _bag_location(path)
    if verify:
        verify_bag(location)
    typestore = get_typestore(Stores.ROS2_JAZZY) if is_rosbag2 else None
    try:
        reader = AnyReader([location], default_typestore=typestore)
        reader.open()
    except Exception as err:  # rosbags raises several unrelated types for a damaged bag
        raise BagError(f'cannot read bag {location}: {err}') from err
    try:
        yield reader
    finally:
        reader.close()


def bag_topics(reader: AnyReader) -> dict[str, str]:
    """Topic -> message type name of every topic in an open reader."""
    return {topic: normalize_msgtype(info.msgtype or '?')
            for topic, info in sorted(reader.topics.items())}


def _describe_topics(topic_types: dict[str, str]) -> str:
    if not topic_types:
        return '(none)'
    return ', '.join(f'{topic} [{msgtype}]' for topic, msgtype in topic_types.items())


def iter_messages(path: Path | str, topics: Sequence[str] | None = None
                  ) -> Iterator[tuple[str, str, int, RosMessage]]:
    """Yield (topic, msgtype, log_time_ns, deserialized message) in log-time order."""
    with open_reader(path) as reader:
        connections = [c for c in reader.connections if topics is None or c.topic in topics]
        if not connections:  # rosbags reads every connection when given none
            return
        for connection, log_time_ns, raw in reader.messages(connections=connections):
            yield (connection.topic, normalize_msgtype(connection.msgtype), log_time_ns,
                   reader.deserialize(raw, connection.msgtype))


def _reference_is_finite(reference: ReferencePose | ReferenceHeading) -> bool:
    """A usable reference: a finite position (the altitude may be unknown), or azimuth."""
    if isinstance(reference, ReferenceHeading):
        return math.isfinite(reference.azimuth_rad)
    return math.isfinite(reference.lat_rad) and math.isfinite(reference.lon_rad)


def _merge_headings(fixes: list[ReferencePose],
                    headings: list[ReferenceHeading]) -> list[ReferencePose]:
    """Give each reference fix the azimuth of the nearest reference odometry within 50 ms."""
    if not headings:
        return fixes
    heading_ns = np.array([h.stamp_ns for h in headings], dtype=np.int64)
    merged = []
    for fix in fixes:
        i = int(np.searchsorted(heading_ns, fix.stamp_ns))
        nearest = min((j for j in (i - 1, i) if 0 <= j < len(headings)),
                      key=lambda j: abs(int(heading_ns[j]) - fix.stamp_ns))
        if abs(int(heading_ns[nearest]) - fix.stamp_ns) <= HEADING_MATCH_TOLERANCE_NS:
            fix = ReferencePose(fix.stamp_ns, fix.lat_rad, fix.lon_rad, fix.alt_m,
                                headings[nearest].azimuth_rad)
        merged.append(fix)
    return merged


def reference_track(fixes: Iterable[ReferencePose],
                    headings: Iterable[ReferenceHeading]) -> list[ReferencePose]:
    """The finite reference fixes in stamp order, with the reference odometry's azimuths."""
    by_stamp = operator.attrgetter('stamp_ns')
    return _merge_headings(sorted(filter(_reference_is_finite, fixes), key=by_stamp),
                           sorted(filter(_reference_is_finite, headings), key=by_stamp))


class InputBag:
    """
    The input topics of a bag, checked once and read on demand, one pass at a time.

    Opening checks the bag (checksums, required topics and their types); every call of
    ``items`` or ``samples`` reads it again from the start, so a long bag is streamed, never
    held. Items come in the bag's (log time) order, none dropped, as a subscriber receives them:
    validation and stamp order are the engine's and the replay's, as in the node. IMU messages
    of a rosbag2 bag are read from their CDR bytes (stamp and yaw rate only).

    :raises BagError: the bag is unreadable or damaged, or a required topic (imu, speed, gps
        fix) is missing or has an unsupported type.
    """

    def __init__(self, path: Path | str, topics: TopicNames = TopicNames(),
                 msgtypes: Mapping[str, str] | None = None) -> None:
        self.path = Path(path)
        self.topics = topics
        self._converters: dict[str, list[Converter]] = {}  # a topic may serve two roles
        self._raw_imu_topic: str | None = None
        with open_reader(path) as reader:
            available = bag_topics(reader)
            for role, topic in topics.items():
                if topic not in available:
                    if role in REQUIRED_ROLES:
                        raise BagError(f'{self.path}: no {role} topic {topic!r}; the bag has: '
                                       f'{_describe_topics(available)}')
                    continue
                expected = (msgtypes or {}).get(role)
                if expected is not None and available[topic] != expected:
                    raise BagError(f'{self.path}: topic {topic} is {available[topic]}, the '
                                   f'parameters say {expected}')
                try:
                    self._converters.setdefault(topic, []).append(
                        input_converter(role, available[topic]))
                except UnsupportedMessageTypeError as err:
                    if role in REQUIRED_ROLES:
                        raise BagError(f'{self.path}: topic {topic}: {err}') from None
                    _LOG.warning('%s: ignoring topic %s: %s', self.path, topic, err)
            if reader.is2 and available.get(topics.imu) == IMU:
                self._raw_imu_topic = topics.imu
            self.topic_types = {topic: available[topic] for topic in self._converters}
            self.message_counts = {topic: reader.topics[topic].msgcount
                                   for topic in self._converters}

    @property
    def input_message_count(self) -> int:
        """Messages on the input topics (metadata's count: what a pass yields as samples)."""
        references = {self.topics.reference_fix, self.topics.reference_odometry}
        return sum(n for topic, n in self.message_counts.items() if topic not in references)

    def items(self) -> Iterator[Converted]:
        """One pass over the bag: input samples and reference items in log order."""
        converters, raw_imu = self._converters, self._raw_imu_topic
        with open_reader(self.path, verify=False) as reader:
            connections = [c for c in reader.connections if c.topic in converters]
            deserialize = reader.deserialize
            try:
                for connection, _, raw in reader.messages(connections=connections):
                    topic = connection.topic
                    if topic == raw_imu:
                        yield imu_cdr_to_gyro(raw)
                        continue
                    msg = deserialize(raw, connection.msgtype)
                    for convert in converters[topic]:
                        yield convert(msg)
            except (GeneratorExit, KeyboardInterrupt):
                raise
            except Exception as err:  # a truncated or corrupt storage file
                raise BagError(f'cannot read bag {self.path}: {err}') from err

    def first_stamp_ns(self) -> int | None:
        """
        The start of the input samples' clock (``core.ordering.ClockStart``), or None.

        The earliest stamp but a glitch (a message stamped 0). One pass that reads the stamps
        from the serialized headers, without deserializing the messages (a third of a full
        pass on a 1 h bag).
        """
        references = {self.topics.reference_fix, self.topics.reference_odometry}
        clock = ClockStart()
        with open_reader(self.path, verify=False) as reader:
            ros1 = not reader.is2
            connections = [c for c in reader.connections
                           if c.topic in self._converters and c.topic not in references]
            try:
                for _, _, raw in reader.messages(connections=connections):
                    clock.add(serialized_stamp_ns(raw, ros1))
            except Exception as err:  # a truncated or corrupt storage file
                raise BagError(f'cannot read bag {self.path}: {err}') from err
        return clock.start_ns()

    def samples(self) -> Iterator[Sample]:
        """One pass over the input samples (no reference items)."""
        for item in self.items():
            if not isinstance(item, (ReferencePose, ReferenceHeading)):
                yield item

    def read(self, sample_sink: Callable[[Sample], object]) -> list[ReferencePose]:
        """One pass: each input sample to ``sample_sink``; returns the reference track."""
        fixes: list[ReferencePose] = []
        headings: list[ReferenceHeading] = []
        for item in self.items():
            if isinstance(item, ReferencePose):
                fixes.append(item)
            elif isinstance(item, ReferenceHeading):
                headings.append(item)
            else:
                sample_sink(item)
        return reference_track(fixes, headings)


def read_bag(path: Path | str, topics: TopicNames = TopicNames(),
             msgtypes: Mapping[str, str] | None = None) -> BagData:
    """
    Read the input samples and reference track of a rosbag2 directory or ROS 1 bag, all at once.

    The input samples come in the bag's order (log time), as a node subscribed to the topics
    would receive them, and none is dropped: the engine's input gate validates them as it does
    the node's, and ``core.replay.run_offline`` puts them in stamp order as the node does. The
    reference track (evaluation only) is kept where finite and in stamp order. For long bags,
    stream with ``InputBag`` instead. Raises BagError as InputBag does, or when the bag holds no
    input sample. ``msgtypes`` (role -> type, as the node's parameters name them) must match the
    bag's types.
    """
    bag = InputBag(path, topics, msgtypes)
    samples: list[Sample] = []
    reference = bag.read(samples.append)
    if not samples:
        raise BagError(f'{Path(path)}: no input samples')
    clock = ClockStart()
    for sample in samples:
        clock.add(sample.stamp_ns)
    start_ns = clock.start_ns()
    assert start_ns is not None
    return BagData(
        path=Path(path), samples=samples, reference=reference, start_ns=start_ns,
        topic_types=dict(bag.topic_types), message_counts=dict(bag.message_counts))


# ---------------------------------------------------------------------------------------------
# Writing


class _ChecksummedWriter(Writer2):
    """The rosbags rosbag2 writer with MCAP files that carry checksums."""

    STORAGE_PLUGINS = {**Writer2.STORAGE_PLUGINS, StoragePlugin.MCAP: ChecksummedMcapStorage}


class _BagWriter:
    """
    Adds a connection per topic on first use and serializes specs for the bag's format.

    The bag is written under a temporary name beside ``out_path`` and renamed to it when the
    block ends without an error (``atomic.atomic_path``): an interrupted or failed write leaves
    nothing that looks like a bag. OSError from the file system propagates (no space, not
    writable).
    """

    def __init__(self, out_path: Path | str, storage: BagFormat) -> None:
        out = Path(out_path)
        if out.exists():
            raise BagError(f'{out} exists already; not overwriting')
        self.is_ros1 = storage is BagFormat.ROS1
        if self.is_ros1 and out.suffix != '.bag':
            raise BagError(f'{out}: a ROS 1 bag name must end in .bag')
        self.out = out
        self.storage = storage
        self.typestore = get_typestore(Stores.ROS1_NOETIC if self.is_ros1 else Stores.ROS2_JAZZY)
        self.factory = rosbags_factory(self.typestore)
        self.writer: Writer1 | Writer2 | None = None
        self._stack = ExitStack()
        self.connections: dict[str, Connection] = {}
        self.counts: Counter[str] = Counter()

    def __enter__(self) -> '_BagWriter':
        with ExitStack() as stack:
            staging = stack.enter_context(atomic_path(self.out))
            if self.is_ros1:
                writer: Writer1 | Writer2 = Writer1(staging)
            else:
                plugin = (StoragePlugin.MCAP if self.storage is BagFormat.MCAP
                          else StoragePlugin.SQLITE3)
                writer2 = _ChecksummedWriter(staging, version=9, storage_plugin=plugin)
                if self.storage is BagFormat.MCAP:  # rosbag2's set_compression
                    writer2.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
                writer = writer2
            writer.open()
            self.writer = writer
            self._stack = stack.pop_all()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        assert self.writer is not None
        try:
            if exc_type is None:
                self.writer.close()
            else:
                with suppress(Exception):
                    self.writer.abort()
        except BaseException as error:  # closing failed (a full disk): remove the bag
            self._stack.__exit__(type(error), error, error.__traceback__)
            raise
        self._stack.__exit__(exc_type, exc, traceback)  # publishes, or removes after an error

    def write(self, record: BagRecord) -> None:
        """Build, serialize and write the message of a record."""
        msgtype = record.spec.msgtype
        msg = build_message(record.spec, self.factory)
        data = (self.typestore.serialize_ros1(msg, msgtype) if self.is_ros1
                else self.typestore.serialize_cdr(msg, msgtype))
        self.write_serialized(record.topic, msgtype, data, record.log_time_ns)

    def write_serialized(self, topic: str, msgtype: str, data: bytes | memoryview,
                         log_time_ns: int) -> None:
        """Write a message already serialized for the bag's format."""
        assert self.writer is not None
        connection = self.connections.get(topic)
        if connection is None:
            connection = self.writer.add_connection(topic, msgtype, typestore=self.typestore)
            self.connections[topic] = connection
        elif connection.msgtype != msgtype:
            raise BagError(f'{topic}: {msgtype} after {connection.msgtype}; one type per topic')
        self.writer.write(connection, int(log_time_ns), data)
        self.counts[topic] += 1


def write_records(out_path: Path | str, records: Iterable[BagRecord],
                  storage: BagFormat = BagFormat.MCAP) -> dict[str, int]:
    """Write records (in the given order) to a new bag; return the messages per topic."""
    with _BagWriter(out_path, storage) as writer:
        for record in records:
            writer.write(record)
    return dict(writer.counts)


def sample_records(samples: Iterable[Sample], topics: TopicNames = TopicNames(),
                   speed_msgtype: str = TWIST_STAMPED,
                   gps_vel_msgtype: str = TWIST_WITH_COVARIANCE_STAMPED
                   ) -> Iterator[BagRecord]:
    """Yield input samples as records on the input topics, logged at their stamps."""
    for sample in samples:
        if isinstance(sample, GyroSample):
            topic, spec = topics.imu, gyro_spec(sample)
        elif isinstance(sample, SpeedSample):
            topic, spec = topics.speed, speed_spec(sample, speed_msgtype)
        elif isinstance(sample, GnssFix):
            topic, spec = topics.gps_fix, fix_spec(sample)
        elif isinstance(sample, GnssVelocity):
            topic, spec = topics.gps_vel, gnss_velocity_spec(sample, gps_vel_msgtype)
        elif isinstance(sample, TemperatureSample):
            topic, spec = topics.temperature, temperature_spec(sample)
        else:
            raise BagError(f'not an input sample: {sample!r}')
        yield BagRecord(topic, spec, sample.stamp_ns)


def reference_records(references: Sequence[ReferencePose], topics: TopicNames = TopicNames(),
                      velocity_enu_mps: np.ndarray | None = None,
                      datum: LocalTangentPlane | None = None) -> Iterator[BagRecord]:
    """
    Yield reference poses as /reference/fix and, with a known azimuth, /reference/odometry.

    :param velocity_enu_mps: optional (N, 2) east/north reference velocity for the odometry twist.
    :param datum: odometry ENU datum; default the first reference position.
    """
    if not references:
        return
    if datum is None:
        first = references[0]
        datum = LocalTangentPlane(first.lat_rad, first.lon_rad, first.alt_m)
    for i, ref in enumerate(references):
        yield BagRecord(topics.reference_fix, reference_fix_spec(ref), ref.stamp_ns)
        if math.isfinite(ref.azimuth_rad):
            v_east, v_north = ((math.nan, math.nan) if velocity_enu_mps is None
                               else (float(velocity_enu_mps[i][0]),
                                     float(velocity_enu_mps[i][1])))
            yield BagRecord(topics.reference_odometry,
                            reference_odometry_spec(ref, datum, v_east, v_north),
                            ref.stamp_ns)


def write_samples_bag(out_path: Path | str, samples: Iterable[Sample],
                      references: Sequence[ReferencePose] = (), *,
                      topics: TopicNames = TopicNames(),
                      storage: BagFormat = BagFormat.MCAP,
                      speed_msgtype: str = TWIST_STAMPED,
                      gps_vel_msgtype: str = TWIST_WITH_COVARIANCE_STAMPED,
                      reference_velocity_enu_mps: np.ndarray | None = None,
                      reference_datum: LocalTangentPlane | None = None) -> dict[str, int]:
    """Write input samples and reference poses to a new bag in stamp order (stable)."""
    records = list(sample_records(samples, topics, speed_msgtype, gps_vel_msgtype))
    records += reference_records(references, topics, reference_velocity_enu_mps,
                                 reference_datum)
    records.sort(key=lambda r: r.log_time_ns)
    return write_records(out_path, records, storage)


def write_solutions(out_path: Path | str, solutions: Iterable[NavSolution],
                    datum: LocalTangentPlane, *, fix_topic: str = OUTPUT_FIX_TOPIC,
                    odometry_topic: str = OUTPUT_ODOMETRY_TOPIC) -> SolutionWriteSummary:
    """
    Write solutions to a new MCAP rosbag2 as NavSatFix and Odometry stamped with their stamps.

    A solution holding NaN or Inf is not written: it is counted and logged.
    """
    written = skipped = 0
    serializer = SolutionSerializer()  # rosbag2 stores messages as CDR: no message objects
    with _BagWriter(out_path, BagFormat.MCAP) as writer:
        for solution in solutions:
            try:
                odometry, fix = serializer.serialize(solution, datum)
            except InvalidSolutionError as err:
                skipped += 1
                _LOG.warning('not written: %s', err)
                continue
            writer.write_serialized(fix_topic, NAV_SAT_FIX, fix, solution.stamp_ns)
            writer.write_serialized(odometry_topic, ODOMETRY, odometry, solution.stamp_ns)
            written += 1
    return SolutionWriteSummary(written, skipped)
