"""
Forward or reverse, for an odometer that reports only the speed's magnitude (OBD-II).

OBD-II speed is never negative: a car backing out of a parking space reads as driving forward,
and dead reckoning moves it the wrong way, twice the distance reversed off. The accelerometer
tells the direction at each pull-away from a standstill. The forward specific force less its
value at rest (gravity on the slope, the sensor's bias) integrates to the signed speed change,

    dv(t) = integral from t0 of (f_fwd - f_rest) dt,

which follows +|v| when the car sets off forward and -|v| when it sets off in reverse. Over the
first odometer readings after the standstill, the slope s = sum(dv |v|) / sum(|v|^2) is near +1
or -1 (the engine on Kingston without GPS velocity, 32 pull-aways decided: 0.47 to 1.78
forward, -1.29 in reverse; off 1 as OBD reads low speeds late and coarsely). The car is taken to
reverse when s <= -``REVERSE_SLOPE``, and until the odometer reads zero again: a car stops to
change direction. Anything else, and an axis not learned yet, is forward.

The IMU's forward axis in its horizontal plane (the plane normal to the mount's up,
``core.mount``) is learned from the drive. As complex numbers in a basis (e1, e2 = up x e1) of
that plane, the horizontal specific force of a car moving forward is f = (a + i v w) z + b: a the
odometer's acceleration, v w the centripetal acceleration of the turn (to the left, i z), z the
forward axis and b the offsets. Least squares over the odometer intervals above
``FORWARD_SPEED_MPS`` (no car reverses that fast) gives z = cov(x, f) / var(x), x = a + i v w.

While GPS velocity comes in, it says the direction outright: a velocity within 45 degrees of
the heading's opposite (at ``GNSS_MIN_SPEED_MPS`` and above) is reversing, within 45 degrees of
the heading forward; this also serves an IMU without linear_acceleration and the start of a
drive, before the axis is learned. A signed odometer (one negative reading is enough) carries
its own sign: nothing is decided.

Under the cut-off: an OBD odometer reads zero below a few km/h, while the car still rolls to its
stop or creeps on. From the last reading above zero, v0 at t0 (less the lag), the speed is carried
on from the forward force, v(t) = v0 + integral from t0 of (f_fwd - b) dt, with b the force's
offset while driving (gravity on the slope, the sensor's bias: f_fwd less the odometer's
acceleration over each interval, an exponential mean), within [0, the cut-off], until the stop
test sees the stop or ``MAX_CREEP_S`` passes (``creep_speed_mps``). Not after a reversal.
"""

import bisect
from collections import deque
from dataclasses import dataclass
import math

from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.inputs import STANDSTILL_SPEED_MPS
from riss_kfpci.core.mount import UpAxis
from riss_kfpci.core.samples import GyroSample

FORWARD_SPEED_MPS = 4.0         # at or above this a car is taken to move forward
MAX_INTERVAL_S = 2.0            # odometer readings further apart give no acceleration
MIN_AXIS_INTERVALS = 30         # intervals before the forward axis is used ...
MIN_AXIS_EXCITATION = 10.0      # ... and sum |x - mean x|^2 ((m/s^2)^2) they must span
AXIS_GAIN_RANGE = (0.5, 2.0)    # |z| outside this: the regression is not a mount (no force)
REST_REFERENCE_S = 1.0          # f_rest: the mean forward force over this long before t0
MIN_REST_REFERENCE_S = 0.3      # a shorter standstill gives no reference: forward assumed
DECISION_SUM_V2 = 0.5           # decide once sum |v|^2 ((m/s)^2) reaches this ...
MIN_DECISION_READINGS = 2       # ... over at least this many readings,
DECISION_READINGS = 5           # or after this many readings
MIN_DECISION_SPEED_MPS = 0.3    # sqrt(sum |v|^2) below this says nothing: forward assumed
REVERSE_SLOPE = 0.4             # s at or below -REVERSE_SLOPE: reversing
GNSS_MIN_SPEED_MPS = 0.5        # a GPS velocity this fast tells the direction ...
GNSS_MIN_COSINE = math.cos(math.radians(45.0))  # ... within 45 degrees of the heading's axis
MAX_CREEP_S = 30.0            # the speed under the cut-off is carried this long at most
CREEP_OFFSET_WEIGHT = 0.2     # of each odometer interval in the force offset's mean
HISTORY_S = 20.0                # force sums kept: a standstill's reference and a decision
HISTORY_NS = int(HISTORY_S * NS_PER_S)


@dataclass
class DirectionCounts:
    """Pull-away decisions so far (for diagnostics)."""

    forward: int = 0
    reverse: int = 0
    undecided: int = 0   # no axis yet, no reference or too little speed: forward assumed
    gnss_forward: int = 0  # pull-aways decided, or directions changed, by the GPS velocity
    gnss_reverse: int = 0


