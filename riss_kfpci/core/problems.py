"""
Named input and filter problems with their severity, and the one log that counts them.

The engine and the node report into the same ``ProblemLog``: a count per problem (never reset)
and the stamp at which each was last seen, so diagnostics can list what happened recently in
stamp time (``PROBLEM_MEMORY_S``).
"""

from collections import Counter
import enum

from riss_kfpci.core.constants import NS_PER_S

PROBLEM_MEMORY_S = 10.0  # a problem stays in recent() this long (stamp time) after it was seen


class Severity(enum.IntEnum):
    """How a problem shows in diagnostics (ordered like diagnostic_msgs levels)."""

    NOTE = 0   # worth knowing, normal for some set-ups (listed, level stays OK)
    WARN = 1
    ERROR = 2


class Problem(enum.Enum):
    """Every problem the engine or the node names; the value is the name shown to users."""

    # gyro
    NON_FINITE_GYRO = 'non_finite_gyro'
    GYRO_OUT_OF_RANGE = 'gyro_out_of_range'
    DUPLICATE_GYRO = 'duplicate_gyro'
    OUT_OF_ORDER_GYRO = 'out_of_order_gyro'
    TIME_JUMP_BACK = 'time_jump_back'
    TIME_JUMP_FORWARD = 'time_jump_forward'
    GYRO_STAMP_GLITCH = 'gyro_stamp_glitch'  # one stamp far off the clock, the next on it
    GYRO_GAP = 'gyro_gap'
    SPECIFIC_FORCE_OUT_OF_RANGE = 'specific_force_out_of_range'  # taken as not published
    # odometer
    NON_FINITE_SPEED = 'non_finite_speed'
    SPEED_OUT_OF_RANGE = 'speed_out_of_range'
    DUPLICATE_SPEED = 'duplicate_speed'
    OUT_OF_ORDER_SPEED = 'out_of_order_speed'
    SPEED_TIMEOUT = 'speed_timeout'
    # the units and sense of the inputs against GPS (core.plausibility)
    ODOMETER_SCALE_IMPLAUSIBLE = 'odometer_scale_implausible'
    YAW_RATE_SIGN_WRONG = 'yaw_rate_sign_wrong'
    YAW_RATE_SCALE_IMPLAUSIBLE = 'yaw_rate_scale_implausible'
    GPS_VELOCITY_AGAINST_FIXES = 'gps_velocity_against_fixes'
    GPS_STAMP_DELAY = 'gps_stamp_delay'  # the GPS stamps later than the gyro's: set it
    # GPS fix
    NO_FIX_STATUS = 'no_fix_status'
    NON_FINITE_FIX = 'non_finite_fix'
    FIX_OUT_OF_RANGE = 'fix_out_of_range'
    FIX_AT_ZERO_ZERO = 'fix_at_zero_zero'  # lat = lon = 0 exactly: a receiver's placeholder
    FIX_COVARIANCE_OUT_OF_RANGE = 'fix_covariance_out_of_range'  # the fix is rejected
    NON_FINITE_ALTITUDE = 'non_finite_altitude'                  # the previous one is kept
    ALTITUDE_OUT_OF_RANGE = 'altitude_out_of_range'              # the previous one is kept
    GPS_FIX_REJECTED_BY_GATE = 'gps_fix_rejected_by_gate'
    GPS_REANCHOR = 'gps_reanchor'
    HEADING_REINITIALIZED = 'heading_reinitialized'  # GPS courses at speed showed it turned round
    GPS_FIX_AWAITING_AGREEMENT = 'gps_fix_awaiting_agreement'  # after an outage (a note)
    GPS_FIX_INCONSISTENT = 'gps_fix_inconsistent'  # dropped: the next fixes disagreed
    # GPS velocity
    NON_FINITE_VELOCITY = 'non_finite_velocity'
    VELOCITY_OUT_OF_RANGE = 'velocity_out_of_range'
    BAD_VELOCITY_COVARIANCE = 'bad_velocity_covariance'
    GPS_VELOCITY_REJECTED_BY_GATE = 'gps_velocity_rejected_by_gate'
    # IMU temperature
    NON_FINITE_TEMPERATURE = 'non_finite_temperature'
    TEMPERATURE_OUT_OF_RANGE = 'temperature_out_of_range'
    OUT_OF_ORDER_TEMPERATURE = 'out_of_order_temperature'
    # GPS timing
    STALE_GNSS = 'stale_gnss'
    FUTURE_GNSS = 'future_gnss'
    # the node
    FIX_COVARIANCE_DEFAULTED = 'fix_covariance_defaulted'  # zero/negative: the default std used
    UNKNOWN_FIX_COVARIANCE = 'unknown_fix_covariance'
    IMU_RATE_HIGH = 'imu_rate_high'
    IMU_TOPIC_SILENT = 'imu_topic_silent'
    SPEED_TOPIC_SILENT = 'speed_topic_silent'
    NO_IMU_DATA_YET = 'no_imu_data_yet'
    NON_FINITE_SOLUTION = 'non_finite_solution'
    IMPLAUSIBLE_SOLUTION = 'implausible_solution'

    @property
    def severity(self) -> Severity:
        """NOTE, WARN or ERROR (WARN unless listed otherwise)."""
        return _SEVERITY.get(self, Severity.WARN)


_SEVERITY = {
    Problem.UNKNOWN_FIX_COVARIANCE: Severity.NOTE,
    Problem.GPS_FIX_AWAITING_AGREEMENT: Severity.NOTE,
    Problem.IMU_TOPIC_SILENT: Severity.ERROR,
    Problem.ODOMETER_SCALE_IMPLAUSIBLE: Severity.ERROR,
    Problem.YAW_RATE_SIGN_WRONG: Severity.ERROR,
    Problem.YAW_RATE_SCALE_IMPLAUSIBLE: Severity.ERROR,
    Problem.GPS_VELOCITY_AGAINST_FIXES: Severity.ERROR,
    Problem.NON_FINITE_SOLUTION: Severity.ERROR,
    Problem.IMPLAUSIBLE_SOLUTION: Severity.ERROR,
}


class ProblemLog:
    """Counts of every problem reported and the stamp each was last seen at."""

    def __init__(self) -> None:
        self.counts: Counter[Problem] = Counter()
        self._last_seen_ns: dict[Problem, int] = {}

    def report(self, problem: Problem, stamp_ns: int) -> None:
        """Count one occurrence at ``stamp_ns``."""
        self.counts[problem] += 1
        self._last_seen_ns[problem] = stamp_ns

    def recent(self, now_ns: int | None) -> tuple[Problem, ...]:
        """
        The problems seen at most PROBLEM_MEMORY_S before ``now_ns``, sorted by name.

        Also those stamped after it (a sample ahead of the filter); all when ``now_ns`` is None.
        """
        memory_ns = PROBLEM_MEMORY_S * NS_PER_S
        return tuple(sorted(
            (problem for problem, stamp_ns in self._last_seen_ns.items()
             if now_ns is None or now_ns - stamp_ns <= memory_ns),
            key=lambda problem: problem.value))

    def forget_recent(self) -> None:
        """Clear the recent list (a reset); the counts stay."""
        self._last_seen_ns.clear()

    def named_counts(self) -> dict[str, int]:
        """The counts by problem name."""
        return {problem.value: count for problem, count in self.counts.items()}
