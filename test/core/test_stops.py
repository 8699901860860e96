"""Tests of the stop detector: when the car counts as stopped, and the zero-rate samples."""

import math

import pytest

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.earth import EARTH_RATE_RADPS
from riss_kfpci.core.stops import StopDetector

NS = 1_000_000_000
LAT = math.radians(44.2)
EARTH = EARTH_RATE_RADPS * math.sin(LAT)
CONFIG = EngineConfig(stop_min_duration_s=2.0, stop_gyro_rate_max_radps=math.radians(2.0),
                      stop_gnss_speed_max_mps=0.3)


def test_stopped_after_the_odometer_read_zero_long_enough():
    stops = StopDetector(CONFIG)
    assert not stops.test(0, EARTH, LAT)  # no odometer yet
    stops.observe_odometer(0, 0.0)
    assert not stops.test(NS, EARTH, LAT)
    assert stops.test(2 * NS, EARTH, LAT)
    stops.observe_odometer(2 * NS, 0.0)  # still zero: the stop started at 0
    assert stops.test(2 * NS, EARTH, LAT)
    stops.observe_odometer(3 * NS, 1.0)
    assert not stops.test(4 * NS, EARTH, LAT)


def test_not_stopped_while_turning_or_while_gps_moves():
    stops = StopDetector(CONFIG)
    stops.observe_odometer(0, 0.0)
    assert not stops.test(3 * NS, EARTH + math.radians(2.5), LAT)
    assert stops.test(3 * NS, EARTH + math.radians(1.5), LAT)
    stops.observe_gnss_speed(3 * NS, 1.0)
    assert not stops.test(3 * NS, EARTH, LAT)
    assert stops.test(6 * NS, EARTH, LAT)  # that GPS speed is too old to count


def test_collected_zero_rate_samples_are_taken_once():
    stops = StopDetector(CONFIG)
    assert stops.take_collected() is None
    stops.collect(EARTH + 1e-4, LAT, 0.1)
    stops.collect(EARTH + 3e-4, LAT, 0.2)
    integral, time_s, dt_squared = stops.take_collected()
    assert integral == pytest.approx(1e-4 * 0.1 + 3e-4 * 0.2)
    assert time_s == pytest.approx(0.3) and dt_squared == pytest.approx(0.05)
    assert stops.take_collected() is None