def horizontal_basis(up: UpAxis) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Unit vectors e1, e2 = up x e1 spanning the plane normal to ``up`` (IMU frame)."""
    ux, uy, uz = up
    # Start from the IMU axis least aligned with up, less its component along up.
    axis = min(range(3), key=lambda i: abs(up[i]))
    seed = [0.0, 0.0, 0.0]
    seed[axis] = 1.0
    along = seed[0] * ux + seed[1] * uy + seed[2] * uz
    e1 = [seed[i] - along * up[i] for i in range(3)]
    norm = math.sqrt(sum(c * c for c in e1))
    e1 = [c / norm for c in e1]
    e2 = (uy * e1[2] - uz * e1[1], uz * e1[0] - ux * e1[2], ux * e1[1] - uy * e1[0])
    return (e1[0], e1[1], e1[2]), e2


class ForwardAxis:
    """The IMU's forward axis in the horizontal plane, learned by complex least squares."""

    def __init__(self, up: UpAxis):
        self.e1, self.e2 = horizontal_basis(up)
        self.axis: complex | None = None  # z, unit length, once learned
        self.intervals = 0
        self._sum_x = self._sum_f = self._sum_xf = 0j
        self._sum_xx = 0.0
        self._interval_force = 0j  # integral of f over the current odometer interval
        self._interval_rate = 0.0  # integral of the yaw rate over it
        self._interval_s = 0.0

    def horizontal(self, sample: GyroSample) -> complex:
        """The sample's horizontal specific force as e1 + i e2 components."""
        fx, fy, fz = sample.accel_x_mps2, sample.accel_y_mps2, sample.accel_z_mps2
        e1, e2 = self.e1, self.e2
        return complex(e1[0] * fx + e1[1] * fy + e1[2] * fz,
                       e2[0] * fx + e2[1] * fy + e2[2] * fz)

    def observe_force(self, force: complex, yaw_rate_radps: float, dt_s: float) -> None:
        """One gyro interval's horizontal force and yaw rate."""
        self._interval_force += force * dt_s
        self._interval_rate += yaw_rate_radps * dt_s
        self._interval_s += dt_s

    def end_interval(self, speed0_mps: float, speed1_mps: float, dt_s: float) -> None:
        """Odometer readings at both ends of the interval just observed (``dt_s`` apart)."""
        time_s = self._interval_s
        force, rate = self._interval_force, self._interval_rate
        self._interval_force, self._interval_rate, self._interval_s = 0j, 0.0, 0.0
        if (time_s <= 0.0 or not 0.0 < dt_s <= MAX_INTERVAL_S
                or min(speed0_mps, speed1_mps) < FORWARD_SPEED_MPS):
            return
        speed = 0.5 * (speed0_mps + speed1_mps)
        x = complex((speed1_mps - speed0_mps) / dt_s, speed * rate / time_s)
        f = force / time_s
        self.intervals += 1
        self._sum_x += x
        self._sum_f += f
        self._sum_xf += x.conjugate() * f
        self._sum_xx += abs(x) ** 2
        n = self.intervals
        excitation = self._sum_xx - abs(self._sum_x) ** 2 / n
        if n < MIN_AXIS_INTERVALS or excitation < MIN_AXIS_EXCITATION:
            return
        z = (self._sum_xf - self._sum_x.conjugate() * self._sum_f / n) / excitation
        gain = abs(z)
        self.axis = z / gain if AXIS_GAIN_RANGE[0] <= gain <= AXIS_GAIN_RANGE[1] else None


