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
SPEED_UNITS = ((3.6, 'km/h instead of m/s?'), (2.2369, 'mph instead of m/s?'))
RATE_UNITS = ((math.degrees(1.0), 'deg/s instead of rad/s?'),)
UNIT_TOLERANCE = 0.1      # a ratio within 10 % of a unit factor names that unit
TRACK_EPOCHS = 5          # the fixes' displacement over this many epochs against the velocity's
MIN_TRACK_M = 20.0        # both at least this long (GPS noise a few metres)
TRACK_PAIRS = 20          # windows before a verdict on the GPS velocity (newest kept: x4)
MAX_TRACK_ANGLE_RAD = math.radians(30.0)  # median angle between them beyond: not the same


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

    def observe_gyro(self, rate_radps: float, dt_s: float) -> None:
        """A yaw rate (rad/s, counter-clockwise about up) over dt_s."""
        self._rotation_rad += rate_radps * dt_s

    def observe_velocity(self, time_s: float, v_east_mps: float, v_north_mps: float,
                         odometer_mps: float) -> None:
        """
        A GPS velocity and the odometer's speed at its time.

        The course change over ``TURN_EPOCHS`` epochs is paired with the gyro's rotation over
        them (a per-epoch pair loses a third of its slope to the GPS velocity's latency and the
        course noise on Kingston); windows are chosen by the gyro's rotation, so that the GPS
        course's noise does not choose them.
        """
        gnss_mps = math.hypot(v_east_mps, v_north_mps)
        self._velocities.append((time_s, v_east_mps, v_north_mps))
        if gnss_mps >= MIN_SPEED_MPS and abs(odometer_mps) >= MIN_SPEED_MPS / MAX_RATIO ** 2:
            self._speed_ratios.append(abs(odometer_mps) / gnss_mps)
        rotation_rad, self._rotation_rad = self._rotation_rad, 0.0
        epochs = self._epochs
        if gnss_mps < MIN_TURN_SPEED_MPS or (epochs and not 0.0 < time_s - epochs[-1][0]
                                             <= MAX_EPOCH_S):
            epochs.clear()
        if gnss_mps < MIN_TURN_SPEED_MPS:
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
        inside = np.array([v for v in self._velocities if start_s <= v[0] <= end_s])
        if len(inside) < TRACK_EPOCHS + 1:
            return
        dt = np.diff(inside[:, 0])
        v_east, v_north = (0.5 * (inside[1:, 1:] + inside[:-1, 1:]) * dt[:, None]).sum(axis=0)
        if min(math.hypot(east_m, north_m), math.hypot(v_east, v_north)) < MIN_TRACK_M:
            return
        track = math.atan2(east_m, north_m)
        self._track_angles.append((math.remainder(math.atan2(v_east, v_north) - track, math.tau),
                                   math.remainder(math.atan2(v_north, v_east) - track, math.tau)))

    def track_angle_rad(self) -> tuple[float, float] | None:
        """Median |angle| of the GPS velocity against the fixes' track, as is and swapped."""
        if len(self._track_angles) < TRACK_PAIRS:
            return None
        angles = np.abs(np.array(self._track_angles))
        return float(np.median(angles[:, 0])), float(np.median(angles[:, 1]))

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
        if speed is not None and not 1.0 / MAX_RATIO <= speed <= MAX_RATIO:
            found.append(Verdict(Problem.ODOMETER_SCALE_IMPLAUSIBLE,
                                 f'the odometer reads {speed:.2f} times the GPS speed'
                                 f"{_unit_hint(speed, SPEED_UNITS)}: check the speed topic's"
                                 ' unit'))
        track = self.track_angle_rad()
        if track is not None and track[0] > MAX_TRACK_ANGLE_RAD:
            as_is, swapped = (math.degrees(angle) for angle in track)
            why = ('follows it with east and north swapped (x north, y east?)'
                   if swapped < math.degrees(MAX_TRACK_ANGLE_RAD) / 2.0 else
                   'points against it: its axes negated (west, south?)'
                   if as_is > 150.0 else
                   'is not the ENU velocity of the fixes (a body-frame twist?)')
            found.append(Verdict(Problem.GPS_VELOCITY_AGAINST_FIXES,
                                 f'the GPS velocity is {as_is:.0f} deg off the track of the fixes'
                                 f' (median over 5 s windows): it {why}'))
            return found
        if track is None or track[1] <= MAX_TRACK_ANGLE_RAD:
            # The yaw rate is judged by the courses of a GPS velocity found good, and found
            # not to be swapped (on a drive along one diagonal the two cannot be told apart).
            return found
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
