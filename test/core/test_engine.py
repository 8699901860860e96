"""
Tests of the navigation engine on seeded simulated drives (riss_kfpci.io.simulator).

One 480 s drive (seed 7, no multipath jumps) with a 60 s outage starting at 300 s is run once per
method / error model and shared by the tests of a module-scoped fixture. Truth is at 100 Hz and
the gyro at 10 Hz on the same grid, so every solution has an exact truth sample.

The drive (seed 7): initial stop to 30 s; stops at 143.1-148.9 s, 196.1-229.7 s, 275.8-298.9 s
and 462.8-468.0 s; the outage window [300, 360) s is 99 % moving at 8-15 m/s.
"""

import dataclasses
import logging
import math
from pathlib import Path
import re
import warnings

import numpy as np
import pytest

from riss_kfpci.core.config import EngineConfig, ErrorModelKind, Method
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.earth import LocalTangentPlane, meridian_radius_m, normal_radius_m
from riss_kfpci.core.engine import NavigationEngine
from riss_kfpci.core.frames import wrap_pi
from riss_kfpci.core.gnss import drop_gnss_in_outages, OutageWindow
from riss_kfpci.core.problems import Problem, ProblemLog, Severity
from riss_kfpci.core.replay import iter_offline, run_offline
from riss_kfpci.core.samples import (
    GnssFix,
    GnssVelocity,
    GyroSample,
    NavMode,
    SpeedSample,
    TemperatureSample,
)
from riss_kfpci.io import bags
from riss_kfpci.io.foreign import remount_imu
from riss_kfpci.io.metrics import error_series, track_from_poses
from riss_kfpci.io.outages import place_outages, PlacementRule
from riss_kfpci.io.serializer import check_solution
from riss_kfpci.io.simulator import simulate_drive, SimulationConfig

SEED = 7
DURATION_S = 480.0
OUTAGE_START_S = 300.0
OUTAGE_S = 60.0
STOP_S = (196.06, 229.74)
RECOVERED_S = OUTAGE_START_S + OUTAGE_S + 10.0
JUMP_S = (150.0, 155.0)
EMBEDDED_BAG = Path(__file__).resolve().parents[2] / 'bags' / 'sim_urban'
NO_JUMPS = SimulationConfig(gps_jump_mean_interval_s=1e9)
CLEAN_SENSORS = SimulationConfig(gyro_profile='none', gyro_quadratic_at_30dps_radps=0.0,
                                 gyro_cubic_at_30dps_radps=0.0, odo_lag_s=0.0,
                                 odo_scale_error=(0.0, 0.0), odo_quantum_mps=0.01,
                                 gps_jump_mean_interval_s=1e9)


@dataclasses.dataclass
class Run:
    """Solutions of one replay with their truth errors."""

    drive: object
    solutions: list
    t_s: np.ndarray
    error_east_m: np.ndarray
    error_north_m: np.ndarray
    std_east_m: np.ndarray
    std_north_m: np.ndarray
    modes: np.ndarray

    @property
    def horizontal_m(self) -> np.ndarray:
        return np.hypot(self.error_east_m, self.error_north_m)

    def between(self, start_s: float, end_s: float) -> np.ndarray:
        return (self.t_s >= start_s) & (self.t_s < end_s)


def truth_errors(drive, solutions) -> Run:
    index = np.array([round((s.stamp_ns - drive.start_ns) / 1e7) for s in solutions])
    datum = LocalTangentPlane(drive.truth_lat_rad[0], drive.truth_lon_rad[0], 75.0)
    east, north, _ = datum.to_enu(np.array([s.lat_rad for s in solutions]),
                                  np.array([s.lon_rad for s in solutions]))
    true_east, true_north, _ = datum.to_enu(drive.truth_lat_rad[index], drive.truth_lon_rad[index])
    return Run(drive, solutions, index * 0.01, east - true_east, north - true_north,
               np.array([s.std_east_m for s in solutions]),
               np.array([s.std_north_m for s in solutions]),
               np.array([s.mode for s in solutions]))


def replay(drive, config=None, method=Method.KF, outages=(), end_s=math.inf) -> Run:
    samples = [s for s in drive.samples() if s.stamp_ns <= drive.stamp_ns(min(end_s, 1e6))]
    return truth_errors(drive, run_offline(samples, config, method, outages))


def outage_window(drive) -> OutageWindow:
    return OutageWindow(drive.stamp_ns(OUTAGE_START_S), int(OUTAGE_S * NS_PER_S))


def heading_init_s(run: Run) -> float:
    return float(run.t_s[np.flatnonzero(run.modes == NavMode.GNSS)[0]])


def with_gps(run: Run) -> np.ndarray:
    """Epochs with GPS after the heading is known, away from the outage and its recovery."""
    return ((run.t_s > heading_init_s(run) + 30.0)
            & ~run.between(OUTAGE_START_S, OUTAGE_START_S + OUTAGE_S + 30.0))


def assert_all_finite(solutions):
    for solution in solutions:
        for name, value in solution._asdict().items():
            if isinstance(value, float):
                assert math.isfinite(value), (name, solution)


@pytest.fixture(scope='module')
def drive():
    return simulate_drive(seed=SEED, duration_s=DURATION_S, config=NO_JUMPS)


@pytest.fixture(scope='module')
def kf(drive):
    return replay(drive, outages=[outage_window(drive)])


@pytest.fixture(scope='module')
def dr(drive):
    """Run dead reckoning to 10 s after the outage."""
    return replay(drive, method=Method.DR, outages=[outage_window(drive)], end_s=RECOVERED_S)


@pytest.fixture(scope='module')
def paper(drive):
    """Run the paper's error model to 10 s after the outage."""
    return replay(drive, EngineConfig(error_model=ErrorModelKind.PAPER),
                  outages=[outage_window(drive)], end_s=RECOVERED_S)


# ------------------------------------------------------------------------------ with GPS


def test_accuracy_with_gps(kf):
    """
    Median horizontal error with GPS below 1.5 m.

    The simulated GPS error is Gauss-Markov (1.2 m, 30 s) plus 0.3 m white per axis, which no
    filter averages away within its correlation time (measured median: 1.0 m).
    """
    assert np.median(kf.horizontal_m[with_gps(kf)]) < 1.5
    assert np.percentile(kf.horizontal_m[with_gps(kf)], 95) < 3.0
    assert_all_finite(kf.solutions)


def test_one_solution_per_gyro_sample_after_the_first_fix(drive, kf):
    first_fix_ns = min(s.stamp_ns for s in drive.samples() if isinstance(s, GnssFix))
    gyro = [s.stamp_ns for s in drive.samples() if isinstance(s, GyroSample)]
    expected = [stamp for stamp in gyro if stamp > first_fix_ns]
    assert [s.stamp_ns for s in kf.solutions] == expected


def test_heading_uncertainty_before_and_after_initialization(kf):
    """Until the car moves the azimuth is unknown (std pi); from GPS velocity it is degrees."""
    init_s = heading_init_s(kf)
    assert 30.0 < init_s < 40.0  # the car starts at 30 s; 3 m/s is reached within seconds
    std = np.array([s.std_azimuth_rad for s in kf.solutions])
    before = kf.t_s < init_s
    assert np.all(std[before] == EngineConfig().init_azimuth_std_rad)
    assert np.all(kf.modes[before] == NavMode.INITIALIZING)
    assert np.degrees(std[kf.t_s >= init_s][0]) < 5.0
    assert np.degrees(np.max(std[kf.between(init_s + 60.0, OUTAGE_START_S)])) < 1.5


def test_azimuth_accuracy_with_gps(kf):
    drive = kf.drive
    index = np.round(kf.t_s / 0.01).astype(int)
    azimuth = np.array([s.azimuth_rad for s in kf.solutions])
    error = np.angle(np.exp(1j * (azimuth - drive.truth_azimuth_rad[index])))
    moving = drive.truth_speed_mps[index] > 3.0
    assert np.degrees(np.median(np.abs(error[with_gps(kf) & moving]))) < 1.0


def test_position_nees_with_white_gps_errors():
    """
    Mean position NEES close to 2 when the GPS errors are white.

    The filter is consistent with its own model: GPS errors white with the reported std
    (1.3 m) give a mean position NEES (2 dof) of 1.9 (measured). The published std floor, meant
    for time-correlated real GPS errors, is lowered so the KF's own covariance is what is tested.
    """
    white = SimulationConfig(gps_jump_mean_interval_s=1e9, gps_gm_std_m=0.0,
                             gps_white_std_m=1.3)
    config = EngineConfig(gnss_position_std_floor_m=0.01)
    run = replay(simulate_drive(seed=SEED, duration_s=200.0, config=white), config)
    nees = (run.error_east_m / run.std_east_m) ** 2 + (run.error_north_m / run.std_north_m) ** 2
    mean = nees[run.t_s > heading_init_s(run) + 30.0].mean()
    assert 0.6 < mean < 6.0


def test_position_nees_with_realistic_gps_errors(kf):
    """
    Mean position NEES within 0.3-3 x dof while GPS is available.

    NEES (2 dof) from std_east/std_north and the truth error, on the simulator's default,
    time-correlated GPS errors (Gauss-Markov 1.2 m, 30 s).
    """
    nees = (kf.error_east_m / kf.std_east_m) ** 2 + (kf.error_north_m / kf.std_north_m) ** 2
    mean = nees[with_gps(kf)].mean()
    assert 0.6 < mean < 6.0, (
        f'mean NEES {mean:.1f}: std {np.median(kf.std_east_m[with_gps(kf)]):.2f} m, '
        f'RMS error east {np.sqrt(np.mean(kf.error_east_m[with_gps(kf)] ** 2)):.2f} m')


