"""Tests of the stop detector: the gyro-statistics stop test, the learned noise, held samples."""

import math

import numpy as np
import pytest
from scipy import stats

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.earth import EARTH_RATE_RADPS
from riss_kfpci.core.stops import chi_square_ratio, RestNoise, StopDetector

NS = 1_000_000_000
DT_S = 0.1
LAT = math.radians(44.2)
EARTH = EARTH_RATE_RADPS * math.sin(LAT)
DEG = math.pi / 180.0
CONFIG = EngineConfig(stop_min_duration_s=2.0, stop_window_s=1.0, stop_test_sigmas=3.0,
                      stop_gnss_speed_max_mps=0.3, gyro_noise_radps=0.05 * DEG,
                      gyro_bias_std_radps=0.03 * DEG)
BIAS = 0.3 * DEG
BIAS_VARIANCE = (0.01 * DEG) ** 2


def at_rest_noise(density: float, count: int, seed: int) -> np.ndarray:
    """White rate noise of a density (rad/s/sqrt(Hz)) averaged over DT_S samples."""
    return np.random.default_rng(seed).normal(0.0, density / math.sqrt(DT_S), count)


def run(stops: StopDetector, rates, start_s: float = 0.0, hold: bool = True) -> list[bool]:
    """The stop test at each 10 Hz sample (held when stopped, as the engine does)."""
    decisions = []
    for k, rate in enumerate(rates):
        stamp = round((start_s + k * DT_S) * NS)
        stopped = stops.test(stamp, float(rate), BIAS, BIAS_VARIANCE, LAT)
        stops.stationary = stopped
        if stopped and hold:
            stops.hold(stamp, float(rate), BIAS, LAT, DT_S)
        decisions.append(stopped)
    return decisions


def test_a_stop_at_rest_is_found_once_the_odometer_read_zero_long_enough():
    stops = StopDetector(CONFIG)
    rates = BIAS + EARTH + at_rest_noise(CONFIG.gyro_noise_radps, 100, seed=1)
    assert not any(run(StopDetector(CONFIG), rates))  # no odometer reading: not a stop
    stops.observe_odometer(0, 0.0)
    decisions = run(stops, rates)
    assert not any(decisions[:20])  # 2 s of zero readings first
    assert np.mean(decisions[20:]) > 0.97  # 3 sigma tests on white noise
    stops.observe_odometer(10 * NS, 2.0)
    assert not run(stops, rates[:1], start_s=10.0)[0]


def interleaved(stops: StopDetector, rates, readings_mps, readings_dt_s: float) -> list[bool]:
    """The stop test at 10 Hz gyro samples with odometer readings every ``readings_dt_s``."""
    decisions, next_reading = [], 0
    for k, rate in enumerate(rates):
        stamp = round(k * DT_S * NS)
        while (next_reading < len(readings_mps)
               and round(next_reading * readings_dt_s * NS) <= stamp):
            stops.observe_odometer(round(next_reading * readings_dt_s * NS),
                                   float(readings_mps[next_reading]))
            next_reading += 1
        stopped = stops.test(stamp, float(rate), BIAS, BIAS_VARIANCE, LAT)
        stops.stationary = stopped
        if stopped:
            stops.hold(stamp, float(rate), BIAS, LAT, DT_S)
        decisions.append(stopped)
    return decisions


@pytest.mark.parametrize('signed', [True, False])
def test_an_odometer_jittering_at_rest_still_tells_a_stop(signed):
    # A filtered wheel odometry at rest: 20 Hz readings of 0.02 m/s noise, never exactly zero
    # (as magnitudes when unsigned); the rule of zero readings alone found no stop in it.
    jitter = np.random.default_rng(5).normal(0.0, 0.02, 400)
    readings = jitter if signed else np.abs(jitter)
    rates = BIAS + EARTH + at_rest_noise(CONFIG.gyro_noise_radps, 200, seed=6)
    decisions = interleaved(StopDetector(CONFIG), rates, readings, 0.05)
    assert not any(decisions[:20])
    assert np.mean(decisions[20:]) > 0.97


@pytest.mark.parametrize('speed_mps', [0.08, 0.3])
def test_an_odometer_reading_a_slow_roll_is_not_still(speed_mps):
    # Steady readings above the mean bound (a creep of a few cm/s or more) are motion.
    rates = BIAS + EARTH + at_rest_noise(CONFIG.gyro_noise_radps, 100, seed=7)
    readings = np.full(200, speed_mps) + np.random.default_rng(8).normal(0.0, 0.01, 200)
    assert not any(interleaved(StopDetector(CONFIG), rates, readings, 0.05))


def test_one_reading_above_the_jitter_bound_ends_the_stillness():
    stops = StopDetector(CONFIG)
    rates = BIAS + EARTH + at_rest_noise(CONFIG.gyro_noise_radps, 100, seed=9)
    readings = np.full(200, 0.01)
    readings[120] = 0.25  # at 6 s: the car sets off
    decisions = interleaved(stops, rates, readings, 0.05)
    assert all(decisions[25:60])
    assert not any(decisions[60:80])  # 2 s of still readings again before a stop


@pytest.mark.parametrize('turn_rate_deg_s', [0.5, -0.5, 1.2])
def test_a_creeping_turn_with_the_odometer_at_zero_is_never_a_stop(turn_rate_deg_s):
    stops = StopDetector(CONFIG)
    stops.observe_odometer(0, 0.0)
    rates = (BIAS + EARTH + turn_rate_deg_s * DEG
             + at_rest_noise(CONFIG.gyro_noise_radps, 150, seed=2))
    assert not any(run(stops, rates))
    assert stops.counts.gyro_mean > 0 and stops.counts.stopped == 0


