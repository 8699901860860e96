"""
riss_kfpci_calibrate's analysis: a drive's inputs -> sensor figures -> engine parameters.

``DriveRecorder`` keeps the inputs of one pass over a bag as compact arrays (never the
reference track); ``calibrate`` finds the stretches at rest (``core.drive_fits``), the gyro's
Allan deviation over them and its noise terms (``core.allan``), the bias drift between stops,
the bias std the GPS courses allow while driving (``core.calibration.CourseBias``, the engine's
own online estimate over the whole drive),
the odometer's lag and scale against GPS velocity, and the GPS noise, and turns them into
``EngineConfig`` values, each with the sentence saying where it came from, clamped to the
field's range. ``params_yaml`` writes them in the ROS 2 parameter-file form.

What each figure assumes:

- at rest the gyro reads its bias plus the Earth rate's vertical component and its noise;
- the bias between stops is a first-order Gauss-Markov process (the engine's model);
- GPS velocity has no lag of its own (the odometer's lag is relative to it) and its noise at
  rest is its noise while moving;
- the GPS position error's std is where s(T) of ``core.drive_fits.position_noise`` levels off
  within 60 s (a slower error shows as less: a bound from below).
"""

from array import array
from dataclasses import dataclass, fields, replace
import math
from typing import Any, Mapping

import numpy as np

from riss_kfpci.core.allan import (
    allan_deviation,
    AllanCurve,
    bias_drift,
    BiasDrift,
    fit_noise,
    NoiseFit,
)
from riss_kfpci.core.calibration import (
    COURSE_BIAS_GRID_RADPS,
    COURSE_BIAS_MARGIN,
    CourseBias,
    DRIVING_NOISE_FACTOR,
    LAG_CHUNK_S,
)
from riss_kfpci.core.config import DEG, EngineConfig
from riss_kfpci.core.constants import NODE_NAME, NS_PER_S
from riss_kfpci.core.drive_fits import (
    at_rest_mask,
    EDGE_S,
    lag_drift,
    LAG_DRIFT_WINDOW_S,
    LagFit,
    LagWindow,
    odometer_lag,
    position_noise,
    PositionNoise,
    robust_std,
    stationary_segments,
)
from riss_kfpci.core.earth import EARTH_RATE_RADPS, LocalTangentPlane
from riss_kfpci.core.gnss import fix_problem, std_or_default, velocity_problem
from riss_kfpci.core.inputs import (
    gyro_rate_problem,
    specific_force_out_of_range,
    speed_problem,
)
from riss_kfpci.core.mount import (
    MAX_GRAVITY_MPS2,
    MIN_GRAVITY_MPS2,
    snap,
    up_from_rpy,
    UpAxis,
    Z_UP,
)
from riss_kfpci.core.plausibility import GnssDelay, SensorPlausibility
from riss_kfpci.core.samples import GnssFix, GnssVelocity, GyroSample, Sample, SpeedSample
from riss_kfpci.core.stops import still_readings
from riss_kfpci.core.thermal import SlopeFit, ThermalState

MIN_SPAN_S = 60.0           # a shorter bag cannot show stops and driving
MIN_STOP_S = 5.0            # shortest stretch at rest used (after trimming its ends)
READING_AGE_S = 2.0         # an odometer or GPS speed this old says nothing about a gyro sample
MAX_FIX_INTERVAL_S = 1.5    # fix-to-fix intervals longer than this break a GPS baseline
RESOLVE_RATE_RADPS = 0.1 * DEG  # the stop window's mean must resolve this rate at stop_test_sigmas
OVERCONFIDENT = 0.5         # a receiver reporting less than this share of the measured noise
MIN_DRIFT_STOPS = 4
FEW_STOPS_S = 60.0          # less time at rest than this gives uncertain gyro figures
MIN_DRIFT_SPAN_S = 300.0
VELOCITY_PAIR_S = 0.05      # a GPS velocity this close to a fix is taken at the fix
LAG_DRIFT_WARN_S = 0.15     # windowed lags this far apart: the clocks drift (a warning)


class CalibrationError(ValueError):
    """The drive cannot be calibrated (one line: what is missing and what to record)."""


