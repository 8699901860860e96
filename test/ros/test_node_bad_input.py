"""
Bad input over DDS: the node keeps running, publishes nothing non-finite, names the problem.

Most faults are injected into one drive, seconds apart, and checked each by its own test on the
shared run; faults that change the whole stream (a silent speed topic, a jump back in time, an
IMU burst, a fix that poisons the altitude) get runs of their own.
"""

from dataclasses import dataclass, replace
import math
from pathlib import Path
import signal

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest

from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.earth import horizontal_distance_m
from riss_kfpci.core.samples import (
    GnssFix,
    GnssVelocity,
    GyroSample,
    SpeedSample,
    TemperatureSample,
)
from riss_kfpci.io.converters import header_stamp_ns
from riss_kfpci.io.msgtypes import COVARIANCE_TYPE_DIAGONAL_KNOWN, COVARIANCE_TYPE_UNKNOWN
from ros_helpers import (
    all_floats,
    Collector,
    DATUM,
    diagnostic_status,
    diagnostic_values,
    Drive,
    fix_record,
    modify,
    offset_ns,
    Processes,
    simulate_drive,
    unique_domain_id,
    write_drive_bag,
)
from test_node import INPUT_TOPICS, OUTPUTS, wait_for_node, wait_until_quiet

pytestmark = pytest.mark.ros

TEMPERATURE_TOPIC = '/imu/temperature'
# Lossless inputs with a queue for any backlog: every injected fault reaches the node.
RELIABLE_INPUTS = ('-p', 'input_reliability:=reliable', '-p', 'input_queue_depth:=20000')


@dataclass
class Run:
    """What one node run published, and how it ended."""

    drive: Drive
    odometry: list
    fixes: list
    diagnostics: list
    exit_code: int
    node_output: str

    def messages(self, suffix: str = 'navigation') -> list[str]:
        return [diagnostic_status(a, suffix).message for a in self.diagnostics]

    def named(self, problem: str) -> bool:
        return any(problem in message for message in self.messages())

    def final_counts(self) -> dict[str, int]:
        values = diagnostic_values(diagnostic_status(self.diagnostics[-1], 'inputs'))
        return {k[len('count_'):]: int(v) for k, v in values.items() if k.startswith('count_')}

    def output_offsets_s(self) -> np.ndarray:
        return np.array([(header_stamp_ns(m) - offset_ns(0.0)) / 1e9 for m in self.fixes])

    def errors_m(self) -> dict[int, float]:
        """Horizontal error of each output at a truth stamp (the last loop, for repeats)."""
        truth = {r.stamp_ns: r for r in self.drive.truth}
        out = {}
        for fix in self.fixes:
            stamp = header_stamp_ns(fix)
            if stamp in truth:
                out[stamp] = float(horizontal_distance_m(
                    math.radians(fix.latitude), math.radians(fix.longitude),
                    truth[stamp].lat_rad, truth[stamp].lon_rad))
        return out


def run_node(tmp: Path, drive: Drive, node_args=(), play_args=(), extra_records=()) -> Run:
    """Start a node, play the drive into it, collect the outputs, stop it with SIGINT."""
    bag = write_drive_bag(tmp / 'input', drive, extra_records)
    log_dir = tmp / 'logs'
    log_dir.mkdir()
    ros = Processes(unique_domain_id(), log_dir)
    collector = Collector(ros.domain_id, OUTPUTS)
    try:
        node = ros.node('-p', 'diagnostics_period_s:=0.25', *node_args)
        wait_for_node(collector)
        temperature = [TEMPERATURE_TOPIC] if drive.samples(TemperatureSample) else []
        play = ros.play(bag, '--topics', *INPUT_TOPICS, *temperature,
                        '--wait-for-subscribers', '1', '--start-delay', '0.5', *play_args)
        assert play.wait(300.0) == 0, play.output()
        wait_until_quiet(collector, '/riss_kfpci/odometry')
        collector.wait_for(lambda: 'imu_topic_silent' in diagnostic_status(
            collector.get('/diagnostics')[-1], 'navigation').message, 30.0,
            'diagnostics after the end of the data')
        assert node.running(), node.output()
        exit_code = node.stop(signal.SIGINT)
        return Run(drive, collector.get('/riss_kfpci/odometry'), collector.get('/riss_kfpci/fix'),
                   collector.get('/diagnostics'), exit_code, node.output())
    finally:
        collector.close()
        ros.stop_all()


def assert_finite_outputs(run: Run) -> None:
    assert run.odometry and len(run.odometry) == len(run.fixes)
    for msg in run.odometry + run.fixes:
        assert all(math.isfinite(v) for v in all_floats(msg))


