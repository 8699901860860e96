"""
The node's ``/diagnostics``: what the node sees of its inputs and itself, with the engine status.

``NodeDiagnostics`` keeps a monitor per input (messages received, stamp rate) and the IMU
callback times, and reports the problems the node names itself into the problem log it shares
with the engine (``core.problems``: each counted, and listed while recent in stamp time);
``report`` joins them with ``NavigationEngine.status()`` into a DiagnosticArray of two statuses,
navigation and inputs, at the level of the worst problem's severity.
``fix_message_problems`` names what the engine cannot see in a NavSatFix.
"""

from collections import deque
import math
from typing import Any, Sequence, TYPE_CHECKING

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np

from riss_kfpci.core.calibration import OffsetEstimate
from riss_kfpci.core.config import EngineConfig, Method
from riss_kfpci.core.constants import NODE_NAME, NS_PER_S
from riss_kfpci.core.problems import Problem, ProblemLog, Severity
from riss_kfpci.core.samples import NavMode
from riss_kfpci.core.thermal import ThermalState
from riss_kfpci.io.msgtypes import COVARIANCE_TYPE_UNKNOWN
from riss_kfpci.ros.parameters import PACKAGE

if TYPE_CHECKING:
    from riss_kfpci.core.engine import EngineStatus

RATE_MESSAGES = 50             # input rates are measured over this many recent messages
JUMP_BACK_NS = NS_PER_S        # an input stamp this far behind the latest restarts its rate
IMU_SILENCE_S = 1.0            # no IMU message for this long (node clock): imu_topic_silent
CALLBACK_TIMES_KEPT = 10000    # IMU callback times kept per diagnostics period (the newest)



class InputMonitor:
    """Per-input message count, first and newest stamp, and the stamp rate of recent messages."""

    def __init__(self) -> None:
        self.received = 0
        self.first_stamp_ns: int | None = None
        self.last_stamp_ns: int | None = None
        self._stamps: deque[int] = deque(maxlen=RATE_MESSAGES)

    def add(self, stamp_ns: int) -> None:
        self.received += 1
        if self.last_stamp_ns is None or stamp_ns < self.last_stamp_ns - JUMP_BACK_NS:
            self._stamps.clear()  # the first message, or time jumped back (a bag loop)
            self.first_stamp_ns = self.last_stamp_ns = stamp_ns
        self.last_stamp_ns = max(self.last_stamp_ns, stamp_ns)
        self._stamps.append(stamp_ns)

    def rate_hz(self) -> float:
        """Messages per second of stamp time over the last RATE_MESSAGES (0 with fewer than 2)."""
        span_ns = self._stamps[-1] - self._stamps[0] if len(self._stamps) > 1 else 0
        return (len(self._stamps) - 1) * NS_PER_S / span_ns if span_ns > 0 else 0.0


class CallbackTimes:
    """Wall times of the IMU callbacks (entry to solution published) since the last report."""

    def __init__(self, max_kept: int = CALLBACK_TIMES_KEPT) -> None:
        self._times_s: deque[float] = deque(maxlen=max_kept)

    def add(self, duration_s: float) -> None:
        self._times_s.append(duration_s)

    def report(self) -> list[tuple[str, float | int]]:
        """p50, p99 and max (ms) and the count of the period; the next period starts empty."""
        count = len(self._times_s)
        p50, p99, top = (np.percentile(self._times_s, (50.0, 99.0, 100.0)) * 1e3 if count
                         else (math.nan,) * 3)
        self._times_s.clear()
        return [('callback_time_p50_ms', float(p50)), ('callback_time_p99_ms', float(p99)),
                ('callback_time_max_ms', float(top)), ('callbacks_timed', count)]


def fix_message_problems(msg: Any) -> list[Problem]:
    """
    Name what the engine cannot see in a NavSatFix (its conversion makes these "unknown").

    A covariance that is zero, negative or non-finite (the engine falls back to the default
    std), or an unknown covariance (the same, but normal for some receivers: a note). The engine
    names the rest (a non-finite altitude, an out-of-range covariance, ...).
    """
    if int(msg.position_covariance_type) == COVARIANCE_TYPE_UNKNOWN:
        return [Problem.UNKNOWN_FIX_COVARIANCE]
    east, north = float(msg.position_covariance[0]), float(msg.position_covariance[4])
    if not (math.isfinite(east) and math.isfinite(north) and east > 0.0 and north > 0.0):
        return [Problem.FIX_COVARIANCE_DEFAULTED]
    return []


def _format(value: Any) -> str:
    if isinstance(value, float):
        return f'{value:.6g}' if math.isfinite(value) else 'n/a'
    return str(value)


def _deg_per_h(radps: float | None) -> float | str:
    return 'learning' if radps is None else math.degrees(radps) * 3600.0


def _status(level: bytes, name: str, message: str,
            values: Sequence[tuple[str, Any]]) -> DiagnosticStatus:
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id=PACKAGE,
                            values=[KeyValue(key=k, value=_format(v)) for k, v in values])


