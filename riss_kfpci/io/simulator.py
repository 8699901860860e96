"""
Seeded synthetic urban drive with truth, MEMS gyro, OBD speed and GPS, written as an input bag.

Truth: a speed / heading-rate profile (30 s initial stop, then blocks of straights at varying
cruise speed, intersections with stops and ~90 degree turns, a few gentle curves, mid-block speed
changes; smooth raised-cosine speed ramps and turn-rate profiles) integrated at 100 Hz on the
WGS-84 ellipsoid with the 2D RISS equations (paper section 2, the same scheme as
``core.riss.step``): A' = -r, V_e = v sin A, V_n = v cos A, lat' = V_n / (R_M + h),
lon' = V_e / ((R_N + h) cos lat), h constant. The vertical gyro senses the heading rate r
(counter-clockwise) plus the Earth rate and the transport rate, so its true reading is
w = r + w_ie sin(lat) + V_e tan(lat) / (R_N + h): a RISS mechanization that compensates them
(as the paper's does) recovers the truth exactly, apart from sensor errors.

Sensors (each error source from its own seeded stream):

- gyro, 10 Hz: the true rate averaged over each sample's preceding 0.1 s interval, plus the
  ``gyro_errors`` 'adi' profile (bias, bias instability, ARW, scale factor, 0.1 % FS nonlinearity,
  thermal drift), plus a clearly nonlinear rate-dependent term beyond the spec,
  c2 w**2 + c3 w**3 with |c2| w**2 = 0.3 deg/s and |c3| w**3 = 0.15 deg/s at w = 30 deg/s
  (seeded signs): what a linear KF error model cannot represent;
- odometer (OBD-II), 1 Hz: (1 + s_od) v(t - 0.2 s) quantized to 1 km/h, s_od ~ U(-1.2 %, -0.8 %),
  reported as zero below ``odo_zero_below_mps`` (real OBD reads 0 below a few km/h; off by
  default); rounded, or truncated with ``odo_truncate`` (0.5 km/h low at every speed, as the
  Kingston drive's CarChip logger reads against its reference); with ``odo_clock_drift_ppm``
  the lag changes by that many microseconds per second of the drive (a logger's clock drifting
  against the GPS: Kingston's lag goes from -0.5 s to 0 s over the hour, about 140 ppm);
- GPS position, 1 Hz: per axis a Gauss-Markov error (sigma 1.2 m, tau 30 s) plus 0.3 m white,
  and multipath jumps (Poisson, one per 120 s on average, lasting 2-8 s, 10-40 m in a random
  direction) during which the reported std rises only to 4 m; reported std 1.3 m otherwise,
  3 m vertical error and std;
- GPS velocity, 1 Hz: truth plus 0.07 m/s white noise per axis, reported std 0.08 m/s;
- reference, 1 Hz: the truth (position, azimuth, ENU velocity) at the GPS stamps.

Optional (off by default, so the embedded bag's recipe is unchanged): creeping turns before a
stop (``creep_probability``: the car rolls at 0.3-1 m/s, under the OBD cut-off, while turning at
0.5-1.5 deg/s, as cars do before a stop line) from a stream of their own; and the gyro grade
(``gyro_profile``: any of ``gyro_errors.PROFILES``, the g-sensitivity fed with the forward
acceleration and the centripetal v r of the truth). ``gyro_error_terms`` keeps only some terms
of the gyro's realization (``gyro_errors.ERROR_TERMS``; the c2, c3 nonlinearity above counts as
``nonlinearity``), the others dropped from the same draws: the same drive with, say, only the
unpredictable bias instability and white noise, for an oracle bound. An accelerometer
(``accelerometer``: specific force in the IMU frame x forward, y left, z up, REP-103: forward
dv/dt, the centripetal v r and gravity, plus a constant bias per axis and white noise) and
reversing after a stop (``reverse_probability``: the car backs up 5-25 m at 0.8-2 m/s, turning a
little, then stops; OBD reports the speed's magnitude, ``odo_signed`` a wheel odometer's sign;
``initial_reverse_m``: out of a parking space before the drive), each from a stream of its own.

Stamps: ``start_ns`` (2008-06-23 12:00:00 UTC) plus the simulated time; gyro at k * 0.1 s
(k >= 1), odometer, GPS and reference at whole seconds from 0.
"""

