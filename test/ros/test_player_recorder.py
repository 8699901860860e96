"""riss_kfpci_play and riss_kfpci_record over DDS: bags written, played, recorded, compared."""

from pathlib import Path
import signal

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.samples import GnssFix, GyroSample
from riss_kfpci.io import bags
from riss_kfpci.io.converters import navsatfix_to_fix
from riss_kfpci.io.messages import build_message, fix_spec, gyro_spec, rosbags_factory
from riss_kfpci.io.msgtypes import IMU, NAV_SAT_FIX
from riss_kfpci.ros import player, recorder

pytestmark = pytest.mark.ros

START_NS = 1_650_000_000 * NS_PER_S
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
PLAY_ARGS = ('--rate', '20', '--wait-for-subscribers', '1', '--start-delay', '0.5')


def write_mixed_bag(path: Path, storage: StoragePlugin = StoragePlugin.MCAP) -> list:
    """3 s of /imu/data at 50 Hz, /gps/fix at 5 Hz and /chatter at 2 Hz; the written records."""
    string = TYPESTORE.types['std_msgs/msg/String']
    factory = rosbags_factory(TYPESTORE)
    written = []
    with Writer(path, version=9, storage_plugin=storage) as writer:
        connections = {topic: writer.add_connection(topic, msgtype, typestore=TYPESTORE)
                       for topic, msgtype in (('/imu/data', IMU),
                                              ('/gps/fix', NAV_SAT_FIX),
                                              ('/chatter', 'std_msgs/msg/String'))}
        events = [(i * 20_000_000, '/imu/data') for i in range(150)]
        events += [(i * 200_000_000 + 5_000_000, '/gps/fix') for i in range(15)]
        events += [(i * 500_000_000 + 7_000_000, '/chatter') for i in range(6)]
        for offset, topic in sorted(events):
            stamp = START_NS + offset
            if topic == '/imu/data':
                spec = gyro_spec(GyroSample(stamp, 0.001 * offset / NS_PER_S))
                msg, msgtype = build_message(spec, factory), IMU
            elif topic == '/gps/fix':
                spec = fix_spec(GnssFix(stamp, 0.77, -1.33, 90.0 + offset / NS_PER_S, 0, 1.5,
                                        2.5))
                msg, msgtype = build_message(spec, factory), NAV_SAT_FIX
            else:
                msg, msgtype = string(data=f'message at {offset} ns'), 'std_msgs/msg/String'
            raw = TYPESTORE.serialize_cdr(msg, msgtype)
            writer.write(connections[topic], stamp, raw)
            written.append((topic, stamp, bytes(raw)))
    return written


def read_all(path: Path) -> list[tuple[str, int, bytes, str]]:
    """
    (topic, log time, CDR, msgtype) of every message of a bag.

    The CDR is re-serialized by rosbags: DDS pads payloads to 4 bytes, rosbags does not.
    """
    with AnyReader([path]) as reader:
        return [(c.topic, t, bytes(TYPESTORE.serialize_cdr(
                    TYPESTORE.deserialize_cdr(raw, c.msgtype), c.msgtype)), c.msgtype)
                for c, t, raw in reader.messages()]


def play_and_record(ros, bag: Path, out: Path, topics, *play_args: str):
    """Record ``topics`` while the player plays ``bag``; both exit 0; the recorded messages."""
    rec = ros.record(out, *topics)
    play = ros.play(bag, *play_args)
    assert play.wait(120.0) == 0, play.output()
    assert rec.stop(signal.SIGINT) == 0, rec.output()
    return read_all(out), play, rec


@pytest.mark.parametrize('storage', [StoragePlugin.MCAP, StoragePlugin.SQLITE3])
def test_round_trip_is_identical_message_by_message(ros, tmp_path, storage):
    written = write_mixed_bag(tmp_path / 'in', storage)
    recorded, play, _ = play_and_record(ros, tmp_path / 'in', tmp_path / 'out',
                                        ['/imu/data', '/gps/fix', '/chatter'], *PLAY_ARGS)
    for topic in ('/imu/data', '/gps/fix', '/chatter'):
        sent = [raw for t, _, raw in written if t == topic]
        received = [raw for t, _, raw, _ in recorded if t == topic]
        assert received == sent, f'{topic}: {len(received)} of {len(sent)} received'
    types = {t: msgtype for t, _, _, msgtype in recorded}
    assert types == {'/imu/data': IMU, '/gps/fix': NAV_SAT_FIX,
                     '/chatter': 'std_msgs/msg/String'}
    assert 'played 171 messages' in play.output()


def test_drop_windows_and_topic_selection(ros, tmp_path):
    written = write_mixed_bag(tmp_path / 'in')
    recorded, play, _ = play_and_record(
        ros, tmp_path / 'in', tmp_path / 'out', ['/imu/data', '/gps/fix', '/chatter'],
        *PLAY_ARGS, '--topics', '/imu/data', '/gps/fix',
        '--drop', '/gps/fix:0.5:1.0', '--drop', '/imu/data:2.0:0.5')

    def dropped(topic, stamp):
        offset_s = (stamp - START_NS) / NS_PER_S
        return ((topic == '/gps/fix' and 0.5 <= offset_s < 1.5)
                or (topic == '/imu/data' and 2.0 <= offset_s < 2.5))

    expected = [(t, raw) for t, stamp, raw in written
                if t != '/chatter' and not dropped(t, stamp)]
    for topic in ('/imu/data', '/gps/fix'):
        assert ([raw for t, _, raw, _ in recorded if t == topic]
                == [raw for t, raw in expected if t == topic])
    assert not [r for r in recorded if r[0] == '/chatter']
    assert '/gps/fix: published 10, dropped 5' in play.output()
    assert '/imu/data: published 125, dropped 25' in play.output()


