"""
Whether the odometer speed, the yaw rate and the GPS velocity have the units and sense of GPS.

A driver stack can hand the engine a speed in km/h or mph, a yaw rate in deg/s or about an
axis that points down (an IMU mounted upside down whose mount neither the parameters, TF nor
gravity tell), or a GPS velocity with east and north swapped, negated or in the body frame. The
filter cannot learn that away: its odometer scale state has a prior of a few per cent and its
heading follows the gyro and the GPS velocity, so the output drifts off with GPS available
(median on a simulated drive: 2.1 km for a speed in km/h, 520 m for a yaw rate of the wrong
sign, 250 m for a GPS velocity with its axes swapped). GPS tells all three: the GPS speed
against the odometer's, the fixes' track against the GPS velocity, and the GPS course change
over a few epochs against the gyro's rotation.

``SensorPlausibility`` compares them over the most recent moving epochs and names what is
implausible, with what the ratio suggests; the engine reports it as an ERROR problem (so
``/diagnostics`` shows it) and logs it once. It corrects nothing: a wrong unit is the user's
to fix, and correcting a yaw rate's sign behind the user's back would hide a mount error.
"""

from collections import deque
import math
from typing import NamedTuple

import numpy as np

from riss_kfpci.core.earth import meridian_radius_m, normal_radius_m
from riss_kfpci.core.problems import Problem

MIN_SPEED_MPS = 3.0       # speed pairs: both above OBD cut-offs and the GPS speed noise
MIN_TURN_SPEED_MPS = 3.0  # course changes: the GPS course is good to a degree or two
TURN_EPOCHS = 5           # a course change over this many epochs (latency small against it)
MIN_TURN_RAD = math.radians(15.0)   # the gyro's rotation over them that says the car turned
MAX_TURN_RAD = math.radians(150.0)  # GPS course changes beyond (or reversals) are left out
MAX_EPOCH_S = 1.5         # consecutive GPS velocities at most this far apart
SPEED_PAIRS = 30          # pairs before a verdict on the odometer (and the newest kept: x4)
TURN_PAIRS = 20           # turning windows before a verdict on the yaw rate (newest kept: x4)
MAX_RATIO = 1.5           # a speed or rate ratio beyond 1.5 (or under 1/1.5) is no scale error
STUCK_RATIO = 0.05        # an odometer this far under the GPS speed reads zero as it moves
SPEED_UNITS = ((3.6, 'km/h instead of m/s?'), (2.2369, 'mph instead of m/s?'))
RATE_UNITS = ((math.degrees(1.0), 'deg/s instead of rad/s?'),)
UNIT_TOLERANCE = 0.1      # a ratio within 10 % of a unit factor names that unit
TRACK_EPOCHS = 5          # the fixes' displacement over this many epochs against the velocity's
MIN_TRACK_M = 20.0        # both at least this long (GPS noise a few metres)
TRACK_PAIRS = 20          # windows before a verdict on the GPS velocity (newest kept: x4)
MAX_TRACK_ANGLE_RAD = math.radians(30.0)  # median angle between them beyond: not the same
SWAP_MARGIN_RAD = math.radians(5.0)  # one of as is / swapped fits this much better (and x3)
DELAY_GRID_S = np.round(np.arange(-1.0, 1.0 + 1e-9, 0.05), 2)  # GPS stamp delays tried
DELAY_EPOCHS = 100        # turning epochs before a verdict on the GPS stamps
MIN_TURN_EPOCH_RAD = math.radians(2.0)  # a course change (or rotation) in an epoch: turning
MIN_DELAY_S = 0.25        # a shorter delay is not named (Kingston's GPS course leads its
                          # denoised gyro by 0.14 s, and moving its stamps by it, either way,
                          # cost its outages 5-10 %)
MIN_DELAY_GAIN = 0.1      # the fit at that delay at least 10 % better than at none
DELAY_HISTORY_S = 5.0     # the gyro's rotation kept this long: an epoch and the shifts
RATE_HALF_WINDOW_S = 0.25  # the yaw rate at an epoch's end: its rotation over +- this
ANTENNA_CLEARLY = 0.95    # a lag is an antenna behind, not late stamps, only at this fraction
                          # of the shift's sums of squares (drivers stamping on receipt are
                          # common; on simulated drives the two differ by 1-3 %)


class Verdict(NamedTuple):
    """An implausible input: the problem and one line saying what GPS measured."""

    problem: Problem
    message: str


def _unit_hint(ratio: float, units: tuple[tuple[float, str], ...]) -> str:
    for factor, hint in units:
        if abs(ratio / factor - 1.0) < UNIT_TOLERANCE:
            return f' ({hint})'
    return ''