class TravelDirection:
    """
    The sign of the odometer speed (+1 forward, -1 reversing) and the speed under its cut-off.

    See the module docstring. The odometer readings and IMU samples are its inputs.

    :param detect_reversing: False: always forward (the ``detect_reversing`` parameter).
    :param estimate_creep: False: no speed under the cut-off (``estimate_creep_speed``).
    :param lag_s: the odometer's latency: a reading at t is the speed at t - lag.
    """

    def __init__(self, up: UpAxis, detect_reversing: bool = True, estimate_creep: bool = True,
                 lag_s: float = 0.0):
        self.detect_reversing = detect_reversing
        self.estimate_creep = estimate_creep
        self.lag_s = lag_s
        self.sign = 1.0
        self.signed_odometer = False
        self.counts = DirectionCounts()
        self.set_up(up)
        self._last_speed: tuple[int, float] | None = None  # (stamp, |v|) of the last reading
        self._standstill_from_ns: int | None = None  # the first zero reading of a standstill
        self._pull_away: _PullAway | None = None  # the pull-away being decided
        self._force_offset: float | None = None  # f_fwd - odometer acceleration, driving
        self._creep: tuple[int, float, float] | None = None  # (t0, v0, integral at t0)

    def set_up(self, up: UpAxis) -> None:
        """A new up direction: the forward axis is learned again."""
        self.axis = ForwardAxis(up)
        self._force_sums = (0.0, 0.0)
        # (stamp, integral of f_fwd dt, integral of f_fwd^2 dt) over the last HISTORY_S
        self._history: deque[tuple[int, float, float]] = deque()

    @property
    def active(self) -> bool:
        """Whether samples are worth feeding: one part enabled, the odometer not known signed."""
        return (self.detect_reversing or self.estimate_creep) and not self.signed_odometer

    def observe_gyro(self, sample: GyroSample, yaw_rate_radps: float, dt_s: float) -> None:
        """One IMU sample (its specific force may be NaN: the IMU publishes none)."""
        if not math.isfinite(sample.accel_x_mps2 + sample.accel_y_mps2 + sample.accel_z_mps2):
            return
        axis = self.axis
        force = axis.horizontal(sample)
        axis.observe_force(force, yaw_rate_radps, dt_s)
        z = axis.axis
        if z is None:
            return
        forward = (force * z.conjugate()).real
        integral, squares = self._force_sums
        self._force_sums = integral, squares = (integral + forward * dt_s,
                                                squares + forward * forward * dt_s)
        history = self._history
        history.append((sample.stamp_ns, integral, squares))
        keep_from_ns = sample.stamp_ns - HISTORY_NS
        while history[0][0] < keep_from_ns:
            history.popleft()

    def observe_speed(self, stamp_ns: int, speed_mps: float) -> None:
        """One accepted odometer reading (m/s; a negative one makes the odometer signed)."""
        if speed_mps < -STANDSTILL_SPEED_MPS:
            self.signed_odometer = True
            self.sign = 1.0
        if not self.active:
            return
        magnitude = abs(speed_mps)
        last = self._last_speed
        if last is not None:
            dt_s = (stamp_ns - last[0]) / NS_PER_S
            self.axis.end_interval(last[1], magnitude, dt_s)
            self._observe_creep(last, stamp_ns, magnitude, dt_s)
        self._last_speed = (stamp_ns, magnitude)
        if magnitude <= STANDSTILL_SPEED_MPS:
            if self._pull_away is not None:
                self._decide()
            self.sign = 1.0
            if self._standstill_from_ns is None:
                self._standstill_from_ns = stamp_ns
            return
        if self.sign < 0.0 and magnitude > FORWARD_SPEED_MPS:
            self.sign = 1.0  # no car reverses this fast: the decision was wrong
        lagged_ns = stamp_ns - int(self.lag_s * NS_PER_S)
        if self._standstill_from_ns is not None:
            self._pull_away = self._rest_reference(self._standstill_from_ns, lagged_ns)
            self._standstill_from_ns = None
            if self._pull_away is None:
                self.counts.undecided += 1
                return
        pull_away = self._pull_away
        if pull_away is None:
            return
        pull_away.add(self._speed_change(pull_away, lagged_ns), magnitude)
        if ((pull_away.sum_v2 >= DECISION_SUM_V2 and pull_away.readings >= MIN_DECISION_READINGS)
                or pull_away.readings >= DECISION_READINGS):
            self._decide()

    def _observe_creep(self, last: tuple[int, float], stamp_ns: int, magnitude: float,
                       dt_s: float) -> None:
        """The force offset while driving; where the odometer fell under its cut-off."""
        moving_before = last[1] > STANDSTILL_SPEED_MPS
        if magnitude > STANDSTILL_SPEED_MPS:
            self._creep = None
        if not self._history or not moving_before or self.sign < 0.0:
            return
        lag_ns = int(self.lag_s * NS_PER_S)
        t0_ns, integral0 = self._integral_at(last[0] - lag_ns)
        if magnitude <= STANDSTILL_SPEED_MPS:
            self._creep = (t0_ns, last[1], integral0)
            return
        t1_ns, integral1 = self._integral_at(stamp_ns - lag_ns)
        if t1_ns <= t0_ns or not 0.0 < dt_s <= MAX_INTERVAL_S:
            return
        offset = ((integral1 - integral0) / ((t1_ns - t0_ns) / NS_PER_S)
                  - (magnitude - last[1]) / dt_s)
        previous = self._force_offset
        self._force_offset = (offset if previous is None
                              else previous + CREEP_OFFSET_WEIGHT * (offset - previous))

    def observe_gnss(self, azimuth_rad: float, v_east_mps: float, v_north_mps: float) -> None:
        """A GPS velocity (ENU) against the heading in use, while the odometer reads > 0."""
        last = self._last_speed
        speed = math.hypot(v_east_mps, v_north_mps)
        if (not self.detect_reversing or last is None
                or not STANDSTILL_SPEED_MPS < last[1] <= FORWARD_SPEED_MPS
                or speed < GNSS_MIN_SPEED_MPS):
            return
        cosine = (v_east_mps * math.sin(azimuth_rad) + v_north_mps * math.cos(azimuth_rad)) / speed
        sign = -1.0 if cosine <= -GNSS_MIN_COSINE else 1.0 if cosine >= GNSS_MIN_COSINE else 0.0
        if sign == 0.0:
            return
        if self._pull_away is None and sign == self.sign:
            return
        self._pull_away = None  # GPS said it: no decision of the accelerometer on top
        self.sign = sign
        if sign > 0.0:
            self.counts.gnss_forward += 1
        else:
            self.counts.gnss_reverse += 1

    def _rest_reference(self, standstill_ns: int, moving_ns: int) -> '_PullAway | None':
        """
        The quietest ``REST_REFERENCE_S`` of the standstill: the car at rest, f_fwd = f_rest.

        The odometer's zero readings do not tell when the car set off (OBD reads zero below
        its cut-off), the spread of the force does: the window of least variance between the
        first zero reading and the first moving one is taken, its end as t0. None: no such
        window in the history (a standstill too short, no axis yet).
        """
        history = self._history
        if not history:
            return None
        window_ns = int(REST_REFERENCE_S * NS_PER_S)
        stamps = [entry[0] for entry in history]  # short: HISTORY_S of samples
        first = bisect.bisect_left(stamps, max(standstill_ns, stamps[0]) + window_ns)
        last = bisect.bisect_right(stamps, moving_ns)
        best: tuple[float, int, float] | None = None  # (variance, end index, mean)
        start = 0
        for end in range(first, last):
            while stamps[start] < stamps[end] - window_ns:
                start += 1
            span_s = (stamps[end] - stamps[start]) / NS_PER_S
            if span_s < MIN_REST_REFERENCE_S:
                continue
            mean = (history[end][1] - history[start][1]) / span_s
            variance = (history[end][2] - history[start][2]) / span_s - mean * mean
            if best is None or variance < best[0]:
                best = (variance, end, mean)
        if best is None:
            return None
        _, end, rest_force = best
        return _PullAway(stamps[end], history[end][1], rest_force)

    def _integral_at(self, at_ns: int) -> tuple[int, float]:
        """The newest (stamp, force integral) of the history at or before ``at_ns``."""
        history = self._history
        index = min(max(bisect.bisect_right(history, at_ns, key=_stamp) - 1, 0),
                    len(history) - 1)
        return history[index][0], history[index][1]

    def _speed_change(self, pull_away: '_PullAway', at_ns: int) -> float:
        """The speed change dv from t0 to ``at_ns`` (see the module docstring)."""
        stamp_ns, integral = self._integral_at(at_ns)
        return (integral - pull_away.integral
                - pull_away.rest_force * max(stamp_ns - pull_away.t0_ns, 0) / NS_PER_S)

    def creep_speed_mps(self, stamp_ns: int, cutoff_mps: float) -> float:
        """The speed under the odometer's cut-off after it fell to zero (0: none known)."""
        creep = self._creep
        if creep is None or self._force_offset is None or not self.estimate_creep:
            return 0.0
        t0_ns, v0, integral0 = creep
        elapsed_s = (stamp_ns - t0_ns) / NS_PER_S
        if elapsed_s > MAX_CREEP_S:
            self._creep = None
            return 0.0
        speed = v0 + self._force_sums[0] - integral0 - self._force_offset * elapsed_s
        return min(max(speed, 0.0), cutoff_mps)

    def stopped(self) -> None:
        """The stop test saw the car stop: no speed under the cut-off any more."""
        self._creep = None

    def _decide(self) -> None:
        pull_away, self._pull_away = self._pull_away, None
        if pull_away is None or pull_away.sum_v2 < MIN_DECISION_SPEED_MPS ** 2:
            self.counts.undecided += 1
            return
        if pull_away.slope() <= -REVERSE_SLOPE and self.detect_reversing:
            self.sign = -1.0
            self.counts.reverse += 1
        else:
            self.counts.forward += 1


def _stamp(entry: tuple[int, float, float]) -> int:
    return entry[0]


@dataclass
class _PullAway:
    """A pull-away being decided: t0, the force integral there, f_rest, and the sums of s."""

    t0_ns: int
    integral: float
    rest_force: float
    sum_dv_v: float = 0.0
    sum_v2: float = 0.0
    readings: int = 0

    def add(self, dv: float, speed_mps: float) -> None:
        self.sum_dv_v += dv * speed_mps
        self.sum_v2 += speed_mps * speed_mps
        self.readings += 1

    def slope(self) -> float:
        """S = sum(dv |v|) / sum(|v|^2)."""
        return self.sum_dv_v / self.sum_v2
