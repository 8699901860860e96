"""
riss_kfpci_node over DDS with a stack it was not made for (issue 13).

A player publishes a drive with driver-style names (``/imu/data_raw`` from an IMU mounted y up,
with its specific force; ``/odom`` as nav_msgs/Odometry; ``/fix``; ``/fix_velocity``); the node
is connected by remapping, by a params file, and in a namespace; TF where tf2_ros exists.
"""

import math
from pathlib import Path
import signal
import time

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import yaml

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.earth import LocalTangentPlane
from riss_kfpci.core.replay import run_offline
from riss_kfpci.io import bags
from riss_kfpci.io.foreign import DRIVER_TOPICS, remount_imu
from riss_kfpci.io.msgtypes import ODOMETRY
from riss_kfpci.ros.tf import tf2_ros_available
from ros_helpers import diagnostic_status, diagnostic_values, simulate_drive

pytestmark = pytest.mark.ros

DETERMINISTIC = ('-p', 'input_reliability:=reliable', '-p', 'input_queue_depth:=20000',
                 '-p', 'reorder_window_s:=0.2', '-p', 'diagnostics_period_s:=0.5')
REMAPPED = ('-r', 'imu/data:=/imu/data_raw', '-r', 'vehicle/speed:=/odom', '-r',
            'gps/fix:=/fix', '-r', 'gps/vel:=/fix_velocity', '-p', 'speed_msg_type:=Odometry')


@pytest.fixture(scope='module')
def driver_drive():
    """A 60 s drive, its IMU mounted y up (roll 90 deg) with the specific force."""
    drive = simulate_drive(duration_s=60.0, imu_hz=50.0)
    samples = remount_imu([s for _, s in drive.records], math.pi / 2, 0.0)
    return samples


def driver_bag(path: Path, samples, prefix: str = '') -> Path:
    topics = bags.TopicNames(**{role: prefix + topic for role, topic in DRIVER_TOPICS.items()
                                if role in ('imu', 'speed', 'gps_fix', 'gps_vel')})
    bags.write_samples_bag(path, samples, topics=topics, speed_msgtype=ODOMETRY)
    return path


def run_node(ros, collect, bag: Path, node_args, odometry_topic: str, topics) -> dict:
    """Start the node, play the bag into it (reliable, 5x), return its outputs and log."""
    collector = collect({odometry_topic: Odometry, '/diagnostics': DiagnosticArray})
    node = ros.node(*DETERMINISTIC, *node_args)
    collector.wait_for(collector.matched, 60.0, 'the node to start')
    play = ros.play(bag, '--topics', *topics, '--rate', '5', '--wait-for-subscribers', '1',
                    '--start-delay', '0.5')
    assert play.wait(120.0) == 0, play.output()
    collector.wait_for(lambda: len(collector.get(odometry_topic)) >= 2900, 60.0,
                       'the solutions')
    diagnostics = collector.get('/diagnostics')[-1]
    assert node.stop(signal.SIGINT) == 0
    return {'odometry': collector.get(odometry_topic), 'diagnostics': diagnostics,
            'log': node.output()}


def check_against_offline(run: dict, samples, diagnostics_suffix: str = 'navigation') -> None:
    """The node's track is the offline replay's (same inputs); the mount came from gravity."""
    offline = run_offline(sorted(samples, key=lambda s: s.stamp_ns), EngineConfig())
    first = offline[0]
    datum = LocalTangentPlane(first.lat_rad, first.lon_rad, first.alt_m)
    expected = {s.stamp_ns: datum.point_to_enu(s.lat_rad, s.lon_rad, s.alt_m) for s in offline}
    gaps = []
    for msg in run['odometry']:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        east, north, _ = expected[stamp]
        gaps.append(math.hypot(msg.pose.pose.position.x - east,
                               msg.pose.pose.position.y - north))
    assert len(gaps) >= 2900 and max(gaps) <= 0.5
    values = diagnostic_values(diagnostic_status(run['diagnostics'], diagnostics_suffix))
    assert values['heading_initialized'] == 'True'
    assert values['imu_mount'].startswith('up = +y')