# -------------------------------------------------------------------------------- outage


def test_mode_switches_to_outage_after_the_timeout_and_back(kf):
    config = EngineConfig()
    last_fix_s = OUTAGE_START_S - 1.0  # fixes at whole seconds; the one at 300 s is withheld
    switch_s = last_fix_s + config.gnss_timeout_s
    init_s = heading_init_s(kf)
    assert np.all(kf.modes[kf.between(init_s, switch_s + 1e-6)] == NavMode.GNSS)
    assert np.all(kf.modes[kf.between(switch_s + 0.05, OUTAGE_START_S + OUTAGE_S)]
                  == NavMode.OUTAGE)
    # back from the outage, the fixes are used once gnss_return_agreeing_fixes agree (the
    # gyro sample at a fix's stamp comes before the fix)
    back_s = OUTAGE_START_S + OUTAGE_S + config.gnss_return_agreeing_fixes - 1
    assert np.all(kf.modes[kf.between(OUTAGE_START_S + OUTAGE_S, back_s + 1e-6)]
                  == NavMode.OUTAGE)
    assert np.all(kf.modes[kf.t_s > back_s + 0.05] == NavMode.GNSS)


def test_error_in_a_60_s_outage_is_bounded(kf):
    """
    The error in a 60 s outage stays below 20 m.

    Measured: max 9.8 m, RMS 6.2 m (KF only, 'adi' gyro with its nonlinear terms, 8-15 m/s, two
    turns). The bound doubles the measured max: a regression in the bias or scale estimation
    or the mechanization gives tens to hundreds of metres (dead reckoning: 140 m).
    """
    inside = kf.between(OUTAGE_START_S, OUTAGE_START_S + OUTAGE_S)
    assert kf.horizontal_m[inside].max() < 20.0
    assert np.sqrt(np.mean(kf.horizontal_m[inside] ** 2)) < 12.0
    # back on GPS the error returns to the GPS level within 30 s
    after = kf.between(OUTAGE_START_S + OUTAGE_S + 30.0, DURATION_S)
    assert np.median(kf.horizontal_m[after]) < 2.0


def test_reported_std_grows_in_the_outage_and_bounds_the_error(kf):
    inside = kf.between(OUTAGE_START_S, OUTAGE_START_S + OUTAGE_S)
    std = np.hypot(kf.std_east_m, kf.std_north_m)[inside]
    assert std[-1] > 5.0 * std[0]
    assert np.all(np.diff(std) > -1e-9)  # prediction only: the covariance never shrinks
    bounded = ((np.abs(kf.error_east_m[inside]) < 3.0 * kf.std_east_m[inside])
               & (np.abs(kf.error_north_m[inside]) < 3.0 * kf.std_north_m[inside]))
    assert np.mean(bounded) >= 0.9
    # the published std drops back once the fixes return
    after = kf.between(OUTAGE_START_S + OUTAGE_S + 10.0, OUTAGE_START_S + OUTAGE_S + 11.0)
    assert np.all(np.hypot(kf.std_east_m, kf.std_north_m)[after] < 2.0)


def outage_max_m(run: Run) -> float:
    return float(run.horizontal_m[run.between(OUTAGE_START_S, OUTAGE_START_S + OUTAGE_S)].max())


def test_dead_reckoning_is_worse_than_the_kf_in_the_outage(kf, dr):
    """Measured: 140 m (raw gyro bias 0.35 deg/s, odometer 1 % low) against 9.8 m."""
    assert outage_max_m(dr) > 3.0 * outage_max_m(kf)
    # DR only replaces the solution in the outage: identical before it
    before = np.count_nonzero(kf.t_s < OUTAGE_START_S)
    assert dr.solutions[:before] == kf.solutions[:before]
    assert_all_finite(dr.solutions)


def test_paper_and_closed_loop_error_models_both_run(kf, paper):
    """
    Both error models run end to end and follow the GPS while it is there.

    With 1 Hz GPS fixes both must stay within a few metres of them. In the outage the
    closed-loop model is better: after feedback the printed model no longer maps an azimuth
    error into position (see error_model).
    """
    assert_all_finite(paper.solutions)
    assert paper.solutions[-1].stamp_ns == kf.drive.stamp_ns(RECOVERED_S)
    assert len(paper.solutions) == np.count_nonzero(kf.t_s <= RECOVERED_S)
    assert outage_max_m(kf) < outage_max_m(paper)
    for name, run in (('closed_loop', kf), ('paper', paper)):
        median = np.median(run.horizontal_m[with_gps(run)])
        gated = np.count_nonzero(run.modes[with_gps(run)] == NavMode.OUTAGE) / 10.0
        assert median < 5.0, (f'{name}: median error with GPS {median:.0f} m, '
                              f'{gated:.0f} s in outage mode with GPS available')


# --------------------------------------------------------------------------- stop detection


def test_stop_detection_holds_the_heading(kf):
    """
    While stopped the solution is stationary and the azimuth does not follow the gyro.

    In the 34 s stop the odometer reads zero from ~197 s; after stop_min_duration_s the car is
    stationary and the azimuth is held: the raw gyro (0.45 deg/s of error here) would turn it
    by 13 deg. Only the zero-rate and GPS updates move it, by the azimuth error they reveal
    through the correlation with the gyro bias (measured: 0.4 deg in all).
    """
    start_s, end_s = STOP_S
    inside = kf.between(start_s + 4.0, end_s)
    stationary = np.array([s.stationary for s in kf.solutions])
    assert np.all(stationary[inside])
    azimuth = np.array([s.azimuth_rad for s in kf.solutions])[inside]
    change = np.angle(np.exp(1j * (azimuth - azimuth[0])))
    assert np.degrees(np.max(np.abs(change))) < 1.0
    drive = kf.drive
    gyro = (drive.gyro_t_s > start_s + 4.0) & (drive.gyro_t_s < end_s)
    assert np.degrees(abs(np.sum(drive.gyro_radps[gyro]) * 0.1)) > 10.0
    index = np.round(kf.t_s / 0.01).astype(int)
    error = np.angle(np.exp(1j * (np.array([s.azimuth_rad for s in kf.solutions])
                                  - drive.truth_azimuth_rad[index])))
    assert np.degrees(np.max(np.abs(error[inside]))) < 0.5
    # never stationary while the car moves
    moving = drive.truth_speed_mps[index] > 0.5
    assert not np.any(stationary[moving & (kf.t_s > 31.0)])
    assert np.all(np.array([s.yaw_rate_radps for s in kf.solutions])[inside] != 0.0)


def test_stop_keeps_the_position(kf):
    start_s, end_s = STOP_S
    inside = kf.between(start_s + 4.0, end_s)
    assert np.max(kf.horizontal_m[inside]) < 3.0
    speeds = [math.hypot(s.v_east_mps, s.v_north_mps)
              for s, flag in zip(kf.solutions, inside) if flag]
    assert max(speeds) == 0.0


# ------------------------------------------------------------------- OBD speed and creeping

CREEPING_OBD = SimulationConfig(gyro_profile='mems', odo_zero_below_mps=5.0 / 3.6,
                                creep_probability=1.0, gps_jump_mean_interval_s=1e9)


@pytest.fixture(scope='module')
def creeping():
    """
    A MEMS gyro and an OBD odometer that reads 0 below 5 km/h, creeping before every stop.

    The car creeps at 0.3-1 m/s and turns at 0.5-1.5 deg/s with the odometer at zero. Outages
    of 60 s start 20 s before the creeps (one in each 90 s at most).
    """
    drive = simulate_drive(seed=11, duration_s=900.0, config=CREEPING_OBD)
    t_s = drive.truth_t_s[:-1]
    odometer = np.interp(t_s, drive.speed_t_s, drive.speed_mps)
    creep = ((odometer == 0.0) & (drive.truth_speed_mps[:-1] > 0.2)
             & (np.abs(drive.truth_yaw_rate_radps) > math.radians(0.3)))
    windows, last_s = [], -math.inf
    for start_s in t_s[np.flatnonzero(np.diff(creep.astype(int)) == 1) + 1]:
        if start_s > 100.0 and start_s - 20.0 > last_s + 90.0:
            last_s = start_s - 20.0
            windows.append(OutageWindow(drive.stamp_ns(last_s), int(60 * NS_PER_S)))
    return replay(drive, outages=windows), windows


def test_a_creeping_turn_at_obd_zero_is_never_a_stop(creeping):
    run, windows = creeping
    assert len(windows) >= 5
    index = np.minimum(np.round(run.t_s / 0.01).astype(int), run.drive.truth_t_s.size - 2)
    turning = np.abs(run.drive.truth_yaw_rate_radps[index]) > math.radians(0.5)
    stationary = np.array([s.stationary for s in run.solutions])
    assert not np.any(stationary & turning)  # the odometer-only test: 420 such samples


def stopped_3_s(truth_speed_mps: np.ndarray) -> np.ndarray:
    """The 100 Hz truth samples at rest for 3 s and more."""
    at_rest = truth_speed_mps == 0.0
    stopped = np.zeros(at_rest.size, dtype=bool)
    run_start = 0
    for k in range(at_rest.size):
        if not at_rest[k]:
            run_start = k + 1
        elif k - run_start >= 300:
            stopped[k] = True
    return stopped


def test_true_stops_are_found_with_obd_speed(creeping):
    run, _ = creeping
    index = np.round(run.t_s / 0.01).astype(int)
    stationary = np.array([s.stationary for s in run.solutions])
    inside = stopped_3_s(run.drive.truth_speed_mps)[index] & (run.t_s > 31.0)
    assert np.mean(stationary[inside]) > 0.9


