"""Tests of riss_kfpci_calibrate on the embedded bag and on seeded simulated drives."""

import dataclasses
import logging
import math
from pathlib import Path
import re

import pytest
import yaml

from riss_kfpci.cli import calibrate, replay
from riss_kfpci.core.config import DEG, EngineConfig
from riss_kfpci.core.constants import NODE_NAME
from riss_kfpci.core.samples import GnssFix, GnssVelocity, GyroSample
from riss_kfpci.io.bags import write_samples_bag
from riss_kfpci.io.calibration import DriveRecorder
from riss_kfpci.io.gyro_errors import GYRO_SPECS
from riss_kfpci.io.params import load_parameters
from riss_kfpci.io.simulator import KMH, simulate_drive, SimulationConfig, write_drive_bag

ROOT = Path(__file__).resolve().parents[1]
SIM_URBAN = ROOT / 'bags' / 'sim_urban'
HUSKY_BAG = ROOT.parent / 'shared' / 'datasets' / 'robot-localization-test1' / 'test1.bag'
PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


def run(argv, capsys) -> tuple[int, str]:
    code = calibrate.main([str(a) for a in argv])
    return code, capsys.readouterr().err


def obd_config(grade: str, **changes) -> SimulationConfig:
    """A drive of one gyro grade with OBD speed (zero below 5 km/h) and creeping turns."""
    return SimulationConfig(gyro_profile=grade, gyro_quadratic_at_30dps_radps=0.0,
                            gyro_cubic_at_30dps_radps=0.0, odo_zero_below_mps=5.0 * KMH,
                            creep_probability=0.5, **changes)


def test_embedded_bag_gives_a_params_file_the_tools_take(tmp_path, capsys, caplog):
    output, report = tmp_path / 'params.yaml', tmp_path / 'report'
    caplog.set_level(logging.INFO, 'riss_kfpci')
    code, err = run([SIM_URBAN, '--output', output, '--report', report], capsys)
    assert code == 0, err
    assert 'calibrate: reading: 49 % of' in caplog.text
    document = yaml.safe_load(output.read_text())
    values = document[NODE_NAME]['ros__parameters']
    loaded = load_parameters(output).engine
    assert loaded == EngineConfig.from_mapping(values)
    # sim_urban: the adi gyro (ARW 3 deg/sqrt(h)), an odometer 0.2 s late and ~1 % low.
    assert loaded.gyro_noise_radps == pytest.approx(GYRO_SPECS['adi'].arw_rad_per_sqrt_s,
                                                    rel=0.1)
    assert loaded.odo_lag_s == pytest.approx(0.2, abs=0.05)
    assert 0.008 * 2 <= loaded.odo_scale_init_std <= 0.012 * 2 + 1e-9
    # GPS velocity noise 0.07 m/s measured, written at least at the floor (0.1 m/s).
    assert loaded.gnss_velocity_std_default_mps == EngineConfig().gnss_velocity_std_floor_mps
    assert re.search(r'epochs at rest \(per axis\): 0\.0[67]\d* m/s', output.read_text())
    assert loaded.gnss_position_std_default_m == pytest.approx(math.hypot(1.2, 0.3), rel=0.3)
    # Every value has a comment above it saying where it came from.
    lines = output.read_text().splitlines()
    for k, line in enumerate(lines):
        if line.startswith('    ') and not line.lstrip().startswith('#'):
            assert lines[k - 1].lstrip().startswith('# ')
    assert 'Allan deviation of' in output.read_text()
    text = (report / 'report.md').read_text()
    assert 'Allan deviation at rest' in text and 'odo_lag_s' in text
    assert 'additive offset' in text
    assert 'lag per 900 s of the drive: 0-900 s +0.2' in text  # a lag of its own, steady
    assert 'lag drifts' not in text and 'lag drifts' not in caplog.text
    assert not loaded.self_calibration and not loaded.learn_odo_lag  # a steady lag: kept
    for image in ('allan.png', 'odometer_lag.png', 'odometer_offset.png'):
        assert (report / image).read_bytes().startswith(PNG_SIGNATURE)
    replayed = tmp_path / 'replayed'
    assert replay.main([str(SIM_URBAN), '--output', str(replayed), '--params', str(output),
                        '-q']) == 0
    assert (replayed / 'metadata.yaml').exists()


