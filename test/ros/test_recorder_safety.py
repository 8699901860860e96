"""
The recorder and player over DDS when things go wrong: kill -9, a full disk, bad arguments.

The recorder runs as a real process receiving from a real player; its bag is opened with
rosbags afterwards and compared message by message with what was played.
"""

from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import get_typestore, Stores
import yaml

from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.samples import GyroSample
from riss_kfpci.io import bags
from riss_kfpci.io.messages import build_message, gyro_spec, rosbags_factory
from riss_kfpci.io.msgtypes import IMU
from ros_helpers import PROJECT_ROOT, ros_environment, unique_domain_id

pytestmark = pytest.mark.ros

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
STRING = 'std_msgs/msg/String'
START_NS = 1_650_000_000 * NS_PER_S


def chatter_bag(path: Path, bursts: list[tuple[float, int]], rate_hz: float = 50.0,
                size: int = 100) -> list[bytes]:
    """/chatter strings in bursts (start s, count) at ``rate_hz``; the CDR of each, in order."""
    sent = []
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection('/chatter', STRING, typestore=TYPESTORE)
        for start_s, count in bursts:
            for i in range(count):
                text = f'{len(sent):06d} '.ljust(size, 'x')
                raw = bytes(TYPESTORE.serialize_cdr(TYPESTORE.types[STRING](data=text),
                                                    STRING))
                writer.write(connection, START_NS + round((start_s + i / rate_hz) * NS_PER_S),
                             raw)
                sent.append(raw)
    return sent


def recorded(path: Path) -> list[bytes]:
    """The CDR of every message of a bag (re-serialized: DDS pads to 4 bytes, rosbags not)."""
    with AnyReader([path]) as reader:
        return [bytes(TYPESTORE.serialize_cdr(TYPESTORE.deserialize_cdr(raw, c.msgtype),
                                              c.msgtype))
                for c, _, raw in reader.messages()]


def listed_messages(bag: Path) -> int:
    """The messages metadata.yaml lists now (0 while there is none)."""
    try:
        info = yaml.safe_load((bag / 'metadata.yaml').read_text())
    except (OSError, yaml.YAMLError):
        return 0
    return int(info['rosbag2_bagfile_information']['message_count']) if info else 0


def wait_until(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f'timed out waiting for {what}'
        time.sleep(0.05)


def test_after_kill_9_the_bag_opens_and_holds_what_was_received(ros, tmp_path):
    sent = chatter_bag(tmp_path / 'in', [(0.0, 100), (6.0, 400)])  # a 4 s pause between
    out = tmp_path / 'out'
    rec = ros.record(out, '/chatter')
    play = ros.play(tmp_path / 'in', '--wait-for-subscribers', '1', '--start-delay', '0.5')
    # The first burst is listed during the pause, parts of the second while it plays.
    wait_until(lambda: listed_messages(out) >= 100, 60.0, 'the first burst listed')
    wait_until(lambda: listed_messages(out) > 150, 60.0, 'the second burst listed')
    listed = listed_messages(out)
    rec.popen.kill()
    assert rec.popen.wait(15.0) == -signal.SIGKILL
    bags.verify_bag(out)
    kept = recorded(out)
    assert len(kept) >= listed >= 150
    assert kept == sent[:len(kept)]  # what was received, in order, nothing damaged
    assert len(kept) < len(sent)
    play.stop()


def test_a_full_disk_stops_the_recording_with_one_line_and_keeps_it_readable(ros, tmp_path,
                                                                             tmpfs_run):
    sent = chatter_bag(tmp_path / 'in', [(0.0, 1500)], rate_hz=100.0, size=2000)  # 3 MB
    play = ros.play(tmp_path / 'in', '--wait-for-subscribers', '1', '--start-delay', '0.5')
    disk, copy = tmp_path / 'disk', tmp_path / 'copy'
    result = tmpfs_run([sys.executable, '-m', 'riss_kfpci.ros.recorder', str(disk / 'out'),
                        '/chatter', '--duration', '60'], disk, 'size=384k', copy_to=copy,
                       env=ros_environment(ros.domain_id), timeout_s=120.0)
    assert result.returncode == 2, result.stderr
    (line,) = [x for x in result.stderr.splitlines() if 'error' in x.lower()]
    assert line.startswith('riss_kfpci_record: error: cannot write')
    assert 'no space left on the device; recording stopped' in line and 'readable' in line
    bags.verify_bag(copy / 'out')
    kept = recorded(copy / 'out')
    assert 0 < len(kept) < len(sent)
    assert kept == sent[:len(kept)]
    play.stop()


def test_parts_are_merged_into_few_complete_files(ros, tmp_path):
    sent = chatter_bag(tmp_path / 'in', [(0.0, 200)])
    out = tmp_path / 'out'
    rec = ros.record(out, '/chatter', '--flush-period', '0.2', '--split-duration', '1.5')
    play = ros.play(tmp_path / 'in', '--wait-for-subscribers', '1', '--start-delay', '0.5')
    assert play.wait(60.0) == 0, play.output()
    wait_until(lambda: listed_messages(out) == len(sent), 30.0, 'every message listed')
    assert rec.stop(signal.SIGINT) == 0, rec.output()
    bags.verify_bag(out)
    assert recorded(out) == sent
    files = bags.storage_files(out)
    assert 1 <= len(files) <= 4  # 4 s of messages in segments of 1.5 s, not 20 parts
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ['metadata.yaml', *(f.name for f in files)])