def test_a_vibrating_gyro_without_gps_is_not_a_stop():
    stops = StopDetector(CONFIG)
    stops.observe_odometer(0, 0.0)
    rates = BIAS + EARTH + at_rest_noise(5.0 * CONFIG.gyro_noise_radps, 100, seed=3)
    assert np.mean(run(stops, rates)[20:]) < 0.05
    assert stops.counts.gyro_spread > stops.counts.stopped


def test_gps_speed_vetoes_a_stop_and_a_low_one_confirms_it_despite_a_bias_offset():
    stops = StopDetector(CONFIG)
    stops.observe_odometer(0, 0.0)
    offset = 0.5 * DEG  # beyond the test of the gyro alone: the bias estimate is off
    rates = BIAS + EARTH + offset + at_rest_noise(CONFIG.gyro_noise_radps, 50, seed=4)
    stops.observe_gnss_speed(0, 1.0)
    assert not any(run(stops, rates[:25]))
    assert stops.counts.gnss_speed > 0
    stops.observe_gnss_speed(round(2.5 * NS), 0.05)
    assert all(run(stops, rates[25:45], start_s=2.5))
    assert not any(run(stops, rates[45:], start_s=4.6))  # that GPS speed is too old


def test_the_at_rest_noise_is_learned_from_stops_gps_confirms():
    true_density = 0.02 * DEG
    stops = StopDetector(CONFIG)  # prior 0.05 deg/s/sqrt(Hz)
    stops.observe_odometer(0, 0.0)
    rates = BIAS + EARTH + at_rest_noise(true_density, 3000, seed=5)
    for k in range(0, 3000, 10):
        stops.observe_gnss_speed(round(k * DT_S * NS), 0.02)
        run(stops, rates[k:k + 10], start_s=k * DT_S)
    assert stops.rest_noise.blocks > 100
    assert stops.rest_noise.density == pytest.approx(true_density, rel=0.1)
    # Without GPS nothing is learned.
    other = StopDetector(CONFIG)
    other.observe_odometer(0, 0.0)
    run(other, rates[:300])
    assert other.rest_noise.blocks == 0
    assert other.rest_noise.density == CONFIG.gyro_noise_radps


def test_rest_noise_starts_from_its_prior_and_weighs_it_like_ten_windows():
    noise = RestNoise(2.0)
    assert noise.density == 2.0
    for _ in range(10):
        noise.learn(variance=1.0, dt_s=1.0)  # a density of 1 each
    assert noise.density ** 2 == pytest.approx(0.5 * (4.0 + 1.0))


def test_held_samples_reach_the_zero_rate_update_one_window_late():
    stops = StopDetector(CONFIG)
    stops.observe_odometer(0, 0.0)
    error = 0.01 * DEG
    rates = np.full(50, BIAS + EARTH + error)
    decisions = run(stops, rates)
    held_s = sum(decisions) * DT_S
    integral, time_s, dt_squared = stops.take_collected()
    assert time_s == pytest.approx(held_s - CONFIG.stop_window_s, abs=1e-9)
    assert integral == pytest.approx(error * time_s)
    assert dt_squared == pytest.approx(time_s * DT_S)
    assert stops.take_collected() is None


def test_a_stop_the_gyro_ends_gives_its_last_window_back_to_the_heading():
    stops = StopDetector(CONFIG)
    stops.observe_odometer(0, 0.0)
    turn = 0.25 * DEG  # slow: the spread test does not see the step at once
    rates = np.concatenate([np.full(40, BIAS + EARTH), np.full(20, BIAS + EARTH + turn)])
    decisions = run(stops, rates)
    ended = decisions.index(False, 30)
    turning_held = sum(1 for k in range(40, ended) if decisions[k])
    assert turning_held > 0  # the window's mean needed a few samples to show the turn
    stops.take_collected()
    rotation, time_s = stops.take_released(BIAS)
    assert time_s == pytest.approx(CONFIG.stop_window_s, abs=DT_S + 1e-9)
    assert rotation == pytest.approx(turning_held * turn * DT_S)
    assert stops.take_stop_record() is None  # GPS did not confirm it


def test_a_stop_the_odometer_ends_takes_its_last_window_for_the_zero_rate_update():
    stops = StopDetector(CONFIG)
    stops.observe_odometer(0, 0.0)
    rates = np.full(50, BIAS + EARTH + 0.02 * DEG)
    decisions = []
    for k in range(0, 49, 7):
        stops.observe_gnss_speed(round(k * DT_S * NS), 0.0)
        decisions += run(stops, rates[k:min(k + 7, 49)], start_s=k * DT_S)
    held_s = sum(decisions) * DT_S
    stops.observe_odometer(5 * NS, 1.5)
    assert not run(stops, rates[49:], start_s=4.9)[0]
    assert stops.take_released(BIAS) == (0.0, 0.0)
    _, time_s, _ = stops.take_collected()
    assert time_s == pytest.approx(held_s)
    record = stops.take_stop_record()
    assert record.duration_s == pytest.approx(held_s)
    assert record.mean_rate_radps == pytest.approx(BIAS + 0.02 * DEG)


@pytest.mark.parametrize('dof', [4, 9, 30, 99])
def test_chi_square_ratio_is_the_quantile_of_its_sigmas(dof):
    quantile = stats.chi2.ppf(stats.norm.cdf(3.0), dof) / dof
    assert chi_square_ratio(dof, 3.0) == pytest.approx(quantile, rel=0.02)
