"""
The engine's input gate: sample validation, time order, and the odometer speed between readings.

Every sample passes here before it reaches the filter; what is rejected is reported to the
problem log by name, and nothing non-finite or out of order goes further. The gate keeps the
filter time (the newest accepted gyro stamp) and the odometer's last reading.
"""

from dataclasses import replace
import enum
import math

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.gnss import fix_problem, velocity_problem
from riss_kfpci.core.problems import Problem, ProblemLog
from riss_kfpci.core.samples import GnssFix, GnssVelocity, GyroSample, SpeedSample

STANDSTILL_SPEED_MPS = 0.01    # an odometer reading at or below this is a zero reading
MAX_EXTRAPOLATION_S = 1.5      # the odometer speed is extrapolated at most this far
MAX_CUTOFF_MPS = 3.0           # no odometer reads zero above this (~11 km/h)
MAX_SPECIFIC_FORCE_MPS2 = 300.0  # beyond the range of any IMU (automotive ones: 2-16 g)


def gyro_rate_problem(rate_radps: float, config: EngineConfig) -> Problem | None:
    """Why a gyro rate cannot be used (not finite, beyond ``max_gyro_rate_radps``), or None."""
    if not math.isfinite(rate_radps):
        return Problem.NON_FINITE_GYRO
    if abs(rate_radps) > config.max_gyro_rate_radps:
        return Problem.GYRO_OUT_OF_RANGE
    return None


def speed_problem(speed_mps: float, config: EngineConfig) -> Problem | None:
    """Why an odometer reading cannot be used (not finite, beyond the speed limits), or None."""
    if not math.isfinite(speed_mps):
        return Problem.NON_FINITE_SPEED
    if not -config.max_reverse_speed_mps <= speed_mps <= config.max_speed_mps:
        return Problem.SPEED_OUT_OF_RANGE
    return None


def specific_force_out_of_range(sample: GyroSample) -> bool:
    """Whether an axis of the specific force is infinite or beyond any IMU's range (NaN: not)."""
    limit = MAX_SPECIFIC_FORCE_MPS2
    return (abs(sample.accel_x_mps2) > limit or abs(sample.accel_y_mps2) > limit
            or abs(sample.accel_z_mps2) > limit)


class OdometerSpeed:
    """
    Forward speed at the gyro epochs from a slower odometer.

    Extrapolates the last reading with the odometer-derived acceleration a_od over the elapsed
    time plus the odometer's latency (``lag_s``; negative when the odometer leads: then back by
    up to the lead, also in the first moments after a reading, where the reading had been kept:
    a lead of 0.3 s on simulated drives cost 3-10 % at 120 s). An odometer that reports
    magnitudes only gets its sign from ``direction`` (``core.direction``).
    """

    def __init__(self, lag_s: float):
        self.lag_s = lag_s
        self.direction = 1.0  # -1.0: the car reverses on an unsigned odometer
        self.last_stamp_ns: int | None = None
        self.last_mps = 0.0  # the last reading, as read
        self._reading_accel_mps2 = 0.0
        self.lowest_moving_mps = math.inf  # the smallest reading above standstill so far

    @property
    def reads_zero(self) -> bool:
        """The last reading was zero (a stop, or a speed under the odometer's cut-off)."""
        return self.last_stamp_ns is not None and abs(self.last_mps) <= STANDSTILL_SPEED_MPS

    def add(self, stamp_ns: int, speed_mps: float) -> None:
        """Take a new reading (stamps increasing)."""
        if abs(speed_mps) > STANDSTILL_SPEED_MPS:
            self.lowest_moving_mps = min(self.lowest_moving_mps, abs(speed_mps))
        if self.last_stamp_ns is not None:
            dt_s = (stamp_ns - self.last_stamp_ns) / NS_PER_S
            self._reading_accel_mps2 = ((speed_mps - self.last_mps) / dt_s
                                        if 0.0 < dt_s <= 2.0 else 0.0)
        self.last_stamp_ns = stamp_ns
        self.last_mps = speed_mps

    @property
    def cutoff_mps(self) -> float:
        """The speed under which it reads zero: its smallest reading above zero (inf: none)."""
        return min(self.lowest_moving_mps, MAX_CUTOFF_MPS)

    @property
    def accel_mps2(self) -> float:
        """The forward acceleration between the last two readings (m/s^2)."""
        return self._reading_accel_mps2 * self.direction

    def at(self, stamp_ns: int) -> float:
        """The speed at ``stamp_ns`` (m/s, < 0 reversing), extrapolated, never through zero."""
        last = self.last_mps
        if self.last_stamp_ns is None or -STANDSTILL_SPEED_MPS <= last <= STANDSTILL_SPEED_MPS:
            return 0.0
        ahead_s = (stamp_ns - self.last_stamp_ns) / NS_PER_S + self.lag_s
        ahead_s = min(max(ahead_s, min(self.lag_s, 0.0)), MAX_EXTRAPOLATION_S)
        speed = last + self._reading_accel_mps2 * ahead_s
        if last > 0.0:
            return max(speed, 0.0) * self.direction
        return min(speed, 0.0)

    def age_s(self, stamp_ns: int) -> float:
        """Seconds since the last reading (inf before the first)."""
        if self.last_stamp_ns is None:
            return math.inf
        return (stamp_ns - self.last_stamp_ns) / NS_PER_S


