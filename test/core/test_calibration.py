"""Online self-calibration: the odometer lag, the gyro noise, the GPS noise scale, the engine."""

import json
import math

import numpy as np
import pytest

from riss_kfpci.core.calibration import (
    BIAS_MIN_PAIRS,
    BiasInstability,
    COURSE_BIAS_MARGIN,
    COURSE_MIN_EPOCHS,
    CourseBias,
    DRIVING_NOISE_FACTOR,
    InnovationScale,
    LAG_CHUNK_S,
    LAG_DRIFT_MIN_CHUNKS,
    LAG_MIN_EPOCHS,
    MAX_GNSS_NOISE_SCALE,
    MAX_OFFSET_MPS,
    NIS_MIN_UPDATES,
    NOISE_BOUND_FACTOR,
    NOISE_MIN_BLOCKS,
    OdometerLag,
    OdometerOffset,
    OFFSET_MIN_CELLS,
    OFFSET_SHRINK_SIGMAS,
    OffsetEstimate,
    OnlineCalibration,
    scale_error_after_offset,
)
from riss_kfpci.core.config import DEG, EngineConfig
from riss_kfpci.core.engine import NavigationEngine
from riss_kfpci.core.samples import GnssVelocity
from riss_kfpci.io.bags import read_bag
from riss_kfpci.io.simulator import simulate_drive, SimulationConfig


def speed_profile(t_s: np.ndarray) -> np.ndarray:
    """A car speeding up and slowing down between 4 and 16 m/s."""
    return 10.0 + 6.0 * np.sin(2.0 * np.pi * t_s / 40.0)


def feed_lag(lag: OdometerLag, true_lag_s: float, duration_s: float, seed: int,
             profile=speed_profile, drift_ppm: float = 0.0) -> None:
    """
    1 Hz odometer reporting the speed of true_lag_s earlier, 1 Hz GPS speed, both noisy.

    With ``drift_ppm`` the lag grows by that much of the time (a drifting clock).
    """
    rng = np.random.default_rng(seed)
    for t in np.arange(0.0, duration_s, 1.0):
        lag_s = true_lag_s + 1e-6 * drift_ppm * t
        lag.observe_gnss_speed(t, float(profile(t) + 0.05 * rng.standard_normal()))
        lag.observe_odometer(t, float(profile(t - lag_s) + 0.05 * rng.standard_normal()))


@pytest.mark.parametrize('true_lag_s', [-0.3, 0.0, 0.2, 0.45])
def test_the_odometer_lag_is_found_from_gps_speed(true_lag_s):
    lag = OdometerLag()
    feed_lag(lag, true_lag_s, 600.0, seed=3)
    assert lag.epochs >= LAG_MIN_EPOCHS
    estimate = lag.estimate_s(prior_s=0.0 if true_lag_s else 0.3)
    assert estimate == pytest.approx(true_lag_s, abs=0.03)


def test_no_lag_before_enough_epochs_or_at_constant_speed():
    early = OdometerLag()
    feed_lag(early, 0.2, 60.0, seed=4)
    assert early.estimate_s(0.0) is None
    steady = OdometerLag()
    feed_lag(steady, 0.2, 600.0, seed=4, profile=lambda t: 12.0 + 0.0 * t)
    assert steady.epochs == 0 and steady.estimate_s(0.0) is None


def test_a_clock_that_steps_back_does_not_disturb_the_lag():
    lag = OdometerLag()
    feed_lag(lag, 0.2, 400.0, seed=6)
    looped = OdometerLag()
    feed_lag(looped, 0.2, 200.0, seed=6)
    feed_lag(looped, 0.2, 200.0, seed=7)  # the same clock again from 0 (a bag played twice)
    assert looped.estimate_s(0.0) == pytest.approx(0.2, abs=0.03)
    assert looped.epochs == pytest.approx(lag.epochs, abs=2)