class SensorPlausibility:
    """The odometer against the GPS speed, the velocity against the fixes, the yaw rate."""

    def __init__(self) -> None:
        self._speed_ratios: deque[float] = deque(maxlen=4 * SPEED_PAIRS)
        self._turns: deque[tuple[float, float]] = deque(maxlen=4 * TURN_PAIRS)  # (course, gyro)
        self._rotation_rad = 0.0  # the gyro's rotation (counter-clockwise) since the last epoch
        # (time_s, course_rad, the gyro's rotation since the epoch before) of consecutive
        # epochs at speed, the newest last
        self._epochs: deque[tuple[float, float, float]] = deque(maxlen=TURN_EPOCHS + 1)
        self._fixes: deque[tuple[float, float, float]] = deque(maxlen=TRACK_EPOCHS + 2)
        self._velocities: deque[tuple[float, float, float]] = deque(maxlen=4 * TRACK_EPOCHS)
        self._track_angles: deque[tuple[float, float]] = deque(maxlen=4 * TRACK_PAIRS)
        self.delay = GnssDelay()  # fed the same gyro and GPS velocity

    def observe_gyro(self, time_s: float, rate_radps: float, dt_s: float) -> None:
        """A yaw rate (rad/s, counter-clockwise about up) over the dt_s before time_s."""
        self._rotation_rad += rate_radps * dt_s
        self.delay.observe_gyro(time_s, rate_radps, dt_s)

    def observe_velocity(self, time_s: float, v_east_mps: float, v_north_mps: float,
                         odometer_mps: float, rate_known: bool = True) -> None:
        """
        A GPS velocity and the odometer's speed at its time (NaN: no fresh reading).

        ``rate_known``: the yaw rate's bias is known (its estimate subtracted from the rates
        given); while not, no turns are paired (a 5 deg/s bias of a cheap IMU, 25 deg in a
        window, made every window a turn and named a right yaw rate wrong).

        The course change over ``TURN_EPOCHS`` epochs is paired with the gyro's rotation over
        them (a per-epoch pair loses a third of its slope to the GPS velocity's latency and the
        course noise on Kingston); windows are chosen by the gyro's rotation, so that the GPS
        course's noise does not choose them.
        """
        self.delay.observe_velocity(time_s, v_east_mps, v_north_mps, rate_known)
        gnss_mps = math.hypot(v_east_mps, v_north_mps)
        self._velocities.append((time_s, v_east_mps, v_north_mps))
        if gnss_mps >= MIN_SPEED_MPS and math.isfinite(odometer_mps):  # zero too: stuck
            self._speed_ratios.append(abs(odometer_mps) / gnss_mps)
        rotation_rad, self._rotation_rad = self._rotation_rad, 0.0
        epochs = self._epochs
        if not rate_known or gnss_mps < MIN_TURN_SPEED_MPS or (
                epochs and not 0.0 < time_s - epochs[-1][0] <= MAX_EPOCH_S):
            epochs.clear()
        if not rate_known or gnss_mps < MIN_TURN_SPEED_MPS:
            return
        epochs.append((time_s, math.atan2(v_east_mps, v_north_mps), rotation_rad))
        if len(epochs) <= TURN_EPOCHS:
            return
        course_rad = math.remainder(epochs[-1][1] - epochs[0][1], math.tau)
        gyro_rad = -sum(epoch[2] for epoch in list(epochs)[1:])  # azimuth turns against it
        if abs(gyro_rad) >= MIN_TURN_RAD and abs(course_rad) <= MAX_TURN_RAD:
            self._turns.append((course_rad, gyro_rad))

    def observe_fix(self, time_s: float, lat_rad: float, lon_rad: float) -> None:
        """
        A GPS fix: the fixes' displacement over ``TRACK_EPOCHS`` epochs against the GPS velocity.

        The window ends at the fix before this one, whose velocity has arrived by now; the
        velocity is integrated over it (trapezoids). The angle between the two, and between
        the fixes' and the velocity with east and north swapped, per window where both are
        ``MIN_TRACK_M`` or more.
        """
        fixes = self._fixes
        if fixes and not 0.0 < time_s - fixes[-1][0] <= MAX_EPOCH_S:
            fixes.clear()
        fixes.append((time_s, lat_rad, lon_rad))
        if len(fixes) < TRACK_EPOCHS + 2:
            return
        (start_s, start_lat, start_lon), (end_s, end_lat, end_lon) = fixes[0], fixes[-2]
        north_m = (end_lat - start_lat) * meridian_radius_m(end_lat)
        east_m = (end_lon - start_lon) * normal_radius_m(end_lat) * math.cos(end_lat)
        inside = [v for v in self._velocities if start_s <= v[0] <= end_s]
        if len(inside) < TRACK_EPOCHS + 1:
            return
        v_east = v_north = 0.0
        for (t0, east0, north0), (t1, east1, north1) in zip(inside, inside[1:]):
            v_east += 0.5 * (east0 + east1) * (t1 - t0)
            v_north += 0.5 * (north0 + north1) * (t1 - t0)
        if min(math.hypot(east_m, north_m), math.hypot(v_east, v_north)) < MIN_TRACK_M:
            return
        track = math.atan2(east_m, north_m)
        self._track_angles.append((math.remainder(math.atan2(v_east, v_north) - track, math.tau),
                                   math.remainder(math.atan2(v_north, v_east) - track, math.tau)))

    def track_angle_rad(self) -> tuple[float, float, float] | None:
        """Median |angle| of the GPS velocity against the fixes' track: as is, swapped, negated."""
        if len(self._track_angles) < TRACK_PAIRS:
            return None
        angles = np.array(self._track_angles)
        negated = np.abs(np.remainder(angles[:, 0], math.tau) - math.pi)
        return (float(np.median(np.abs(angles[:, 0]))), float(np.median(np.abs(angles[:, 1]))),
                float(np.median(negated)))

    def speed_ratio(self) -> float | None:
        """The median odometer / GPS speed over the newest pairs (None: too few yet)."""
        if len(self._speed_ratios) < SPEED_PAIRS:
            return None
        return float(np.median(self._speed_ratios))

    def rate_ratio(self) -> float | None:
        """Least-squares gyro rotation / GPS course change over turning windows (None: few)."""
        if len(self._turns) < TURN_PAIRS:
            return None
        course, gyro = np.array(self._turns).T
        return float(np.dot(course, gyro) / np.dot(course, course))

    def verdicts(self) -> list[Verdict]:
        """What is implausible now (nothing while the evidence is short)."""
        found = []
        speed = self.speed_ratio()
        if speed is not None and speed <= STUCK_RATIO:
            found.append(Verdict(Problem.ODOMETER_SCALE_IMPLAUSIBLE,
                                 f'the odometer reads {speed:.2f} times the GPS speed: it reads '
                                 'zero while the car moves (a stuck reading, or the wrong '
                                 'topic or field?)'))
        elif speed is not None and not 1.0 / MAX_RATIO <= speed <= MAX_RATIO:
            found.append(Verdict(Problem.ODOMETER_SCALE_IMPLAUSIBLE,
                                 f'the odometer reads {speed:.2f} times the GPS speed'
                                 f"{_unit_hint(speed, SPEED_UNITS)}: check the speed topic's"
                                 ' unit'))
        track = self.track_angle_rad()
        if track is None:
            return found  # the yaw rate is judged by the courses of a GPS velocity found good
        as_is, swapped, negated = track

        def fits_better(other: float) -> bool:
            return as_is >= 3.0 * other + SWAP_MARGIN_RAD

        why = ('follows it with east and north swapped (x north, y east?)'
               if fits_better(swapped) and swapped <= negated else
               'points against it: its axes negated (west, south?)'
               if fits_better(negated) else
               'is not the ENU velocity of the fixes (a body-frame twist?)'
               if as_is > MAX_TRACK_ANGLE_RAD else None)
        if why is not None:
            found.append(Verdict(Problem.GPS_VELOCITY_AGAINST_FIXES,
                                 f'the GPS velocity is {math.degrees(as_is):.0f} deg off the '
                                 f'track of the fixes (median over 5 s windows): it {why}'))
            return found
        if swapped < 3.0 * as_is + SWAP_MARGIN_RAD:
            return found  # swapped fits about as well (a drive along one diagonal): no verdict
        rate = self.rate_ratio()
        if rate is not None and rate < 0.0:
            found.append(Verdict(Problem.YAW_RATE_SIGN_WRONG,
                                 f'the yaw rate turns against the GPS course ({rate:.2f} times '
                                 "its change): the IMU's up is not the axis taken as up; set "
                                 'the mount (imu_mount_roll_deg: 180 for z down) or publish '
                                 'linear_acceleration'))
        elif rate is not None and not 1.0 / MAX_RATIO <= rate <= MAX_RATIO:
            found.append(Verdict(Problem.YAW_RATE_SCALE_IMPLAUSIBLE,
                                 f"the yaw rate is {rate:.2f} times the GPS course's rate of "
                                 f"change{_unit_hint(rate, RATE_UNITS)}: check the IMU's unit"))
        return found


