"""Tests of the gyro error profiles: each term's statistics or closed form, determinism."""

import math

import numpy as np
import pytest

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.io.gyro_errors import (
    apply_gyro_errors,
    DEG,
    ERROR_TERMS,
    gyro_error_components,
    GYRO_SPECS,
    sample_intervals_s,
)

SPEC = GYRO_SPECS['adi']
DT_S = 0.1


def allan_deviation(rate: np.ndarray, dt_s: float, tau_s: float) -> float:
    """Non-overlapping Allan deviation of a rate series at averaging time ``tau_s``."""
    m = int(round(tau_s / dt_s))
    means = rate[:rate.size // m * m].reshape(-1, m).mean(axis=1)
    return math.sqrt(0.5 * np.mean(np.diff(means) ** 2))


@pytest.fixture(scope='module')
def long_run():
    """Eleven hours at 10 Hz of a car turning back and forth, errors of seed 11."""
    t = np.arange(400_000) * DT_S
    rate = 0.3 * np.sin(2 * math.pi * t / 60.0)
    return t, rate, gyro_error_components(t, rate, 'adi', seed=11)


def test_none_adds_nothing():
    t = np.arange(100) * DT_S
    rate = np.linspace(-1.0, 1.0, 100)
    assert np.array_equal(apply_gyro_errors(t, rate, 'none', 3), rate)
    assert np.all(gyro_error_components(t, rate, 'none', 3).total_radps == 0.0)


def test_apply_is_rate_plus_all_components():
    t = np.arange(1000) * DT_S
    rate = np.full(1000, 0.2)
    parts = gyro_error_components(t, rate, 'adi', 5)
    assert np.array_equal(apply_gyro_errors(t, rate, 'adi', 5), rate + parts.total_radps)


def test_a_subset_of_terms_keeps_the_same_realization_of_each():
    t = np.arange(1000) * DT_S
    rate = 0.3 * np.sin(t)
    parts = gyro_error_components(t, rate, 'adi', 5)
    only_noise = apply_gyro_errors(t, rate, 'adi', 5, ('white_noise',))
    assert np.array_equal(only_noise, rate + parts.white_noise_radps)
    without_noise = apply_gyro_errors(t, rate, 'adi', 5,
                                      [term for term in ERROR_TERMS if term != 'white_noise'])
    np.testing.assert_allclose(only_noise + without_noise - rate,
                               rate + parts.total_radps, atol=1e-15)
    assert np.array_equal(apply_gyro_errors(t, rate, 'adi', 5, ()), rate)
    with pytest.raises(ValueError, match='unknown gyro error terms'):
        apply_gyro_errors(t, rate, 'adi', 5, ('temperature',))


def test_deterministic_by_seed():
    t = np.arange(2000) * DT_S
    rate = np.zeros(2000)
    first = apply_gyro_errors(t, rate, 'adi', 9)
    assert np.array_equal(first, apply_gyro_errors(t, rate, 'adi', 9))
    assert not np.array_equal(first, apply_gyro_errors(t, rate, 'adi', 10))


def test_constant_bias_within_spec_but_never_negligible():
    t = np.arange(10) * DT_S
    biases = np.array([gyro_error_components(t, np.zeros(10), 'adi', s).constant_bias_radps
                       for s in range(200)])
    assert np.all(np.abs(biases) <= 0.5 * DEG)
    assert np.all(np.abs(biases) >= 0.25 * DEG)
    assert 60 < np.count_nonzero(biases > 0) < 140


def test_scale_factor_and_nonlinearity_closed_form(long_run):
    _, rate, parts = long_run
    assert abs(parts.scale_factor) <= 0.001
    np.testing.assert_allclose(parts.scale_error_radps, parts.scale_factor * rate, rtol=1e-12)
    np.testing.assert_allclose(parts.nonlinear_error_radps,
                               parts.nonlinearity_per_radps * rate ** 2, rtol=1e-12)
    at_full_scale = abs(parts.nonlinearity_per_radps) * SPEC.full_scale_radps ** 2
    assert at_full_scale == pytest.approx(0.001 * SPEC.full_scale_radps)


def test_angle_random_walk(long_run):
    _, _, parts = long_run
    white = parts.white_noise_radps
    n_deg_per_sqrt_h = 3.0
    for tau_s in (1.0, 10.0):
        expected = n_deg_per_sqrt_h * DEG / 60.0 / math.sqrt(tau_s)  # N / sqrt(tau)
        assert allan_deviation(white, DT_S, tau_s) == pytest.approx(expected, rel=0.05)
    angle_after_1h = white[:36_000 * 11].reshape(11, 36_000).sum(axis=1) * DT_S
    assert np.std(angle_after_1h) / DEG == pytest.approx(n_deg_per_sqrt_h, rel=0.6)


def test_bias_instability_is_gauss_markov_with_spec_std_and_time(long_run):
    _, _, parts = long_run
    gm = parts.bias_instability_radps
    assert np.std(gm) / (DEG / 3600.0) == pytest.approx(40.0, rel=0.15)
    lag = int(SPEC.bias_corr_time_s / DT_S)
    correlation = np.corrcoef(gm[:-lag], gm[lag:])[0, 1]
    assert correlation == pytest.approx(math.exp(-1.0), abs=0.1)


def test_bias_instability_statistics_over_seeds():
    t = np.arange(2000) * DT_S
    starts = np.array([gyro_error_components(t, np.zeros(2000), 'adi', s)
                       .bias_instability_radps[0] for s in range(300)])
    assert np.std(starts) / (DEG / 3600.0) == pytest.approx(40.0, rel=0.15)  # stationary start


def test_thermal_drift_closed_form(long_run):
    t, _, parts = long_run
    warmup = parts.parameters['warmup_amplitude_radps']
    phase = parts.parameters['thermal_phase_rad']
    assert abs(warmup) == pytest.approx(0.15 * DEG)
    expected = (warmup * np.exp(-t / 600.0)
                + 0.03 * DEG * np.sin(2 * math.pi * t / 1800.0 + phase))
    np.testing.assert_allclose(parts.thermal_drift_radps, expected, rtol=0, atol=1e-15)
    assert parts.thermal_drift_radps[0] == pytest.approx(warmup + 0.03 * DEG * math.sin(phase))


def test_irregular_stamps_scale_the_white_noise():
    rng = np.random.default_rng(0)
    dt = np.where(rng.random(200_000) < 0.5, 0.05, 0.2)
    t = np.cumsum(dt)
    parts = gyro_error_components(t, np.zeros(t.size), 'adi', 1)
    interval = sample_intervals_s(t)
    normalized = parts.white_noise_radps * np.sqrt(interval) / (3.0 * DEG / 60.0)
    for value in (0.05, 0.2):
        chosen = np.isclose(interval, value)
        assert np.count_nonzero(chosen) > 90_000
        assert np.std(normalized[chosen]) == pytest.approx(1.0, rel=0.02)


def test_bad_inputs_raise():
    t = np.arange(10) * DT_S
    with pytest.raises(ValueError, match='unknown gyro error profile'):
        apply_gyro_errors(t, np.zeros(10), 'crossbow', 0)
    with pytest.raises(ValueError, match='strictly increasing'):
        apply_gyro_errors(t[::-1], np.zeros(10), 'adi', 0)
    with pytest.raises(ValueError, match='9 rates for 10 stamps'):
        apply_gyro_errors(t, np.zeros(9), 'adi', 0)


@pytest.mark.parametrize('profile', ['tactical', 'mems', 'automotive'])
def test_each_grade_has_its_bias_and_angle_random_walk(profile):
    spec = GYRO_SPECS[profile]
    t = np.arange(200_000) * DT_S
    parts = gyro_error_components(t, np.zeros(t.size), profile, seed=4)
    assert spec.bias_min_fraction * spec.bias_bound_radps <= abs(parts.constant_bias_radps)
    assert abs(parts.constant_bias_radps) <= spec.bias_bound_radps
    # white noise: Allan deviation N / sqrt(tau) at tau = 1 s
    assert allan_deviation(parts.white_noise_radps, DT_S, 1.0) == pytest.approx(
        spec.arw_rad_per_sqrt_s, rel=0.05)
    assert np.std(parts.bias_instability_radps) == pytest.approx(spec.bias_instability_radps,
                                                                 rel=0.3)


def test_g_sensitivity_follows_the_specific_force_within_its_bound():
    t = np.arange(1000) * DT_S
    forward = np.sin(t)
    lateral = np.cos(0.3 * t)
    parts = gyro_error_components(t, np.zeros(t.size), 'mems', 6, forward, lateral)
    g_forward = parts.parameters['g_forward_radps_per_mps2']
    g_lateral = parts.parameters['g_lateral_radps_per_mps2']
    bound = GYRO_SPECS['mems'].g_sensitivity_radps_per_mps2
    assert 0.0 < max(abs(g_forward), abs(g_lateral)) <= bound
    np.testing.assert_allclose(parts.g_sensitivity_radps,
                               g_forward * forward + g_lateral * lateral)
    same_seed_without = gyro_error_components(t, np.zeros(t.size), 'mems', 6)
    assert np.all(same_seed_without.g_sensitivity_radps == 0.0)
    np.testing.assert_array_equal(same_seed_without.white_noise_radps, parts.white_noise_radps)
    assert np.all(gyro_error_components(t, np.zeros(t.size), 'adi', 6, forward,
                                        lateral).g_sensitivity_radps == 0.0)


def test_engine_parameters_are_the_grade_s_noise_figures():
    for spec in GYRO_SPECS.values():
        config = EngineConfig(**spec.engine_parameters())
        assert config.gyro_noise_radps == spec.arw_rad_per_sqrt_s
        assert config.gyro_bias_std_radps == spec.bias_instability_radps
