"""Tests of the NavINST importer on the real Kingston dataset (bags built in tmp_path)."""

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from riss_kfpci.cli import import_navinst as cli
from riss_kfpci.core.samples import (
    GnssFix,
    GnssVelocity,
    GyroSample,
    SpeedSample,
    TemperatureSample,
)
from riss_kfpci.io import bags, navinst
from riss_kfpci.io.converters import odometry_azimuth_rad
from riss_kfpci.io.gyro_errors import (
    apply_gyro_errors,
    gyro_error_components,
    TEMPERATURE_AMBIENT_C,
    TEMPERATURE_COEFFICIENT_RADPS_PER_K,
    TEMPERATURE_NOISE_C,
)

DATASET = Path(__file__).resolve().parents[3] / 'shared' / 'datasets' / \
    'navinst-kingston-2008-06-23'

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not DATASET.is_dir(), reason=f'dataset not at {DATASET}')]


def load(name: str) -> dict:
    return scipy.io.loadmat(DATASET / name, squeeze_me=True, struct_as_record=False)


@pytest.fixture(scope='module')
def imported(tmp_path_factory):
    """Import the dataset once without gyro errors and read the bag back."""
    out = tmp_path_factory.mktemp('navinst') / 'kingston'
    summary = navinst.import_navinst(DATASET, out)
    return summary, bags.read_bag(out)


def test_gps_time_to_utc_closed_form():
    # 1980-01-06 + 1485 weeks + 152142 s - 14 s = 2008-06-23 18:15:28 UTC
    assert int(navinst.gps_to_unix_ns(152142)) == 1_214_244_928 * 10 ** 9
    assert int(navinst.gps_to_unix_ns(152143.09)) == 1_214_244_929_090_000_000


def test_message_counts(imported):
    summary, data = imported
    assert summary.messages == {'/imu/data': 35305, '/vehicle/speed': 3532, '/gps/fix': 3532,
                                '/gps/vel': 3533, '/reference/fix': 3530,
                                '/reference/odometry': 3530}
    assert summary.skipped_rows == dict.fromkeys(navinst.FILES, 0)
    assert len(data.reference) == 3530
    assert all(math.isfinite(r.azimuth_rad) for r in data.reference)
    assert data.start_ns == summary.start_ns == 1_214_244_928 * 10 ** 9
    assert (summary.end_ns - summary.start_ns) * 1e-9 == pytest.approx(3532.0)


def test_gyro_sign_against_reference_azimuth_rate(imported):
    _, data = imported
    gyro = [s for s in data.samples if isinstance(s, GyroSample)]
    t_gyro = np.array([s.stamp_ns for s in gyro]) * 1e-9
    rate = np.array([s.rate_z_radps for s in gyro])
    t_ref = np.array([r.stamp_ns for r in data.reference]) * 1e-9
    azimuth = np.unwrap([r.azimuth_rad for r in data.reference])
    azimuth_rate = np.diff(azimuth) / np.diff(t_ref)
    # mean gyro rate over each reference interval (t_ref[i], t_ref[i+1]]
    index = np.searchsorted(t_ref, t_gyro, side='left') - 1
    inside = (index >= 0) & (index < azimuth_rate.size)
    mean_rate = (np.bincount(index[inside], rate[inside], azimuth_rate.size)
                 / np.maximum(np.bincount(index[inside], None, azimuth_rate.size), 1))
    correlation = np.corrcoef(mean_rate, azimuth_rate)[0, 1]
    assert correlation < -0.98  # z up counter-clockwise, azimuth clockwise
    slope = np.polyfit(mean_rate, azimuth_rate, 1)[0]
    assert slope == pytest.approx(-1.0, abs=0.03)


def test_imu_axes_converted_to_rep103(imported):
    summary, _ = imported
    mat = load(navinst.FILES['imu'])
    first = next(m for _, _, _, m in bags.iter_messages(summary.out_path, ['/imu/data']))
    w, f = mat['w'], mat['f']
    assert (first.angular_velocity.x, first.angular_velocity.y, first.angular_velocity.z) == (
        w.y[0], -w.x[0], w.z[0])
    assert (first.linear_acceleration.x, first.linear_acceleration.y,
            first.linear_acceleration.z) == (f.y[0], -f.x[0], f.z[0])
    assert first.orientation_covariance[0] == -1.0


def test_speed_is_the_measured_1hz_obd_and_agrees_with_reference(imported):
    _, data = imported
    speeds = [s for s in data.samples if isinstance(s, SpeedSample)]
    assert [s.speed_mps for s in speeds] == list(load(navinst.FILES['speed'])['CarChip_Speed_1HZ'])
    ins = load(navinst.FILES['reference'])
    ref_speed = np.hypot(ins['INS_ve'], ins['INS_vn'])
    ref_t = navinst.gps_to_unix_ns(ins['INS_second'])
    odo = np.interp(ref_t, [s.stamp_ns for s in speeds], [s.speed_mps for s in speeds])
    moving = ref_speed > 3.0
    ratio = np.median(odo[moving] / ref_speed[moving])
    assert ratio == pytest.approx(0.99, abs=0.01)  # the README's ~1 % low OBD speed