# ---------------------------------------------------------------------------------------------
# Faults in one drive


def with_stamps_swapped(drive: Drive, kind: type, first_s: float, pairs: int) -> Drive:
    """Swap the stamps of ``pairs`` consecutive pairs of ``kind`` samples from ``first_s``."""
    indices = [i for i, (_, s) in enumerate(drive.records)
               if isinstance(s, kind) and s.stamp_ns >= offset_ns(first_s)]
    records = list(drive.records)
    for k in range(pairs):
        a, b = indices[4 * k], indices[4 * k + 1]
        (arrival_a, sample_a), (arrival_b, sample_b) = records[a], records[b]
        records[a] = (arrival_a, replace(sample_a, stamp_ns=sample_b.stamp_ns))
        records[b] = (arrival_b, replace(sample_b, stamp_ns=sample_a.stamp_ns))
    return Drive(records, drive.truth)


def with_stale_stamp(drive: Drive, kind: type, at_s: float, stamp_s: float) -> Drive:
    """Restamp the ``kind`` sample stamped ``at_s`` with the earlier ``stamp_s``."""
    return modify(drive, kind, (at_s, at_s + 0.001),
                  lambda s: replace(s, stamp_ns=offset_ns(stamp_s)))


def with_duplicates(drive: Drive, kind: type, window_s: tuple[float, float]) -> Drive:
    """Send every ``kind`` sample stamped in the window twice."""
    records = []
    for arrival, sample in drive.records:
        records.append((arrival, sample))
        if isinstance(sample, kind) and offset_ns(window_s[0]) <= sample.stamp_ns < offset_ns(
                window_s[1]):
            records.append((arrival + 1, sample))
    return Drive(records, drive.truth)


def with_temperature(drive: Drive, broken: dict[float, float]) -> Drive:
    """The IMU's temperature at 1 Hz (25 deg C + 0.05 K/s), ``broken`` readings at those s."""
    records = list(drive.records)
    for second in range(70):
        reading = broken.get(float(second), 25.0 + 0.05 * second)
        stamp = offset_ns(second + 0.5)
        records.append((stamp, TemperatureSample(stamp, reading)))
    records.sort(key=lambda record: record[0])
    return Drive(records, drive.truth)


def faulty_drive() -> tuple[Drive, list]:
    """Build a 70 s drive with the faults below; some fixes become raw NavSatFix records."""
    drive = simulate_drive(70.0, seed=5, imu_hz=50.0)
    nan, inf = math.nan, math.inf
    drive = modify(drive, GyroSample, (8.0, 8.05), lambda s: replace(s, rate_z_radps=nan))
    drive = modify(drive, GyroSample, (9.0, 9.03), lambda s: replace(s, rate_z_radps=inf))
    drive = modify(drive, GyroSample, (9.04, 9.05), lambda s: replace(s, rate_z_radps=-inf))
    drive = modify(drive, SpeedSample, (11.0, 11.25), lambda s: replace(s, speed_mps=nan))
    drive = modify(drive, SpeedSample, (12.0, 12.05), lambda s: replace(s, speed_mps=inf))
    drive = modify(drive, GnssFix, (14.0, 14.5), lambda s: replace(s, lat_rad=nan))
    drive = modify(drive, GnssFix, (15.0, 15.5), lambda s: replace(s, lon_rad=inf))
    drive = modify(drive, GnssVelocity, (16.0, 16.5), lambda s: replace(s, v_east_mps=nan))
    drive = modify(drive, GnssFix, (18.0, 18.5), lambda s: replace(s, status=-1))  # NO_FIX
    drive = modify(drive, GnssFix, (19.0, 19.5), lambda s: replace(s, status=-2))  # UNKNOWN
    north_per_rad = DATUM.to_enu(DATUM.lat0_rad + 1e-6, DATUM.lon0_rad)[1] / 1e-6
    drive = modify(drive, GnssFix, (30.0, 31.5),
                   lambda s: replace(s, lat_rad=s.lat_rad + 100.0 / north_per_rad))
    drive = with_duplicates(drive, GyroSample, (36.0, 36.1))
    drive = with_stamps_swapped(drive, GyroSample, 40.0, 3)
    drive = with_duplicates(drive, SpeedSample, (44.0, 44.05))
    drive = with_stale_stamp(drive, SpeedSample, 45.1, 44.5)
    drive = with_temperature(drive, broken={50.0: nan, 52.0: 900.0})
    # Covariances no GnssFix can express: sent as raw NavSatFix fields instead.
    covariances = {21.0: {'position_covariance': np.zeros(9),
                          'position_covariance_type': COVARIANCE_TYPE_DIAGONAL_KNOWN},
                   22.0: {'position_covariance': np.diag([-1.0, 1.0, 1.0]).ravel()},
                   23.0: {'position_covariance': np.zeros(9),
                          'position_covariance_type': COVARIANCE_TYPE_UNKNOWN},
                   24.0: {'position_covariance': np.full(9, nan)}}
    extra, records = [], []
    for arrival, sample in drive.records:
        offset_s = round((sample.stamp_ns - offset_ns(0.0)) / 1e9, 3)
        if isinstance(sample, GnssFix) and offset_s in covariances:
            extra.append(fix_record(sample, arrival, **covariances[offset_s]))
        else:
            records.append((arrival, sample))
    return Drive(records, drive.truth), extra