def test_outages_with_creeping_turns_stay_bounded(creeping):
    """
    The outage errors stay bounded and inside the published 3 sigma.

    Measured: at most 12.4 m, mean of the maxima 7.9 m (the odometer-only test: 22.5, 9.7);
    98.7 % of the outage epochs inside 3 sigma on both axes (the unseen rolling counted).
    """
    run, windows = creeping
    maxima, inside_3_sigma = [], []
    for window in windows:
        start_s = (window.start_ns - run.drive.start_ns) / NS_PER_S
        inside = run.between(start_s, start_s + window.duration_ns / NS_PER_S)
        maxima.append(np.max(run.horizontal_m[inside]))
        inside_3_sigma += list((np.abs(run.error_east_m[inside]) < 3.0 * run.std_east_m[inside])
                               & (np.abs(run.error_north_m[inside])
                                  < 3.0 * run.std_north_m[inside]))
    assert max(maxima) < 16.0 and np.mean(maxima) < 9.0
    assert np.mean(inside_3_sigma) > 0.95


def jittering_wheel_odometer(drive, seed: int) -> list:
    """The drive's samples with a 20 Hz signed odometer of 0.02 m/s noise, at rest too."""
    t_s = np.arange(0.0, drive.duration_s, 0.05)
    noise = np.random.default_rng(seed).normal(0.0, 0.02, t_s.size)
    speed = np.interp(t_s, drive.truth_t_s, drive.truth_speed_mps) + noise
    samples = [s for s in drive.samples() if not isinstance(s, SpeedSample)]
    samples += [SpeedSample(drive.stamp_ns(t), float(v)) for t, v in zip(t_s, speed)]
    return sorted(samples, key=lambda s: s.stamp_ns)


def test_an_odometer_jittering_at_rest_gives_the_stops_and_the_mount_at_rest():
    """
    Never exactly zero at rest: still all the same (core.stops), for stops and the IMU mount.

    The rule of zero readings found no stop in such an odometer.
    """
    drive = simulate_drive(seed=11, duration_s=400.0,
                           config=dataclasses.replace(NO_JUMPS, accelerometer=True))
    samples = remount_imu(jittering_wheel_odometer(drive, seed=3), math.pi, 0.0)
    engine = NavigationEngine()
    first_motion_s = drive.truth_t_s[np.argmax(drive.truth_speed_mps > 0.0)]
    for sample in samples:
        if sample.stamp_ns >= drive.stamp_ns(first_motion_s):
            break
        engine.process(sample)
    assert engine.status().imu_mount_source == 'gravity'  # from the first stop
    solutions = [s for s in map(NavigationEngine().process, samples) if s is not None]
    t_s = np.array([(s.stamp_ns - drive.start_ns) / NS_PER_S for s in solutions])
    index = np.minimum(np.round(t_s / 0.01).astype(int), drive.truth_t_s.size - 1)
    stationary = np.array([s.stationary for s in solutions])
    inside = stopped_3_s(drive.truth_speed_mps)[index]
    assert inside.sum() > 500
    assert np.mean(stationary[inside]) > 0.9
    # in a pull-away, until the next reading above 0.2 m/s (measured: at most 0.17 m/s)
    assert np.max(drive.truth_speed_mps[index][stationary]) < 0.2


def four_outage_figures(drive, samples, config: EngineConfig) -> tuple[float, float, float]:
    """
    KF over four 60 s outages of a 900 s drive (at 200, 400, 600, 800 s).

    :return: (median error with GPS (m), rms azimuth error with GPS (deg), outages' mean max (m)).
    """
    starts_s = (200.0, 400.0, 600.0, 800.0)
    windows = [OutageWindow(drive.stamp_ns(t), int(60 * NS_PER_S)) for t in starts_s]
    solutions = run_offline(samples, config, Method.KF, windows)
    run = truth_errors(drive, solutions)
    in_outage = np.any([run.between(t, t + 90.0) for t in starts_s], axis=0)
    gps = (run.t_s > 100.0) & ~in_outage
    truth = drive.truth_azimuth_rad[np.round(run.t_s / 0.01).astype(int)]
    azimuth_error = np.array([wrap_pi(s.azimuth_rad - a) for s, a in zip(solutions, truth)])
    return (float(np.median(run.horizontal_m[gps])),
            math.degrees(float(np.sqrt(np.mean(azimuth_error[gps] ** 2)))),
            float(np.mean([np.max(run.horizontal_m[run.between(t, t + 60.0)])
                           for t in starts_s])))


def with_antenna_ahead(drive, forward_m: float) -> list:
    """The drive's GPS measured at an antenna forward_m ahead of the vehicle frame."""
    samples = []
    for sample in drive.samples():
        if isinstance(sample, (GnssFix, GnssVelocity)):
            k = min(round((sample.stamp_ns - drive.start_ns) / NS_PER_S / 0.01),
                    drive.truth_t_s.size - 2)
            azimuth, rate = drive.truth_azimuth_rad[k], drive.truth_yaw_rate_radps[k]
            if isinstance(sample, GnssFix):
                plane = LocalTangentPlane(sample.lat_rad, sample.lon_rad, sample.alt_m)
                lat, lon, _ = plane.to_geodetic(forward_m * math.sin(azimuth),
                                                forward_m * math.cos(azimuth))
                sample = dataclasses.replace(sample, lat_rad=float(lat), lon_rad=float(lon))
            else:  # turning left (rate > 0) the antenna moves to the left of the heading
                sample = dataclasses.replace(
                    sample, v_east_mps=sample.v_east_mps - rate * forward_m * math.cos(azimuth),
                    v_north_mps=sample.v_north_mps + rate * forward_m * math.sin(azimuth))
        samples.append(sample)
    return samples


def with_gyro_lagging(drive, lag_s: float) -> list:
    """The drive's gyro samples carrying the rate of lag_s before their stamps (interpolated)."""
    samples = drive.samples()
    gyros = [s for s in samples if isinstance(s, GyroSample)]
    t_s = np.array([s.stamp_ns for s in gyros]) / NS_PER_S
    lagged = iter(np.interp(t_s - lag_s, t_s, [s.rate_z_radps for s in gyros]).tolist())
    return [dataclasses.replace(s, rate_z_radps=next(lagged)) if isinstance(s, GyroSample)
            else s for s in samples]


@pytest.mark.parametrize('offset, setting', [
    (lambda drive: with_antenna_ahead(drive, 2.0), {'gnss_antenna_forward_m': 2.0}),
    (lambda drive: with_gyro_lagging(drive, 0.15), {'imu_stamp_delay_s': 0.15}),
], ids=['antenna 2 m ahead', 'gyro stamped 0.15 s late'])
def test_a_sensor_offset_set_in_its_parameter_gives_what_none_does(offset, setting):
    """
    gnss_antenna_forward_m, imu_stamp_delay_s: an offset sensor, set, is as one without.

    Not set, the GPS antenna's sideways speed in turns (yaw rate x 2 m) is taken for a heading
    error, and the solution is the antenna's; a gyro stamped late makes the heading lag the
    car's in every turn by yaw rate x 0.15 s, which the GPS velocity pulls back.
    """
    drive = simulate_drive(seed=3, duration_s=900.0, config=NO_JUMPS)
    true = four_outage_figures(drive, drive.samples(), EngineConfig())
    offset_samples = offset(drive)
    not_set = four_outage_figures(drive, offset_samples, EngineConfig())
    moved = four_outage_figures(drive, offset_samples, EngineConfig(**setting))
    # measured (median with GPS, heading rms with GPS, outages' mean max): 1.70 m, 0.34 deg,
    # 5.80 m without an offset; antenna not set 1.93 m, 0.59 deg, 5.47 m; gyro not set 1.70 m,
    # 0.56 deg, 5.79 m, set 1.70 m, 0.35 deg, 5.83 m
    assert moved == pytest.approx(true, rel=0.05)
    assert not_set[1] > 1.3 * true[1]
    if 'gnss_antenna_forward_m' in setting:
        assert not_set[0] > true[0] + 0.1


# ------------------------------------------------------------------------ sensor estimation


def test_gyro_bias_and_odometer_scale_are_estimated():
    """
    A known gyro bias and odometer scale error are estimated.

    Clean gyro plus a constant 0.3 deg/s bias; speed scaled by 0.98: after 4 min with GPS the
    engine reports the bias within 10 % and the odometer scale 1 / 0.98 within 0.5 %
    (measured: 0.299 deg/s; 1.0194, 0.1 % low).
    """
    drive = simulate_drive(seed=SEED, duration_s=240.0, config=CLEAN_SENSORS)
    bias_radps = math.radians(0.3)
    drive = dataclasses.replace(drive, gyro_radps=drive.gyro_true_radps + bias_radps,
                                speed_mps=drive.speed_mps * 0.98)
    engine = NavigationEngine()
    solutions = [s for s in map(engine.process, drive.samples()) if s is not None]
    status = engine.status()
    assert status.gyro_bias_radps == pytest.approx(bias_radps, rel=0.1)
    assert status.odometer_scale == pytest.approx(1.0 / 0.98, rel=0.005)
    assert status.counts == {} and status.problems == ()
    assert status.mode is NavMode.GNSS
    assert status.initialized and status.heading_initialized
    assert status.stamp_ns == drive.stamp_ns(240.0)
    assert status.time_since_gnss_s == 0.0 and status.distance_since_gnss_m == 0.0
    assert not status.stationary
    assert status.pci_state == 'disabled' and math.isnan(status.pci_score)
    run = truth_errors(drive, solutions)
    assert np.median(run.horizontal_m[run.t_s > 90.0]) < 1.5