from dataclasses import dataclass
import logging
import math
from pathlib import Path

import numpy as np

from riss_kfpci.core.constants import STANDARD_GRAVITY_MPS2
from riss_kfpci.core.earth import EARTH_RATE_RADPS, meridian_radius_m, normal_radius_m
from riss_kfpci.core.frames import wrap_two_pi
from riss_kfpci.core.samples import (
    GnssFix,
    GnssVelocity,
    GyroSample,
    ReferencePose,
    Sample,
    SpeedSample,
    TemperatureSample,
)
from riss_kfpci.io import bags
from riss_kfpci.io.gyro_errors import (
    check_profile,
    DEG,
    ERROR_TERMS,
    gyro_error_components,
    GyroErrorComponents,
    imu_temperature_c,
    TEMPERATURE_AMBIENT_C,
    TEMPERATURE_COEFFICIENT_RADPS_PER_K,
    TEMPERATURE_NOISE_C,
    TEMPERATURE_QUANTUM_C,
)

_LOG = logging.getLogger(__name__)

START_NS = 1_214_222_400 * 1_000_000_000  # 2008-06-23 12:00:00 UTC
KINGSTON_LAT_DEG = 44.2325
KINGSTON_LON_DEG = -76.4665
KMH = 1.0 / 3.6


@dataclass(frozen=True)
class SimulationConfig:
    """Figures of the synthetic drive and its sensors (SI units)."""

    lat0_deg: float = KINGSTON_LAT_DEG
    lon0_deg: float = KINGSTON_LON_DEG
    alt_m: float = 75.0
    truth_dt_s: float = 0.01
    gyro_dt_s: float = 0.1
    initial_stop_s: float = 30.0
    cruise_speed_mps: tuple[float, float] = (8.0, 15.0)
    block_length_m: tuple[float, float] = (60.0, 250.0)
    turn_speed_mps: tuple[float, float] = (4.0, 6.5)
    turn_radius_m: tuple[float, float] = (12.0, 20.0)
    stop_probability: float = 0.45
    stop_duration_s: tuple[float, float] = (5.0, 40.0)
    turn_probability: float = 0.7
    curve_probability: float = 0.15
    speed_change_probability: float = 0.3
    accel_mps2: float = 1.2
    decel_mps2: float = 1.8
    gyro_profile: str = 'adi'
    gyro_error_terms: tuple[str, ...] = ERROR_TERMS
    gyro_quadratic_at_30dps_radps: float = 0.3 * DEG
    gyro_cubic_at_30dps_radps: float = 0.15 * DEG
    odo_lag_s: float = 0.2
    odo_scale_error: tuple[float, float] = (-0.012, -0.008)
    odo_quantum_mps: float = KMH
    odo_zero_below_mps: float = 0.0
    odo_truncate: bool = False
    odo_clock_drift_ppm: float = 0.0
    creep_probability: float = 0.0
    creep_speed_mps: tuple[float, float] = (0.3, 1.0)
    creep_duration_s: tuple[float, float] = (5.0, 15.0)
    creep_turn_rate_radps: tuple[float, float] = (0.5 * DEG, 1.5 * DEG)
    reverse_probability: float = 0.0
    reverse_speed_mps: tuple[float, float] = (0.8, 2.0)
    reverse_distance_m: tuple[float, float] = (5.0, 25.0)
    reverse_turn_rad: tuple[float, float] = (-20.0 * DEG, 20.0 * DEG)
    reverse_stop_s: tuple[float, float] = (1.0, 5.0)
    initial_reverse_m: float = 0.0
    odo_signed: bool = False
    accelerometer: bool = False
    accel_bias_std_mps2: float = 0.05
    accel_noise_mps2: float = 0.02
    gps_gm_std_m: float = 1.2
    gps_gm_corr_time_s: float = 30.0
    gps_white_std_m: float = 0.3
    gps_reported_std_m: float = 1.3
    gps_vertical_std_m: float = 3.0
    gps_jump_mean_interval_s: float = 120.0
    gps_jump_duration_s: tuple[float, float] = (2.0, 8.0)
    gps_jump_size_m: tuple[float, float] = (10.0, 40.0)
    gps_jump_reported_std_m: float = 4.0
    gps_velocity_noise_mps: float = 0.07
    gps_velocity_reported_std_mps: float = 0.08
    gps_dt_s: float = 1.0  # a 5-10 Hz receiver: 0.2-0.1 (the same error processes, sampled finer)
    # The IMU's temperature (sensor_msgs/Temperature at 1 Hz), when ``temperature``: the one
    # that drives the profile's thermal drift, ambient + drift / coefficient (the drift exactly
    # linear in it: kinder than a real gyro's hysteresis), with noise and 1/16 K steps.
    temperature: bool = False
    temperature_coefficient_radps_per_k: float = TEMPERATURE_COEFFICIENT_RADPS_PER_K
    temperature_ambient_c: float = TEMPERATURE_AMBIENT_C
    temperature_noise_c: float = TEMPERATURE_NOISE_C
    temperature_quantum_c: float = TEMPERATURE_QUANTUM_C