@pytest.fixture(scope='module')
def faults_run(tmp_path_factory):
    drive, extra = faulty_drive()
    return run_node(tmp_path_factory.mktemp('faults'), drive, RELIABLE_INPUTS, ('--rate', '8'),
                    extra)


def test_faults_never_reach_the_outputs(faults_run):
    assert_finite_outputs(faults_run)


def test_the_node_keeps_running_and_recovers(faults_run):
    assert faults_run.exit_code == 0
    assert faults_run.output_offsets_s().max() > 69.0
    late = [e for stamp, e in faults_run.errors_m().items() if stamp > offset_ns(50.0)]
    assert late and max(late) < 3.0


@pytest.mark.parametrize('problem, count', [
    ('non_finite_gyro', 6), ('non_finite_speed', 4), ('non_finite_fix', 2),
    ('non_finite_velocity', 1), ('no_fix_status', 2), ('fix_covariance_defaulted', 3),
    ('gps_fix_rejected_by_gate', 2), ('duplicate_gyro', 5), ('out_of_order_gyro', 3),
    ('duplicate_speed', 1), ('out_of_order_speed', 1)])
def test_diagnostics_name_each_problem(faults_run, problem, count):
    assert faults_run.named(problem), faults_run.messages()
    assert faults_run.final_counts().get(problem, 0) >= count, faults_run.final_counts()
    levels = {diagnostic_status(a, 'navigation').level for a in faults_run.diagnostics
              if problem in diagnostic_status(a, 'navigation').message}
    assert levels <= {DiagnosticStatus.WARN, DiagnosticStatus.ERROR}


def test_an_unknown_covariance_is_noted_without_a_warning(faults_run):
    assert faults_run.named('(note: unknown_fix_covariance)')
    assert faults_run.final_counts()['unknown_fix_covariance'] == 1


# ---------------------------------------------------------------------------------------------
# Faults with runs of their own


def test_speed_topic_silent_for_10_s(tmp_path):
    drive = simulate_drive(35.0, seed=6, imu_hz=50.0)
    run = run_node(tmp_path, drive, RELIABLE_INPUTS,
                   ('--rate', '8', '--drop', '/vehicle/speed:12:10'))
    assert_finite_outputs(run)
    assert run.exit_code == 0
    messages = run.messages()
    silent = [i for i, m in enumerate(messages) if 'speed_topic_silent' in m]
    assert silent and run.named('speed_timeout')
    assert any('speed_topic_silent' not in m and m.startswith('gnss')
               for m in messages[silent[-1] + 1:])
    assert run.output_offsets_s().max() > 34.0


def test_a_jump_back_in_time_resets_once_and_goes_on(tmp_path):
    once = simulate_drive(25.0, seed=7, imu_hz=50.0)
    loop_ns = offset_ns(25.0) - offset_ns(0.0)
    twice = Drive(once.records + [(arrival + loop_ns, s) for arrival, s in once.records],
                  once.truth)
    run = run_node(tmp_path, twice, RELIABLE_INPUTS, ('--rate', '8'))
    assert_finite_outputs(run)
    assert run.exit_code == 0
    assert run.named('time_jump_back')
    assert run.node_output.count('time jumped back') == 1
    offsets = run.output_offsets_s()
    jump = int(np.argmax(np.diff(offsets) < 0)) + 1
    assert offsets[jump - 1] > 24.0 and offsets[jump:].max() > 24.0
    errors = run.errors_m()  # the second loop's outputs overwrite the first at equal stamps
    assert max(e for stamp, e in errors.items() if stamp > offset_ns(10.0)) < 3.0


