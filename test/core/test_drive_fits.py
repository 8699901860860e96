"""The calibrate tool's drive fits against synthetic signals of known lag, scale and noise."""

import math

import numpy as np
import pytest

from riss_kfpci.core.drive_fits import (
    at_rest_mask,
    lag_drift,
    odometer_lag,
    position_noise,
    robust_std,
    stationary_segments,
)

DT_S = 0.1


def test_odometer_lag_and_scale_of_a_late_high_odometer():
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 600.0, 1.0)
    speed = lambda s: 10.0 + 5.0 * np.sin(2.0 * math.pi * s / 37.0)  # noqa: E731
    odo = 1.02 * speed(t - 0.3)  # 0.3 s late, reads 2 % high
    gps = speed(t) + 0.05 * rng.standard_normal(t.size)
    fit = odometer_lag(t, odo, t, gps, max_gap_s=1.5)
    assert fit.lag_s == pytest.approx(0.3, abs=0.03)
    assert fit.odometer_error == pytest.approx(0.02, abs=0.002)
    assert fit.epochs > 500 and np.argmin(fit.cost) == np.argmin(np.abs(fit.grid_s - 0.3))


def test_the_offset_of_an_odometer_that_truncates_whole_km_per_h():
    """Cruises at 150 random speeds: the engine's estimator over the whole drive."""
    rng = np.random.default_rng(2)
    speed = [3.0]
    for target in rng.uniform(3.0, 15.0, 150):
        speed += list(np.linspace(speed[-1], target, int(abs(target - speed[-1])) + 2)[1:])
        speed += [target] * 20
    speed = np.array(speed)
    t = np.arange(float(speed.size))
    kmh = 1.0 / 3.6
    truncated = np.floor(1.01 * speed / kmh) * kmh  # 1 % high, then whole km/h truncated
    gps = speed + 0.05 * rng.standard_normal(t.size)
    fit = odometer_lag(t, truncated, t, gps, max_gap_s=1.5)
    offset = fit.offset
    assert offset is not None and offset.significant and offset.cells >= 20
    assert offset.offset_mps == pytest.approx(0.5 * kmh / 1.01, abs=3.0 * offset.std_mps)
    assert offset.std_mps < 0.03
    assert fit.odometer_error == pytest.approx(0.01 - 0.5 * kmh / 9.0, abs=0.01)
    rounded = odometer_lag(t, np.round(1.01 * speed / kmh) * kmh, t, gps, max_gap_s=1.5).offset
    assert rounded is not None and not rounded.significant


def test_odometer_lag_needs_moving_epochs():
    t = np.arange(0.0, 100.0)
    assert odometer_lag(t, np.zeros(t.size), t, np.full(t.size, 1.0), 1.5) is None


def test_an_odometer_reading_zero_while_gps_moves_has_no_lag_or_scale():
    """Stuck at zero: no fit (it divided by zero and ended riss_kfpci_calibrate)."""
    t = np.arange(0.0, 600.0)
    assert odometer_lag(t, np.zeros(t.size), t + 0.5, np.full(t.size, 10.0), 2.0) is None


def test_position_noise_of_white_and_correlated_errors():
    rng = np.random.default_rng(2)
    n, white, correlated, corr_time = 4000, 0.3, 1.2, 30.0
    t = np.arange(float(n))
    phi = math.exp(-1.0 / corr_time)
    errors = np.zeros((n, 2))
    errors[0] = correlated * rng.standard_normal(2)
    for k in range(1, n):
        errors[k] = phi * errors[k - 1] + correlated * math.sqrt(1 - phi ** 2) \
            * rng.standard_normal(2)
    errors += white * rng.standard_normal((n, 2))
    east_true = 8.0 * t
    velocity = np.full(n, 8.0) + 0.05 * rng.standard_normal(n)
    fit = position_noise(t, east_true + errors[:, 0], errors[:, 1], velocity,
                         0.05 * rng.standard_normal(n), 0.05, 1.5)
    # s(T)^2 = white^2 + correlated^2 (1 - exp(-T / corr_time)): what is not common to both ends.
    for baseline, std in zip(fit.baselines_s, fit.std_m):
        expected = math.sqrt(white ** 2 + correlated ** 2 * (1.0 - phi ** baseline))
        assert std == pytest.approx(expected, rel=0.15)
    assert fit.white_m == fit.std_m[0] and fit.total_m == max(fit.std_m)