@dataclass(frozen=True)
class SimulatedDrive:
    """
    One simulated drive: truth at 100 Hz, sensor series, and the reference at 1 Hz.

    Times ``*_t_s`` are seconds from ``start_ns``. Truth ``yaw_rate_radps`` is the heading rate r
    (counter-clockwise, A' = -r) on the interval starting at each truth time.
    """

    seed: int
    duration_s: float
    start_ns: int
    truth_t_s: np.ndarray
    truth_lat_rad: np.ndarray
    truth_lon_rad: np.ndarray
    truth_alt_m: np.ndarray
    truth_azimuth_rad: np.ndarray
    truth_speed_mps: np.ndarray
    truth_yaw_rate_radps: np.ndarray
    gyro_t_s: np.ndarray
    gyro_true_radps: np.ndarray
    gyro_radps: np.ndarray
    gyro_errors: GyroErrorComponents
    gyro_extra_nonlinear_radps: np.ndarray
    accel_mps2: np.ndarray | None  # (N, 3) at the gyro stamps, IMU frame; None: no accelerometer
    speed_t_s: np.ndarray
    speed_mps: np.ndarray
    odo_scale_error: float
    gps_t_s: np.ndarray
    gps_lat_rad: np.ndarray
    gps_lon_rad: np.ndarray
    gps_alt_m: np.ndarray
    gps_std_m: np.ndarray
    gps_error_enu_m: np.ndarray
    gps_jump: np.ndarray
    gps_v_east_mps: np.ndarray
    gps_v_north_mps: np.ndarray
    ref_t_s: np.ndarray
    ref_lat_rad: np.ndarray
    ref_lon_rad: np.ndarray
    ref_alt_m: np.ndarray
    ref_azimuth_rad: np.ndarray
    ref_v_east_mps: np.ndarray
    ref_v_north_mps: np.ndarray
    gps_velocity_std_mps: float = 0.08
    temperature_t_s: np.ndarray | None = None  # None: no temperature topic
    temperature_c: np.ndarray | None = None

    def stamp_ns(self, t_s: float) -> int:
        """Convert simulated time (s) to a stamp (ns), rounded to the microsecond."""
        return self.start_ns + int(round(float(t_s) * 1e6)) * 1000

    def samples(self) -> list[Sample]:
        """All sensor samples in stamp order (gyro, speed, fix, velocity at equal stamps)."""
        if self.accel_mps2 is None:
            out: list[Sample] = [GyroSample(self.stamp_ns(t), float(w))
                                 for t, w in zip(self.gyro_t_s, self.gyro_radps)]
        else:
            out = [GyroSample(self.stamp_ns(t), float(w), 0.0, 0.0, float(f[0]), float(f[1]),
                              float(f[2]))
                   for t, w, f in zip(self.gyro_t_s, self.gyro_radps, self.accel_mps2)]
        out += [SpeedSample(self.stamp_ns(t), float(v))
                for t, v in zip(self.speed_t_s, self.speed_mps)]
        out += [GnssFix(self.stamp_ns(t), float(lat), float(lon), float(alt), 0,
                        float(std), float(std))
                for t, lat, lon, alt, std in zip(self.gps_t_s, self.gps_lat_rad,
                                                 self.gps_lon_rad, self.gps_alt_m,
                                                 self.gps_std_m)]
        out += [GnssVelocity(self.stamp_ns(t), float(ve), float(vn), self.gps_velocity_std_mps)
                for t, ve, vn in zip(self.gps_t_s, self.gps_v_east_mps, self.gps_v_north_mps)]
        if self.temperature_t_s is not None and self.temperature_c is not None:
            out += [TemperatureSample(self.stamp_ns(t), float(c))
                    for t, c in zip(self.temperature_t_s, self.temperature_c)]
        return sorted(out, key=lambda s: s.stamp_ns)

    def references(self) -> list[ReferencePose]:
        """Return the truth at the reference stamps, with azimuth."""
        return [ReferencePose(self.stamp_ns(t), float(lat), float(lon), float(alt), float(az))
                for t, lat, lon, alt, az in zip(self.ref_t_s, self.ref_lat_rad,
                                                self.ref_lon_rad, self.ref_alt_m,
                                                self.ref_azimuth_rad)]

    def reference_velocity_enu_mps(self) -> np.ndarray:
        """(N, 2) east/north truth velocity at the reference stamps."""
        return np.column_stack((self.ref_v_east_mps, self.ref_v_north_mps))