@dataclass(frozen=True)
class Drive:
    """A drive's inputs as arrays in stamp order; times in seconds from ``start_ns``."""

    start_ns: int
    gyro_t: np.ndarray
    rates: np.ndarray      # (n, 3) IMU-frame angular velocity (rad/s)
    accels: np.ndarray     # (n, 3) IMU-frame specific force (NaN where not published)
    odo_t: np.ndarray
    odo_mps: np.ndarray
    fix_t: np.ndarray
    fix_lat_rad: np.ndarray
    fix_lon_rad: np.ndarray
    fix_std_m: np.ndarray  # the receiver's per-axis std (NaN: none reported)
    vel_t: np.ndarray
    vel_east_mps: np.ndarray
    vel_north_mps: np.ndarray
    vel_std_mps: np.ndarray

    @property
    def span_s(self) -> float:
        ends = [a[[0, -1]] for a in (self.gyro_t, self.odo_t, self.fix_t) if a.size]
        return float(np.ptp(np.concatenate(ends))) if ends else 0.0


class _Columns:
    """Rows of one input kept compactly: int64 stamps and ``width`` doubles per row."""

    def __init__(self, width: int, required: int) -> None:
        self.width, self.required = width, required
        self.stamps = array('q')
        self.values = array('d')

    def add(self, stamp_ns: int, *values: float) -> None:
        self.stamps.append(stamp_ns)
        self.values.extend(values)

    def table(self, start_ns: int) -> np.ndarray:
        """
        Time (s from start_ns), then the values.

        In stamp order, one row per stamp, only rows whose first ``required`` values are finite.
        """
        stamps = np.frombuffer(self.stamps, dtype=np.int64)
        values = np.frombuffer(self.values, dtype=float).reshape(-1, self.width)
        order = np.argsort(stamps, kind='stable')
        stamps, values = stamps[order], values[order]
        keep = np.concatenate(([True], np.diff(stamps) > 0))[:stamps.size]
        keep &= np.isfinite(values[:, :self.required]).all(axis=1)
        return np.column_stack([(stamps[keep] - start_ns) / NS_PER_S, values[keep]])


class DriveRecorder:
    """
    Collects one pass of input samples into a ``Drive``.

    Only samples whose values the engine would take (``core.inputs``, ``core.gnss``): rates
    and speeds within ``config``'s limits, a specific force beyond any IMU's range as not
    published (a 1e300 m/s speed had made the odometer fit's scale 0, and ended the tool).

    About 60 bytes per gyro sample: a 3 h drive at 200 Hz takes 130 MB.
    """

    def __init__(self, config: EngineConfig | None = None) -> None:
        self.config = config or EngineConfig()
        self.gyro = _Columns(6, 3)
        self.odo = _Columns(1, 1)
        self.fixes = _Columns(3, 2)
        self.velocities = _Columns(3, 2)

    def add(self, sample: Sample) -> None:
        """Keep one sample."""
        config = self.config
        if isinstance(sample, GyroSample):
            rates = (sample.rate_x_radps, sample.rate_y_radps, sample.rate_z_radps)
            if any(gyro_rate_problem(rate, config) for rate in rates):
                return  # about any axis: the mount may take it as the yaw rate
            force = ((math.nan,) * 3 if specific_force_out_of_range(sample) else
                     (sample.accel_x_mps2, sample.accel_y_mps2, sample.accel_z_mps2))
            self.gyro.add(sample.stamp_ns, *rates, *force)
        elif isinstance(sample, SpeedSample):
            if speed_problem(sample.speed_mps, config) is None:
                self.odo.add(sample.stamp_ns, sample.speed_mps)
        elif isinstance(sample, GnssFix):
            if fix_problem(sample) is None:  # what the engine would take
                self.fixes.add(sample.stamp_ns, sample.lat_rad, sample.lon_rad,
                               0.5 * (sample.std_east_m + sample.std_north_m))
        elif isinstance(sample, GnssVelocity) and velocity_problem(sample) is None:
            self.velocities.add(sample.stamp_ns, sample.v_east_mps, sample.v_north_mps,
                                sample.std_mps)

    def drive(self) -> Drive:
        """The arrays, each in stamp order without repeated stamps or non-finite values."""
        stamps = [min(c.stamps) for c in (self.gyro, self.odo, self.fixes) if c.stamps]
        start_ns = min(stamps) if stamps else 0
        gyro, odo, fix, vel = (c.table(start_ns)
                               for c in (self.gyro, self.odo, self.fixes, self.velocities))
        return Drive(start_ns, gyro[:, 0], gyro[:, 1:4], gyro[:, 4:7], odo[:, 0], odo[:, 1],
                     fix[:, 0], fix[:, 1], fix[:, 2], fix[:, 3], vel[:, 0], vel[:, 1],
                     vel[:, 2], vel[:, 3])


