"""
Bags as other vehicles bring them (issue 13), through the real command lines.

robot_localization's Husky bag (ROS 1, its own topic names, an IMU mounted y up, no GPS
velocity) with a params file that only names its topics and speed type; and the embedded drive
written again with the IMU turned z down, y up and tilted 10 deg (with its specific force),
without GPS velocity, and with driver-style topic names in a params file.
"""

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from riss_kfpci.cli import evaluate, replay
from riss_kfpci.io.bags import iter_messages, read_bag, write_samples_bag
from riss_kfpci.io.foreign import DRIVER_TOPICS, remount_imu, without_gnss_velocity
from riss_kfpci.io.msgtypes import ODOMETRY

ROOT = Path(__file__).resolve().parents[1]
HUSKY_BAG = ROOT.parent / 'shared' / 'datasets' / 'robot-localization-test1' / 'test1.bag'
SIM_BAG = ROOT / 'bags' / 'sim_urban'
SIM_OUTAGES = ('306:60', '471:60', '640:60', '781:60')  # evaluate's placement, seed 0


def run_evaluate(bag: Path, tmp_path: Path, outages, *extra: str) -> dict:
    report = tmp_path / f'report_{bag.name}'
    argv = [str(bag), '--methods', 'kf', '--report', str(report), '-q', *extra]
    argv += [a for outage in outages for a in ('--outage', outage)]
    assert evaluate.main(argv) == 0
    return json.loads((report / 'results.json').read_text())['cases'][0]['methods']['kf']


def replayed_track(bag: Path, out: Path, *extra: str) -> np.ndarray:
    """riss_kfpci_replay's solution: (stamp, east, north, yaw) per output odometry message."""
    assert replay.main([str(bag), '--output', str(out), '-q', *extra]) == 0
    rows = []
    for _, _, _, msg in iter_messages(out, ['/riss_kfpci/odometry']):
        q = msg.pose.pose.orientation
        rows.append((msg.header.stamp.sec * 1e9 + msg.header.stamp.nanosec,
                     msg.pose.pose.position.x, msg.pose.pose.position.y,
                     math.atan2(2.0 * q.w * q.z, 1.0 - 2.0 * q.z * q.z)))
    return np.array(rows)


@pytest.mark.skipif(not HUSKY_BAG.is_file() and not os.environ.get('CI'),
                    reason=f'robot_localization bag not found at {HUSKY_BAG}')
def test_the_husky_bag_as_it_comes(tmp_path):
    """
    Its topics and speed type in a params file, nothing converted; GPS withheld 30 s twice.

    The heading comes from the track at 1 m/s, the IMU mount (y up) from gravity.
    """
    params = tmp_path / 'husky.yaml'
    params.write_text('riss_kfpci_node:\n  ros__parameters:\n'
                      '    speed_topic: /husky_velocity_controller/odom\n'
                      '    speed_msg_type: Odometry\n'
                      '    gps_fix_topic: /fix\n')
    kf = run_evaluate(HUSKY_BAG, tmp_path, ('100:30', '250:30'), '--params', str(params),
                      '--reference-topic', '/fix')
    summary = kf['summary']
    assert summary['evaluated'] == 2
    assert summary['gnss_median_m'] <= 1.0  # the GPS-aided track agrees with the fixes
    for outage in kf['outages']:
        # The error at the withheld fixes, reported and bounded (issue target: 8 m at 30 s).
        assert outage['points'] >= 50 and outage['final_m'] <= 8.0 and outage['max_m'] <= 8.0


@pytest.fixture(scope='module')
def sim():
    return read_bag(SIM_BAG)


def write_variant(path: Path, data, samples, **kwargs) -> Path:
    write_samples_bag(path, sorted(samples, key=lambda s: s.stamp_ns), data.reference, **kwargs)
    return path


@pytest.mark.slow
@pytest.mark.parametrize('name, roll_deg, pitch_deg, tolerance_m', [
    ('z_down', 180.0, 0.0, 1e-6), ('y_up', 90.0, 0.0, 1e-6), ('tilted', 10.0, 0.0, 1e-3),
    ('tilted_pitch', 0.0, -10.0, 1e-3)])
def test_a_turned_imu_gives_the_upright_solution(sim, tmp_path, name, roll_deg, pitch_deg,
                                                 tolerance_m):
    """Gravity at the 30 s start tells the mount; exact swaps give the same solution."""
    upright = replayed_track(SIM_BAG, tmp_path / 'upright')
    bag = write_variant(tmp_path / name, sim, remount_imu(sim.samples, math.radians(roll_deg),
                                                          math.radians(pitch_deg)))
    turned = replayed_track(bag, tmp_path / f'{name}_out')
    assert turned.shape == upright.shape
    assert np.max(np.hypot(*(turned[:, 1:3] - upright[:, 1:3]).T)) <= tolerance_m


@pytest.mark.slow
def test_a_z_down_imu_with_its_mount_parameter(sim, tmp_path):
    """The mount parameter alone (no gravity used) gives the same solution."""
    upright = replayed_track(SIM_BAG, tmp_path / 'upright')
    bag = write_variant(tmp_path / 'z_down', sim, remount_imu(sim.samples, math.pi, 0.0))
    params = tmp_path / 'mount.yaml'
    params.write_text('imu_mount_roll_deg: 180.0\n')
    turned = replayed_track(bag, tmp_path / 'z_down_out', '--params', str(params))
    assert np.max(np.hypot(*(turned[:, 1:3] - upright[:, 1:3]).T)) <= 1e-6


@pytest.mark.slow
def test_without_gps_velocity_the_heading_comes_from_the_track(sim, tmp_path):
    """Heading initialized, outage errors within 30 % of the drive with GPS velocity."""
    with_velocity = run_evaluate(SIM_BAG, tmp_path, SIM_OUTAGES)['summary']
    bag = write_variant(tmp_path / 'no_vel', sim, without_gnss_velocity(sim.samples))
    without = run_evaluate(bag, tmp_path, SIM_OUTAGES)['summary']
    assert without['evaluated'] == 4
    assert without['mean_max_m'] <= 1.3 * with_velocity['mean_max_m']
    assert without['gnss_median_m'] <= 2.0


@pytest.mark.slow
def test_driver_style_names_in_a_params_file(sim, tmp_path):
    """/imu/data_raw, /odom as nav_msgs/Odometry, /fix, /fix_velocity: the same solution."""
    bag = write_variant(tmp_path / 'driver', sim, sim.samples, topics=DRIVER_TOPICS,
                        speed_msgtype=ODOMETRY)
    params = tmp_path / 'driver.yaml'
    params.write_text('riss_kfpci_node:\n  ros__parameters:\n    imu_topic: imu/data_raw\n'
                      '    speed_topic: odom\n    speed_msg_type: Odometry\n'
                      '    gps_fix_topic: fix\n    gps_vel_topic: fix_velocity\n')
    upright = replayed_track(SIM_BAG, tmp_path / 'upright')
    driver = replayed_track(bag, tmp_path / 'driver_out', '--params', str(params))
    assert driver.shape == upright.shape  # the same within the bag's float round trip:
    assert np.max(np.hypot(*(driver[:, 1:3] - upright[:, 1:3]).T)) <= 1e-6
    assert replay.main([str(bag), '--output', str(tmp_path / 'x'), '-q']) == 2  # no params