def test_driver_names_connected_by_remapping(ros, collect, tmp_path, driver_drive):
    bag = driver_bag(tmp_path / 'driver', driver_drive)
    run = run_node(ros, collect, bag, REMAPPED, '/riss_kfpci/odometry',
                   ('/imu/data_raw', '/odom', '/fix', '/fix_velocity'))
    check_against_offline(run, driver_drive)
    assert 'imu /imu/data_raw, speed /odom, gps_fix /fix, gps_vel /fix_velocity' in run['log']


def test_driver_names_connected_by_a_params_file(ros, collect, tmp_path, driver_drive):
    bag = driver_bag(tmp_path / 'driver', driver_drive)
    params = tmp_path / 'driver.yaml'
    params.write_text(yaml.safe_dump({'riss_kfpci_node': {'ros__parameters': {
        'imu_topic': 'imu/data_raw', 'speed_topic': 'odom', 'speed_msg_type': 'Odometry',
        'gps_fix_topic': 'fix', 'gps_vel_topic': 'fix_velocity', 'imu_topci': 'typo'}}}))
    run = run_node(ros, collect, bag, ('--params-file', str(params)), '/riss_kfpci/odometry',
                   ('/imu/data_raw', '/odom', '/fix', '/fix_velocity'))
    check_against_offline(run, driver_drive)
    assert 'unknown parameter imu_topci (ignored); did you mean imu_topic?' in run['log']


def test_a_namespaced_node(ros, collect, tmp_path, driver_drive):
    """-r __ns:=/car1: inputs, outputs and the diagnostics names follow the namespace."""
    bag = driver_bag(tmp_path / 'car1', driver_drive, prefix='/car1')
    params = tmp_path / 'car1.yaml'
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'imu_topic': 'imu/data_raw', 'speed_topic': 'odom', 'speed_msg_type': 'Odometry',
        'gps_fix_topic': 'fix', 'gps_vel_topic': 'fix_velocity'}}}))
    run = run_node(ros, collect, bag, ('-r', '__ns:=/car1', '--params-file', str(params)),
                   '/car1/riss_kfpci/odometry',
                   ('/car1/imu/data_raw', '/car1/odom', '/car1/fix', '/car1/fix_velocity'))
    check_against_offline(run, driver_drive, 'car1/riss_kfpci_node: navigation')
    assert 'imu /car1/imu/data_raw' in run['log'] and '/car1/riss_kfpci/odometry' in run['log']


@pytest.mark.skipif(not tf2_ros_available(),
                    reason='tf2_ros is not importable (the PyPI wheels have none): no TF')
def test_tf_is_published(ros, collect, tmp_path, driver_drive):
    from tf2_msgs.msg import TFMessage
    bag = driver_bag(tmp_path / 'driver', driver_drive)
    collector = collect({'/tf': TFMessage})
    run_node(ros, collect, bag, (*REMAPPED, '-p', 'publish_tf:=true'), '/riss_kfpci/odometry',
             ('/imu/data_raw', '/odom', '/fix', '/fix_velocity'))
    transforms = [t for msg in collector.get('/tf') for t in msg.transforms]
    assert transforms and {(t.header.frame_id, t.child_frame_id) for t in transforms} == {
        ('map', 'base_link')}
    assert np.isfinite([t.transform.translation.x for t in transforms]).all()


def test_without_tf2_ros_publish_tf_says_so(ros, tmp_path):
    if tf2_ros_available():
        pytest.skip('tf2_ros is importable here: test_tf_is_published covers it')
    node = ros.node('-p', 'publish_tf:=true')
    deadline = time.monotonic() + 60.0
    while 'tf2_ros is not importable' not in node.output() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert 'publish_tf is set but tf2_ros is not importable' in node.output()
    assert node.stop(signal.SIGINT) == 0