@dataclass(frozen=True)
class Entry:
    """One parameter written: its value and where it came from."""

    value: Any
    source: str


@dataclass(frozen=True)
class Calibration:
    """Everything the drive told, and the parameters chosen from it."""

    drive_span_s: float
    dt_s: float
    up: UpAxis
    up_source: str
    segments_s: tuple[tuple[float, float], ...]  # (start, length) of each stretch at rest
    curve: AllanCurve
    noise: NoiseFit
    drift: BiasDrift | None
    bias_at_rest_max_radps: float
    lag: LagFit | None
    lag_windows: tuple[LagWindow, ...]  # the lag per window of the drive (its drift)
    velocity_noise_mps: float
    velocity_epochs: int
    position: PositionNoise | None
    course_bias: CourseBias | None  # the GPS courses' bias std (None: no GPS velocity)
    temperature: SlopeFit | None  # the gyro bias on the IMU temperature (None: no temperature)
    gnss_delay: GnssDelay  # the GPS stamps' delay against the gyro, from the courses in turns
    input_checks: tuple[str, ...]  # what of the odometer, yaw rate, GPS velocity does not fit
    reported_position_std_m: float
    reported_velocity_std_mps: float
    entries: Mapping[str, Entry]

    @property
    def stop_time_s(self) -> float:
        return float(sum(length for _, length in self.segments_s))

    @property
    def lag_drifts(self) -> bool:
        """The lag per window of the drive differs by ``LAG_DRIFT_WARN_S`` or more."""
        lags = [w.lag_s for w in self.lag_windows]
        return bool(lags) and max(lags) - min(lags) >= LAG_DRIFT_WARN_S

    def warnings(self) -> list[str]:
        """What the drive could not tell well, or at all (the defaults stay for those)."""
        found = []
        if self.stop_time_s < FEW_STOPS_S:
            k = int(np.argmin(np.abs(np.log(self.curve.tau_s))))  # the tau nearest 1 s
            found.append(f'only {self.stop_time_s:.0f} s at rest: the gyro figures are uncertain'
                         f' (ADEV at tau {self.curve.tau_s[k]:.2g} s to '
                         f'{100 * float(self.curve.relative_error[k]):.0f} %, longer taus '
                         f'worse); record stops of {FEW_STOPS_S:g} s or more in all')
        if self.lag is None:
            found.append('no GPS velocity above 2 m/s beside the odometer: odo_lag_s and '
                         'odo_scale_init_std not estimated')
        if self.position is None:
            found.append('no GPS velocity at the fixes: the GPS position noise not measured')
        if self.lag_drifts:
            lags = [w.lag_s for w in self.lag_windows]
            first, last = self.lag_windows[0], self.lag_windows[-1]
            found.append(f'the odometer lag drifts over the drive ({first.lag_s:+.2f} s from '
                         f'{first.start_s:.0f} s, {last.lag_s:+.2f} s from {last.start_s:.0f} s;'
                         f' {min(lags):+.2f} .. {max(lags):+.2f} s per {LAG_DRIFT_WINDOW_S:.0f}'
                         ' s): the clocks of the odometer and the GPS drift apart; odo_lag_s is'
                         " the whole drive's mean, and learn_odo_lag is true: the engine "
                         f'follows the drift (a line through the lags of its {LAG_CHUNK_S:.0f} s '
                         'chunks)')
        found.extend(f'{message}; the figures measured against it are not to be trusted'
                     for message in self.input_checks)
        named = self.gnss_delay.verdict(0.0)
        if named is not None and self.gnss_delay.delay_to_set_s() is None:  # not late stamps
            found.append(f'{named.message}: no gnss_stamp_delay_s written')
        fit = self.temperature
        if fit is not None and fit.coefficient_radps_per_k == 0.0:
            found.append('the IMU temperature came in, but the gyro bias against it '
                         + (f'(slope {_deg(fit.slope_radps_per_k)}/K, t {fit.t:.2g}) is not '
                            'significant' if math.isfinite(fit.t) else
                            f'is no slope yet ({fit.blocks} blocks of 60 s: about 40 min of GPS '
                            'driving give one)')
                         + ': gyro_temperature_coefficient_radps_per_k not written')
        return found