@pytest.mark.parametrize('grade, seed', [('tactical', 1), ('mems', 2), ('automotive', 3)])
def test_simulated_gyro_figures_are_recovered(tmp_path, capsys, grade, seed):
    drive = simulate_drive(seed, 900.0, obd_config(grade))
    bag, output = tmp_path / 'bag', tmp_path / 'params.yaml'
    write_drive_bag(bag, drive)
    code, err = run([bag, '--output', output, '-q'], capsys)
    assert code == 0, err
    calibrated = load_parameters(output).engine
    spec = GYRO_SPECS[grade]
    assert calibrated.gyro_noise_radps == pytest.approx(spec.arw_rad_per_sqrt_s, rel=0.1)
    # The bias instability from short stops is an upper bound, never far below the truth;
    # what is written is what the GPS courses allow the KF, between that and the prior.
    at_rest = float(re.search(r'at least the figure at rest ([0-9.e+-]+) deg/s',
                              output.read_text()).group(1)) * DEG
    assert 0.7 * spec.bias_instability_radps <= at_rest <= 5.0 * spec.bias_instability_radps
    written = calibrated.gyro_bias_std_radps  # beside at_rest as printed, to 4 digits
    assert 0.999 * at_rest <= written <= 1.001 * max(at_rest, EngineConfig().gyro_bias_std_radps)
    if grade == 'tactical':  # the courses cannot resolve 1 deg/h: what they allow, 2-20 x
        assert 2.0 * at_rest < written < 20.0 * at_rest
    constant_bias = abs(drive.gyro_errors.constant_bias_radps)
    assert calibrated.gyro_bias_init_std_radps >= 0.8 * constant_bias
    assert calibrated.odo_lag_s == pytest.approx(SimulationConfig().odo_lag_s, abs=0.05)


def test_params_topics_and_values_are_carried(tmp_path, capsys):
    params = tmp_path / 'in.yaml'
    params.write_text(yaml.safe_dump({NODE_NAME: {'ros__parameters': {
        'imu_topic': '/imu/data', 'speed_msg_type': 'TwistStamped', 'gnss_timeout_s': 4.0,
        'odo_lag_s': 0.5}}}))
    output = tmp_path / 'params.yaml'
    code, err = run([SIM_URBAN, '--output', output, '--params', params, '-q'], capsys)
    assert code == 0, err
    loaded = load_parameters(output)
    assert loaded.node['imu_topic'] == '/imu/data'
    assert loaded.node['speed_msg_type'] == 'TwistStamped'
    assert loaded.engine.gnss_timeout_s == 4.0
    assert loaded.engine.odo_lag_s == pytest.approx(0.2, abs=0.05)  # calibrated, not carried


@pytest.mark.skipif(not HUSKY_BAG.is_file(), reason=f'robot_localization bag not found at '
                                                   f'{HUSKY_BAG}')
def test_a_foreign_bag_with_its_topics(tmp_path, capsys, caplog):
    """robot_localization's Husky bag: ROS 1, IMU y up, 1 m/s, no GPS velocity, one short stop."""
    params = tmp_path / 'husky.yaml'
    params.write_text(yaml.safe_dump({NODE_NAME: {'ros__parameters': {
        'speed_topic': '/husky_velocity_controller/odom', 'speed_msg_type': 'Odometry',
        'gps_fix_topic': '/fix'}}}))
    output = tmp_path / 'params.yaml'
    code, err = run([HUSKY_BAG, '--output', output, '--params', params], capsys)
    assert code == 0, err
    loaded = load_parameters(output)
    assert loaded.node['speed_msg_type'] == 'Odometry' and loaded.node['gps_fix_topic'] == '/fix'
    # Its gyro at rest about y: a MEMS-grade white noise, not the z axis' (near zero) one.
    assert 0.3 * DEG / 60.0 < loaded.engine.gyro_noise_radps < 10.0 * DEG / 60.0
    assert loaded.engine.odo_lag_s == EngineConfig().odo_lag_s  # no GPS velocity: not estimated
    assert 'odo_lag_s and odo_scale_init_std not estimated' in caplog.text
    assert 's at rest: the gyro figures are uncertain' in caplog.text


def test_an_odometer_clock_that_drifts_is_reported(tmp_path, capsys, caplog):
    """The lag 0.2 s at the start, 300 ppm less every second: -0.4 s after 2000 s."""
    bag, output = tmp_path / 'bag', tmp_path / 'params.yaml'
    write_drive_bag(bag, simulate_drive(9, 2000.0, SimulationConfig(odo_clock_drift_ppm=-300.0)))
    code, err = run([bag, '--output', output, '--report', tmp_path / 'report'], capsys)
    assert code == 0, err
    assert re.search(r'the odometer lag drifts over the drive \(\+0\.0[5-8] s from 0 s, '
                     r'-0\.2[0-3] s from 900 s', caplog.text), caplog.text
    written = load_parameters(output).engine
    assert written.odo_lag_s == pytest.approx(-0.1, abs=0.05)
    # One lag cannot follow a drift: the engine learns the lag on, the rest stays.
    assert written.learn_odo_lag and not written.self_calibration