def test_a_forward_clock_step_restarts_once_and_is_back_on_gps(tmp_path):
    """
    Every header stamp from 25 s on is 1 h ahead (a sensor clock that steps), arrival goes on.

    Before: the node integrated the hour (a gyro bias of -61,090 deg/h, a std of 319 km) and
    stayed broken until ~/reset with only a WARN. Now: one restart of the navigation, logged
    once, named in diagnostics, and the outputs are back on GPS within a minute.
    """
    step_ns = 3600 * NS_PER_S
    drive = simulate_drive(60.0, seed=7, imu_hz=50.0)
    stepped = Drive([(arrival, replace(s, stamp_ns=s.stamp_ns + step_ns)
                      if s.stamp_ns >= offset_ns(25.0) else s)
                     for arrival, s in drive.records], drive.truth)
    run = run_node(tmp_path, stepped, RELIABLE_INPUTS, ('--rate', '8'))
    assert_finite_outputs(run)
    assert run.exit_code == 0
    assert run.named('time_jump_forward')
    assert run.node_output.count('time jumped forward') == 1
    truth = {r.stamp_ns: r for r in drive.truth}
    errors = {}
    for fix in run.fixes:
        stamp = header_stamp_ns(fix)
        original = stamp - step_ns if stamp >= offset_ns(25.0) + step_ns else stamp
        if original in truth:
            errors[original] = float(horizontal_distance_m(
                math.radians(fix.latitude), math.radians(fix.longitude),
                truth[original].lat_rad, truth[original].lon_rad))
    assert max(errors.values()) < 30.0  # nothing absurd, before or after the step
    back = [e for stamp, e in errors.items() if stamp > offset_ns(45.0)]
    assert back and max(back) < 3.0
    assert max(max(m.pose.covariance[0], m.pose.covariance[7]) for m in run.odometry) < 1e4


def test_a_1_khz_imu_burst_for_10_s(tmp_path):
    drive = simulate_drive(16.0, seed=8, imu_hz=50.0, burst=(4.0, 10.0))
    run = run_node(tmp_path, drive, ('-p', 'max_imu_rate_hz:=300.0'), ('--rate', '1'))
    assert_finite_outputs(run)
    assert run.exit_code == 0
    assert run.named('imu_rate_high')
    assert run.final_counts()['imu_rate_high'] > 100
    assert run.output_offsets_s().max() > 15.0


def test_an_infinite_altitude_in_a_fix(tmp_path):
    drive = simulate_drive(25.0, seed=9, imu_hz=50.0)
    drive = modify(drive, GnssFix, (12.0, 12.5), lambda s: replace(s, alt_m=math.inf))
    run = run_node(tmp_path, drive, RELIABLE_INPUTS, ('--rate', '8'))
    assert_finite_outputs(run)
    assert run.exit_code == 0
    assert run.named('non_finite_altitude')
    assert run.output_offsets_s().max() > 24.0  # a 2D solution goes on without the altitude


def test_a_broken_temperature_is_named_and_the_good_ones_are_read(faults_run):
    counts = faults_run.final_counts()
    assert counts['non_finite_temperature'] == 1 and counts['temperature_out_of_range'] == 1
    calibration = diagnostic_values(diagnostic_status(faults_run.diagnostics[-1], 'calibration'))
    # learning (no coefficient configured, none from earlier drives): read, not compensated
    assert calibration['gyro_temperature_compensation'] == 'none'
    assert float(calibration['temperature_c']) == pytest.approx(25.0 + 0.05 * 69)
    assert float(calibration['gyro_temperature_compensation_deg_s']) == 0.0
    inputs = diagnostic_values(diagnostic_status(faults_run.diagnostics[-1], 'inputs'))
    assert int(inputs['received_temperature']) == 70


def test_a_speed_in_km_per_h_is_an_error_in_diagnostics(tmp_path):
    """The speed topic in km/h: /diagnostics names it as an ERROR, the log says the unit."""
    drive = simulate_drive(100.0, seed=10, imu_hz=50.0)
    drive = modify(drive, SpeedSample, (0.0, 1e6),
                   lambda s: replace(s, speed_mps=3.6 * s.speed_mps))
    run = run_node(tmp_path, drive, RELIABLE_INPUTS, ('--rate', '8'))
    assert_finite_outputs(run)
    assert run.exit_code == 0
    named = [diagnostic_status(a, 'navigation') for a in run.diagnostics
             if 'odometer_scale_implausible' in diagnostic_status(a, 'navigation').message]
    assert named and all(status.level == DiagnosticStatus.ERROR for status in named)
    assert 'km/h instead of m/s?' in run.node_output