class GyroAdmission(enum.Enum):
    """What the gate made of a gyro sample that brings no time step."""

    FIRST = 'first'            # the first sample: the filter clock starts
    REJECTED = 'rejected'      # invalid, duplicate, out of order (reported), or off the clock
    JUMPED_BACK = 'jumped_back'  # far behind the filter time: the caller restarts
    JUMPED_FORWARD = 'jumped_forward'  # far ahead of it: the caller restarts


class InputGate:
    """
    Validation and time order of the inputs; the filter clock and the odometer.

    :param problems: where rejected samples are reported.
    """

    def __init__(self, config: EngineConfig, problems: ProblemLog):
        self.config = config
        self.problems = problems
        self.stamp_ns: int | None = None  # filter time: the newest accepted gyro stamp
        self.jump_s = 0.0  # how far the last JUMPED_* sample was ahead of the filter time
        self._jump_ns: int | None = None  # a gyro stamp far off the clock, awaiting the next
        self.odometer = OdometerSpeed(config.odo_lag_s)

    def reconfigure(self, config: EngineConfig) -> None:
        """Take new parameters at runtime (the clock and the odometer reading kept)."""
        self.config = config
        self.odometer.lag_s = config.odo_lag_s

    def checked_specific_force(self, sample: GyroSample) -> GyroSample:
        """
        The sample, its specific force dropped when beyond any IMU's range.

        An axis infinite or beyond ``MAX_SPECIFIC_FORCE_MPS2`` makes the specific force NaN
        (as not published) and is reported; the rates stay.
        """
        if not specific_force_out_of_range(sample):
            return sample
        self.problems.report(Problem.SPECIFIC_FORCE_OUT_OF_RANGE, sample.stamp_ns)
        return replace(sample, accel_x_mps2=math.nan, accel_y_mps2=math.nan,
                       accel_z_mps2=math.nan)

    def admit_gyro(self, sample: GyroSample, rate: float) -> float | GyroAdmission:
        """
        The time step (s) since the previous gyro sample, or why there is none.

        :param rate: the sample's yaw rate (``core.mount``), the one the filter would use.
        """
        problem = gyro_rate_problem(rate, self.config)
        if problem is not None:
            self.problems.report(problem, sample.stamp_ns)
            return GyroAdmission.REJECTED
        if self.stamp_ns is None:
            self.stamp_ns = sample.stamp_ns
            return GyroAdmission.FIRST
        dt_s = (sample.stamp_ns - self.stamp_ns) / NS_PER_S
        if -dt_s > self.config.time_jump_back_s or dt_s > self.config.time_jump_forward_s:
            return self._jumped(sample.stamp_ns, dt_s)
        if self._jump_ns is not None:  # back on the clock: the stamp off it was a glitch
            self.problems.report(Problem.GYRO_STAMP_GLITCH, self._jump_ns)
            self._jump_ns = None
        if dt_s <= 0.0:
            self.problems.report(Problem.DUPLICATE_GYRO if dt_s == 0.0
                                 else Problem.OUT_OF_ORDER_GYRO, sample.stamp_ns)
            return GyroAdmission.REJECTED
        self.stamp_ns = sample.stamp_ns
        return dt_s

    def _jumped(self, stamp_ns: int, dt_s: float) -> GyroAdmission:
        """
        A gyro stamp far off the filter time: a jump of the clock once the next agrees.

        A loop or a clock step moves every later stamp; a single glitched one (a stamp of 0, a
        stale one, a day ahead) does not, and restarting the navigation for it would lose the
        heading (in an outage, the solution until GPS returns). The first stamp off the clock
        waits; the next, within a gyro gap after it, confirms the jump. (A stamp glitched ahead
        by less than ``time_jump_forward_s`` is a gyro gap: it is taken, and the stamps after
        it are a jump back.)
        """
        pending, self._jump_ns = self._jump_ns, stamp_ns
        if pending is None or not 0 < stamp_ns - pending <= (self.config.max_gyro_gap_s
                                                             * NS_PER_S):
            if pending is not None:
                self.problems.report(Problem.GYRO_STAMP_GLITCH, pending)
            return GyroAdmission.REJECTED
        self._jump_ns = None
        assert self.stamp_ns is not None
        self.jump_s = (pending - self.stamp_ns) / NS_PER_S  # where the new clock began
        return GyroAdmission.JUMPED_BACK if dt_s < 0.0 else GyroAdmission.JUMPED_FORWARD

    def restart_clock(self) -> None:
        """Forget the filter time (after a jump): the next gyro sample starts it again."""
        self.stamp_ns = None
        self._jump_ns = None

    def far_from_the_clock(self, stamp_ns: int) -> bool:
        """
        Whether a slower input's stamp is far from the gyro's time: a glitched stamp.

        More than ``speed_timeout_s`` (at least ``time_jump_back_s``) behind the filter time or
        ``time_jump_forward_s`` ahead of it. A loop or a clock step shows in the gyro stream
        too, which starts the filter time again.
        """
        if self.stamp_ns is None:
            return False
        config = self.config
        behind_s = max(config.time_jump_back_s, config.speed_timeout_s)
        return not (-behind_s * NS_PER_S <= stamp_ns - self.stamp_ns
                    <= config.time_jump_forward_s * NS_PER_S)

    def admit_speed(self, sample: SpeedSample) -> bool:
        """Take an odometer reading into ``odometer``; False (reported) when it is not usable."""
        speed = sample.speed_mps
        problem = speed_problem(speed, self.config)
        if problem is not None:
            self.problems.report(problem, sample.stamp_ns)
            return False
        if self.far_from_the_clock(sample.stamp_ns):
            # A reading stamped 0 taken as a loop had aged the odometer by decades and blown
            # up the covariance.
            self.problems.report(Problem.OUT_OF_ORDER_SPEED, sample.stamp_ns)
            return False
        last = self.odometer.last_stamp_ns
        if last is not None and sample.stamp_ns <= last:
            if last - sample.stamp_ns > self.config.time_jump_back_s * NS_PER_S:
                # A loop in the input: the gyro stream resets the engine; follow it.
                self.odometer = OdometerSpeed(self.config.odo_lag_s)
            else:
                self.problems.report(Problem.DUPLICATE_SPEED if sample.stamp_ns == last
                                     else Problem.OUT_OF_ORDER_SPEED, sample.stamp_ns)
                return False
        if abs(speed) > STANDSTILL_SPEED_MPS:
            speed += math.copysign(self.config.odo_offset_mps, speed)
        self.odometer.add(sample.stamp_ns, speed)
        return True

    def admit_fix(self, fix: GnssFix) -> bool:
        """False (reported) when the fix cannot be used at all."""
        problem = fix_problem(fix)
        if problem is not None:
            self.problems.report(problem, fix.stamp_ns)
            return False
        return True

    def admit_velocity(self, velocity: GnssVelocity) -> bool:
        """False (reported) when the GPS velocity cannot be used at all."""
        problem = velocity_problem(velocity)
        if problem is not None:
            self.problems.report(problem, velocity.stamp_ns)
            return False
        return True

    def latency_s(self, stamp_ns: int) -> float | None:
        """Seconds the filter is ahead of a GPS measurement, or None (reported) if unusable."""
        config = self.config
        lag_s = (self.stamp_ns - stamp_ns) / NS_PER_S if self.stamp_ns is not None else 0.0
        delay_s = config.gnss_stamp_delay_s  # the stamps were moved back by it: older by it
        if lag_s > config.gnss_max_latency_s + max(delay_s, 0.0):
            self.problems.report(Problem.STALE_GNSS, stamp_ns)
            return None
        if -lag_s > config.gnss_max_latency_s + config.max_gyro_gap_s + max(-delay_s, 0.0):
            # Far ahead of the gyro stream: extrapolating the mechanization that far is a guess.
            self.problems.report(Problem.FUTURE_GNSS, stamp_ns)
            return None
        return lag_s
