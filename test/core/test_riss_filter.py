"""
Tests of the RISS Kalman filter.

Initialization, deferred propagation, the update path with its feedback, and the published std
that must follow every change of P.
"""

import math

import numpy as np
import pytest

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.earth import meridian_radius_m
from riss_kfpci.core.error_model import IDX, make_error_model, State
from riss_kfpci.core.measurements import PositionMeasurements, ZeroRateMeasurements
from riss_kfpci.core.riss_filter import HEADING_INIT_EXTRA_STD_RAD, RissKalmanFilter
from riss_kfpci.core.samples import GnssFix, GnssVelocity

LAT, LON, ALT = math.radians(44.2), math.radians(-76.5), 75.0
FIX = GnssFix(0, LAT, LON, ALT, 0, 2.0, 2.0)


def moving_filter(config=EngineConfig()) -> RissKalmanFilter:
    kf = RissKalmanFilter(config, make_error_model(config))
    kf.initialize_position(FIX, 2.0, 2.0)
    kf.initialize_heading(GnssVelocity(0, 6.0, 8.0), 10.0, 0.1)
    return kf


def assert_stds_follow_P(kf: RissKalmanFilter) -> None:
    east, north, _, azimuth = kf.published_stds(kf.nav, 0.0, False)
    floor = kf.config.gnss_position_std_floor_m
    assert east == max(math.sqrt(max(kf.P[IDX.EAST, IDX.EAST], 0.0)), floor)
    assert north == max(math.sqrt(max(kf.P[IDX.NORTH, IDX.NORTH], 0.0)), floor)
    if kf.heading_initialized:
        assert azimuth == math.sqrt(kf.P[IDX.AZIMUTH, IDX.AZIMUTH])


def test_heading_initialization_seeds_the_covariance():
    kf = moving_filter()
    assert kf.heading_initialized
    assert kf.nav.azimuth_rad == pytest.approx(math.atan2(6.0, 8.0))
    assert kf.P[State.AZIMUTH, State.AZIMUTH] == pytest.approx(
        (0.1 / 10.0) ** 2 + HEADING_INIT_EXTRA_STD_RAD ** 2)
    assert kf.P[State.NORTH, State.NORTH] == 4.0 and not np.any(kf.x)


def test_before_the_heading_the_position_std_grows_with_the_distance():
    config = EngineConfig()
    kf = RissKalmanFilter(config, make_error_model(config))
    kf.initialize_position(FIX, 2.0, 2.0)
    assert not kf.mechanize(0.0, 5.0, 0.1, False, 0.0, distance_since_fix_m=12.0)
    assert kf.P[State.NORTH, State.NORTH] == pytest.approx(14.0 ** 2)
    assert (kf.nav.lat_rad, kf.nav.lon_rad) == (LAT, LON)  # held at the fix
    assert_stds_follow_P(kf)


def test_propagation_is_due_once_per_interval():
    kf = moving_filter(EngineConfig(covariance_interval_s=1.0))
    assert not kf.propagate(False)  # nothing counted yet
    due = [kf.mechanize(0.0, 10.0, 0.125, False, 0.0, 0.0) for _ in range(8)]
    assert due == [False] * 7 + [True]
    variance = kf.P[State.AZIMUTH, State.AZIMUTH]
    assert kf.propagate(False)
    assert kf.P[State.AZIMUTH, State.AZIMUTH] > variance
    assert not kf.propagate(False)


def test_an_accepted_update_is_fed_back_and_reset():
    kf = moving_filter()
    kf.nav = kf.nav._replace(lat_rad=LAT + 3.0 / meridian_radius_m(LAT))  # 3 m north
    lat_before = kf.nav.lat_rad
    measurement = PositionMeasurements(kf.config).of_fix(kf.nav, FIX, 1.0, 1.0, 0.0)
    result = kf.update(measurement)
    assert result.accepted
    moved_m = (lat_before - kf.nav.lat_rad) * meridian_radius_m(LAT)
    assert moved_m == pytest.approx(result.x[State.NORTH], rel=1e-4) and moved_m > 1.0
    fed_back = kf.model.kept_after_feedback == 0.0
    assert not np.any(kf.x[fed_back])


def test_a_gated_update_changes_nothing():
    kf = moving_filter()
    before = kf.nav, kf.P.copy()
    far = GnssFix(0, LAT + 1000.0 / meridian_radius_m(LAT), LON, ALT)
    result = kf.update(PositionMeasurements(kf.config).of_fix(kf.nav, far, 1.0, 1.0, 0.0))
    assert not result.accepted
    assert kf.nav == before[0]
    np.testing.assert_array_equal(kf.P, before[1])


def test_the_zero_rate_update_estimates_the_gyro_bias():
    kf = moving_filter()
    bias = math.radians(0.1)
    zero_rates = ZeroRateMeasurements(kf.config)
    for _ in range(30):
        kf.update(zero_rates.of_interval(bias - kf.gyro_bias_radps, 1.0, 0.1))
    assert kf.gyro_bias_radps == pytest.approx(bias, rel=0.05)


def test_published_std_follows_every_change_of_P():
    """The std is kept between covariance changes: every change must refresh it."""
    kf = moving_filter()
    positions = PositionMeasurements(kf.config)
    assert_stds_follow_P(kf)
    for step in range(40):
        if kf.mechanize(0.001, 10.0, 0.1, False, 0.3, 0.0):
            kf.propagate(False)
        assert_stds_follow_P(kf)
        if step % 10 == 9:
            kf.update(positions.of_fix(kf.nav, FIX, 2.0, 2.0, 0.0))
            assert_stds_follow_P(kf)
        if step == 15:
            kf.add_variance((IDX.AZIMUTH,), 1e-3)
            assert_stds_follow_P(kf)
    kf.reanchor(FIX, 3.0, 3.0)
    assert_stds_follow_P(kf)
