"""Tests of the measurements (z, H, R, gate): GPS position, GPS velocity, zero rate."""

import math

import numpy as np
import pytest
from scipy.stats import chi2

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.earth import meridian_radius_m, normal_radius_m
from riss_kfpci.core.error_model import LinearizationPoint, make_error_model, N_STATES, State
from riss_kfpci.core.measurements import (
    PositionMeasurements,
    VelocityMeasurements,
    ZeroRateMeasurements,
)
from riss_kfpci.core.riss import RissState
from riss_kfpci.core.samples import GnssFix, GnssVelocity

CONFIG = EngineConfig()
LAT, LON, ALT = math.radians(44.2), math.radians(-76.5), 75.0


def test_position_z_is_mechanization_minus_fix_in_metres_at_the_fix_stamp():
    positions = PositionMeasurements(CONFIG)
    nav = RissState(LAT, LON, ALT, 0.3, 6.0, 8.0)
    north_m, east_m = 3.0, -2.0
    fix = GnssFix(0, LAT - north_m / (meridian_radius_m(LAT) + ALT),
                  LON - east_m / ((normal_radius_m(LAT) + ALT) * math.cos(LAT)), ALT)
    z, H, R, gate = positions.of_fix(nav, fix, 2.0, 1.5, lag_s=0.25)
    np.testing.assert_allclose(z, [north_m - 8.0 * 0.25, east_m - 6.0 * 0.25], atol=1e-6)
    expected_H = np.zeros((2, N_STATES))
    expected_H[0, State.NORTH] = expected_H[1, State.EAST] = 1.0
    np.testing.assert_array_equal(H, expected_H)
    np.testing.assert_array_equal(R, np.diag([4.0, 2.25]))
    assert gate == pytest.approx(chi2.ppf(CONFIG.gnss_gate_probability, 2))


@pytest.mark.parametrize('kind', ['closed_loop', 'paper'])
def test_velocity_z_is_the_odometer_along_the_azimuth_minus_gps(kind):
    config = CONFIG.replace(error_model=kind)
    model = make_error_model(config)
    velocities = VelocityMeasurements(config, model)
    azimuth = math.radians(60.0)
    nav = RissState(LAT, LON, ALT, azimuth)
    point = LinearizationPoint(LAT, ALT, azimuth, 10.0)
    z, H, R, _ = velocities.of_velocity(nav, GnssVelocity(0, 8.0, 5.0), 10.0, point, 0.2)
    np.testing.assert_allclose(z, [10.0 * math.sin(azimuth) - 8.0,
                                   10.0 * math.cos(azimuth) - 5.0])
    np.testing.assert_array_equal(H, model.velocity_measurement_matrix(point))
    np.testing.assert_allclose(R, np.diag([0.04, 0.04]), rtol=1e-15)


def test_zero_rate_is_the_time_weighted_mean_with_its_variance():
    zero_rates = ZeroRateMeasurements(CONFIG)
    dts = np.array([0.1, 0.1, 0.05, 0.2])
    rates = np.array([1e-4, 3e-4, -2e-4, 2e-4])
    z, H, R, gate = zero_rates.of_interval(float(rates @ dts), float(dts.sum()),
                                          float(dts @ dts))
    assert z[0] == pytest.approx(float(rates @ dts / dts.sum()))
    # the per-sample variances n^2 / dt + s^2, averaged with weights dt / T
    n, s = CONFIG.gyro_noise_radps, CONFIG.zaru_std_radps
    expected = float(np.sum((dts / dts.sum()) ** 2 * (n ** 2 / dts + s ** 2)))
    assert R[0, 0] == pytest.approx(expected)
    assert H.shape == (1, N_STATES) and H[0, State.GYRO] == 1.0 and H.sum() == 1.0
    assert gate == pytest.approx(chi2.ppf(CONFIG.gnss_gate_probability, 1))