def test_play_and_record_take_the_topics_of_the_node_parameters(ros, tmp_path):
    """--params: the player plays the inputs the file names, the recorder records them."""
    written = write_mixed_bag(tmp_path / 'in')
    params = tmp_path / 'node.yaml'
    params.write_text('riss_kfpci_node:\n  ros__parameters:\n    gps_fix_topic: gps/fix\n'
                      '    imu_topic: /imu/data\n')
    recorded, play, rec = play_and_record(ros, tmp_path / 'in', tmp_path / 'out',
                                          ['--params', str(params)], *PLAY_ARGS, '--params',
                                          str(params))
    for topic in ('/imu/data', '/gps/fix'):
        assert ([raw for t, _, raw, _ in recorded if t == topic]
                == [raw for t, _, raw in written if t == topic])
    assert not [r for r in recorded if r[0] == '/chatter']  # not an input: not played
    assert '/riss_kfpci/odometry: never published' in rec.output()


def test_clock_follows_the_bag_time(ros, tmp_path):
    write_mixed_bag(tmp_path / 'in')
    recorded, _, _ = play_and_record(ros, tmp_path / 'in', tmp_path / 'out',
                                     ['/imu/data', '/clock'], '--rate', '2', '--clock', '50',
                                     '--topics', '/imu/data', '--wait-for-subscribers', '1',
                                     '--start-delay', '1.0')
    clocks = [TYPESTORE.deserialize_cdr(raw, msgtype).clock
              for topic, _, raw, msgtype in recorded if topic == '/clock']
    clock_ns = np.array([c.sec * NS_PER_S + c.nanosec for c in clocks])
    last_ns = START_NS + 149 * 20_000_000
    # Ticks at 50 Hz of wall time over 1.5 s of playback, then the bag's end time.
    assert len(clock_ns) >= 40
    assert np.all(np.diff(clock_ns) >= 0)
    assert clock_ns[0] >= START_NS
    assert clock_ns[-1] == last_ns


def test_ros1_bag_is_published_in_ros2_form(ros, tmp_path):
    fixes = [GnssFix(START_NS + i * NS_PER_S // 10, 0.77, -1.33, 90.0 + i, 0, 1.0, 2.0)
             for i in range(20)]
    records = [bags.BagRecord('/gps/fix', fix_spec(f), f.stamp_ns) for f in fixes]
    bags.write_records(tmp_path / 'in.bag', records, bags.BagFormat.ROS1)
    recorded, _, _ = play_and_record(ros, tmp_path / 'in.bag', tmp_path / 'out', ['/gps/fix'],
                                     *PLAY_ARGS)
    received = [navsatfix_to_fix(TYPESTORE.deserialize_cdr(raw, msgtype))
                for _, _, raw, msgtype in recorded]
    assert received == fixes


def test_player_errors_are_clear(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        player.main([str(tmp_path / 'missing_bag')])
    assert exit_info.value.code == 2  # the README's promise (was 1)
    assert 'missing_bag' in capsys.readouterr().err

    write_mixed_bag(tmp_path / 'in')
    with pytest.raises(SystemExit) as exit_info:
        player.main([str(tmp_path / 'in'), '--topics', '/nope'])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2
    assert '/nope' in err and '/imu/data (sensor_msgs/msg/Imu)' in err

    for bad in (['--drop', '/gps/fix:1'], ['--drop', '/gps/fix:-1:2'], ['--rate', '0']):
        with pytest.raises(SystemExit) as exit_info:
            player.main([str(tmp_path / 'in'), *bad])
        assert exit_info.value.code == 2
        assert 'error' in capsys.readouterr().err

    with pytest.raises(SystemExit) as exit_info:
        player.main([str(tmp_path / 'in'), '--drop', '/chatter:0:1', '--topics', '/imu/data'])
    assert exit_info.value.code == 2
    assert '--drop topic(s) not played: /chatter' in capsys.readouterr().err


def test_parse_drop_keeps_colons_in_topic_names():
    window = player.parse_drop('/ns/gps:fix:12.5:60')
    assert window == player.DropWindow('/ns/gps:fix', 12.5, 60.0)
    assert window.contains('/ns/gps:fix', 12_500_000_000)
    assert not window.contains('/ns/gps:fix', 72_500_000_000)
    assert not window.contains('/other', 20_000_000_000)


def test_help_texts(capsys):
    for main in (player.main, recorder.main):
        with pytest.raises(SystemExit) as exit_info:
            main(['--help'])
        assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert 'TOPIC:START_S:DURATION_S' in out and '--clock' in out and 'OUT_BAG' in out.upper()


def test_recorder_refuses_an_existing_path(tmp_path, capsys):
    (tmp_path / 'out').mkdir()
    assert recorder.main([str(tmp_path / 'out'), '/imu/data']) == 2  # was 1
    assert 'exists already' in capsys.readouterr().err


@pytest.mark.parametrize('how', ['duration', 'sigterm'])
def test_recorder_waits_for_topics_and_stops_cleanly(ros, tmp_path, how):
    written = write_mixed_bag(tmp_path / 'in')
    args = ['/chatter', '/never/published']
    rec = ros.record(tmp_path / 'out', *args, *(['--duration', '8'] if how == 'duration' else []))
    play = ros.play(tmp_path / 'in', *PLAY_ARGS, '--topics', '/chatter')
    assert play.wait(60.0) == 0, play.output()
    if how == 'sigterm':
        assert rec.stop(signal.SIGTERM) == 0, rec.output()
    else:
        assert rec.wait(60.0) == 0, rec.output()
    recorded = read_all(tmp_path / 'out')
    assert [raw for _, _, raw, _ in recorded] == [raw for t, _, raw in written if t == '/chatter']
    assert '/never/published: never published' in rec.output()