def initializing_message(status: 'EngineStatus', config: EngineConfig) -> str:
    """What the filter waits for while it has no heading (the navigation status's message)."""
    if not status.initialized:
        return 'initializing: no valid GPS fix yet'
    return (f'initializing: heading unknown until the vehicle drives '
            f'{config.heading_init_min_distance_m:g} m or more with GPS (or moves at '
            f'{config.heading_init_min_speed_mps:g} m/s with GPS velocity)')


class NodeDiagnostics:
    """
    The node's side of ``/diagnostics`` and the report that joins it with the engine status.

    :param roles: the input roles to monitor ('imu' and 'speed' among them).
    :param now_ns: node-clock time at the start (the IMU silence is measured from it).
    :param problems: the problem log shared with the engine.
    :param node_name: the node's fully qualified name: the statuses are named after it, so two
        instances can be told apart.
    """

    def __init__(self, roles: Sequence[str], now_ns: int, problems: ProblemLog,
                 node_name: str = NODE_NAME) -> None:
        self.node_name = node_name.lstrip('/')
        self.monitors = {role: InputMonitor() for role in roles}
        self.callback_times = CallbackTimes()
        self.problems = problems
        self._counts_at_report: dict[str, int] = {}
        self._imu_received_at_report = 0
        self._imu_seen_at_ns = now_ns

    def problem(self, problem: Problem, stamp_ns: int) -> None:
        """Count a problem the node found in an input stamped ``stamp_ns``."""
        self.problems.report(problem, stamp_ns)

    def _current_problems(self, status: 'EngineStatus', imu_silent_s: float,
                          speed_timeout_s: float) -> set[str]:
        """
        The recent problems of the log (the engine's status lists them) and the inputs' state.

        :param imu_silent_s: node-clock time since the last report that saw new IMU messages.
        """
        problems = set(status.problems)
        imu, speed = self.monitors['imu'], self.monitors['speed']
        now_ns = imu.last_stamp_ns
        if now_ns is None or imu.first_stamp_ns is None:
            return problems | {Problem.NO_IMU_DATA_YET.value}
        speed_ns = speed.last_stamp_ns if speed.last_stamp_ns is not None else imu.first_stamp_ns
        if now_ns - speed_ns > speed_timeout_s * NS_PER_S:
            problems.add(Problem.SPEED_TOPIC_SILENT.value)
        if imu_silent_s > IMU_SILENCE_S:
            problems.add(Problem.IMU_TOPIC_SILENT.value)
        return problems

    def report(self, status: 'EngineStatus', now_ns: int, method: Method, config: EngineConfig,
               published: int) -> DiagnosticArray:
        """
        The DiagnosticArray of one diagnostics period (its header stamp left to the caller).

        Every problem is named once: recent in stamp time, or counted since the last report.

        :param now_ns: node-clock time of the report.
        :param published: solutions published so far.
        """
        received = self.monitors['imu'].received
        if received != self._imu_received_at_report:
            self._imu_received_at_report, self._imu_seen_at_ns = received, now_ns
        imu_silent_s = (now_ns - self._imu_seen_at_ns) / NS_PER_S
        counts = status.counts
        new_counts = sorted(k for k, v in counts.items() if v > self._counts_at_report.get(k, 0))
        self._counts_at_report = dict(counts)
        problems = sorted(self._current_problems(status, imu_silent_s, config.speed_timeout_s)
                          | set(new_counts))
        severity = {name: Problem(name).severity for name in problems}
        errors = [p for p in problems if severity[p] is Severity.ERROR]
        notes = [p for p in problems if severity[p] is Severity.NOTE]
        warnings = [p for p in problems if severity[p] is Severity.WARN]
        level = (DiagnosticStatus.ERROR if errors else
                 DiagnosticStatus.WARN if warnings or status.mode is not NavMode.GNSS else
                 DiagnosticStatus.OK)
        summary = (initializing_message(status, config) if status.mode is NavMode.INITIALIZING
                   else status.mode.value)
        if errors or warnings:
            summary += ': ' + ', '.join(errors + warnings)
        if notes:
            summary += f' (note: {", ".join(notes)})'
        navigation = [
            ('mode', status.mode.value), ('method', method.value),
            ('error_model', config.error_model.value),
            ('initialized', status.initialized),
            ('heading_initialized', status.heading_initialized),
            ('time_since_gnss_s', status.time_since_gnss_s),
            ('distance_since_gnss_m', status.distance_since_gnss_m),
            ('gyro_bias_deg_per_h', math.degrees(status.gyro_bias_radps) * 3600.0),
            ('odometer_scale', status.odometer_scale), ('stationary', status.stationary),
            ('reversing', status.reversing),
            ('pci_state', status.pci_state), ('pci_score', status.pci_score),
            ('imu_mount', status.imu_mount),
            ('gnss_velocity_source', status.gnss_velocity_source),
            *status.pci_gate,
            ('solutions_published', published),
            ('problems', ', '.join(problems) or 'none'),
        ]
        inputs = [(f'rate_{role}_hz', monitor.rate_hz())
                  for role, monitor in self.monitors.items()]
        inputs += [(f'received_{role}', monitor.received)
                   for role, monitor in self.monitors.items()]
        inputs += [(f'count_{name}', count) for name, count in sorted(counts.items())]
        inputs += self.callback_times.report()
        learned = status.learned
        decisions = status.stop_decisions
        calibration = [
            ('self_calibration', config.self_calibration),
            ('learn_odo_lag', config.learn_odo_lag),
            ('odometer_lag_s', learned.odo_lag_s if learned.odo_lag_s is not None
             else 'learning'), ('odometer_lag_epochs', learned.lag_epochs),
            ('odometer_lag_drift_ppm', learned.lag_drift_ppm),
            ('odo_lag_s_in_use', config.odo_lag_s),
            ('odometer_offset_mps', _offset_of(learned.odo_offset_estimate)),
            ('odo_offset_mps_in_use', config.odo_offset_mps),
            ('rest_noise_deg_per_sqrt_h', math.degrees(learned.rest_noise_radps) * 60.0),
            ('rest_noise_windows', learned.rest_noise_blocks),
            ('gyro_noise_deg_per_sqrt_h_in_use', math.degrees(config.gyro_noise_radps) * 60.0),
            ('bias_stop_pairs', learned.bias_stop_pairs),
            ('course_bias_deg_per_h', _deg_per_h(learned.course_bias_std_radps)),
            ('course_bias_bound_deg_per_h', _deg_per_h(learned.course_bias_bound_radps)),
            ('course_epochs', learned.course_epochs),
            ('gyro_bias_std_deg_per_h_in_use',
             math.degrees(config.gyro_bias_std_radps) * 3600.0),
            ('gnss_position_nis_per_dim', learned.gnss_position_nis),
            ('gnss_velocity_nis_per_dim', learned.gnss_velocity_nis),
            ('gnss_position_variance_scale', learned.gnss_position_variance_scale),
            ('gnss_velocity_variance_scale', learned.gnss_velocity_variance_scale),
        ] + [(f'stop_{name}', count) for name, count in decisions.items()]
        calibration += [(f'pull_away_{name}', count)
                        for name, count in status.direction_decisions.items()]
        calibration += _thermal_values(status.thermal)
        array = DiagnosticArray()
        array.status = [
            _status(level, f'{self.node_name}: navigation', summary, navigation),
            _status(DiagnosticStatus.WARN if new_counts else DiagnosticStatus.OK,
                    f'{self.node_name}: inputs',
                    ('rejected or dropped since the last report: ' + ', '.join(new_counts)
                     if new_counts else 'ok'), inputs),
            _status(DiagnosticStatus.OK, f'{self.node_name}: calibration',
                    _calibration_summary(status, config), calibration),
        ]
        return array


