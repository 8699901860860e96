"""The node's diagnostics without DDS: input rates, callback times, problem memory, levels."""

import math
from types import SimpleNamespace

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from sensor_msgs.msg import NavSatFix

from riss_kfpci.core.calibration import LearnedValues, OffsetEstimate
from riss_kfpci.core.config import DEG, EngineConfig, Method
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.problems import Problem, ProblemLog
from riss_kfpci.core.samples import NavMode
from riss_kfpci.io.msgtypes import COVARIANCE_TYPE_DIAGONAL_KNOWN
from riss_kfpci.ros.diagnostics import (
    CallbackTimes,
    fix_message_problems,
    InputMonitor,
    NodeDiagnostics,
)

T0_NS = 1_700_000_000 * NS_PER_S


def engine_status(**changes) -> SimpleNamespace:
    """What the report reads of ``NavigationEngine.status()``: GPS mode, by default no problems."""
    values = dict(mode=NavMode.GNSS, initialized=True, heading_initialized=True,
                  time_since_gnss_s=0.1, distance_since_gnss_m=1.0, gyro_bias_radps=0.0,
                  odometer_scale=1.0, stationary=False, counts={}, problems=(),
                  pci_state='disabled', pci_score=math.nan, imu_mount='up = +z (assumed)',
                  imu_mount_source='assumed', gnss_velocity_source='topic', pci_gate=(),
                  stop_decisions={'stopped': 40, 'gyro_mean': 3, 'gyro_spread': 2,
                                  'gnss_speed': 1},
                  reversing=True,
                  direction_decisions={'forward': 12, 'reverse': 2, 'undecided': 1},
                  learned=LearnedValues(odo_lag_s=0.21, lag_epochs=150, lag_drift_ppm=140.0,
                                        odo_offset_mps=0.09,
                                        odo_offset_estimate=OffsetEstimate(0.15, 0.03, 40),
                                        rest_noise_radps=0.004 * DEG, rest_noise_blocks=35,
                                        course_bias_std_radps=1.5 / 3600.0 * DEG,
                                        course_bias_bound_radps=2.0 / 3600.0 * DEG,
                                        course_epochs=900))
    values.update(changes)
    values.setdefault('thermal', None)
    return SimpleNamespace(**values)


class Drive:
    """Node diagnostics fed 10 Hz IMU and speed stamps; reports on a node clock."""

    def __init__(self) -> None:
        self.problems = ProblemLog()  # shared with the engine, whose status lists it
        self.diagnostics = NodeDiagnostics(('imu', 'speed'), 0, self.problems)
        self.stamp_ns = T0_NS
        self.clock_ns = 0

    def advance(self, seconds: float, speed: bool = True) -> None:
        for _ in range(round(seconds * 10)):
            self.stamp_ns += NS_PER_S // 10
            self.clock_ns += NS_PER_S // 10
            self.diagnostics.monitors['imu'].add(self.stamp_ns)
            if speed:
                self.diagnostics.monitors['speed'].add(self.stamp_ns)

    def report(self, status: SimpleNamespace | None = None, silent_s: float = 0.0):
        """(navigation, inputs) statuses, after ``silent_s`` of node clock without input."""
        self.clock_ns += round(silent_s * NS_PER_S)
        status = status or engine_status(
            counts=self.problems.named_counts(),
            problems=tuple(p.value for p in self.problems.recent(self.stamp_ns)))
        array = self.diagnostics.report(status, self.clock_ns, Method.KF, EngineConfig(),
                                        published=7)
        navigation, inputs, self.calibration = array.status
        return navigation, inputs