def test_position_noise_baselines_do_not_span_gaps():
    t = np.concatenate([np.arange(0.0, 30.0), np.arange(100.0, 130.0)])
    zeros = np.zeros(t.size)
    fit = position_noise(t, zeros, zeros, zeros, zeros, 0.0, 1.5)
    assert fit.baselines_s == (1.0, 2.0, 5.0, 10.0, 20.0)  # no 30 s baseline inside a piece
    assert all(p <= 2 * (30 - b) for p, b in zip(fit.pairs, fit.baselines_s))


def test_at_rest_needs_zero_odometer_and_low_gps_speed_on_both_sides():
    gyro_t = np.arange(0.0, 20.0, DT_S)
    odo_t = np.arange(0.0, 21.0)
    odo = np.where((odo_t >= 5) & (odo_t <= 15), 0.0, 3.0)
    gps_speed = np.where(odo_t >= 12, 0.5, 0.05)
    mask = at_rest_mask(gyro_t, odo_t, np.abs(odo) <= 0.01, odo_t, gps_speed, 0.3, 2.0)
    rest = gyro_t[mask]
    assert rest.min() == pytest.approx(5.0) and rest.max() == pytest.approx(11.0)
    no_gps = at_rest_mask(gyro_t, odo_t, np.abs(odo) <= 0.01, None, None, 0.3, 2.0)
    assert gyro_t[no_gps].max() == pytest.approx(15.0)


def test_stationary_segments_cut_out_a_creeping_turn():
    rng = np.random.default_rng(3)
    n = 600
    gyro_t = np.arange(n) * DT_S
    rate = 0.01 + 0.002 * rng.standard_normal(n)
    rate[300:350] += 0.015  # a creep at 0.9 deg/s for 5 s inside the stretch at rest
    segments = stationary_segments(gyro_t, rate, np.ones(n, dtype=bool), DT_S, 5.0)
    # 1 s trimmed at both ends, the creep's 1 s blocks cut out.
    assert segments == [(10, 300), (350, 590)]


def test_robust_std_ignores_outliers():
    rng = np.random.default_rng(4)
    values = rng.standard_normal(10_000)
    values[:200] = 50.0
    assert robust_std(values) == pytest.approx(1.0, rel=0.06)


def test_the_lag_of_an_odometer_whose_clock_drifts():
    """-0.5 s at the start, 0 at the end of an hour (139 ppm): each window finds its own lag."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 3600.0, 1.0)
    speed = lambda s: 10.0 + 5.0 * np.sin(2.0 * math.pi * s / 37.0)  # noqa: E731
    lag = -0.5 + 0.5 * t / 3600.0
    gps = speed(t) + 0.05 * rng.standard_normal(t.size)
    windows = lag_drift(t, speed(t - lag), t, gps, max_gap_s=1.5)
    assert len(windows) == 4
    for window in windows:
        middle = 0.5 * (window.start_s + window.end_s)
        assert window.lag_s == pytest.approx(-0.5 + 0.5 * middle / 3600.0, abs=0.03)
    steady = lag_drift(t, speed(t - 0.2), t, gps, max_gap_s=1.5)
    assert all(w.lag_s == pytest.approx(0.2, abs=0.03) for w in steady)
    assert lag_drift(t[:100], speed(t[:100]), t[:100], gps[:100], max_gap_s=1.5) == ()
