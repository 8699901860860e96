"""MCAP files written here: valid for the official reader and rosbags, and damage is detected."""

import random
import struct

import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

from riss_kfpci.cli import replay
from riss_kfpci.core.samples import GyroSample
from riss_kfpci.io import bags
from riss_kfpci.io.mcap_files import McapDamageError, McapFileWriter, verify_mcap
from riss_kfpci.io.messages import build_message, gyro_spec, rosbags_factory
from riss_kfpci.io.msgtypes import IMU
from riss_kfpci.io.simulator import simulate_drive

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
STRING = 'std_msgs/msg/String'


@pytest.fixture(scope='module')
def drive():
    return simulate_drive(seed=6, duration_s=300.0)


@pytest.fixture
def bag(drive, tmp_path):
    path = tmp_path / 'bag'
    bags.write_samples_bag(path, drive.samples(), drive.references())
    return path


def test_the_official_reader_validates_every_checksum(bag):
    mcap_reader = pytest.importorskip('mcap.reader')
    stream_reader = pytest.importorskip('mcap.stream_reader')
    (file,) = bags.storage_files(bag)
    with open(file, 'rb') as stream:
        reader = mcap_reader.make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        messages = sum(1 for _ in reader.iter_messages())
    assert messages == summary.statistics.message_count == sum(
        bags.read_bag(bag).message_counts.values())
    assert all(index.compression == 'zstd' for index in summary.chunk_indexes)
    data = file.read_bytes()
    for index in summary.chunk_indexes:  # the chunk record's uncompressed_crc
        assert struct.unpack_from('<I', data, index.chunk_start_offset + 9 + 24)[0] != 0
    with open(file, 'rb') as stream:  # data-section and chunk CRCs, record by record
        records = list(stream_reader.StreamReader(stream, validate_crcs=True).records)
    (data_end,) = [r for r in records if type(r).__name__ == 'DataEnd']
    assert data_end.data_section_crc != 0
    check = verify_mcap(file)
    assert check.data_crc_checked and check.summary_crc_checked


@pytest.mark.parametrize('seed', range(6))
def test_sixteen_flipped_bytes_are_refused_in_one_line(bag, tmp_path, capsys, seed):
    (file,) = bags.storage_files(bag)
    data = bytearray(file.read_bytes())
    rng = random.Random(seed)
    for offset in rng.sample(range(len(data)), 16):
        data[offset] ^= 1 << rng.randrange(8)
    file.write_bytes(data)
    with pytest.raises(bags.BagError, match='damaged bag|not an MCAP file|no MCAP footer'):
        bags.verify_bag(bag)
    code = replay.main([str(bag), '--output', str(tmp_path / 'out'), '-q'])
    assert code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith('riss_kfpci_replay: error: ')
    assert not (tmp_path / 'out').exists()


def test_a_truncated_file_is_refused(bag):
    (file,) = bags.storage_files(bag)
    data = file.read_bytes()
    file.write_bytes(data[:len(data) * 2 // 3])
    with pytest.raises(bags.BagError, match='no MCAP footer'):
        bags.verify_bag(bag)


def rosbags_imu_bag(path, count: int):
    """A bag written by the rosbags writer, which writes no checksums."""
    factory = rosbags_factory(TYPESTORE)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection('/imu/data', IMU, typestore=TYPESTORE)
        for i in range(count):
            stamp = 1_700_000_000_000_000_000 + i * 10_000_000
            message = build_message(gyro_spec(GyroSample(stamp, 0.01 * i)), factory)
            writer.write(connection, stamp, TYPESTORE.serialize_cdr(message, IMU))
    return path


def test_files_without_checksums_still_read(tmp_path):
    """Bags of other writers (rosbags writes no CRC): nothing to verify, read as before."""
    path = rosbags_imu_bag(tmp_path / 'old', 500)
    (file,) = bags.storage_files(path)
    check = verify_mcap(file)
    assert not check.data_crc_checked and not check.summary_crc_checked
    bags.verify_bag(path)
    with AnyReader([path]) as reader:
        assert reader.message_count == 500


def test_copied_chunks_make_one_valid_file(tmp_path):
    """The recorder's merge: the chunks of two files copied byte for byte into a third."""
    definition, _ = TYPESTORE.generate_msgdef(STRING, ros_version=2)
    parts, sent = [], []
    for k in range(2):
        file = McapFileWriter(tmp_path / f'part{k}.mcap', compress=False)
        file.add_channel('/chatter', file.add_schema(STRING, 'ros2msg', definition), '[]')
        for i in range(3000):
            raw = bytes(TYPESTORE.serialize_cdr(TYPESTORE.types[STRING](data=f'{k} {i}' * 40),
                                                STRING))
            file.write(1, 1_000 + 3000 * k + i, raw)
            sent.append(raw)
        parts.append(file.finish())
    merged = McapFileWriter(tmp_path / 'merged.mcap', compress=False)
    merged.add_channel('/chatter', merged.add_schema(STRING, 'ros2msg', definition), '[]')
    for part in parts:
        merged.copy_chunks(part)
    contents = merged.finish()
    assert contents.message_count == 6000 and len(contents.chunks) == 2
    verify_mcap(contents.path)
    with AnyReader([contents.path]) as reader:
        assert [bytes(raw) for _, _, raw in reader.messages()] == sent
    data = bytearray(contents.path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    contents.path.write_bytes(data)
    with pytest.raises(McapDamageError, match='data checksum mismatch'):
        verify_mcap(contents.path)


def zero_file_checksums(file) -> None:
    """Zero the data-section and summary CRCs (as other writers leave them): chunk CRCs stay."""
    data = bytearray(file.read_bytes())
    footer = len(data) - 8 - 29
    (summary_start,) = struct.unpack_from('<Q', data, footer + 9)
    data[summary_start - 4:summary_start] = bytes(4)   # DataEnd's data_section_crc
    data[-12:-8] = bytes(4)                             # the footer's summary_crc
    file.write_bytes(data)


def test_a_damaged_chunk_found_in_the_middle_of_the_read_is_one_line(bag, tmp_path, capsys):
    """With only chunk CRCs, the damage shows when that chunk is read: one line, exit 2."""
    mcap_reader = pytest.importorskip('mcap.reader')
    (file,) = bags.storage_files(bag)
    with open(file, 'rb') as stream:
        chunks = mcap_reader.make_reader(stream).get_summary().chunk_indexes
    assert len(chunks) >= 2
    middle = chunks[-1]  # read after the messages of the first
    zero_file_checksums(file)
    bags.verify_bag(bag)  # nothing to check before reading
    data = bytearray(file.read_bytes())
    data[middle.chunk_start_offset + middle.chunk_length // 2] ^= 0x10
    file.write_bytes(data)
    assert replay.main([str(bag), '--output', str(tmp_path / 'out'), '-q']) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith('riss_kfpci_replay: error: cannot read bag')
    assert not (tmp_path / 'out').exists()