# ------------------------------------------------------------------------------ bad input


@dataclasses.dataclass
class BadInputRun:
    drive: object
    solutions: list
    status: object
    loop_start: int
    statuses: dict


def bad_input_samples(drive):
    """
    Return the drive's samples with every kind of bad input, then a loop back to the start.

    Injected (seconds of the drive): no-fix status before 20 s; NaN gyro x3 and a 20 rad/s gyro;
    NaN and 500 m/s speed; NaN and bad-covariance fixes; NaN velocity; a duplicated and a
    swapped pair of gyro samples; a duplicated and a late speed sample; a 2 s gyro gap; a 5 s
    speed gap; a 100 m GPS jump for 5 fixes; then the first 60 s again.
    """
    clean = drive.samples()
    samples = []
    for sample in clean:
        t_s = (sample.stamp_ns - drive.start_ns) / NS_PER_S
        if isinstance(sample, GnssFix) and t_s < 20.0:
            sample = dataclasses.replace(sample, status=-1 if t_s < 19.0 else -2)
        elif isinstance(sample, GyroSample):
            if t_s in (50.5, 80.5, 81.0):
                sample = dataclasses.replace(sample, rate_z_radps=math.nan)
            elif t_s == 90.5:
                sample = dataclasses.replace(sample, rate_z_radps=20.0)
            elif 120.0 < t_s < 122.0:
                continue  # a gyro gap of 2 s > max_gyro_gap_s
        elif isinstance(sample, SpeedSample):
            if t_s == 60.0:
                sample = dataclasses.replace(sample, speed_mps=math.nan)
            elif t_s == 61.0:
                sample = dataclasses.replace(sample, speed_mps=500.0)
            elif 170.0 <= t_s < 175.0:
                continue  # 5 s without odometer > speed_timeout_s
        elif isinstance(sample, GnssFix):
            if t_s == 100.0:
                sample = dataclasses.replace(sample, lat_rad=math.nan)
            elif t_s == 101.0:
                sample = dataclasses.replace(sample, std_east_m=-1.0)
            elif JUMP_S[0] <= t_s < JUMP_S[1]:
                lat = sample.lat_rad + 100.0 / (meridian_radius_m(sample.lat_rad) + 75.0)
                sample = dataclasses.replace(sample, lat_rad=lat)
        elif isinstance(sample, GnssVelocity) and t_s == 102.0:
            sample = dataclasses.replace(sample, v_east_mps=math.nan)
        samples.append(sample)
        if isinstance(sample, GyroSample) and t_s == 70.0:
            samples.append(sample)  # duplicate
        if isinstance(sample, SpeedSample) and t_s == 65.0:
            samples.append(sample)  # duplicate
        if isinstance(sample, SpeedSample) and t_s == 66.0:
            samples.append(dataclasses.replace(sample, stamp_ns=sample.stamp_ns - NS_PER_S // 2))
    # swap two gyro samples: the later one first, then the earlier one is out of order
    first, second = [i for i, s in enumerate(samples) if isinstance(s, GyroSample)
                     and (s.stamp_ns - drive.start_ns) / NS_PER_S in (110.0, 110.1)]
    samples[first], samples[second] = samples[second], samples[first]
    loop = [s for s in clean if s.stamp_ns - drive.start_ns <= 60 * NS_PER_S]
    return samples + loop


@pytest.fixture(scope='module')
def bad_input():
    drive = simulate_drive(seed=5, duration_s=240.0, config=NO_JUMPS)
    engine = NavigationEngine()
    solutions, statuses = [], {}
    for sample in bad_input_samples(drive):
        solution = engine.process(sample)
        if solution is not None:
            solutions.append(solution)
            t_s = (solution.stamp_ns - drive.start_ns) / NS_PER_S
            if t_s in (52.0, 65.0) and t_s not in statuses:
                statuses[t_s] = engine.status()
    stamps = np.array([s.stamp_ns for s in solutions])
    loop_start = int(np.flatnonzero(np.diff(stamps) < 0)[0]) + 1
    return BadInputRun(drive, solutions, engine.status(), loop_start, statuses)


def test_bad_input_never_gives_a_non_finite_solution(bad_input):
    assert len(bad_input.solutions) > 2500
    assert_all_finite(bad_input.solutions)


def test_bad_input_counts_name_each_problem(bad_input):
    counts = bad_input.status.counts
    expected = {'no_fix_status': 20, 'non_finite_gyro': 3, 'gyro_out_of_range': 1,
                'non_finite_speed': 1, 'speed_out_of_range': 1, 'non_finite_fix': 1,
                'fix_covariance_out_of_range': 1, 'non_finite_velocity': 1, 'duplicate_gyro': 1,
                'out_of_order_gyro': 1, 'duplicate_speed': 1, 'out_of_order_speed': 2,
                'gyro_gap': 1, 'gps_fix_rejected_by_gate': 5, 'time_jump_back': 1}
    # out_of_order_speed: the late one of 66 s, and the loop's first reading, which comes
    # before the gyro shows the jump (a stamp far behind the gyro's time is a glitch until then)
    assert {name: counts.get(name, 0) for name in expected} == expected
    assert counts['speed_timeout'] >= 10  # every gyro sample while the odometer is silent
    # the loop's first fix and velocity arrive before the gyro shows the jump: too old
    assert counts['stale_gnss'] == 2
    # the fixes of 100 and 101 s are rejected: GPS is back from a 3 s gap at 102 s, and the
    # next fixes wait until gnss_return_agreeing_fixes agree
    assert counts['gps_fix_awaiting_agreement'] == EngineConfig().gnss_return_agreeing_fixes - 1
    assert set(counts) - set(expected) <= {'speed_timeout', 'stale_gnss',
                                           'gps_fix_awaiting_agreement'}, counts


def test_status_problems_are_recent(bad_input):
    """status().problems lists the problems of the last 10 s, sorted."""
    assert bad_input.statuses[52.0].problems == ('non_finite_gyro',)  # 1.5 s ago
    # 60 and 61 s: bad speeds; the NaN gyro of 50.5 s is 14.5 s old
    assert bad_input.statuses[65.0].problems == ('non_finite_speed', 'speed_out_of_range')
    # the end of the loop, 60 s after the reset: nothing recent
    assert bad_input.status.problems == ()


def test_first_solution_only_after_the_first_valid_fix(bad_input):
    first = bad_input.solutions[0]
    assert bad_input.drive.stamp_ns(20.0) < first.stamp_ns <= bad_input.drive.stamp_ns(20.1)
    assert first.mode is NavMode.INITIALIZING


def test_gps_jump_is_rejected_and_does_not_pull_the_position(bad_input):
    first_pass = truth_errors(bad_input.drive, bad_input.solutions[:bad_input.loop_start])
    jump = first_pass.between(JUMP_S[0], JUMP_S[1] + 5.0)
    before = first_pass.between(JUMP_S[0] - 15.0, JUMP_S[0])
    assert np.max(first_pass.horizontal_m[jump]) < np.max(first_pass.horizontal_m[before]) + 2.0
    assert np.max(first_pass.horizontal_m[jump]) < 4.0


def test_a_short_gps_jump_does_not_re_anchor(bad_input):
    """The 5 jumped fixes are gated; 5 < gnss_reanchor_count (10): no re-anchor."""
    assert bad_input.status.counts.get('gps_reanchor', 0) == 0


def test_fixes_that_agree_with_each_other_but_not_the_filter_re_anchor_it(caplog):
    """
    From 150 s on every fix is 30 m east: the filter re-anchors on them once.

    A receiver that jumped to a new solution and stays there: the first gnss_reanchor_count
    fixes are gated (the solution is in outage mode then), then the filter re-anchors, takes
    its heading again from the next GPS velocity, and follows the fixes.
    """
    drive = simulate_drive(seed=5, duration_s=240.0, config=NO_JUMPS)
    offset_m = 30.0
    samples = []
    for sample in drive.samples():
        if isinstance(sample, GnssFix) and sample.stamp_ns >= drive.stamp_ns(150.0):
            scale = (normal_radius_m(sample.lat_rad) + 75.0) * math.cos(sample.lat_rad)
            sample = dataclasses.replace(sample, lon_rad=sample.lon_rad + offset_m / scale)
        samples.append(sample)
    config = EngineConfig()
    engine = NavigationEngine(config)
    with caplog.at_level(logging.INFO, logger='riss_kfpci'):
        solutions = [s for s in map(engine.process, samples) if s is not None]
    counts = engine.status().counts
    assert counts.get('gps_reanchor') == 1, counts
    assert caplog.text.count('re-anchoring the position') == 1
    assert caplog.text.count('heading initialized from GPS velocity') == 2
    assert counts.get('gps_fix_rejected_by_gate') == config.gnss_reanchor_count
    run = truth_errors(drive, solutions)
    anchored_s = 150.0 + config.gnss_reanchor_count - 1
    assert set(run.modes[run.between(152.0, anchored_s)]) == {NavMode.OUTAGE}
    later = run.between(anchored_s + 20.0, 240.0)
    assert np.all(np.abs(run.error_east_m[later] - offset_m) < 3.0)
    assert np.all(run.modes[later] == NavMode.GNSS)


def test_time_jump_back_restarts_the_navigation(bad_input):
    looped = bad_input.solutions[bad_input.loop_start:]
    # the restart forgets the navigation state: it starts again from the next valid fix
    assert bad_input.drive.stamp_ns(1.0) < looped[0].stamp_ns <= bad_input.drive.stamp_ns(1.1)
    assert looped[0].mode is NavMode.INITIALIZING
    assert looped[0].std_azimuth_rad == EngineConfig().init_azimuth_std_rad
    run = truth_errors(bad_input.drive, looped)
    assert np.max(run.horizontal_m[run.modes == NavMode.GNSS]) < 4.0
    assert np.count_nonzero(run.modes == NavMode.GNSS) > 200
    status = bad_input.status
    assert status.initialized and status.heading_initialized
    assert status.stamp_ns == bad_input.drive.stamp_ns(60.0)


def with_clock_step(samples, at_ns: int, step_ns: int) -> list:
    """The samples with every stamp from ``at_ns`` on moved by ``step_ns`` (a clock step)."""
    return [dataclasses.replace(s, stamp_ns=s.stamp_ns + step_ns) if s.stamp_ns >= at_ns else s
            for s in samples]


def test_a_forward_clock_step_restarts_the_navigation_and_keeps_the_sensor_errors(caplog):
    """
    All stamps jump 1 h ahead at 200 s (a paused bag, a sensor clock that steps).

    Before: latitude up to 8.5e7 deg offline, a bias of -61,090 deg/h over DDS. Now the
    navigation restarts from the next fixes (logged once), the gyro bias and odometer scale
    learned before are kept, nothing absurd is output, and the solution is back on GPS within a
    minute.
    """
    drive = simulate_drive(seed=SEED, duration_s=DURATION_S, config=NO_JUMPS)
    step_ns, at_ns = 3600 * NS_PER_S, drive.stamp_ns(200.05)
    engine = NavigationEngine()
    solutions, before = [], None
    with caplog.at_level(logging.WARNING, logger='riss_kfpci'):
        for sample in with_clock_step(drive.samples(), at_ns, step_ns):
            if before is None and sample.stamp_ns >= at_ns:
                before = engine.status()
            solution = engine.process(sample)
            if solution is not None:
                solutions.append(solution)
    assert caplog.text.count('time jumped forward by 3600.1') == 1
    status = engine.status()
    assert status.counts['time_jump_forward'] == 1
    assert status.gyro_bias_radps == pytest.approx(before.gyro_bias_radps, abs=math.radians(0.02))
    assert status.odometer_scale == pytest.approx(before.odometer_scale, abs=0.005)
    shifted = [s._replace(stamp_ns=s.stamp_ns - step_ns) if s.stamp_ns >= at_ns + step_ns else s
               for s in solutions]
    run = truth_errors(drive, shifted)
    assert_all_finite(solutions)
    assert np.max(run.horizontal_m) < 25.0  # no absurd position, before or after the step
    back_on_gps = run.t_s[(run.t_s > 200.0) & (run.modes == NavMode.GNSS)][0]
    assert back_on_gps < 260.0
    assert np.max(run.horizontal_m[run.t_s > back_on_gps + 20.0]) < 4.0
    assert np.max([s.std_east_m for s in solutions]) < 100.0


@pytest.mark.parametrize('glitch_s', [-1_214_222_400.0, -30.0, 86_400.0])
def test_one_gyro_stamp_off_the_clock_in_an_outage_does_not_restart_the_navigation(glitch_s):
    """
    A single gyro sample stamped 0, 30 s stale or a day ahead, in the middle of an outage.

    Taken as a jump of the clock it restarted the navigation: no heading, and no solution
    until GPS came back. Now it is dropped (``gyro_stamp_glitch``) and the outage goes on.
    """
    drive = simulate_drive(seed=5, duration_s=200.0, config=NO_JUMPS)
    outage = OutageWindow(drive.stamp_ns(120.0), 60 * NS_PER_S)
    samples = drive.samples()
    at = next(i for i, s in enumerate(samples)
              if isinstance(s, GyroSample) and s.stamp_ns > drive.stamp_ns(150.0))
    samples[at] = dataclasses.replace(samples[at], stamp_ns=samples[at].stamp_ns
                                      + round(glitch_s * NS_PER_S))
    problems = ProblemLog()
    solutions = list(iter_offline(samples, outages=[outage], problems=problems))
    assert problems.named_counts().get('gyro_stamp_glitch') == 1
    assert not {'time_jump_back', 'time_jump_forward'} & set(problems.named_counts())
    clean = list(iter_offline(drive.samples(), outages=[outage]))
    assert len(solutions) == len(clean) - 1  # every gyro sample but the glitched one
    run, clean_run = truth_errors(drive, solutions), truth_errors(drive, clean)
    in_outage = run.between(125.0, 180.0)
    assert np.all(run.modes[in_outage] == NavMode.OUTAGE)
    assert np.max(run.horizontal_m[in_outage]) == pytest.approx(
        np.max(clean_run.horizontal_m[clean_run.between(125.0, 180.0)]), rel=0.03)


def test_a_gyro_gap_below_the_jump_bound_keeps_the_covariance_bounded():
    """8 s without gyro while driving: propagated in steps, the heading std grows, GPS goes on."""
    drive = simulate_drive(seed=5, duration_s=200.0, config=NO_JUMPS)
    samples = [s for s in drive.samples() if not (
        isinstance(s, GyroSample) and drive.stamp_ns(120.0) < s.stamp_ns < drive.stamp_ns(128.0))]
    engine = NavigationEngine()
    run = truth_errors(drive, [s for s in map(engine.process, samples) if s is not None])
    assert engine.status().counts.get('gyro_gap') == 1
    assert 'time_jump_forward' not in engine.status().counts
    after_gap = run.between(128.0, 131.0)
    std_azimuth = np.array([s.std_azimuth_rad for s in run.solutions])[after_gap]
    assert math.radians(5.0) < std_azimuth[0] < math.radians(60.0)
    assert np.max(run.horizontal_m[run.between(140.0, 200.0)]) < 4.0


@pytest.mark.parametrize('seed', [4, 5])
def test_a_10_hz_receiver_gives_its_outages_what_1_hz_does(seed, caplog):
    """
    GPS at 10 Hz with errors correlated over 30 s: every fix used, the filter overconfident.

    Measured on tactical drives (seeds 3-7, 60 s outages): with every fix 4.5-6.9 m, one per
    gnss_update_interval_s 2.6-5.0 m; the simulated MEMS and automotive grades the same way
    (mean 9.0 -> 7.5 m and 7.2 -> 5.6 m, at 1 Hz 7.3 and 5.9 m).
    """
    drive = simulate_drive(seed=seed, duration_s=900.0, config=dataclasses.replace(
        NO_JUMPS, gps_dt_s=0.1, gyro_profile='tactical'))
    starts_s = (300.0, 500.0, 700.0)
    outages = [OutageWindow(drive.stamp_ns(s), 60 * NS_PER_S) for s in starts_s]

    def outage_mean_m(interval_s):
        run = truth_errors(drive, list(iter_offline(
            drive.samples(), EngineConfig(gnss_update_interval_s=interval_s), Method.KF,
            outages)))
        return np.mean([np.max(run.horizontal_m[run.between(s, s + 60.0)]) for s in starts_s])

    with caplog.at_level(logging.INFO, logger='riss_kfpci'):
        decimated = outage_mean_m(1.0)
    assert caplog.text.count('GPS measurements come faster than one per') == 1
    assert decimated < 0.8 * outage_mean_m(0.0)


def test_gps_back_inside_a_multipath_burst_does_not_capture_the_filter():
    """
    The embedded drive's 120 s outage at 417 s ends inside a multipath burst.

    Fixes 20 m off with a reported std of 4 m at 537 and 538 s. Before: the first fix was
    accepted against the outage's large covariance (the error jumped from 5.5 to 17.7 m with a
    published std of 2.4 m) and the good fixes after it were gated for 10 s. Now the returning
    fixes must agree with each other first: the burst's are dropped, the good ones used.
    """
    data = bags.read_bag(EMBEDDED_BAG)
    window = OutageWindow(data.start_ns + 417 * NS_PER_S, 120 * NS_PER_S)
    engine_solutions = run_offline(data.samples, EngineConfig(), Method.KF, [window])
    reference = track_from_poses(data.reference)
    errors = error_series(track_from_poses(engine_solutions), reference)
    at_end = errors.select(window.end_ns, window.end_ns + 1)
    after = errors.select(window.end_ns + 1, window.end_ns + 60 * NS_PER_S)
    assert at_end.horizontal_m[0] > 5.0  # the outage's error when GPS comes back
    assert np.max(after.horizontal_m) < 4.0
    stds = {s.stamp_ns: max(s.std_east_m, s.std_north_m) for s in engine_solutions}
    assert all(error < 3.0 * stds[stamp] for stamp, error in
               zip(after.stamps_ns.tolist(), after.horizontal_m))


def run_with_burst_at_outage_end(seed: int, burst_fixes: int) -> tuple[Run, float]:
    """
    A 60 s outage on a seeded drive, then ``burst_fixes`` fixes 15-30 m off (reported 4 m).

    The outage starts at the first moving second after 200 s; the offset has a seeded
    direction.

    :return: the run and the outage's end (s).
    """
    drive = simulate_drive(seed=seed, duration_s=420.0, config=NO_JUMPS)
    rng = np.random.default_rng(seed)
    speed = np.interp(np.arange(420.0), drive.truth_t_s, drive.truth_speed_mps)
    start_s = float(np.flatnonzero((speed > 5.0) & (np.arange(420.0) > 200.0))[0])
    window = OutageWindow(drive.stamp_ns(start_s), 60 * NS_PER_S)
    burst_s = start_s + 60.0 + np.arange(burst_fixes)
    samples = with_burst(drive, drive.samples(), burst_s, rng)
    return truth_errors(drive, run_offline(samples, EngineConfig(), Method.KF, [window])), \
        start_s + 60.0


def with_burst(drive, samples, burst_s, rng) -> list:
    """The fixes stamped at ``burst_s`` (s of the drive) 15-30 m off (seeded), reported 4 m."""
    direction = rng.uniform(0.0, 2.0 * math.pi)
    offset_m = rng.uniform(15.0, 30.0) * np.array([math.sin(direction), math.cos(direction)])
    out = []
    for sample in samples:
        t_s = (sample.stamp_ns - drive.start_ns) / NS_PER_S
        if isinstance(sample, GnssFix) and np.any(np.isclose(t_s, burst_s)):
            north_scale = meridian_radius_m(sample.lat_rad) + 75.0
            east_scale = (normal_radius_m(sample.lat_rad) + 75.0) * math.cos(sample.lat_rad)
            sample = dataclasses.replace(
                sample, lat_rad=sample.lat_rad + offset_m[1] / north_scale,
                lon_rad=sample.lon_rad + offset_m[0] / east_scale, std_east_m=4.0,
                std_north_m=4.0)
        out.append(sample)
    return out


@pytest.mark.parametrize('seed', [11, 12, 13])
def test_a_burst_after_a_short_gps_gap_is_not_taken_for_an_outage_drift(seed):
    """
    One GPS epoch missing, then six fixes 15-30 m off (reported 4 m): they stay rejected.

    Every gap longer than gnss_timeout_s was followed by the 30 s probation of an outage's end
    (gated fixes that agree re-anchor after 3, not gnss_reanchor_count), so a burst right
    after one dropped epoch moved the position to it (20 % of the epochs dropped on simulated
    drives: single 60 s outages 4 -> 22 m that started after one). The probation now follows
    gaps of 10 s or more: in 2 s without GPS a filter does not drift 15 m.
    """
    drive = simulate_drive(seed=seed, duration_s=420.0, config=NO_JUMPS)
    gap_s, burst_s = 250.0, 251.0 + np.arange(6)
    samples = [s for s in drive.samples()
               if not (isinstance(s, (GnssFix, GnssVelocity))
                       and s.stamp_ns == drive.stamp_ns(gap_s))]
    samples = with_burst(drive, samples, burst_s, np.random.default_rng(seed))
    run = truth_errors(drive, run_offline(samples, EngineConfig(), Method.KF))
    # measured: 1.70, 1.63, 1.76 m; before 23.7, 1.63, 29.96 m
    assert np.max(run.horizontal_m[run.between(gap_s, gap_s + 40.0)]) < 4.0


@pytest.mark.parametrize('seed, burst_fixes', [(11, 1), (12, 2), (13, 1), (14, 2), (15, 2)])
def test_seeded_multipath_bursts_at_outage_ends_do_not_capture_the_filter(seed, burst_fixes):
    """
    Bursts shorter than gnss_return_agreeing_fixes (3) are dropped: no jump after.

    The error grows on for the few seconds the returning fixes wait (0.3 m measured), far
    below the 15-30 m of the burst, then the good fixes bring it down.
    """
    run, end_s = run_with_burst_at_outage_end(seed, burst_fixes)
    during = run.between(end_s - 60.0, end_s)
    after = run.between(end_s, end_s + 30.0)
    assert np.max(run.horizontal_m[after]) < np.max(run.horizontal_m[during]) + 2.0
    assert np.max(run.horizontal_m[run.between(end_s + 10.0, end_s + 30.0)]) < 4.0


@pytest.mark.parametrize('seed', [15, 16])
def test_a_burst_as_long_as_the_agreement_run_is_covered_by_the_published_std(seed):
    """
    A 3-fix burst is used, but the published std covers it and the good fixes are not gated.

    The three fixes 15-30 m off agree with each other; the published std stays at their
    reported 4 m, so the error is within 3 sigma, and the error is back under 4 m within 5 s.
    """
    run, end_s = run_with_burst_at_outage_end(seed, 3)
    after = run.between(end_s, end_s + 30.0)
    std_m = np.maximum(run.std_east_m, run.std_north_m)
    assert np.all(run.horizontal_m[after] < 3.0 * std_m[after])
    assert np.max(run.horizontal_m[run.between(end_s + 8.0, end_s + 30.0)]) < 4.0


def _replaced_at(samples, kind, times_s, start_ns, **fields):
    """The samples with those of ``kind`` stamped at ``times_s`` (s of the drive) changed."""
    at_ns = {start_ns + round(t * NS_PER_S) for t in times_s}
    return [dataclasses.replace(s, **fields) if isinstance(s, kind) and s.stamp_ns in at_ns
            else s for s in samples]


@pytest.mark.parametrize('alt_m', [-1e300, 1e300, 2.0e5, -5000.0])
def test_a_fix_at_an_impossible_altitude_keeps_the_last_one(alt_m):
    """
    Its position is used, its altitude is not.

    2D navigation: the altitude scales the Earth radii; -1e300 m had frozen the position and
    overflowed the updates. Found by feeding the engine seeded random corruptions.
    """
    drive = simulate_drive(seed=5, duration_s=200.0, config=NO_JUMPS)
    samples = _replaced_at(drive.samples(), GnssFix, [100.0, 101.0, 150.0], drive.start_ns,
                           alt_m=alt_m)
    with warnings.catch_warnings():
        warnings.simplefilter('error')  # no overflow anywhere
        problems = ProblemLog()
        solutions = list(iter_offline(samples, problems=problems))
    assert problems.counts[Problem.ALTITUDE_OUT_OF_RANGE] == 3
    assert all(abs(s.alt_m - 75.0) < 20.0 for s in solutions)
    run = truth_errors(drive, solutions)
    assert np.max(run.horizontal_m[run.between(90.0, 200.0)]) < 6.0


def test_an_impossible_specific_force_is_taken_as_not_published():
    """
    The rates of the sample are used, its specific force beyond any IMU's range is not.

    1e300 m/s^2 had overflowed the mount's estimate from gravity (an exception).
    """
    drive = simulate_drive(seed=5, duration_s=200.0,
                           config=dataclasses.replace(NO_JUMPS, accelerometer=True))
    samples = _replaced_at(drive.samples(), GyroSample, [5.0, 60.0], drive.start_ns,
                           accel_x_mps2=1e300, accel_z_mps2=-math.inf)
    engine = NavigationEngine()
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        solutions = [s for s in map(engine.process, samples) if s is not None]
    status = engine.status()
    assert status.counts['specific_force_out_of_range'] == 2
    assert status.imu_mount_source == 'gravity'
    run = truth_errors(drive, solutions)
    assert np.max(run.horizontal_m[run.between(60.0, 200.0)]) < 6.0


@pytest.mark.parametrize('seed', [1, 3, 44])  # each failed before (overflow, crash, 1e9 m)
def test_seeded_random_corruption_never_crashes_or_publishes_garbage(seed):
    """
    Any field bad, stamps glitched, samples lost: every solution may be published.

    In 1-20 % of the samples a field is NaN, inf, +-1e300, 0 or the smallest float (statuses
    odd integers), the stamp moved by seconds or to 0 or a day away, or the sample dropped or
    duplicated, and the clock steps in the middle: every solution of KF, KF-PCI and DR passes
    ``io.serializer.check_solution``, with no numpy overflow.
    """
    rng = np.random.default_rng(seed)
    drive = simulate_drive(seed=seed % 7, duration_s=300.0,
                           config=SimulationConfig(accelerometer=bool(seed % 2)))
    samples = []
    rate = float(rng.choice([0.01, 0.05, 0.2]))
    for sample in drive.samples():
        if rng.random() >= rate:
            samples.append(sample)
            continue
        kind = rng.integers(0, 6)
        names = [f.name for f in dataclasses.fields(sample) if f.name != 'stamp_ns']
        name = names[rng.integers(len(names))]
        if kind <= 2 and isinstance(getattr(sample, name), int):
            samples.append(dataclasses.replace(sample, **{name: int(rng.integers(-99, 99))}))
        elif kind <= 2:
            value = rng.choice([math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0, 5e-324])
            samples.append(dataclasses.replace(sample, **{name: float(value)}))
        elif kind == 3:
            shift_ns = int(rng.choice([-3, -1, 1, 5])) * NS_PER_S
            samples.append(dataclasses.replace(sample, stamp_ns=sample.stamp_ns + shift_ns))
        elif kind == 4:
            stamp_ns = int(rng.choice([0, 1, sample.stamp_ns + 86_400 * NS_PER_S]))
            samples.append(dataclasses.replace(sample, stamp_ns=stamp_ns))
        else:
            samples += [sample] * int(rng.integers(0, 3))  # dropped or duplicated
    middle = len(samples) // 2
    samples[middle:] = [dataclasses.replace(s, stamp_ns=s.stamp_ns + 100 * NS_PER_S)
                        for s in samples[middle:]]
    outage = [OutageWindow(drive.stamp_ns(150.0), 60 * NS_PER_S)]
    for method in (Method.KF, Method.KFPCI, Method.DR):
        with warnings.catch_warnings():
            warnings.simplefilter('error')
            solutions = list(iter_offline(samples, EngineConfig(pci_min_train_s=60.0), method,
                                          outage))
        assert solutions, method
        for solution in solutions:
            check_solution(solution)


def test_solution_stamps_increase_apart_from_the_loop(bad_input):
    stamps = np.array([s.stamp_ns for s in bad_input.solutions])
    assert np.all(np.diff(stamps[:bad_input.loop_start]) > 0)
    assert np.all(np.diff(stamps[bad_input.loop_start:]) > 0)


def test_a_jumped_fix_just_before_the_heading_starts_is_left_soon(drive, kf):
    """
    The two fixes before the heading is known 30 m off (a multipath jump at the pull-away).

    Before the heading each fix sets the position, so the heading starts from the jumped one;
    the fixes after it agree with each other, not with it, and re-anchor the filter after
    gnss_return_agreeing_fixes of them, as soon as after an outage (before: after the
    gnss_reanchor_count fixes of a re-anchoring, 10 s at 30 m; seen on the embedded bag).
    """
    start_s = heading_init_s(kf)
    offset_m = 30.0
    samples = []
    for sample in drive.samples():
        if (isinstance(sample, GnssFix)
                and drive.stamp_ns(start_s - 2.0) <= sample.stamp_ns < drive.stamp_ns(start_s)):
            scale = (normal_radius_m(sample.lat_rad) + 75.0) * math.cos(sample.lat_rad)
            sample = dataclasses.replace(sample, lon_rad=sample.lon_rad + offset_m / scale)
        samples.append(sample)
    config = EngineConfig()
    engine = NavigationEngine(config)
    run = truth_errors(drive, [s for s in map(engine.process, samples) if s is not None])
    counts = engine.status().counts
    assert heading_init_s(run) == pytest.approx(start_s, abs=1.0)
    assert run.horizontal_m[run.between(start_s, start_s + 1.0)].max() > 0.8 * offset_m
    moved_s = start_s + config.gnss_return_agreeing_fixes + 1.0
    assert run.horizontal_m[run.between(moved_s, moved_s + 20.0)].max() < 5.0
    assert counts.get('gps_fix_rejected_by_gate') == config.gnss_return_agreeing_fixes, counts
    assert counts.get('gps_reanchor') == 1


@pytest.mark.parametrize('change, problem, words', [
    (None, None, None),
    ('bias_5dps', None, None),  # a cheap IMU's bias: learned at the stops, not a wrong rate
    ('speed_kmh', 'odometer_scale_implausible', 'km/h instead of m/s?'),
    ('speed_zero', 'odometer_scale_implausible', 'reads zero while the car moves'),
    ('rate_sign', 'yaw_rate_sign_wrong', 'imu_mount_roll_deg: 180'),
    ('velocity_swapped', 'gps_velocity_against_fixes', 'east and north swapped'),
])
def test_a_wrong_unit_or_sense_of_the_inputs_is_named(drive, caplog, change, problem, words):
    """
    A speed in km/h or stuck at 0, a wrong yaw rate sign, GPS velocity axes swapped: an ERROR.

    None can the filter learn away (on a simulated drive: 2.1 km, 520 m and 250 m median error
    with GPS in); the drive as it is has none (nor Kingston, nor the simulated grades, nor
    reversing, creeping or nonlinear drives: ratios 0.98-1.03, core.plausibility).
    """
    samples = []
    for sample in drive.samples():
        if change == 'speed_kmh' and isinstance(sample, SpeedSample):
            sample = dataclasses.replace(sample, speed_mps=3.6 * sample.speed_mps)
        elif change == 'speed_zero' and isinstance(sample, SpeedSample):
            sample = dataclasses.replace(sample, speed_mps=0.0)  # a stuck field
        elif change == 'bias_5dps' and isinstance(sample, GyroSample):
            sample = dataclasses.replace(sample, rate_z_radps=sample.rate_z_radps
                                         + math.radians(5.0))
        elif change == 'rate_sign' and isinstance(sample, GyroSample):
            sample = dataclasses.replace(sample, rate_z_radps=-sample.rate_z_radps)
        elif change == 'velocity_swapped' and isinstance(sample, GnssVelocity):
            sample = dataclasses.replace(sample, v_east_mps=sample.v_north_mps,
                                         v_north_mps=sample.v_east_mps)
        samples.append(sample)
    engine = NavigationEngine()
    with caplog.at_level(logging.WARNING, logger='riss_kfpci'):
        for sample in samples:
            engine.process(sample)
    counts = engine.status().counts
    named = {'odometer_scale_implausible', 'yaw_rate_sign_wrong', 'yaw_rate_scale_implausible',
             'gps_velocity_against_fixes', 'gps_stamp_delay'}
    assert named & set(counts) == ({problem} if problem else set()), counts
    if problem:
        assert Problem(problem).severity is Severity.ERROR
        assert caplog.text.count(words) == 1


def test_gps_stamped_late_is_named_and_the_delay_parameter_takes_it_back(caplog):
    """
    GPS stamped 0.4 s after its instant (a driver stamping on receipt): named, and fixed.

    A WARN with the delay to set (measured 0.40 s); with gnss_stamp_delay_s at it the median
    error with GPS is within 15 % of that of the drive as simulated (measured 1.07 against
    0.96 m; without it 3.0 m).
    """
    drive = simulate_drive(seed=5, duration_s=1200.0, config=NO_JUMPS)
    late = sorted((dataclasses.replace(s, stamp_ns=s.stamp_ns + 400_000_000)
                   if isinstance(s, (GnssFix, GnssVelocity)) else s for s in drive.samples()),
                  key=lambda s: s.stamp_ns)
    medians = {}
    for delay_s in (0.0, 0.4):
        engine = NavigationEngine(EngineConfig(gnss_stamp_delay_s=delay_s))
        with caplog.at_level(logging.WARNING, logger='riss_kfpci'):
            run = truth_errors(drive, [s for s in map(engine.process, late) if s is not None])
        medians[delay_s] = float(np.median(run.horizontal_m[run.t_s > 60.0]))
        assert ('gps_stamp_delay' in engine.status().counts) == (delay_s == 0.0)
    assert Problem.GPS_STAMP_DELAY.severity is Severity.WARN
    said = re.search(r'stamped on receipt\? set gnss_stamp_delay_s: ([0-9.]+)', caplog.text)
    assert float(said.group(1)) == pytest.approx(0.4, abs=0.05)
    clean = replay(drive)
    assert medians[0.4] == pytest.approx(float(np.median(clean.horizontal_m[clean.t_s > 60.0])),
                                         rel=0.15)
    assert medians[0.0] > 1.5 * medians[0.4]


@pytest.fixture(scope='module')
def gap_drive():
    """Seed 5 drive at 8.8 m/s straight from 110 to 125 s, accelerating 8.6-12.5 m/s at 170-175."""
    return simulate_drive(seed=5, duration_s=200.0, config=NO_JUMPS)


def test_gyro_gap_while_driving_keeps_gps_usable(gap_drive):
    """
    After a gyro gap while driving the next fixes are accepted.

    2 s without gyro at 8.8 m/s: the mechanization does not integrate across the gap, so the
    position falls 18 m behind. The covariance must say so (or the position be carried on with
    the odometer), else the next fixes are gated for gnss_reanchor_count seconds.
    """
    samples = [s for s in gap_drive.samples() if not (
        isinstance(s, GyroSample) and gap_drive.stamp_ns(120.0) < s.stamp_ns
        < gap_drive.stamp_ns(122.0))]
    engine = NavigationEngine()
    run = truth_errors(gap_drive, [s for s in map(engine.process, samples) if s is not None])
    counts = engine.status().counts
    assert counts.get('gyro_gap') == 1
    assert counts.get('gps_fix_rejected_by_gate', 0) == 0, counts
    assert np.max(run.horizontal_m[run.between(124.0, 140.0)]) < 5.0


def test_speed_gap_while_accelerating_keeps_gps_usable(gap_drive):
    """
    After an odometer gap while accelerating the next fixes are accepted.

    5 s without odometer while accelerating from 8.6 to 12.5 m/s: the speed is held after
    1.5 s of extrapolation, 14 m of position error. The covariance must grow with the stale
    speed, else the next fixes are gated for gnss_reanchor_count seconds.
    """
    samples = [s for s in gap_drive.samples() if not (
        isinstance(s, SpeedSample) and gap_drive.stamp_ns(170.0) <= s.stamp_ns
        < gap_drive.stamp_ns(175.0))]
    engine = NavigationEngine()
    run = truth_errors(gap_drive, [s for s in map(engine.process, samples) if s is not None])
    counts = engine.status().counts
    assert counts.get('speed_timeout', 0) > 0
    assert counts.get('gps_fix_rejected_by_gate', 0) == 0, counts
    assert np.max(run.horizontal_m[run.between(177.0, 195.0)]) < 5.0


def test_covariance_interval_changes_little(drive, kf):
    """
    Propagating P once a second (the default) instead of at every gyro sample changes little.

    The 60 s outage's error and std and the error with GPS within 2 % of those with a 10 Hz
    propagation (measured 0.5, 0.7, 0.4 %).
    """
    every_sample = replay(drive, EngineConfig(covariance_interval_s=0.0),
                          outages=[outage_window(drive)])
    in_outage = kf.between(OUTAGE_START_S, OUTAGE_START_S + OUTAGE_S)
    assert outage_max_m(kf) == pytest.approx(outage_max_m(every_sample), rel=0.02)
    assert kf.std_north_m[in_outage].max() == pytest.approx(
        every_sample.std_north_m[in_outage].max(), rel=0.02)
    assert np.median(kf.horizontal_m[with_gps(kf)]) == pytest.approx(
        np.median(every_sample.horizontal_m[with_gps(every_sample)]), rel=0.02)


def test_position_before_the_heading_is_known_stays_within_its_std(kf):
    """
    Before the heading is known the published position is within 3 sigma of the truth.

    Between the car starting (30 s) and the heading from GPS velocity (36 s) the published
    position must stay within 3 sigma per axis of the truth, like every published solution.
    """
    initializing = kf.modes == NavMode.INITIALIZING
    ratio_east = np.abs(kf.error_east_m[initializing]) / kf.std_east_m[initializing]
    ratio_north = np.abs(kf.error_north_m[initializing]) / kf.std_north_m[initializing]
    assert max(ratio_east.max(), ratio_north.max()) < 3.0


def test_unknown_sample_type_raises():
    with pytest.raises(TypeError):
        NavigationEngine().process(object())


def test_reset_keeps_counts_and_forgets_the_state(drive):
    engine = NavigationEngine()
    for sample in drive.samples()[:2000]:
        engine.process(sample)
    engine.process(GyroSample(drive.stamp_ns(1000.0), math.nan))
    assert engine.status().initialized
    engine.reset()
    status = engine.status()
    assert not status.initialized and not status.heading_initialized
    assert status.mode is NavMode.INITIALIZING
    assert status.counts == {'non_finite_gyro': 1}
    assert math.isinf(status.time_since_gnss_s)
    assert engine.process(GyroSample(drive.stamp_ns(1.0), 0.0)) is None


@pytest.mark.slow
def test_kfpci_beats_the_kf_on_a_strongly_nonlinear_gyro():
    """
    KF-PCI beats the KF on a gyro with a strong even + odd rate nonlinearity.

    1 deg/s + 0.5 deg/s at 30 deg/s, on top of the ``adi`` profile: the KF's bias state cannot
    model it, PCI on the gyro rate can.

    Measured (seed 7, 3600 s, 8 x 120 s outages, with the online self-calibration): mean
    per-outage max error 19.6 m (KF) -> 13.5 m (KF-PCI, ``physical`` with
    ``pci_even_rate_part``, which a quadratic error needs; 18.2 m with the default odd part
    alone; 17.9 m with ``rate``, 16.9 m with its shadows 60 s long); about 10 m with the exact
    nonlinearity as the model or without the nonlinearity in the gyro (before the
    self-calibration).
    """
    drive = simulate_drive(seed=SEED, duration_s=3600.0, config=SimulationConfig(
        gyro_quadratic_at_30dps_radps=math.radians(1.0),
        gyro_cubic_at_30dps_radps=math.radians(0.5)))
    samples = drive.samples()
    speeds = [s for s in samples if isinstance(s, SpeedSample)]
    outages = place_outages(np.array([s.stamp_ns for s in speeds]),
                            np.array([s.speed_mps for s in speeds]), samples[0].stamp_ns,
                            samples[-1].stamp_ns,
                            PlacementRule(120.0, 8, seed=0, warmup_s=600.0)).windows
    config = EngineConfig(pci_even_rate_part=True)
    runs = {method: replay(drive, config, method, outages) for method in (Method.KF, Method.KFPCI)}

    def outage_maxima(run: Run) -> np.ndarray:
        starts_s = [(window.start_ns - drive.start_ns) / NS_PER_S for window in outages]
        return np.array([run.horizontal_m[run.between(start, start + 120.0)].max()
                         for start in starts_s])

    kf, kfpci = outage_maxima(runs[Method.KF]), outage_maxima(runs[Method.KFPCI])
    assert any(s.pci_correction_rad != 0.0 for s in runs[Method.KFPCI].solutions)
    assert kfpci.mean() <= 0.9 * kf.mean(), (kf.round(1), kfpci.round(1))


@pytest.mark.parametrize('changes, method', [
    ({'gyro_noise_radps': math.radians(0.1), 'gnss_gate_probability': 0.999}, None),
    ({'error_model': 'paper'}, None),
    ({}, Method.KFPCI),
])
def test_reconfiguring_mid_outage_keeps_the_solution_going(drive, changes, method):
    """
    New parameters in the middle of the 60 s outage: the solution goes on.

    Before, the engine was re-created and the node published nothing for 20 s; now there is a
    solution at every gyro sample, in outage mode, still near the truth.
    """
    config = EngineConfig()
    engine = NavigationEngine(config)
    window = outage_window(drive)
    change_ns = drive.stamp_ns(OUTAGE_START_S + 20.0)
    solutions = []
    for sample in drop_gnss_in_outages(drive.samples(), [window]):
        if sample.stamp_ns >= change_ns and engine.prior_config is config:
            engine.reconfigure(config.replace(**changes), method)
        solution = engine.process(sample)
        if solution is not None:
            solutions.append(solution)
    run = truth_errors(drive, solutions)
    around = run.between(OUTAGE_START_S + 15.0, OUTAGE_START_S + 25.0)
    assert np.count_nonzero(around) == 100  # every 10 Hz gyro sample has its solution
    assert np.all(run.modes[around] == NavMode.OUTAGE)
    in_outage = run.between(OUTAGE_START_S, OUTAGE_START_S + OUTAGE_S)
    assert np.max(run.horizontal_m[in_outage]) < 10.0
    if 'error_model' not in changes:  # the paper model drifts with GPS too (README)
        assert np.max(run.horizontal_m[run.between(RECOVERED_S + 10.0, DURATION_S)]) < 4.0
    if method is not None:
        assert engine.status().pci_state.startswith('collecting')


# ---------------------------------------------------------------------------------------------
# The IMU temperature (core.thermal)

WARM_MEMS = SimulationConfig(gyro_profile='mems', temperature=True)
K_TRUE_RADPS_PER_K = WARM_MEMS.temperature_coefficient_radps_per_k


def outage_max_error_m(drive, config, start_s: float, duration_s: float = 120.0) -> float:
    window = OutageWindow(drive.stamp_ns(start_s), round(duration_s * NS_PER_S))
    run = truth_errors(drive, run_offline(drive.samples(), config, Method.KF, [window]))
    return float(run.horizontal_m[run.between(start_s, start_s + duration_s)].max())


@pytest.mark.slow
def test_the_true_temperature_coefficient_lowers_the_warm_up_outages_on_average():
    # a 120 s outage in the warm-up (0.1 deg/s over 600 s) of six seeds; measured 14.14 ->
    # 11.97 m on average (13.9 -> 7.0 m on seed 1; seeds 5 and 6 worse by 2.3 and 1.3 m: the
    # drift had offset other errors there, as the thermal oracle's own drives show)
    plain, known = [], []
    for seed in range(1, 7):
        drive = simulate_drive(seed=seed, duration_s=560.0, config=WARM_MEMS)
        plain.append(outage_max_error_m(drive, EngineConfig(), 400.0))
        known.append(outage_max_error_m(drive, EngineConfig(
            gyro_temperature_coefficient_radps_per_k=K_TRUE_RADPS_PER_K), 400.0))
    assert np.mean(known) < 0.9 * np.mean(plain)


def test_a_broken_temperature_is_named_and_the_last_good_one_kept():
    engine = NavigationEngine(EngineConfig(gyro_temperature_coefficient_radps_per_k=1e-4))
    engine.process(TemperatureSample(NS_PER_S, 30.0))
    engine.process(TemperatureSample(2 * NS_PER_S, math.nan))
    engine.process(TemperatureSample(3 * NS_PER_S, 900.0))
    engine.process(TemperatureSample(NS_PER_S // 2, 31.0))
    assert engine.problems.named_counts() == {'non_finite_temperature': 1,
                                              'temperature_out_of_range': 1,
                                              'out_of_order_temperature': 1}
    thermal = engine.status().thermal
    assert thermal is not None and thermal.temperature_c == 30.0
    assert thermal.source == 'configured'
    assert NavigationEngine().status().thermal is None  # no temperature: no compensation


def test_a_temperature_stamped_far_from_the_gyro_time_does_not_block_the_next():
    """A reading stamped a day ahead had made every later one out of order."""
    engine = NavigationEngine(EngineConfig(gyro_temperature_coefficient_radps_per_k=1e-4))
    engine.process(GyroSample(NS_PER_S, 0.0))
    engine.process(TemperatureSample(NS_PER_S, 30.0))
    engine.process(TemperatureSample(86_400 * NS_PER_S, 35.0))
    engine.process(GyroSample(2 * NS_PER_S, 0.0))
    engine.process(TemperatureSample(2 * NS_PER_S, 31.0))
    assert engine.problems.named_counts() == {'out_of_order_temperature': 1}
    assert engine.status().thermal.temperature_c == 31.0


@pytest.mark.slow
def test_the_coefficient_learned_on_a_drive_is_used_from_the_next_one(tmp_path):
    drive = simulate_drive(seed=23, duration_s=3000.0, config=WARM_MEMS)
    first = NavigationEngine(EngineConfig())
    for sample in drive.samples():
        first.process(sample)
    learned = first.status().thermal
    assert learned is not None and learned.source == 'none'  # measured, not used
    assert learned.compensation_radps == 0.0
    assert learned.drive.t > 2.0
    assert learned.drive.slope_radps_per_k == pytest.approx(K_TRUE_RADPS_PER_K, rel=0.6)
    first.save_calibration(tmp_path / 'calibration.json')
    second = NavigationEngine(EngineConfig())
    second.load_calibration(tmp_path / 'calibration.json')
    second.process(TemperatureSample(drive.stamp_ns(0.0), 20.0))
    used = second.status().thermal
    assert used.source == 'earlier drives'
    assert used.coefficient_radps_per_k == pytest.approx(
        learned.drive.coefficient_radps_per_k, rel=1e-12)
    assert used.pooled.drives == 1