def test_recorder_invalid_topic_and_folder_are_one_line(tmp_path, tmpfs_run, capsys):
    assert subprocess_main('riss_kfpci.ros.recorder', tmp_path / 'out', '/bad topic!') == (
        2, "riss_kfpci_record: error: invalid topic name '/bad topic!': topic name must not "
           "contain characters other than alphanumerics, '_', or '/'")
    readonly = tmp_path / 'readonly'
    result = tmpfs_run([sys.executable, '-m', 'riss_kfpci.ros.recorder', str(readonly / 'out'),
                        '/chatter'], readonly, 'ro')
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        f'riss_kfpci_record: error: cannot create {readonly}/out: Read-only file system']


def subprocess_main(module: str, *args) -> tuple[int, str]:
    """Run a ROS executable; its exit status and stderr (stripped)."""
    result = subprocess.run([sys.executable, '-m', module, *(str(a) for a in args)],
                            capture_output=True, text=True, timeout=120, cwd=PROJECT_ROOT,
                            env=ros_environment(unique_domain_id()))
    return result.returncode, result.stderr.strip()


@pytest.mark.parametrize('module, prog, before', [
    ('riss_kfpci.ros.node', 'riss_kfpci_node', []),
    ('riss_kfpci.ros.player', 'riss_kfpci_play', ['bags/sim_urban']),
    ('riss_kfpci.ros.recorder', 'riss_kfpci_record', ['{tmp}/out', '/chatter'])])
@pytest.mark.parametrize('ros_args, message', [
    (['--bogus'], 'unknown ROS argument(s) after --ros-args: --bogus'),
    (['--params-file', '/nonexistent/params.yaml'],
     'params file not found: /nonexistent/params.yaml'),
    (['-r'], "bad ROS arguments: Failed to parse ROS arguments: Couldn't parse trailing -r "
             'flag. No remap rule found.')])
def test_bad_ros_arguments_are_one_line_and_exit_2(tmp_path, module, prog, before, ros_args,
                                                   message):
    args = [a.format(tmp=tmp_path) for a in before]
    assert subprocess_main(module, *args, '--ros-args', *ros_args) == (
        2, f'{prog}: error: {message}')
    assert not (tmp_path / 'out').exists()


def zstd_bag_with_a_damaged_chunk(path: Path) -> int:
    """An Imu bag of the rosbags writer (no checksums), zstd chunks, one damaged; its size."""
    factory = rosbags_factory(TYPESTORE)
    count = 15000
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        connection = writer.add_connection('/imu/data', IMU, typestore=TYPESTORE)
        for i in range(count):
            stamp = START_NS + i * NS_PER_S // 1000
            message = build_message(gyro_spec(GyroSample(stamp, 0.001 * i)), factory)
            writer.write(connection, stamp, TYPESTORE.serialize_cdr(message, IMU))
    (file,) = bags.storage_files(path)
    data = bytearray(file.read_bytes())
    frames = [i for i in range(len(data) - 4) if data[i:i + 4] == b'\x28\xb5\x2f\xfd']
    assert len(frames) >= 3
    data[frames[2]:frames[2] + 4] = bytes(4)  # the third chunk's zstd frame
    file.write_bytes(data)
    return count


def test_player_a_zstd_error_in_the_middle_of_play_is_one_line(ros, tmp_path):
    zstd_bag_with_a_damaged_chunk(tmp_path / 'in')
    play = ros.play(tmp_path / 'in', '--rate', '100', '--wait-for-acks', '0')
    assert play.wait(120.0) == 2
    errors = [line for line in play.output().splitlines() if 'error' in line.lower()]
    assert len(errors) == 1 and 'Traceback' not in play.output()
    assert errors[0].startswith('riss_kfpci_play: error: cannot read the bag after ')
    assert ' messages (damaged?): ' in errors[0]


def test_player_refuses_a_bag_that_fails_its_checksums(ros, tmp_path):
    samples = [GyroSample(START_NS + i * NS_PER_S // 100, 0.0) for i in range(3000)]
    bags.write_samples_bag(tmp_path / 'in', samples)
    (file,) = bags.storage_files(tmp_path / 'in')
    data = bytearray(file.read_bytes())
    data[len(data) // 3] ^= 0x04
    file.write_bytes(data)
    play = ros.play(tmp_path / 'in')
    assert play.wait(60.0) == 2
    (line,) = play.output().strip().splitlines()
    assert line.startswith('riss_kfpci_play: error: damaged bag: ')