# ---------------------------------------------------------------------------------------------
# The speed / heading-rate profile


class _Profile:
    """Accumulates per-interval speed and heading rate at the truth step."""

    def __init__(self, dt_s: float):
        self.dt = dt_s
        self.speed: list[np.ndarray] = []
        self.rate: list[np.ndarray] = []
        self.duration_s = 0.0
        self.v = 0.0

    def _append(self, speed: np.ndarray, rate: np.ndarray) -> None:
        self.speed.append(speed)
        self.rate.append(rate)
        self.duration_s += speed.size * self.dt

    def _steps(self, duration_s: float) -> np.ndarray:
        n = max(1, int(round(duration_s / self.dt)))
        return (np.arange(n) + 0.5) / n  # interval midpoints as fractions of the manoeuvre

    def hold(self, duration_s: float) -> None:
        x = self._steps(duration_s)
        self._append(np.full(x.size, self.v), np.zeros(x.size))

    def ramp(self, v1: float, accel_mps2: float) -> None:
        """Raised-cosine speed change with peak acceleration ``accel_mps2``."""
        dv = v1 - self.v
        if abs(dv) < 1e-9:
            return
        x = self._steps(0.5 * math.pi * abs(dv) / accel_mps2)
        self._append(self.v + dv * 0.5 * (1.0 - np.cos(math.pi * x)), np.zeros(x.size))
        self.v = v1

    def turn(self, angle_rad: float, radius_m: float) -> None:
        """Heading change at constant speed, raised-cosine rate peaking at v / radius."""
        peak = self.v / radius_m
        x = self._steps(2.0 * abs(angle_rad) / peak)
        shape = 0.5 * (1.0 - np.cos(2.0 * math.pi * x))
        rate = shape * (angle_rad / (shape.sum() * self.dt))  # exact total heading change
        self._append(np.full(x.size, self.v), rate)

    def creep(self, rate_radps: float, duration_s: float) -> None:
        """Roll on at the current speed while turning at ``rate_radps`` (smooth in and out)."""
        x = self._steps(duration_s)
        self._append(np.full(x.size, self.v), rate_radps * np.sin(math.pi * x) ** 2)

    def reverse(self, speed_mps: float, distance_m: float, turn_rad: float,
                accel_mps2: float) -> None:
        """From a stop, back up ``distance_m`` at ``speed_mps``, turning ``turn_rad``; stop."""
        self.ramp(-speed_mps, accel_mps2)
        x = self._steps(distance_m / speed_mps)
        self._append(np.full(x.size, self.v), turn_rad * 2.0 * np.sin(math.pi * x) ** 2
                     / (x.size * self.dt))  # the mean of sin^2 is 1/2: exactly turn_rad
        self.ramp(0.0, accel_mps2)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate(self.speed), np.concatenate(self.rate)