def _up(drive: Drive, at_rest: np.ndarray, config: EngineConfig) -> tuple[UpAxis, str]:
    """The vehicle's up in the IMU frame: the mount parameters, gravity at rest, or z."""
    mount = config.imu_mount_rpy_rad
    if mount is not None:
        return up_from_rpy(mount[0], mount[1]), 'the imu_mount parameters'
    force = drive.accels[at_rest]
    force = force[np.isfinite(force).all(axis=1)]
    if force.size:
        mean = force.mean(axis=0)
        norm = float(np.linalg.norm(mean))
        if MIN_GRAVITY_MPS2 <= norm <= MAX_GRAVITY_MPS2:
            return snap(UpAxis(*(mean / norm))), 'gravity at rest'
    return Z_UP, 'assumed (no specific force at rest)'


def _median(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if finite.size else math.nan


def calibrate(drive: Drive, config: EngineConfig,
              thermal: ThermalState | None = None) -> Calibration:
    """
    The figures of a drive and the parameters they give (CalibrationError: cannot).

    :param thermal: the engine's gyro temperature state at the end of the drive (None: the bag
        has no temperature).
    """
    span = drive.span_s
    if drive.gyro_t.size < 2:
        raise CalibrationError('no gyro samples')
    if span < MIN_SPAN_S:
        raise CalibrationError(f'too short: {span:.0f} s of inputs; calibrating needs at least '
                               f'{MIN_SPAN_S:g} s with stops and driving')
    if drive.fix_t.size == 0:
        raise CalibrationError('no valid GPS fix: the stops are confirmed and the odometer '
                               'and GPS noise measured against GPS')
    if drive.odo_t.size == 0:
        raise CalibrationError('no valid odometer reading: the stops are where the odometer '
                               'reads zero, and its lag and scale are measured against GPS')
    dt = float(np.median(np.diff(drive.gyro_t)))
    has_velocity = drive.vel_t.size > 0
    vel_speed = np.hypot(drive.vel_east_mps, drive.vel_north_mps)
    at_rest = at_rest_mask(drive.gyro_t, drive.odo_t,
                           still_readings(drive.odo_t, drive.odo_mps, config.stop_window_s),
                           drive.vel_t if has_velocity else None, vel_speed,
                           config.stop_gnss_speed_max_mps, READING_AGE_S)
    up, up_source = _up(drive, at_rest, config)
    yaw = drive.rates @ np.array(up)
    segments = stationary_segments(drive.gyro_t, yaw, at_rest, dt, MIN_STOP_S)
    if not segments:
        raise CalibrationError(
            f'no stationary stretch of {MIN_STOP_S + 2 * EDGE_S:g} s or more (odometer zero, GPS '
            f'speed below {config.stop_gnss_speed_max_mps:g} m/s, gyro steady): record a drive '
            f'with stops of 10 s or more')
    curve = allan_deviation([yaw[a:b] for a, b in segments], dt)
    noise = fit_noise(curve)
    white = noise.white_radps if noise.white_radps > 0.0 else curve.adev[0] * math.sqrt(
        curve.tau_s[0])
    lat = float(drive.fix_lat_rad[0])
    earth = EARTH_RATE_RADPS * math.sin(lat)
    times = np.array([0.5 * (drive.gyro_t[a] + drive.gyro_t[b - 1]) for a, b in segments])
    lengths = np.array([(b - a) * dt for a, b in segments])
    means = np.array([float(np.mean(yaw[a:b])) for a, b in segments])
    drift = None
    if len(segments) >= 3:
        drift = bias_drift(times, means, white ** 2 / lengths)
    lag = None
    lag_windows: tuple[LagWindow, ...] = ()
    if has_velocity and drive.odo_t.size:
        lag = odometer_lag(drive.odo_t, drive.odo_mps, drive.vel_t, vel_speed,
                           max_gap_s=READING_AGE_S)
        lag_windows = lag_drift(drive.odo_t, drive.odo_mps, drive.vel_t, vel_speed,
                                max_gap_s=READING_AGE_S)
    velocity_noise, velocity_epochs = _velocity_noise(drive, segments)
    position = _position_noise(drive, velocity_noise)
    delay, input_checks = _input_checks(drive, yaw - np.interp(drive.gyro_t, times, means))
    calibration = Calibration(
        drive_span_s=span, dt_s=dt, up=up, up_source=up_source,
        segments_s=tuple((float(drive.gyro_t[a]), (b - a) * dt) for a, b in segments),
        curve=curve, noise=noise, drift=drift,
        bias_at_rest_max_radps=float(np.max(np.abs(means - earth))),
        lag=lag, lag_windows=lag_windows, velocity_noise_mps=velocity_noise,
        velocity_epochs=velocity_epochs,
        position=position, course_bias=_course_bias(drive, yaw, config, white),
        reported_position_std_m=_median(drive.fix_std_m),
        reported_velocity_std_mps=_median(drive.vel_std_mps),
        temperature=thermal.drive if thermal is not None else None,
        gnss_delay=delay, input_checks=input_checks, entries={})
    return _with_entries(calibration, config, white)


def _input_checks(drive: Drive, yaw_radps: np.ndarray) -> tuple[GnssDelay, tuple[str, ...]]:
    """
    The engine's checks of the inputs over the drive (core.plausibility), in stamp order.

    ``yaw_radps``: the yaw rate less its bias (at rest, between the stops), as the engine
    gives the checks its rate less the KF's bias.

    The GPS stamps' delay against the gyro, and what of the odometer's unit, the yaw rate's
    sense and the GPS velocity's axes does not fit GPS at the end of the drive.
    """
    checks = SensorPlausibility()
    gyro_t, rates = drive.gyro_t.tolist(), yaw_radps.tolist()
    dt = np.diff(drive.gyro_t, prepend=drive.gyro_t[0]).tolist()
    odo_at_vel = np.interp(drive.vel_t, drive.odo_t, drive.odo_mps).tolist() \
        if drive.odo_t.size else [math.nan] * drive.vel_t.size
    gnss = sorted([(t, 1, i) for i, t in enumerate(drive.fix_t.tolist())]
                  + [(t, 2, i) for i, t in enumerate(drive.vel_t.tolist())])
    k = 0
    for time_s, kind, i in gnss:
        while k < len(gyro_t) and gyro_t[k] <= time_s:
            checks.observe_gyro(gyro_t[k], rates[k], dt[k])
            k += 1
        if kind == 1:
            checks.observe_fix(time_s, float(drive.fix_lat_rad[i]), float(drive.fix_lon_rad[i]))
        else:
            v_east, v_north = float(drive.vel_east_mps[i]), float(drive.vel_north_mps[i])
            checks.observe_velocity(time_s, v_east, v_north, odo_at_vel[i])
    return checks.delay, tuple(v.message for v in checks.verdicts())


def _course_bias(drive: Drive, yaw_radps: np.ndarray, config: EngineConfig,
                 white_radps: float) -> CourseBias | None:
    """
    The engine's ``CourseBias`` over the whole drive, or None.

    None without GPS velocity or when too little is seen. The yaw rate integrated
    (trapezoid) between the GPS velocity epochs; the driving noise as the engine learns it
    (``DRIVING_NOISE_FACTOR`` times the white noise).
    """
    if drive.vel_t.size < 2:
        return None
    courses = CourseBias()
    noise = config.replace(gyro_noise_radps=DRIVING_NOISE_FACTOR * white_radps)
    turned = np.concatenate(([0.0], np.cumsum(0.5 * (yaw_radps[1:] + yaw_radps[:-1])
                                                * np.diff(drive.gyro_t))))
    inside = (drive.vel_t >= drive.gyro_t[0]) & (drive.vel_t <= drive.gyro_t[-1])
    at_epochs = np.interp(drive.vel_t[inside], drive.gyro_t, turned)
    std = [std_or_default(float(s), config.gnss_velocity_std_default_mps,
                          config.gnss_velocity_std_floor_mps) for s in drive.vel_std_mps[inside]]
    previous = 0.0
    for t, turn, east, north, sigma in zip(drive.vel_t[inside], at_epochs,
                                           drive.vel_east_mps[inside],
                                           drive.vel_north_mps[inside], std):
        courses.observe_rotation(float(turn - previous))
        previous = float(turn)
        courses.observe_course(float(t), float(east), float(north), float(sigma), noise)
    return courses if courses.ready else None


def _velocity_noise(drive: Drive, segments: list[tuple[int, int]]) -> tuple[float, int]:
    """Per-axis std of the GPS velocity at the epochs inside stretches at rest."""
    inside = np.zeros(drive.vel_t.size, dtype=bool)
    for a, b in segments:
        inside |= (drive.vel_t >= drive.gyro_t[a]) & (drive.vel_t <= drive.gyro_t[b - 1])
    count = int(inside.sum())
    if count < 10:
        return math.nan, count
    east, north = drive.vel_east_mps[inside], drive.vel_north_mps[inside]
    return math.sqrt(0.5 * (robust_std(east) ** 2 + robust_std(north) ** 2)), count


def _position_noise(drive: Drive, velocity_noise_mps: float) -> PositionNoise | None:
    """s(T) of the fixes against GPS velocity at the fix epochs (None without velocity)."""
    if drive.vel_t.size < 3:
        return None
    index = np.clip(np.searchsorted(drive.vel_t, drive.fix_t), 1, drive.vel_t.size - 1)
    nearest = np.where(np.abs(drive.vel_t[index - 1] - drive.fix_t)
                       < np.abs(drive.vel_t[index] - drive.fix_t), index - 1, index)
    paired = np.abs(drive.vel_t[nearest] - drive.fix_t) <= VELOCITY_PAIR_S
    if paired.sum() < 3:
        return None
    plane = LocalTangentPlane(float(drive.fix_lat_rad[0]), float(drive.fix_lon_rad[0]))
    east, north, _ = plane.to_enu(drive.fix_lat_rad[paired], drive.fix_lon_rad[paired])
    velocity_std = velocity_noise_mps if math.isfinite(velocity_noise_mps) else 0.0
    return position_noise(drive.fix_t[paired], east, north,
                          drive.vel_east_mps[nearest[paired]],
                          drive.vel_north_mps[nearest[paired]], velocity_std,
                          MAX_FIX_INTERVAL_S)


def clamp(name: str, value: float) -> tuple[float, str]:
    """
    ``value`` inside the EngineConfig field's range, and a note when it had to move.

    :raises CalibrationError: ``value`` is not finite (a figure not measured is not written).
    """
    if not math.isfinite(value):
        raise CalibrationError(f'{name}: {value} is not a figure to write')
    low, high = next(f for f in fields(EngineConfig) if f.name == name).metadata['range']
    clamped = value
    if low is not None:
        clamped = max(clamped, low)
    if high is not None:
        clamped = min(clamped, high)
    note = '' if clamped == value else f' (clamped from {value:.4g} to the valid range)'
    return clamped, note


def _deg(radps: float) -> str:
    return f'{radps / DEG:.4g} deg/s'


def _with_entries(cal: Calibration, config: EngineConfig, white: float) -> Calibration:
    """Choose the parameters from the figures (see the README's calibration section)."""
    entries: dict[str, Entry] = {}

    def put(name: str, value: float, source: str) -> None:
        value, note = clamp(name, float(value))
        entries[name] = Entry(value, source + note)

    stops = (f'{cal.stop_time_s:.0f} s at rest in {len(cal.segments_s)} stretch(es)')
    noise, drift = cal.noise, cal.drift
    put('gyro_noise_radps', white,
        f'Allan deviation of {stops}: the -1/2 slope at tau 1 s (ARW '
        f'{white / DEG * 60.0:.3g} deg/sqrt(h))')
    floor, bound = noise.flicker_radps, noise.instability_bound_radps
    allan = (f'Allan deviation of {stops}: minimum {_deg(noise.adev_min_radps)} at tau '
             f'{noise.tau_min_s:.3g} s / 0.664 = {_deg(bound)}')
    usable = drift is not None and drift.stops >= MIN_DRIFT_STOPS \
        and drift.span_s >= MIN_DRIFT_SPAN_S
    if drift is not None and usable and drift.corr_time_resolved:
        put('gyro_bias_std_radps', max(drift.std_radps, floor),
            f'Gauss-Markov fit to the mean rates of {drift.stops} stops over {drift.span_s:.0f}'
            f' s ({_deg(drift.std_radps)}; Allan floor / 0.664 {_deg(floor)}: the larger)')
        put('gyro_bias_corr_time_s', drift.corr_time_s,
            f'Gauss-Markov fit to the mean rates of {drift.stops} stops')
    elif drift is not None and usable and drift.corr_time_at_top:
        prior = config.gyro_bias_corr_time_s
        from_rate = math.sqrt(drift.rate * prior / 2.0)
        put('gyro_bias_std_radps', max(from_rate, bound),
            f'the bias drifts linearly between {drift.stops} stops over {drift.span_s:.0f} s: '
            f'q = 2 sigma^2 / T = {drift.rate:.3g} (rad/s)^2/s at the prior T {prior:g} s gives '
            f'{_deg(from_rate)}; {allan}: the larger')
    else:
        reason = ('too few stops, or too close, for the drift between stops' if not usable
                  else 'no drift between stops beyond their noise')
        put('gyro_bias_std_radps', bound, f'{allan} (an upper bound; {reason})')
    courses = cal.course_bias
    if courses is not None:
        at_rest = entries['gyro_bias_std_radps']
        estimate = courses.estimate_radps() or math.nan
        upper = courses.upper_bound_radps()
        above = upper is None
        bound = float(COURSE_BIAS_GRID_RADPS[-1]) if upper is None else upper
        prior = config.gyro_bias_std_radps
        put('gyro_bias_std_radps',
            min(max(COURSE_BIAS_MARGIN * bound, at_rest.value), max(prior, at_rest.value)),
            f'the GPS courses of {courses.epochs} epochs against the gyro integrated while '
            f'driving: maximum likelihood {_deg(estimate)}, 95 % upper bound '
            f'{"above " if above else ""}{_deg(bound)}, times {COURSE_BIAS_MARGIN:g} (what the '
            f'bias state absorbs while driving), at least the figure at rest '
            f'{_deg(at_rest.value)}, at most the prior {_deg(prior)} unless the figure at rest '
            f'is larger (as the engine tightens its prior online)')
    bias_std = entries['gyro_bias_std_radps'].value
    put('gyro_bias_init_std_radps', max(cal.bias_at_rest_max_radps, bias_std),
        f'the largest bias seen at rest, Earth rate removed ({_deg(cal.bias_at_rest_max_radps)}'
        f'), at least the bias instability')
    sigmas = config.stop_test_sigmas
    window = min(max((sigmas * white / RESOLVE_RATE_RADPS) ** 2, config.stop_window_s), 10.0)
    put('stop_window_s', window,
        f'the shortest window (at least {config.stop_window_s:g} s) whose mean rate resolves '
        f'{_deg(RESOLVE_RATE_RADPS)} at {sigmas:g} sigma of the ARW')
    init_bias = entries['gyro_bias_init_std_radps'].value
    put('stop_gyro_rate_max_radps',
        sigmas * math.sqrt(white ** 2 / entries['stop_window_s'].value + init_bias ** 2),
        f'{sigmas:g} sigma of a window mean at rest: the ARW over the window and the initial '
        f'bias uncertainty')
    if cal.lag is not None:
        lag = cal.lag
        put('odo_lag_s', lag.lag_s,
            f'odometer against GPS speed at {lag.epochs} epochs above 2 m/s: least-squares scale'
            f' per lag, lags -1..1 s, parabola through the best three (residual '
            f'{lag.rms_mps:.3g} m/s)')
        offset = lag.offset
        if offset is not None and offset.significant:
            put('odo_offset_mps', offset.lower_bound_mps,
                f'GPS speed = k (odometer + offset) over {offset.cells} cells of 1 km/h of the '
                f'odometer at steady epochs, as the engine learns it: {offset.offset_mps:+.3f} '
                f'+- {offset.std_mps:.3f} m/s, less two std (the odometer reads that much low '
                f'at every speed: whole units truncated)')
        error = lag.odometer_error
        put('odo_scale_init_std', max(2.0 * abs(error), 0.005),
            f'the odometer reads {100 * error:+.2f} % against GPS speed: twice that (at least '
            f'0.5 %) as the scale prior')
    if math.isfinite(cal.velocity_noise_mps):
        measured = cal.velocity_noise_mps
        put('gnss_velocity_std_default_mps', max(measured, config.gnss_velocity_std_floor_mps),
            f'std of the GPS velocity at {cal.velocity_epochs} epochs at rest (per axis): '
            f'{measured:.3g} m/s, at least the floor')
        reported = cal.reported_velocity_std_mps
        if math.isfinite(reported) and reported < OVERCONFIDENT * measured:
            put('gnss_velocity_std_floor_mps', measured,
                f'the receiver reports {reported:.3g} m/s, less than half the measured')
    if cal.position is not None:
        measured = cal.position.total_m
        put('gnss_position_std_default_m', max(measured, config.gnss_position_std_floor_m),
            f'fixes against GPS velocity integrated between them: std where s(T) levels off '
            f'within {cal.position.baselines_s[-1]:g} s (per axis): {measured:.3g} m, at least '
            f'the floor')
        reported = cal.reported_position_std_m
        if math.isfinite(reported) and reported < OVERCONFIDENT * measured:
            put('gnss_position_std_floor_m', measured,
                f'the receiver reports {reported:.3g} m, less than half the measured')
    fit = cal.temperature
    if fit is not None and fit.coefficient_radps_per_k != 0.0:
        put('gyro_temperature_coefficient_radps_per_k', fit.coefficient_radps_per_k,
            f"the engine's bias against the IMU temperature over {fit.blocks} blocks of 60 s: "
            f'slope {_deg(fit.slope_radps_per_k)}/K, t {fit.t:.3g} with the blocks correlated '
            f'over the bias correlation time, shrunk by (1 - (2 / t)^2)')
    delay = cal.gnss_delay
    late_s = delay.delay_to_set_s()
    if late_s is not None:
        put('gnss_stamp_delay_s', config.gnss_stamp_delay_s + late_s,
            f'the GPS courses against the yaw rate over {delay.epochs} turning epochs: the '
            f'best shift of the stamps (sums of squares {100 * delay.gain():.0f} % below those '
            'of none; a driver that stamps GPS on receipt)')
    entries['self_calibration'] = Entry(
        False, 'the values above were measured on this drive: the engine keeps them (true: it '
        'goes on learning the lag and the gyro noise online, these as its priors)')
    if cal.lag_drifts:
        entries['learn_odo_lag'] = Entry(
            True, 'the odometer lag drifts over this drive (the clocks of the odometer and the '
            'GPS apart), which one odo_lag_s cannot follow: the engine learns the lag and its '
            'drift online, odo_lag_s as the prior')
    EngineConfig.from_mapping({k: e.value for k, e in entries.items()})  # ranges hold
    return replace(cal, entries=entries)


def yaml_value(value: Any) -> str:
    """A scalar as rcl's parameter parser and PyYAML both read it (floats with a dot)."""
    if isinstance(value, np.generic):  # a numpy scalar: as the Python value it holds
        value = value.item()
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return '.nan'
        if math.isinf(value):
            return '.inf' if value > 0 else '-.inf'
        text = repr(value)
        if 'e' in text and '.' not in text.split('e')[0]:
            mantissa, exponent = text.split('e')
            text = f'{mantissa}.0e{exponent}'
        return text
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(yaml_value(v) for v in value) + ']'
    return "'" + str(value).replace("'", "''") + "'"


def params_yaml(entries: Mapping[str, Entry], carried: Mapping[str, Any], header: str) -> str:
    """
    The ROS 2 parameter file: the calibrated values, then those carried from --params.

    :param carried: parameters of the input --params file (topic names, message types, engine
        values) that the calibration does not set.
    """
    lines = [f'# {line}' if line else '#' for line in header.splitlines()]
    lines += [f'{NODE_NAME}:', '  ros__parameters:']
    for name, entry in entries.items():
        lines.append(f'    # {entry.source}')
        lines.append(f'    {name}: {yaml_value(entry.value)}')
    for name, value in carried.items():
        if name not in entries:
            lines.append('    # from --params')
            lines.append(f'    {name}: {yaml_value(value)}')
    return '\n'.join(lines) + '\n'