def _thermal_values(thermal: ThermalState | None) -> list[tuple[str, Any]]:
    """The gyro's temperature compensation (core.thermal), or that there is no temperature."""
    if thermal is None:
        return [('gyro_temperature_compensation', 'no temperature')]
    return [('gyro_temperature_compensation', thermal.source),
            ('temperature_c', thermal.temperature_c),
            ('gyro_temperature_coefficient_deg_s_per_k_in_use',
             math.degrees(thermal.coefficient_radps_per_k)),
            ('gyro_temperature_compensation_deg_s', math.degrees(thermal.compensation_radps)),
            ('gyro_temperature_slope_this_drive_deg_s_per_k',
             math.degrees(thermal.drive.slope_radps_per_k)),
            ('gyro_temperature_slope_this_drive_t', thermal.drive.t),
            ('gyro_temperature_slope_pooled_deg_s_per_k',
             math.degrees(thermal.pooled.slope_radps_per_k)),
            ('gyro_temperature_slope_pooled_t', thermal.pooled.t),
            ('gyro_temperature_blocks', thermal.pooled.blocks),
            ('gyro_temperature_drives', thermal.pooled.drives)]


def _offset_of(estimate: OffsetEstimate | None) -> str:
    """The odometer offset estimate, its standard error and cell count, or 'learning'."""
    if estimate is None:
        return 'learning'
    return (f'{estimate.offset_mps:+.3f} +- {estimate.std_mps:.3f} ({estimate.cells} cells'
            f'{", used" if estimate.significant else ""})')


def _calibration_summary(status: 'EngineStatus', config: EngineConfig) -> str:
    """One line: the stop decisions and the learned values in use."""
    decisions = status.stop_decisions
    vetoed = sum(v for k, v in decisions.items() if k != 'stopped')
    line = (f'stopped {decisions.get("stopped", 0)} gyro samples, odometer zero but moving '
            f'{vetoed}; odometer lag {config.odo_lag_s:.2f} s, offset '
            f'{config.odo_offset_mps:+.2f} m/s, gyro noise '
            f'{math.degrees(config.gyro_noise_radps) * 60.0:.2f} deg/sqrt(h), gyro bias '
            f'{math.degrees(config.gyro_bias_std_radps) * 3600.0:.3g} deg/h')
    if not config.self_calibration:
        line += (' (self-calibration off but for the odometer lag)' if config.learn_odo_lag
                 else ' (self-calibration off)')
    return line