def test_gps_fix_and_velocity_values(imported):
    _, data = imported
    pos = load(navinst.FILES['gps_fix'])
    fixes = [s for s in data.samples if isinstance(s, GnssFix)]
    assert np.degrees([f.lat_rad for f in fixes]) == pytest.approx(pos['BGP_Lat'], abs=1e-12)
    assert [f.std_east_m for f in fixes] == pytest.approx(pos['BGP_Long_std'], rel=1e-12)
    assert [f.std_north_m for f in fixes] == pytest.approx(pos['BGP_Lat_std'], rel=1e-12)
    assert {f.status for f in fixes} == {0}
    vel = load(navinst.FILES['gps_vel'])
    velocities = [s for s in data.samples if isinstance(s, GnssVelocity)]
    assert [v.v_east_mps for v in velocities] == list(vel['BGV_ve'])
    assert [v.v_north_mps for v in velocities] == list(vel['BGV_vn'])


def test_cli_adds_seeded_gyro_errors(tmp_path, imported):
    _, clean = imported
    out = tmp_path / 'adi'
    assert cli.main([str(DATASET), str(out), '--gyro-errors', 'adi', '--seed', '3']) == 0
    gyro = [s.rate_z_radps for s in bags.read_bag(out).samples if isinstance(s, GyroSample)]
    mat = load(navinst.FILES['imu'])
    expected = apply_gyro_errors(mat['IMU_second'], mat['w'].z, 'adi', 3,
                                 forward_accel_mps2=mat['f'].y, lateral_accel_mps2=-mat['f'].x)
    assert np.array_equal(gyro, expected)
    clean_gyro = [s.rate_z_radps for s in clean.samples if isinstance(s, GyroSample)]
    assert np.mean(np.array(gyro) - clean_gyro) != 0.0


def test_cli_adds_the_temperature_that_drives_the_thermal_drift(tmp_path):
    out = tmp_path / 'mems'
    assert cli.main([str(DATASET), str(out), '--gyro-errors', 'mems', '--seed', '3',
                     '--temperature']) == 0
    data = bags.read_bag(out)
    temperatures = [s for s in data.samples if isinstance(s, TemperatureSample)]
    mat = load(navinst.FILES['imu'])
    errors = gyro_error_components(mat['IMU_second'], mat['w'].z, 'mems', 3)
    assert len(temperatures) == math.ceil(mat['IMU_second'][-1] - mat['IMU_second'][0])
    t_s = mat['IMU_second'][0] + np.arange(len(temperatures))
    drift = np.interp(t_s, mat['IMU_second'], errors.thermal_drift_radps)
    celsius = np.array([s.temperature_c for s in temperatures])
    expected = TEMPERATURE_AMBIENT_C + drift / TEMPERATURE_COEFFICIENT_RADPS_PER_K
    assert np.std(celsius - expected) == pytest.approx(TEMPERATURE_NOISE_C, rel=0.1)
    assert np.ptp(expected) > 5.0  # the warm-up (0.1 deg/s) and the swing of the profile


def test_cli_names_missing_files(tmp_path, capsys):
    (tmp_path / 'rover' / 'Mat').mkdir(parents=True)
    (tmp_path / navinst.FILES['imu']).write_bytes((DATASET / navinst.FILES['imu']).read_bytes())
    assert cli.main([str(tmp_path), str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err
    assert 'rover/Mat/BESTGPSPOS.mat' in err and 'OBDII_Speed' in err
    assert 'f_w_IMSseconds_dt.mat' not in err
    assert 'Traceback' not in err
    assert not (tmp_path / 'out').exists()


def test_cli_refuses_existing_output(tmp_path, capsys):
    (tmp_path / 'out').mkdir()
    assert cli.main([str(DATASET), str(tmp_path / 'out')]) == 2
    assert 'output exists' in capsys.readouterr().err


def test_cli_help(capsys):
    assert cli.main(['--help']) == 0
    text = capsys.readouterr().out
    assert '--gyro-errors {none,adi,tactical,mems,automotive}' in text
    assert 'BESTGPSPOS.mat' in text


def test_message_fields_follow_the_topic_contract(imported):
    summary, _ = imported
    firsts = {}
    for topic, _, _, msg in bags.iter_messages(summary.out_path):
        firsts.setdefault(topic, msg)
        if len(firsts) == 6:
            break
    fix = firsts['/gps/fix']
    assert fix.position_covariance_type == 2 and fix.status.status == 0  # DIAGONAL_KNOWN, FIX
    pos = load(navinst.FILES['gps_fix'])
    assert list(fix.position_covariance[[0, 4, 8]]) == pytest.approx(
        [pos['BGP_Long_std'][0] ** 2, pos['BGP_Lat_std'][0] ** 2, pos['BGP_Alt_std'][0] ** 2])
    odom = firsts['/reference/odometry']
    assert (odom.header.frame_id, odom.child_frame_id) == ('map', 'base_link')
    p = odom.pose.pose.position
    assert (p.x, p.y, p.z) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)  # datum: first fix
    ins = load(navinst.FILES['reference'])
    assert math.degrees(odometry_azimuth_rad(odom)) == pytest.approx(ins['INS_Azi'][0])
    assert math.hypot(odom.twist.twist.linear.x, odom.twist.twist.linear.y) == pytest.approx(
        math.hypot(ins['INS_ve'][0], ins['INS_vn'][0]))