def _drive_profile(duration_s: float, cfg: SimulationConfig, rng: np.random.Generator,
                   rng_creep: np.random.Generator, rng_reverse: np.random.Generator
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Per-interval speed (m/s) and heading rate (rad/s, CCW) covering ``duration_s``."""
    profile = _Profile(cfg.truth_dt_s)
    profile.hold(cfg.initial_stop_s)
    if cfg.initial_reverse_m > 0.0:  # out of a parking space first
        profile.reverse(1.5, cfg.initial_reverse_m, 30.0 * DEG, cfg.accel_mps2)
        profile.hold(2.0)
    while profile.duration_s < duration_s:
        profile.ramp(rng.uniform(*cfg.cruise_speed_mps), cfg.accel_mps2)
        profile.hold(rng.uniform(*cfg.block_length_m) / profile.v)
        if rng.random() < cfg.speed_change_probability:
            new_speed = rng.uniform(*cfg.cruise_speed_mps)
            profile.ramp(new_speed, cfg.accel_mps2 if new_speed > profile.v else cfg.decel_mps2)
            profile.hold(rng.uniform(5.0, 15.0))
        if rng.random() < cfg.curve_probability:
            profile.turn(rng.choice((-1.0, 1.0)) * rng.uniform(20.0, 45.0) * DEG,
                         rng.uniform(40.0, 80.0))
        if rng.random() < cfg.stop_probability:
            if rng_creep.random() < cfg.creep_probability:
                profile.ramp(rng_creep.uniform(*cfg.creep_speed_mps), cfg.decel_mps2)
                profile.creep(rng_creep.choice((-1.0, 1.0))
                              * rng_creep.uniform(*cfg.creep_turn_rate_radps),
                              rng_creep.uniform(*cfg.creep_duration_s))
            profile.ramp(0.0, cfg.decel_mps2)
            profile.hold(rng.uniform(*cfg.stop_duration_s))
            if rng_reverse.random() < cfg.reverse_probability:
                profile.reverse(rng_reverse.uniform(*cfg.reverse_speed_mps),
                                rng_reverse.uniform(*cfg.reverse_distance_m),
                                rng_reverse.uniform(*cfg.reverse_turn_rad), cfg.accel_mps2)
                profile.hold(rng_reverse.uniform(*cfg.reverse_stop_s))
        if rng.random() < cfg.turn_probability:
            turn_speed = rng.uniform(*cfg.turn_speed_mps)
            profile.ramp(turn_speed,
                         cfg.accel_mps2 if turn_speed > profile.v else cfg.decel_mps2)
            profile.turn(rng.choice((-1.0, 1.0)) * rng.uniform(80.0, 100.0) * DEG,
                         rng.uniform(*cfg.turn_radius_m))
    speed, rate = profile.arrays()
    n = int(round(duration_s / cfg.truth_dt_s))
    return speed[:n], rate[:n]


# ---------------------------------------------------------------------------------------------
# Truth and sensors


def _integrate(speed: np.ndarray, rate: np.ndarray, azimuth0: float, cfg: SimulationConfig
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Midpoint integration of the 2D RISS equations; returns node arrays and gyro rates."""
    dt, h = cfg.truth_dt_s, cfg.alt_m
    n = speed.size
    lat = np.empty(n + 1)
    lon = np.empty(n + 1)
    azimuth = np.empty(n + 1)
    v_east = np.empty(n)
    v_north = np.empty(n)
    sensed = np.empty(n)
    lat[0], lon[0], azimuth[0] = math.radians(cfg.lat0_deg), math.radians(cfg.lon0_deg), azimuth0
    for i in range(n):
        a_mid = azimuth[i] - 0.5 * rate[i] * dt
        v_east[i] = speed[i] * math.sin(a_mid)
        v_north[i] = speed[i] * math.cos(a_mid)
        lat_mid = lat[i] + 0.5 * dt * v_north[i] / (meridian_radius_m(lat[i]) + h)
        lat[i + 1] = lat[i] + dt * v_north[i] / (meridian_radius_m(lat_mid) + h)
        lon[i + 1] = lon[i] + dt * v_east[i] / ((normal_radius_m(lat_mid) + h)
                                                * math.cos(lat_mid))
        azimuth[i + 1] = azimuth[i] - rate[i] * dt
        sensed[i] = (rate[i] + EARTH_RATE_RADPS * math.sin(lat_mid)
                     + v_east[i] * math.tan(lat_mid) / (normal_radius_m(lat_mid) + h))
    return lat, lon, azimuth, v_east, v_north, sensed


def _gauss_markov(n: int, dt_s: float, sigma: float, tau_s: float,
                  rng: np.random.Generator) -> np.ndarray:
    phi = math.exp(-dt_s / tau_s)
    drive = sigma * math.sqrt(1.0 - phi * phi) * rng.standard_normal(n)
    out = np.empty(n)
    out[0] = sigma * rng.standard_normal()
    for k in range(1, n):
        out[k] = phi * out[k - 1] + drive[k]
    return out


def _gps_jumps(t_s: np.ndarray, cfg: SimulationConfig,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) ENU multipath offsets and a flag of the epochs inside a jump."""
    offsets = np.zeros((t_s.size, 2))
    flag = np.zeros(t_s.size, dtype=bool)
    start = cfg.initial_stop_s + rng.exponential(cfg.gps_jump_mean_interval_s)
    while start < t_s[-1]:
        duration = rng.uniform(*cfg.gps_jump_duration_s)
        size = rng.uniform(*cfg.gps_jump_size_m)
        direction = rng.uniform(0.0, 2.0 * math.pi)
        inside = (t_s >= start) & (t_s < start + duration)
        offsets[inside] += size * np.array([math.sin(direction), math.cos(direction)])
        flag |= inside
        start += duration + rng.exponential(cfg.gps_jump_mean_interval_s)
    return offsets, flag


def simulate_drive(seed: int = 7, duration_s: float = 600.0,
                   config: SimulationConfig = SimulationConfig()) -> SimulatedDrive:
    """Simulate one drive (see the module docstring); deterministic for a given seed."""
    cfg = config
    if duration_s < cfg.initial_stop_s + 10.0:
        raise ValueError(f'duration must exceed {cfg.initial_stop_s + 10.0} s')
    check_profile(cfg.gyro_profile, cfg.gyro_error_terms)
    streams = np.random.SeedSequence(seed).spawn(9)  # child i does not depend on the count
    rng_profile, rng_odo, rng_gps, rng_vel = (np.random.default_rng(s) for s in streams[:4])
    gyro_seed = int(streams[4].generate_state(1)[0])
    rng_creep, rng_reverse, rng_accel = (np.random.default_rng(s) for s in streams[5:8])

    speed, rate = _drive_profile(duration_s, cfg, rng_profile, rng_creep, rng_reverse)
    azimuth0 = rng_profile.uniform(0.0, 2.0 * math.pi)
    lat, lon, azimuth, v_east, v_north, sensed = _integrate(speed, rate, azimuth0, cfg)
    n = speed.size
    truth_t = np.arange(n + 1) * cfg.truth_dt_s
    node_speed = np.concatenate(([speed[0]], 0.5 * (speed[1:] + speed[:-1]), [speed[-1]]))

    # Gyro: mean of the sensed rate over each 0.1 s interval ending at the stamp.
    per_sample = int(round(cfg.gyro_dt_s / cfg.truth_dt_s))
    n_gyro = n // per_sample
    gyro_t = (np.arange(n_gyro) + 1) * cfg.gyro_dt_s
    gyro_true = sensed[:n_gyro * per_sample].reshape(n_gyro, per_sample).mean(axis=1)
    # The horizontal specific force over each gyro interval (g-sensitivity): forward dv/dt and
    # the centripetal v r (to the left for a counter-clockwise turn).
    forward = (np.diff(node_speed) / cfg.truth_dt_s)[:n_gyro * per_sample]
    lateral = (speed * rate)[:n_gyro * per_sample]
    errors = gyro_error_components(
        gyro_t, gyro_true, cfg.gyro_profile, gyro_seed,
        forward.reshape(n_gyro, per_sample).mean(axis=1),
        lateral.reshape(n_gyro, per_sample).mean(axis=1))
    rng_nl = np.random.default_rng(gyro_seed + 1)
    ref_rate = 30.0 * DEG
    c2 = rng_nl.choice((-1.0, 1.0)) * cfg.gyro_quadratic_at_30dps_radps / ref_rate ** 2
    c3 = rng_nl.choice((-1.0, 1.0)) * cfg.gyro_cubic_at_30dps_radps / ref_rate ** 3
    extra = c2 * gyro_true ** 2 + c3 * gyro_true ** 3
    if 'nonlinearity' not in cfg.gyro_error_terms:
        extra = np.zeros_like(extra)
    gyro = gyro_true + errors.sum_of(cfg.gyro_error_terms) + extra
    accel = None
    if cfg.accelerometer:
        force = np.column_stack((forward.reshape(n_gyro, per_sample).mean(axis=1),
                                 lateral.reshape(n_gyro, per_sample).mean(axis=1),
                                 np.full(n_gyro, STANDARD_GRAVITY_MPS2)))
        accel = (force + cfg.accel_bias_std_mps2 * rng_accel.standard_normal(3)
                 + cfg.accel_noise_mps2 * rng_accel.standard_normal((n_gyro, 3)))

    # Odometer: scale error, lag, 1 km/h quantization, at whole seconds.
    sec_t = np.arange(int(math.floor(duration_s)) + 1, dtype=np.float64)
    sec_t = sec_t[sec_t <= truth_t[-1]]
    odo_scale = rng_odo.uniform(*cfg.odo_scale_error)
    lag_s = cfg.odo_lag_s + 1e-6 * cfg.odo_clock_drift_ppm * sec_t
    lagged = np.interp(sec_t - lag_s, truth_t, node_speed, left=0.0)
    if not cfg.odo_signed:
        lagged = np.abs(lagged)  # OBD-II: the speed's magnitude
    quantize = np.trunc if cfg.odo_truncate else np.round
    odo = quantize((1.0 + odo_scale) * lagged / cfg.odo_quantum_mps) * cfg.odo_quantum_mps
    odo[np.abs(odo) < cfg.odo_zero_below_mps] = 0.0

    # Truth at whole seconds (reference and GPS epochs).
    idx = np.round(sec_t / cfg.truth_dt_s).astype(int)
    ref_lat, ref_lon, ref_az = lat[idx], lon[idx], np.array([wrap_two_pi(a) for a in azimuth[idx]])
    ref_speed = node_speed[idx]
    ref_ve, ref_vn = ref_speed * np.sin(ref_az), ref_speed * np.cos(ref_az)

    # GPS epochs every gps_dt_s (at 1 s the reference's whole seconds).
    if cfg.gps_dt_s == 1.0:
        gps_t, gps_lat, gps_lon, gps_ve, gps_vn = sec_t, ref_lat, ref_lon, ref_ve, ref_vn
    else:
        gps_t = np.arange(0.0, truth_t[-1] + 1e-9, cfg.gps_dt_s)
        gi = np.round(gps_t / cfg.truth_dt_s).astype(int)
        gps_lat, gps_lon = lat[gi], lon[gi]
        gps_ve = node_speed[gi] * np.sin(azimuth[gi])
        gps_vn = node_speed[gi] * np.cos(azimuth[gi])

    # GPS position: Gauss-Markov + white + multipath jumps; ENU offsets -> geodetic.
    m = gps_t.size
    error = np.column_stack([
        _gauss_markov(m, cfg.gps_dt_s, cfg.gps_gm_std_m, cfg.gps_gm_corr_time_s, rng_gps)
        + cfg.gps_white_std_m * rng_gps.standard_normal(m) for _ in range(2)])
    jumps, jump_flag = _gps_jumps(gps_t, cfg, rng_gps)
    error += jumps
    up_error = cfg.gps_vertical_std_m * rng_gps.standard_normal(m)
    north_scale = np.array([meridian_radius_m(x) for x in gps_lat]) + cfg.alt_m
    east_scale = (np.array([normal_radius_m(x) for x in gps_lat]) + cfg.alt_m) * np.cos(gps_lat)
    gps_std = np.where(jump_flag, cfg.gps_jump_reported_std_m, cfg.gps_reported_std_m)

    # GPS velocity.
    vel_noise = cfg.gps_velocity_noise_mps * rng_vel.standard_normal((m, 2))
    temperature = (imu_temperature_c(sec_t, gyro_t, errors.thermal_drift_radps,
                                     np.random.default_rng(streams[8]),
                                     cfg.temperature_coefficient_radps_per_k,
                                     cfg.temperature_ambient_c, cfg.temperature_noise_c,
                                     cfg.temperature_quantum_c)
                   if cfg.temperature else None)

    drive = SimulatedDrive(
        seed=seed, duration_s=float(duration_s), start_ns=START_NS,
        truth_t_s=truth_t, truth_lat_rad=lat, truth_lon_rad=lon,
        truth_alt_m=np.full(n + 1, cfg.alt_m), truth_azimuth_rad=np.mod(azimuth, 2.0 * math.pi),
        truth_speed_mps=node_speed, truth_yaw_rate_radps=rate,
        gyro_t_s=gyro_t, gyro_true_radps=gyro_true, gyro_radps=gyro, gyro_errors=errors,
        gyro_extra_nonlinear_radps=extra, accel_mps2=accel,
        speed_t_s=sec_t, speed_mps=odo, odo_scale_error=float(odo_scale),
        gps_t_s=gps_t, gps_lat_rad=gps_lat + error[:, 1] / north_scale,
        gps_lon_rad=gps_lon + error[:, 0] / east_scale, gps_alt_m=cfg.alt_m + up_error,
        gps_std_m=gps_std, gps_error_enu_m=error, gps_jump=jump_flag,
        gps_v_east_mps=gps_ve + vel_noise[:, 0], gps_v_north_mps=gps_vn + vel_noise[:, 1],
        ref_t_s=sec_t, ref_lat_rad=ref_lat, ref_lon_rad=ref_lon,
        ref_alt_m=np.full(sec_t.size, cfg.alt_m), ref_azimuth_rad=ref_az,
        ref_v_east_mps=ref_ve, ref_v_north_mps=ref_vn,
        gps_velocity_std_mps=cfg.gps_velocity_reported_std_mps,
        temperature_t_s=sec_t if temperature is not None else None, temperature_c=temperature)
    _LOG.info('simulated %.0f s (seed %d): %.0f m driven, %d gyro, %d GPS epochs, %d in jumps',
              duration_s, seed, float(np.sum(speed) * cfg.truth_dt_s), gyro_t.size, m,
              int(jump_flag.sum()))
    return drive


def write_drive_bag(out_path: Path | str, drive: SimulatedDrive,
                    storage: bags.BagFormat = bags.BagFormat.MCAP) -> dict[str, int]:
    """Write a simulated drive's input topics and reference to a new bag; counts per topic."""
    return bags.write_samples_bag(Path(out_path), drive.samples(), drive.references(),
                                  storage=storage,
                                  reference_velocity_enu_mps=drive.reference_velocity_enu_mps())