def values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_input_rate_over_the_recent_stamps_restarts_after_a_jump_back():
    monitor = InputMonitor()
    assert monitor.rate_hz() == 0.0
    for k in range(60):
        monitor.add(T0_NS + k * NS_PER_S // 10)
    assert monitor.rate_hz() == pytest.approx(10.0)
    assert (monitor.received, monitor.first_stamp_ns) == (60, T0_NS)
    monitor.add(T0_NS)  # 5.9 s back: a bag loop
    assert (monitor.received, monitor.first_stamp_ns, monitor.rate_hz()) == (61, T0_NS, 0.0)


def test_callback_times_give_the_period_percentiles_then_start_again():
    times = CallbackTimes()
    for ms in range(1, 101):
        times.add(ms / 1e3)
    report = dict(times.report())
    assert report['callback_time_p50_ms'] == pytest.approx(np.percentile(range(1, 101), 50))
    assert report['callback_time_max_ms'] == pytest.approx(100.0)
    assert report['callbacks_timed'] == 100
    again = dict(times.report())
    assert again['callbacks_timed'] == 0 and math.isnan(again['callback_time_p99_ms'])


def test_fix_message_problems_name_what_the_conversion_hides():
    msg = NavSatFix()
    assert fix_message_problems(msg) == [Problem.UNKNOWN_FIX_COVARIANCE]
    msg.position_covariance_type = COVARIANCE_TYPE_DIAGONAL_KNOWN
    assert fix_message_problems(msg) == [Problem.FIX_COVARIANCE_DEFAULTED]  # zero variances
    msg.position_covariance[0] = msg.position_covariance[4] = 4.0
    assert fix_message_problems(msg) == []
    msg.altitude = math.inf
    assert fix_message_problems(msg) == []  # the engine names it (non_finite_altitude)


def test_before_any_imu_message_the_report_warns():
    navigation, inputs = Drive().report()
    assert navigation.level == DiagnosticStatus.WARN
    assert navigation.message == 'gnss: no_imu_data_yet'
    assert navigation.name == 'riss_kfpci_node: navigation'
    assert inputs.level == DiagnosticStatus.OK and inputs.message == 'ok'


def test_a_node_problem_is_named_while_recent_in_stamp_time_and_counted_once():
    drive = Drive()
    drive.advance(2.0)
    drive.diagnostics.problem(Problem.NON_FINITE_SOLUTION, drive.stamp_ns)
    navigation, inputs = drive.report()
    assert navigation.level == DiagnosticStatus.ERROR
    assert navigation.message == 'gnss: non_finite_solution'
    assert inputs.level == DiagnosticStatus.WARN
    assert inputs.message == 'rejected or dropped since the last report: non_finite_solution'
    assert values(inputs)['count_non_finite_solution'] == '1'
    drive.advance(9.0)
    navigation, inputs = drive.report()
    assert navigation.level == DiagnosticStatus.ERROR and inputs.message == 'ok'
    drive.advance(2.0)  # 11 s of stamps after the problem
    navigation, inputs = drive.report()
    assert (navigation.level, navigation.message) == (DiagnosticStatus.OK, 'gnss')
    assert values(navigation)['problems'] == 'none'
    assert values(inputs)['count_non_finite_solution'] == '1'


def test_forgotten_problems_keep_their_counts():
    drive = Drive()
    drive.advance(1.0)
    drive.diagnostics.problem(Problem.IMU_RATE_HIGH, drive.stamp_ns)
    drive.report()
    drive.problems.forget_recent()  # what an engine reset does
    navigation, inputs = drive.report()
    assert navigation.message == 'gnss' and values(inputs)['count_imu_rate_high'] == '1'


def test_a_note_neither_warns_nor_errs():
    drive = Drive()
    drive.advance(1.0)
    drive.diagnostics.problem(Problem.UNKNOWN_FIX_COVARIANCE, drive.stamp_ns)
    drive.report()
    navigation, _ = drive.report()
    assert navigation.level == DiagnosticStatus.OK
    assert navigation.message == 'gnss (note: unknown_fix_covariance)'


def test_silent_inputs_and_an_outage_are_reported():
    drive = Drive()
    drive.advance(1.0)
    drive.report()
    navigation, _ = drive.report(silent_s=1.5)  # no IMU message since the last report
    assert navigation.message == 'gnss: imu_topic_silent'
    assert navigation.level == DiagnosticStatus.ERROR
    drive.advance(3.5, speed=False)  # speed_timeout_s (3 s) of IMU stamps without speed
    navigation, _ = drive.report()
    assert navigation.message == 'gnss: speed_topic_silent'
    drive.advance(1.0)
    navigation, inputs = drive.report(engine_status(
        mode=NavMode.OUTAGE, problems=('gps_fix_rejected_by_gate',), counts={'stale_gnss': 2}))
    assert navigation.level == DiagnosticStatus.WARN
    assert navigation.message == 'outage: gps_fix_rejected_by_gate, stale_gnss'
    assert values(navigation)['method'] == 'kf'
    assert values(navigation)['solutions_published'] == '7'
    assert values(inputs)['received_imu'] == '55' and values(inputs)['rate_imu_hz'] == '10'


def test_initializing_is_a_warning_that_says_what_the_filter_waits_for():
    drive = Drive()
    drive.advance(1.0)
    navigation, _ = drive.report(engine_status(mode=NavMode.INITIALIZING, initialized=False,
                                               heading_initialized=False))
    assert navigation.level == DiagnosticStatus.WARN
    assert navigation.message == 'initializing: no valid GPS fix yet'
    navigation, _ = drive.report(engine_status(
        mode=NavMode.INITIALIZING, heading_initialized=False, imu_mount='up = +y (gravity)'))
    assert navigation.level == DiagnosticStatus.WARN
    assert navigation.message.startswith('initializing: heading unknown until the vehicle '
                                         'drives 10 m')
    assert values(navigation)['imu_mount'] == 'up = +y (gravity)'


def test_the_statuses_are_named_after_the_node():
    diagnostics = NodeDiagnostics(('imu', 'speed'), 0, ProblemLog(), '/car1/riss_kfpci_node')
    array = diagnostics.report(engine_status(), 0, Method.KF, EngineConfig(), 0)
    assert [s.name for s in array.status] == ['car1/riss_kfpci_node: navigation',
                                              'car1/riss_kfpci_node: inputs',
                                              'car1/riss_kfpci_node: calibration']


def test_the_calibration_status_shows_stop_decisions_and_learned_values():
    drive = Drive()
    drive.advance(1.0)
    navigation, _ = drive.report()
    calibration = drive.calibration
    assert calibration.level == DiagnosticStatus.OK
    assert calibration.message.startswith('stopped 40 gyro samples, odometer zero but moving 6')
    shown = values(calibration)
    assert shown['odometer_lag_s'] == '0.21' and shown['odometer_lag_epochs'] == '150'
    assert shown['odometer_lag_drift_ppm'] == '140'
    assert shown['odometer_offset_mps'] == '+0.150 +- 0.030 (40 cells, used)'
    assert float(shown['rest_noise_deg_per_sqrt_h']) == pytest.approx(0.24)
    assert shown['stop_gyro_mean'] == '3' and shown['stop_gnss_speed'] == '1'
    assert shown['pull_away_reverse'] == '2' and shown['pull_away_undecided'] == '1'
    assert values(navigation)['reversing'] == 'True'
    assert float(shown['course_bias_deg_per_h']) == pytest.approx(1.5)
    assert float(shown['course_bias_bound_deg_per_h']) == pytest.approx(2.0)
    assert shown['course_epochs'] == '900'
    assert calibration.message.endswith('gyro bias 108 deg/h')  # the default's 0.03 deg/s
    drive.report(engine_status(learned=LearnedValues()))
    assert values(drive.calibration)['odometer_lag_s'] == 'learning'
    assert values(drive.calibration)['odometer_offset_mps'] == 'learning'
    assert values(drive.calibration)['course_bias_deg_per_h'] == 'learning'