@pytest.mark.parametrize('drift_ppm', [200.0, -150.0])
def test_a_drifting_lag_is_followed(drift_ppm):
    # -0.3 s at the start, 0.72 s later after an hour at +200 ppm: the chunks' line gives
    # the lag now within 0.05 s and the drift within 15 %; the forgetting sums alone lag
    # behind by about half the drive's drift.
    duration_s = 3600.0
    lag = OdometerLag()
    feed_lag(lag, -0.3, duration_s, seed=8, drift_ppm=drift_ppm)
    now_s = -0.3 + 1e-6 * drift_ppm * (duration_s - 1.0)
    assert lag.estimate_s(prior_s=0.0) == pytest.approx(now_s, abs=0.05)
    assert lag.drift_s_per_s == pytest.approx(1e-6 * drift_ppm, rel=0.15)
    assert lag.drift() is not None
    early = OdometerLag()
    feed_lag(early, -0.3, LAG_CHUNK_S * LAG_DRIFT_MIN_CHUNKS, seed=8, drift_ppm=drift_ppm)
    assert early.drift() is None  # not before enough chunks are closed


@pytest.mark.parametrize('seed', range(4))
def test_a_constant_lag_finds_no_drift(seed):
    lag = OdometerLag()
    feed_lag(lag, 0.2, 3600.0, seed=seed)
    assert lag.drift() is None
    assert lag.estimate_s(prior_s=0.0) == pytest.approx(0.2, abs=0.03)
    assert lag.drift_s_per_s == 0.0


def test_a_lag_no_better_than_the_prior_is_not_taken():
    lag = OdometerLag()
    feed_lag(lag, 0.2, 600.0, seed=5)
    assert lag.estimate_s(prior_s=0.2) is None  # the prior is the minimum already


KMH = 1.0 / 3.6


def cruises(seed: int, count: int = 150) -> tuple[np.ndarray, np.ndarray]:
    """1 Hz speeds: cruises of 20 s at random speeds of 3-15 m/s with 1 m/s^2 ramps."""
    rng = np.random.default_rng(seed)
    speeds = [3.0]
    for target in rng.uniform(3.0, 15.0, count):
        ramp = np.linspace(speeds[-1], target, int(abs(target - speeds[-1])) + 2)[1:]
        speeds += list(ramp) + [target] * 20
    return np.arange(len(speeds), dtype=float), np.array(speeds)


def feed_quantized(lag: OdometerLag, quantize, seed: int) -> None:
    """A whole-km/h odometer (no lag) and a GPS speed with 0.1 m/s noise."""
    rng = np.random.default_rng(seed + 100)
    for t, v in zip(*cruises(seed)):
        lag.observe_gnss_speed(t, float(v + 0.1 * rng.standard_normal()))
        lag.observe_odometer(t, float(quantize(v / KMH) * KMH))


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_a_truncating_odometers_offset_is_found_and_a_rounding_one_has_none(seed):
    truncating, rounding = OdometerLag(), OdometerLag()
    feed_quantized(truncating, np.trunc, seed)
    feed_quantized(rounding, np.round, seed)
    found = truncating.offset.estimate()
    assert found is not None and found.cells >= OFFSET_MIN_CELLS and found.significant
    assert found.offset_mps == pytest.approx(KMH / 2, abs=3.0 * found.std_mps)
    assert 0.0 < found.lower_bound_mps < found.offset_mps
    none = rounding.offset.estimate()
    assert none is not None and not none.significant
    assert abs(none.offset_mps) < 3.0 * none.std_mps


def test_no_offset_from_few_cells_nor_from_gps_outliers():
    offset = OdometerOffset()
    for v in np.linspace(5.0, 6.0, 50):  # four cells only
        offset.observe(float(v), float(v + 0.14))
    assert offset.estimate() is None
    outliers = OdometerOffset()
    for v in np.linspace(3.0, 15.0, 500):
        outliers.observe(float(v), float(v))
        outliers.observe(float(v), float(v + 3.0))  # a GPS speed jump: skipped
    assert outliers.estimate() is not None
    assert outliers.estimate().offset_mps == pytest.approx(0.0, abs=1e-9)