class GnssDelay:
    """
    How much later the GPS stamps are than the gyro's, from the courses in turns.

    A driver that stamps GPS messages on receipt makes them its latency late (0.1-0.5 s): on a
    simulated drive 0.3 s doubled the median error with GPS and 1 s made it 8 m. Each epoch's
    GPS course change is compared with the gyro's rotation over the same interval shifted by
    each delay of ``DELAY_GRID_S``; the sums of squares over turning epochs give the delay
    (a parabola through the best three). The pair of an epoch is judged one epoch later, when
    the gyro has covered the shifts. Reported, not applied: the comparison gives the delay of
    GPS against the gyro, and a gyro that lags (a filtered one) looks the same, as does (leading)
    an antenna L ahead of the rear axle: in a turn its course is the heading less w L / v (w
    counter-clockwise), so an epoch's course change is the rotation's less L d(w / v). The same
    sums with that term fitted by least squares (``lever_fit``) tell the two apart where the
    turns' speeds differ: a lead that is an antenna shrinks with the speed.
    """

    def __init__(self) -> None:
        self._rotation_rad = 0.0
        self._history: deque[tuple[float, float]] = deque()  # (time_s, rotation so far)
        self._last: tuple[float, float, float] | None = None  # (time_s, course, speed)
        self._pending: deque[tuple[float, float, float, float, float]] = deque()
        # (start, end, course change, GPS speed at the start, at the end)
        self._sse = np.zeros(DELAY_GRID_S.size)  # sums of y^2, y = course change - rotation
        self._sxy = np.zeros(DELAY_GRID_S.size)  # of x y, x = -d(w / v): the antenna's term
        self._sxx = np.zeros(DELAY_GRID_S.size)
        self.epochs = 0

    def observe_gyro(self, time_s: float, rate_radps: float, dt_s: float) -> None:
        """A yaw rate (rad/s, counter-clockwise about up) over the dt_s before time_s."""
        self._rotation_rad += rate_radps * dt_s
        history = self._history
        history.append((time_s, self._rotation_rad))
        while history[0][0] < time_s - DELAY_HISTORY_S:
            history.popleft()

    def observe_velocity(self, time_s: float, v_east_mps: float, v_north_mps: float,
                         rate_known: bool = True) -> None:
        """
        A GPS velocity (at its stamp, as the engine takes it).

        None is paired while not ``rate_known`` (the yaw rate's bias not yet known).
        """
        self._judge_pending()
        speed_mps = math.hypot(v_east_mps, v_north_mps)
        if not rate_known or speed_mps < MIN_TURN_SPEED_MPS:
            self._last = None
            return
        course_rad = math.atan2(v_east_mps, v_north_mps)
        last, self._last = self._last, (time_s, course_rad, speed_mps)
        if last is None or not 0.0 < time_s - last[0] <= MAX_EPOCH_S:
            return
        change_rad = math.remainder(course_rad - last[1], math.tau)
        if abs(change_rad) <= math.radians(45.0):
            self._pending.append((last[0], time_s, change_rad, last[2], speed_mps))

    def _judge_pending(self) -> None:
        history = self._history
        if not history:
            return
        newest_s = history[-1][0]
        ready_s = newest_s + DELAY_GRID_S[0] - RATE_HALF_WINDOW_S
        while self._pending and self._pending[0][1] <= ready_s:
            start_s, end_s, change_rad, start_mps, end_mps = self._pending.popleft()
            times, rotations = np.array(history).T

            def rotation(at_s: float) -> np.ndarray:
                return np.interp(at_s - DELAY_GRID_S, times, rotations)

            def rate(at_s: float) -> np.ndarray:
                return ((rotation(at_s + RATE_HALF_WINDOW_S) - rotation(at_s - RATE_HALF_WINDOW_S))
                        / (2.0 * RATE_HALF_WINDOW_S))

            gyro = -(rotation(end_s) - rotation(start_s))
            at_zero = gyro[DELAY_GRID_S.size // 2]
            if max(abs(change_rad), abs(at_zero)) >= MIN_TURN_EPOCH_RAD:
                y = change_rad - gyro
                x = -(rate(end_s) / end_mps - rate(start_s) / start_mps)
                self._sse += y * y
                self._sxy += x * y
                self._sxx += x * x
                self.epochs += 1

    def estimate_s(self) -> float | None:
        """The GPS stamps' delay against the gyro (s; None: too few turning epochs yet)."""
        if self.epochs < DELAY_EPOCHS:
            return None
        best = int(np.argmin(self._sse))
        if 0 < best < DELAY_GRID_S.size - 1:
            before, at, after = self._sse[best - 1:best + 2]
            curvature = before - 2.0 * at + after
            if curvature > 0.0:
                step = DELAY_GRID_S[1] - DELAY_GRID_S[0]
                return float(DELAY_GRID_S[best] + 0.5 * step * (before - after) / curvature)
        return float(DELAY_GRID_S[best])

    def gain(self) -> float:
        """1 - SSE at the best delay of the grid / SSE at none."""
        at_zero = self._sse[DELAY_GRID_S.size // 2]
        return 1.0 - float(np.min(self._sse)) / at_zero if at_zero > 0.0 else 0.0

    def lever_fit(self) -> tuple[float, float, float]:
        """
        The courses read as an antenna ahead of the rear axle against a delay.

        :return: (L, the sums of squares with L and no shift, those at the best shift alone):
            L (m, positive ahead) fitted by least squares at no shift.
        """
        mid = DELAY_GRID_S.size // 2
        sxx, sxy = float(self._sxx[mid]), float(self._sxy[mid])
        lever_m = sxy / sxx if sxx > 0.0 else 0.0
        return lever_m, float(self._sse[mid]) - lever_m * sxy, float(np.min(self._sse))

    def _named_s(self) -> float | None:
        """The delay when it is worth naming (long enough, fitting better than none)."""
        delay_s = self.estimate_s()
        if delay_s is None or abs(delay_s) < MIN_DELAY_S or self.gain() < MIN_DELAY_GAIN:
            return None
        return delay_s

    def _antenna_fits_better(self, by: float = 1.0) -> bool:
        """Whether the courses fit an antenna off the rear axle better than a shift, by ``by``."""
        _, lever_sse, delay_sse = self.lever_fit()
        return lever_sse <= by * delay_sse

    def delay_to_set_s(self) -> float | None:
        """The delay named as late GPS stamps (``verdict``), to add to the configured one."""
        delay_s = self._named_s()
        if delay_s is None or delay_s <= 0.0 or self._antenna_fits_better(ANTENNA_CLEARLY):
            return None
        return delay_s

    def verdict(self, configured_s: float, configured_imu_s: float = 0.0,
                configured_antenna_m: float = 0.0) -> Verdict | None:
        """
        A delay worth naming, or None (the stamp delays and antenna offset in use given).

        Late GPS stamps (a driver stamping on receipt) come with the delay to set, unless an
        antenna behind the rear axle fits the lag clearly better (``lever_fit``,
        ``ANTENNA_CLEARLY``). A course that leads the gyro cannot be stamps set before their
        instant: an antenna ahead of the rear axle or a gyro that lags (``imu_stamp_delay_s``
        moves its samples back), named in the order of their fit, each with its value; shifting
        the GPS stamps by the lead made the outages worse (an antenna 1.5 m ahead: 4.29 -> 4.84
        m at 60 s; Kingston, whose GPS course leads a gyro that keeps time with the reference's
        heading by 0.14 s: 5-10 %), so no GPS shift is advised.
        """
        delay_s = self._named_s()
        if delay_s is None:
            return None
        how = f'(its courses against the yaw rate over {self.epochs} turning epochs)'
        lever_m = self.lever_fit()[0]
        antenna = (f'an antenna {abs(lever_m):.1f} m {"ahead of" if lever_m >= 0.0 else "behind"} '
                   f'the rear axle (gnss_antenna_forward_m: {configured_antenna_m + lever_m:.1f})')
        if delay_s > 0.0:
            stamps = f'gnss_stamp_delay_s: {configured_s + delay_s:.2f}'
            if self.delay_to_set_s() is not None:
                return Verdict(Problem.GPS_STAMP_DELAY,
                               f"the GPS stamps are {delay_s:.2f} s later than the gyro's {how}: "
                               f'stamped on receipt? set {stamps}')
            return Verdict(Problem.GPS_STAMP_DELAY,
                           f"the GPS course lags the gyro's rotation by {delay_s:.2f} s in turns "
                           f'{how}: it fits {antenna} better than GPS stamps set late ({stamps})')
        gyro = (f'a gyro that lags (a filtered one; imu_stamp_delay_s: '
                f'{configured_imu_s - delay_s:.2f})')
        first, second = (antenna, gyro) if self._antenna_fits_better() else (gyro, antenna)
        return Verdict(Problem.GPS_STAMP_DELAY,
                       f"the GPS course leads the gyro's rotation by {-delay_s:.2f} s in turns "
                       f'{how}: it fits {first} better than {second}')
