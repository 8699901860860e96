"""Allan deviation and the noise fits against closed forms (seeded)."""

import math

import numpy as np
import pytest

from riss_kfpci.core.allan import (
    allan_deviation,
    AllanCurve,
    AllanError,
    bias_drift,
    cluster_sizes,
    fit_noise,
    FLICKER_FLOOR,
)

DT_S = 0.1


def _within(curve, expected, sigmas=4.0):
    """Every point of the curve within ``sigmas`` of its relative error from ``expected``."""
    return np.all(np.abs(curve.adev / expected - 1.0) <= sigmas * curve.relative_error)


def test_white_noise_adev_is_n_over_sqrt_tau():
    density = 0.002  # rad/sqrt(s)
    rng = np.random.default_rng(1)
    rate = density / math.sqrt(DT_S) * rng.standard_normal(200_000)
    curve = allan_deviation([rate], DT_S)
    assert _within(curve, density / np.sqrt(curve.tau_s))
    fit = fit_noise(curve)
    assert fit.white_radps == pytest.approx(density, rel=0.01)
    assert fit.flicker_radps < 0.05 * density and fit.random_walk < 0.01 * density


def test_segments_pool_like_one_series():
    density = 0.001
    rng = np.random.default_rng(2)
    segments = [density / math.sqrt(DT_S) * rng.standard_normal(n)
                for n in rng.integers(100, 600, 200)]
    curve = allan_deviation(segments, DT_S)
    assert curve.tau_s.max() <= max(len(s) for s in segments) // 2 * DT_S + 1e-9
    assert _within(curve, density / np.sqrt(curve.tau_s))
    assert fit_noise(curve).white_radps == pytest.approx(density, rel=0.02)


def test_random_walk_has_the_plus_half_slope():
    walk = 1e-5  # rad/s^2/sqrt(Hz)
    rng = np.random.default_rng(3)
    segments = [np.cumsum(walk * math.sqrt(DT_S) * rng.standard_normal(20_000))
                for _ in range(50)]
    curve = allan_deviation(segments, DT_S, np.array([30, 100, 300, 1000, 2000]))
    assert _within(curve, walk * np.sqrt(curve.tau_s / 3.0))
    slope = np.polyfit(np.log(curve.tau_s), np.log(curve.adev), 1)[0]
    assert slope == pytest.approx(0.5, abs=0.05)
    assert fit_noise(curve).random_walk == pytest.approx(walk, rel=0.1)


def test_fit_reads_the_floor_as_bias_instability():
    white, instability = 0.001, 2e-5
    tau = np.geomspace(0.1, 1000.0, 31)
    curve = AllanCurve(tau, np.sqrt(white ** 2 / tau + (FLICKER_FLOOR * instability) ** 2),
                       np.full(tau.size, 1000.0))
    fit = fit_noise(curve)
    assert fit.white_radps == pytest.approx(white, rel=1e-6)
    assert fit.flicker_radps == pytest.approx(instability, rel=1e-6)
    assert fit.random_walk == pytest.approx(0.0, abs=1e-12)
    assert fit.tau_min_s == tau[-1]
    # The minimum / 0.664 bounds B from above while white noise still shows.
    assert instability < fit.instability_bound_radps
    assert np.allclose(fit.adev(tau), curve.adev)


def test_cluster_sizes_and_errors():
    sizes = cluster_sizes(1000)
    assert sizes[0] == 1 and sizes[-1] == 500 and np.all(np.diff(sizes) > 0)
    with pytest.raises(AllanError):
        cluster_sizes(1)
    with pytest.raises(AllanError):
        allan_deviation([np.zeros(1)], DT_S)
    with pytest.raises(AllanError):
        bias_drift(np.array([0.0, 10.0]), np.zeros(2), np.zeros(2))


def test_bias_drift_recovers_a_gauss_markov_bias():
    sigma, corr_time = 3e-4, 300.0
    rng = np.random.default_rng(5)
    estimates = []
    for _ in range(20):
        t = np.sort(rng.uniform(0.0, 3600.0, 40))
        bias = np.empty(t.size)
        bias[0] = sigma * rng.standard_normal()
        for k in range(1, t.size):
            phi = math.exp(-(t[k] - t[k - 1]) / corr_time)
            bias[k] = phi * bias[k - 1] + sigma * math.sqrt(1.0 - phi ** 2) * rng.standard_normal()
        noise = np.full(t.size, (0.2 * sigma) ** 2)
        means = bias + np.sqrt(noise) * rng.standard_normal(t.size)
        estimates.append(bias_drift(t, means, noise))
    stds = np.array([e.std_radps for e in estimates])
    times = np.array([e.corr_time_s for e in estimates])
    assert np.median(stds) == pytest.approx(sigma, rel=0.25)
    assert corr_time / 3.0 < np.median(times) < 3.0 * corr_time


def test_bias_drift_of_a_random_walk_gives_its_rate():
    rate = 2e-10  # (rad/s)^2/s: the bias wanders as a random walk, no correlation time
    rng = np.random.default_rng(6)
    rates = []
    for _ in range(20):
        t = np.sort(rng.uniform(0.0, 3600.0, 40))
        steps = np.sqrt(rate * np.diff(t, prepend=0.0)) * rng.standard_normal(t.size)
        # Correlation times far beyond the span: g = dt / T, D = q dt, a linear drift.
        drift = bias_drift(t, np.cumsum(steps), np.full(t.size, 1e-12), np.array([1e6, 1e7]))
        rates.append(drift.rate)
    assert np.median(rates) == pytest.approx(rate, rel=0.3)


def test_bias_drift_of_a_ramp_is_at_the_top_of_the_grid():
    t = np.linspace(0.0, 3600.0, 30)
    drift = bias_drift(t, 1e-7 * t, np.zeros(t.size))
    assert drift.corr_time_at_top and not drift.corr_time_resolved