def test_the_offset_is_used_at_its_lower_bound_and_dropped_when_no_longer_significant():
    assert OffsetEstimate(0.15, 0.03, 40).lower_bound_mps == pytest.approx(
        0.15 - OFFSET_SHRINK_SIGMAS * 0.03)
    assert OffsetEstimate(-9.0, 0.1, 40).lower_bound_mps == -MAX_OFFSET_MPS
    calibration = OnlineCalibration()
    feed_quantized(calibration.lag, np.trunc, seed=1)
    prior = EngineConfig()
    learned = calibration.decide(prior, prior)
    bound = calibration.lag.offset.estimate().lower_bound_mps
    assert learned is not None and learned.odo_offset_mps == pytest.approx(bound)
    assert calibration.effective(prior).odo_offset_mps == pytest.approx(bound)
    feed_quantized(calibration.lag, np.round, seed=2)  # a wheel change: what it says now
    for seed in range(3, 12):
        if not calibration.lag.offset.estimate().significant:
            break
        feed_quantized(calibration.lag, np.round, seed=seed)
    again = calibration.decide(learned, prior)
    assert again is not None and again.odo_offset_mps == prior.odo_offset_mps
    assert calibration.effective(prior) == prior


def test_an_offset_change_keeps_the_speed_at_the_mean_speed():
    scale = scale_error_after_offset(-0.012, 9.0, 0.0, 0.14)
    assert (1.0 + scale) * (9.0 + 0.14) == pytest.approx((1.0 - 0.012) * 9.0, rel=1e-12)
    assert scale_error_after_offset(scale, 9.0, 0.14, 0.0) == pytest.approx(-0.012, rel=1e-12)
    assert scale_error_after_offset(0.01, math.nan, 0.0, 0.14) == 0.01  # no steady epoch yet


def test_gps_noise_scale_only_grows_and_is_bounded():
    confident = InnovationScale()
    for _ in range(NIS_MIN_UPDATES):
        confident.observe(0.4, 2)  # NIS / m = 0.2: the receiver is pessimistic
    assert confident.variance_scale(1.0) == 1.0
    optimistic = InnovationScale()
    for _ in range(NIS_MIN_UPDATES - 1):
        optimistic.observe(6.0, 2)
    assert optimistic.variance_scale(1.0) == 1.0  # not enough seen yet
    optimistic.observe(6.0, 2)
    assert optimistic.variance_scale(1.0) == pytest.approx(3.0)
    assert optimistic.variance_scale(3.0) == MAX_GNSS_NOISE_SCALE


def test_gyro_noise_from_the_rest_noise_is_bounded_by_the_prior():
    prior = EngineConfig()
    calibration = OnlineCalibration()
    calibration.observe_rest_noise(0.001 * DEG, NOISE_MIN_BLOCKS - 1)
    assert calibration.decide(prior, prior) is None  # too few windows
    calibration.observe_rest_noise(0.01 * DEG, NOISE_MIN_BLOCKS)
    learned = calibration.decide(prior, prior)
    assert learned.gyro_noise_radps == pytest.approx(DRIVING_NOISE_FACTOR * 0.01 * DEG)
    calibration.observe_rest_noise(1e-6, NOISE_MIN_BLOCKS)
    assert calibration.decide(prior, prior).gyro_noise_radps == pytest.approx(
        prior.gyro_noise_radps / NOISE_BOUND_FACTOR)
    assert calibration.effective(prior.replace(max_speed_mps=50.0)).max_speed_mps == 50.0


def gauss_markov_stops(sigma_b: float, tau_s: float, density: float, count: int, seed: int,
                       bias: BiasInstability) -> None:
    """Stops of 10-40 s every 60-200 s on a first-order Gauss-Markov bias, noisy means."""
    rng = np.random.default_rng(seed)
    value, time_s = sigma_b * rng.standard_normal(), 0.0
    for _ in range(count):
        gap_s = rng.uniform(60.0, 200.0)
        time_s += gap_s
        keep = math.exp(-gap_s / tau_s)
        value = keep * value + sigma_b * math.sqrt(1.0 - keep ** 2) * rng.standard_normal()
        length_s = rng.uniform(10.0, 40.0)
        mean = value + density / math.sqrt(length_s) * rng.standard_normal()
        bias.observe_stop(time_s, mean, length_s, density)


@pytest.mark.parametrize('sigma_b_dps, density_dps', [(0.003, 0.005), (0.03, 0.05)])
def test_the_bias_instability_is_found_from_stop_pairs(sigma_b_dps, density_dps):
    """A tactical and a MEMS gyro: their stop means' noise 0.001 and 0.01 deg/s."""
    bias = BiasInstability()
    gauss_markov_stops(sigma_b_dps * DEG, 300.0, density_dps * DEG, 150, seed=8, bias=bias)
    assert bias.estimate_radps(300.0) == pytest.approx(sigma_b_dps * DEG, rel=0.25)


