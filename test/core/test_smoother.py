"""Tests of the fixed-interval heading-error smoother (core/smoother.py)."""

import math

import numpy as np
import pytest

from riss_kfpci.core.smoother import (
    course_std_rad,
    smooth_heading_error,
    SmootherNoise,
    TURN_ERROR_FRACTION,
)

NOISE = SmootherNoise(arw_rad_per_sqrt_s=math.radians(0.05), bias_std_radps=math.radians(0.03),
                      bias_corr_time_s=300.0, turn_error_fraction=0.01)


def batch_posterior_mean(heading_time_s, duration_s, turn_rad, z_rad, z_std_rad, noise):
    """E[e | z] of the same linear-Gaussian model, from its normal equations (all at once)."""
    n = len(z_rad)
    dim = 2 * n
    information = np.zeros((dim, dim))
    vector = np.zeros(dim)
    prior = np.diag([noise.initial_error_std_rad ** 2, noise.bias_std_radps ** 2])
    information[:2, :2] += np.linalg.inv(prior)
    for k in range(1, n):
        t = heading_time_s[k]
        phi = math.exp(-duration_s[k] / noise.bias_corr_time_s)
        q = np.diag([noise.arw_rad_per_sqrt_s ** 2 * t + (noise.turn_error_fraction
                                                           * turn_rad[k]) ** 2,
                     noise.bias_std_radps ** 2 * (1.0 - phi * phi)])
        # residual x_k - F x_(k-1) = A x with A over (x_(k-1), x_k)
        a = np.zeros((2, dim))
        a[:, 2 * k - 2:2 * k] = -np.array([[1.0, t], [0.0, phi]])
        a[:, 2 * k:2 * k + 2] = np.eye(2)
        information += a.T @ np.linalg.inv(q) @ a
    for k in range(n):
        if not math.isnan(z_rad[k]):
            information[2 * k, 2 * k] += 1.0 / z_std_rad[k] ** 2
            vector[2 * k] += z_rad[k] / z_std_rad[k] ** 2
    return np.linalg.solve(information, vector)[0::2]


def drive_epochs(rng, n):
    """Epochs of about 1 s, stops (the heading held most of the epoch), turns, some no course."""
    duration = rng.uniform(0.9, 1.1, n)
    heading_time = np.where(rng.random(n) < 0.1, 0.05, duration)
    turn = np.where(rng.random(n) < 0.2, rng.normal(0.0, 0.3, n), 0.0)
    z_std = rng.uniform(0.003, 0.02, n)
    return heading_time, duration, turn, z_std


def test_equals_the_batch_posterior_mean_of_its_model():
    rng = np.random.default_rng(1)
    n = 80
    heading_time, duration, turn, z_std = drive_epochs(rng, n)
    z = np.cumsum(rng.normal(0.0, 0.002, n)) + rng.normal(0.0, 1.0, n) * z_std
    z[rng.random(n) < 0.3] = math.nan
    smoothed, _ = smooth_heading_error(heading_time, duration, turn, z, z_std, NOISE)
    expected = batch_posterior_mean(heading_time, duration, turn, z, z_std, NOISE)
    np.testing.assert_allclose(smoothed, expected, rtol=0.0, atol=1e-9)


def test_a_turn_error_is_placed_at_the_turn():
    # A 0.5 deg heading error made in one turn, courses with 0.5 deg of noise: the smoothed
    # error steps there, within a few epochs, and stays.
    rng = np.random.default_rng(2)
    n = 400
    duration = np.ones(n)
    turn = np.zeros(n)
    turn[200] = math.radians(90.0)
    truth = np.where(np.arange(n) >= 200, math.radians(0.5), 0.0) + math.radians(1.0)
    z_std = np.full(n, math.radians(0.5))
    z = truth + rng.normal(0.0, 1.0, n) * z_std
    smoothed, _ = smooth_heading_error(duration, duration, turn, z, z_std, NOISE)
    steps = np.diff(smoothed)
    assert np.sum(steps[195:205]) == pytest.approx(math.radians(0.5), abs=math.radians(0.12))
    assert np.max(np.abs(smoothed - truth)) < math.radians(0.25)
    assert steps[199] > math.radians(0.4)  # e_200 - e_199: the turn's epoch
    assert np.max(np.abs(np.delete(steps, 199))) < 0.1 * steps[199]


def test_the_default_turn_fraction_does_not_shrink_the_errors_made_in_turns():
    # Turn errors of 1.5 % of turns of +-30..120 deg every 12 s, 1 deg courses between them: the
    # errors made there, as a regression target, keep their size with the default (wide)
    # fraction (slope 1.00); a tight one (1 %) halves them (0.49).
    rng = np.random.default_rng(3)
    n = 2000
    duration = np.ones(n)
    turn = np.zeros(n)
    turns_at = np.arange(6, n, 12)
    turn[turns_at] = rng.choice((-1.0, 1.0), turns_at.size) * np.radians(
        rng.uniform(30.0, 120.0, turns_at.size))
    made = 0.015 * np.abs(turn)
    z_std = np.where(turn == 0.0, math.radians(1.0), math.inf)
    z = np.cumsum(made) + rng.normal(0.0, 1.0, n) * np.where(turn == 0.0, z_std, 0.0)
    z[turn != 0.0] = math.nan

    def slope(noise: SmootherNoise) -> float:
        smoothed, _ = smooth_heading_error(duration, duration, turn, z, z_std, noise)
        steps = np.diff(smoothed, prepend=0.0)[turns_at]
        return float(steps @ made[turns_at] / (made[turns_at] @ made[turns_at]))

    default = SmootherNoise(NOISE.arw_rad_per_sqrt_s, NOISE.bias_std_radps,
                            NOISE.bias_corr_time_s)
    assert default.turn_error_fraction == TURN_ERROR_FRACTION
    assert slope(default) == pytest.approx(1.0, abs=0.1)
    assert slope(NOISE) < 0.6


def test_an_outlying_course_is_not_used():
    n = 100
    ones = np.ones(n)
    z = np.full(n, 0.01)
    z[50] = math.radians(30.0)
    smoothed, bias = smooth_heading_error(ones, ones, np.zeros(n), z, np.full(n, 0.005), NOISE)
    np.testing.assert_allclose(smoothed, 0.01, atol=1e-5)
    np.testing.assert_allclose(bias, 0.0, atol=1e-7)
    assert smooth_heading_error(ones[:0], ones[:0], ones[:0], ones[:0], ones[:0],
                                NOISE)[0].shape == (0,)


def test_course_std_grows_in_turns_and_at_low_speed():
    std = course_std_rad(np.array([0.1, 0.1, 0.1]), np.array([10.0, 2.0, 10.0]),
                         np.array([0.0, 0.0, 0.3]))
    assert std[0] == pytest.approx(math.hypot(0.01, math.radians(0.1)))
    assert std[1] > 4.0 * std[0]
    assert std[2] == math.inf  # 0.3 rad/s: the antenna's lever arm turns the course
    gentle = course_std_rad(np.array([0.1]), np.array([10.0]), np.array([math.radians(0.5)]))
    assert math.isfinite(gentle[0]) and gentle[0] > std[0]