@pytest.mark.slow
def test_the_gyro_temperature_coefficient_is_written_when_the_drive_vouches_for_it(
        tmp_path, capsys, caplog):
    # seed 23 of the simulated MEMS gyro: 0.01 deg/s per K, its warm-up and a slow swing
    config = SimulationConfig(gyro_profile='mems', temperature=True)
    long_bag, short_bag = tmp_path / 'long', tmp_path / 'short'
    write_drive_bag(long_bag, simulate_drive(23, 3000.0, config))
    write_drive_bag(short_bag, simulate_drive(23, 900.0, config))
    code, err = run([long_bag, '--output', tmp_path / 'long.yaml'], capsys)
    assert code == 0, err
    written = load_parameters(tmp_path / 'long.yaml').engine
    assert written.gyro_temperature_coefficient_radps_per_k == pytest.approx(
        config.temperature_coefficient_radps_per_k, rel=0.6)
    assert "the engine's bias against the IMU temperature over" in (
        tmp_path / 'long.yaml').read_text()
    code, err = run([short_bag, '--output', tmp_path / 'short.yaml'], capsys)
    assert code == 0, err
    assert 'gyro_temperature_coefficient_radps_per_k not written' in caplog.text
    assert math.isnan(
        load_parameters(tmp_path / 'short.yaml').engine.gyro_temperature_coefficient_radps_per_k)


def test_no_stops_is_a_one_line_error(tmp_path, capsys):
    drive = simulate_drive(4, 300.0, SimulationConfig(initial_stop_s=2.0, stop_probability=0.0))
    bag = tmp_path / 'bag'
    write_drive_bag(bag, drive)
    code, err = run([bag, '--output', tmp_path / 'p.yaml'], capsys)
    assert code == 2
    assert err.splitlines()[-1].startswith('riss_kfpci_calibrate: error: ')
    assert 'no stationary stretch' in err and not (tmp_path / 'p.yaml').exists()


def test_no_valid_gps_is_a_one_line_error(tmp_path, capsys):
    drive = simulate_drive(5, 200.0)
    samples = [dataclasses.replace(s, status=-1) if isinstance(s, GnssFix) else s
               for s in drive.samples()]
    bag = tmp_path / 'bag'
    write_samples_bag(bag, samples)
    code, err = run([bag, '--output', tmp_path / 'p.yaml'], capsys)
    assert code == 2 and 'no valid GPS fix' in err.splitlines()[-1]


def test_the_drive_keeps_the_gps_the_engine_would_take():
    """A velocity with a covariance the engine refuses, a fix out of range: not recorded."""
    recorder = DriveRecorder()
    recorder.add(GyroSample(0, 0.0))
    recorder.add(GnssVelocity(1_000_000_000, 3.0, 4.0, std_mps=-1.0))   # refused
    recorder.add(GnssVelocity(2_000_000_000, 3.0, 4.0))                 # no std: kept
    recorder.add(GnssFix(1_000_000_000, 0.8, 7.0, 80.0))                # longitude > pi
    recorder.add(GnssFix(2_000_000_000, 0.8, -1.3, 80.0, std_east_m=2.0, std_north_m=2.0))
    drive = recorder.drive()
    assert drive.vel_t.tolist() == [2.0] and math.isnan(drive.vel_std_mps[0])
    assert drive.fix_t.tolist() == [2.0]


def test_too_short_is_a_one_line_error(tmp_path, capsys):
    bag = tmp_path / 'bag'
    write_drive_bag(bag, simulate_drive(6, 45.0))
    code, err = run([bag, '--output', tmp_path / 'p.yaml'], capsys)
    assert code == 2 and 'too short: 45 s' in err.splitlines()[-1]


def test_bad_paths_are_one_line_errors(tmp_path, capsys):
    code, err = run([tmp_path / 'missing', '--output', tmp_path / 'p.yaml'], capsys)
    assert code == 2 and 'bag not found' in err
    existing = tmp_path / 'exists.yaml'
    existing.write_text('keep: 1\n')
    code, err = run([SIM_URBAN, '--output', existing], capsys)
    assert code == 2 and 'output exists' in err and existing.read_text() == 'keep: 1\n'
    report = tmp_path / 'report'
    report.mkdir()
    (report / 'old.md').write_text('old')
    code, err = run([SIM_URBAN, '--output', tmp_path / 'p.yaml', '--report', report], capsys)
    assert code == 2 and 'not empty' in err and not (tmp_path / 'p.yaml').exists()
    code, err = run([SIM_URBAN, '--output', tmp_path / 'no' / 'p.yaml'], capsys)
    assert code == 2 and 'folder does not exist' in err


def test_help_explains(capsys):
    assert calibrate.main(['--help']) == 0
    text = capsys.readouterr().out
    assert 'Allan deviation' in text and '--params-file' in text and '--report' in text