def test_no_bias_instability_before_enough_pairs_and_from_long_stops_only():
    bias = BiasInstability()
    gauss_markov_stops(0.01 * DEG, 300.0, 0.05 * DEG, BIAS_MIN_PAIRS, seed=9, bias=bias)
    assert bias.pairs == BIAS_MIN_PAIRS - 1 and bias.estimate_radps(300.0) is None
    bias.observe_stop(1e6, 0.0, 1.0, 0.05 * DEG)  # a 1 s stop says too little
    assert bias.pairs == BIAS_MIN_PAIRS - 1


def test_the_bias_instability_is_reported_not_applied():
    prior = EngineConfig()
    calibration = OnlineCalibration()
    gauss_markov_stops(0.003 * DEG, 300.0, 0.005 * DEG, 50, seed=10, bias=calibration.bias)
    assert calibration.decide(prior, prior) is None
    assert calibration.learned().gyro_bias_std_radps == pytest.approx(0.003 * DEG, rel=0.4)
    assert calibration.effective(prior).gyro_bias_std_radps == prior.gyro_bias_std_radps


def drive_courses(courses: CourseBias, sigma_b_dps: float, duration_s: float, seed: int,
                  start_s: float = 0.0, turn_dps: float = 0.0, gps_hz: int = 1) -> None:
    """
    A car at 12 m/s, straight with a 90 deg turn every 60 s (or turning at ``turn_dps``).

    10 Hz gyro with a constant bias, a Gauss-Markov bias (300 s) and an ARW of
    0.5 deg/sqrt(h); GPS velocity (0.05 m/s noise, 1 Hz or every gyro sample) of the true
    course.
    """
    rng = np.random.default_rng(seed)
    config = EngineConfig(gyro_noise_radps=0.5 * DEG / 60.0)
    sigma, tau, dt = sigma_b_dps * DEG, 300.0, 0.1
    keep = math.exp(-dt / tau)
    constant, bias, azimuth = 0.2 * DEG, sigma * rng.standard_normal(), 0.0
    for step in range(round(duration_s / dt)):
        t = start_s + step * dt
        true_rate = turn_dps * DEG if turn_dps else (9.0 * DEG if t % 60.0 >= 50.0 else 0.0)
        bias = keep * bias + sigma * math.sqrt(1.0 - keep * keep) * rng.standard_normal()
        noise = config.gyro_noise_radps / math.sqrt(dt) * rng.standard_normal()
        courses.observe_gyro(true_rate + constant + bias + noise, dt)
        azimuth -= true_rate * dt
        if step % (10 // gps_hz) == 10 // gps_hz - 1:
            v_east, v_north = 12.0 * math.sin(azimuth), 12.0 * math.cos(azimuth)
            courses.observe_course(t + dt, v_east + 0.05 * rng.standard_normal(),
                                   v_north + 0.05 * rng.standard_normal(), 0.05, config)


@pytest.mark.parametrize('sigma_b_dps', [0.01, 0.03, 0.06])
def test_the_course_bias_std_of_a_mems_gyro_is_found_and_not_tightened(sigma_b_dps):
    courses = CourseBias()
    drive_courses(courses, sigma_b_dps, 2400.0, seed=12)
    assert courses.estimate_radps() == pytest.approx(sigma_b_dps * DEG, rel=0.5)
    bound = courses.upper_bound_radps()
    assert bound is not None and courses.estimate_radps() < bound < 2.5 * sigma_b_dps * DEG
    assert courses.tightened_radps(sigma_b_dps * DEG) is None  # a prior at the truth stays


def test_a_tactical_gyros_courses_bound_its_bias_and_tighten_the_mems_prior():
    """1 deg/h: the courses cannot resolve it, their 95 % bound is a few deg/h."""
    courses = CourseBias()
    drive_courses(courses, 1.0 / 3600.0, 2400.0, seed=13)
    bound = courses.upper_bound_radps()
    assert bound is not None and 1.0 / 3600.0 * DEG < bound < 0.005 * DEG
    prior = EngineConfig().gyro_bias_std_radps
    assert courses.tightened_radps(prior) == pytest.approx(COURSE_BIAS_MARGIN * bound)


def test_a_fast_receiver_gives_one_course_a_second():
    once, fast = CourseBias(), CourseBias()
    drive_courses(once, 1.0 / 3600.0, 1200.0, seed=17)
    drive_courses(fast, 1.0 / 3600.0, 1200.0, seed=17, gps_hz=10)
    assert fast.epochs == pytest.approx(once.epochs, abs=5)
    assert fast.upper_bound_radps() == pytest.approx(once.upper_bound_radps(), rel=0.3)


def test_no_course_bias_before_enough_courses_nor_from_turns_and_a_step_back_restarts():
    courses = CourseBias()
    drive_courses(courses, 0.03, 500.0, seed=14)  # 500 epochs, but under 600 s
    assert courses.epochs >= COURSE_MIN_EPOCHS and courses.estimate_radps() is None
    turning = CourseBias()
    drive_courses(turning, 0.03, 900.0, seed=15, turn_dps=10.0)
    assert turning.epochs == 0  # a course 10 deg/s into a turn is not the heading
    drive_courses(courses, 0.03, 100.0, seed=16, start_s=-1000.0)
    assert courses.epochs < 100


def test_the_course_bias_is_applied_to_tighten_only_and_saved():
    prior = EngineConfig()
    calibration = OnlineCalibration()
    drive_courses(calibration.courses, 1.0 / 3600.0, 2400.0, seed=13)
    learned = calibration.decide(prior, prior)
    assert learned is not None and learned.gyro_bias_std_radps < prior.gyro_bias_std_radps / 3
    assert calibration.effective(prior) == learned
    again = OnlineCalibration()
    again.restore(json.loads(json.dumps(calibration.state())))
    assert again.effective(prior).gyro_bias_std_radps == learned.gyro_bias_std_radps
    # A smaller prior than the courses' bound is kept.
    small = prior.replace(gyro_bias_std_radps=learned.gyro_bias_std_radps / 2)
    assert again.effective(small) == small
    mems = OnlineCalibration()
    drive_courses(mems.courses, 0.03, 2400.0, seed=12)
    assert mems.decide(prior, prior) is None and mems.learned().course_bias_std_radps


def test_the_engine_tightens_the_bias_model_of_a_tactical_gyro_only():
    """Simulated drives: a tactical gyro's bias std tightened, a MEMS gyro's prior kept."""
    stds = {}
    for grade in ('tactical', 'mems'):
        drive = simulate_drive(seed=21, duration_s=1800.0,
                               config=SimulationConfig(gyro_profile=grade))
        engine = run_engine(drive.samples(), EngineConfig())
        stds[grade] = engine.config.gyro_bias_std_radps
        assert engine.status().learned.course_epochs > COURSE_MIN_EPOCHS
    prior = EngineConfig().gyro_bias_std_radps
    assert stds['tactical'] < prior / 3 and stds['mems'] == prior


@pytest.mark.parametrize('truncate', [True, False])
def test_the_engine_learns_the_offset_of_a_truncating_odometer_only(truncate):
    """Simulated MEMS drives: OBD truncating whole km/h (0.14 m/s low) or rounding them."""
    drive = simulate_drive(seed=21, duration_s=1800.0, config=SimulationConfig(
        gyro_profile='mems', odo_truncate=truncate))
    engine = run_engine(drive.samples(), EngineConfig())
    estimate = engine.status().learned.odo_offset_estimate
    assert estimate is not None
    if truncate:
        assert 0.05 < engine.config.odo_offset_mps < KMH / 2
        assert estimate.offset_mps == pytest.approx(KMH / 2, abs=3.0 * estimate.std_mps)
    else:
        assert engine.config.odo_offset_mps == 0.0 and not estimate.significant


def test_a_saved_state_restores_and_a_bad_one_is_refused():
    calibration = OnlineCalibration()
    calibration.observe_rest_noise(0.01 * DEG, NOISE_MIN_BLOCKS)
    feed_quantized(calibration.lag, np.trunc, seed=1)
    calibration.decide(EngineConfig(), EngineConfig())
    again = OnlineCalibration()
    again.restore(json.loads(json.dumps(calibration.state())))
    assert again.effective(EngineConfig()) == calibration.effective(EngineConfig())
    assert again.effective(EngineConfig()).odo_offset_mps > 0.0
    for bad in ({}, {'version': 1, 'odo_lag_s': 7.0}, {'version': 1, 'odo_offset_mps': 1.0},
                {'version': 1, 'gnss_position_variance_scale': 0.5}):
        with pytest.raises(ValueError):
            OnlineCalibration().restore(bad)


@pytest.fixture(scope='module')
def embedded_samples():
    return read_bag('bags/sim_urban').samples


def run_engine(samples, config: EngineConfig) -> NavigationEngine:
    engine = NavigationEngine(config)
    for sample in sorted(samples, key=lambda s: s.stamp_ns):
        engine.process(sample)
    return engine


def test_the_engine_learns_the_embedded_drives_odometer_lag(embedded_samples, tmp_path):
    engine = run_engine(embedded_samples, EngineConfig())
    learned = engine.status().learned
    assert learned.odo_lag_s == pytest.approx(0.2, abs=0.03)  # bags/README.md: 0.2 s lag
    assert engine.config.odo_lag_s == pytest.approx(learned.odo_lag_s, abs=0.05)
    assert engine.prior_config.odo_lag_s == 0.0
    assert math.isfinite(learned.gnss_position_nis) and math.isfinite(learned.gnss_velocity_nis)
    assert engine.status().stop_decisions['stopped'] > 0
    # A runtime change of an unrelated parameter keeps what was learned.
    engine.reconfigure(engine.prior_config.replace(max_speed_mps=60.0))
    assert engine.config.odo_lag_s == pytest.approx(learned.odo_lag_s, abs=0.05)
    # Saved and loaded into a new engine, it is in use at once.
    path = tmp_path / 'calibration.json'
    engine.save_calibration(path)
    fresh = NavigationEngine(EngineConfig())
    fresh.load_calibration(path)
    assert fresh.config.odo_lag_s == pytest.approx(learned.odo_lag_s)
    path.write_text('{"version": 1, "odo_lag_s": "soon"}')
    with pytest.raises(ValueError, match='odo_lag_s'):
        fresh.load_calibration(path)


def test_without_gps_velocity_the_lag_comes_from_pairs_of_fixes(embedded_samples):
    engine = run_engine([s for s in embedded_samples if not isinstance(s, GnssVelocity)],
                        EngineConfig())
    assert engine.status().gnss_velocity_source == 'fixes'
    assert engine.status().learned.odo_lag_s == pytest.approx(0.2, abs=0.04)


def test_without_self_calibration_the_configuration_stays(embedded_samples):
    engine = run_engine(embedded_samples, EngineConfig(self_calibration=False))
    assert engine.config == engine.prior_config == EngineConfig(self_calibration=False)
    assert engine.status().learned.odo_lag_s is None


def test_learn_odo_lag_alone_learns_the_lag_and_keeps_the_rest(embedded_samples):
    prior = EngineConfig(self_calibration=False, learn_odo_lag=True)
    engine = run_engine(embedded_samples, prior)
    assert engine.config.odo_lag_s == pytest.approx(0.2, abs=0.05)  # bags/README.md: 0.2 s
    assert engine.config == prior.replace(odo_lag_s=engine.config.odo_lag_s)
    assert engine.calibration.position_scale == engine.calibration.velocity_scale == 1.0


def test_a_drifting_odometer_clock_is_followed_by_the_engine():
    # A simulated MEMS drive whose odometer clock runs 300 ppm slow against the GPS: the lag
    # goes 0.2 s -> -0.34 s over the 30 min; the engine's lag at the end is near the drive's.
    drift_ppm = -300.0
    drive = simulate_drive(seed=12, duration_s=1800.0, config=SimulationConfig(
        gyro_profile='mems', odo_clock_drift_ppm=drift_ppm))
    engine = run_engine(drive.samples(), EngineConfig())
    learned = engine.status().learned
    assert learned.lag_drift_ppm == pytest.approx(drift_ppm, rel=0.3)
    assert engine.config.odo_lag_s == pytest.approx(0.2 + 1e-6 * drift_ppm * 1800.0, abs=0.08)
