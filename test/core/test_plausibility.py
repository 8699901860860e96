"""
The odometer's unit and the yaw rate's sense against GPS (``core.plausibility``).

Synthetic drives (seeded): a car at 4-14 m/s turning left and right, a 100 Hz yaw rate, 1 Hz
GPS fixes and velocities of the truth with noise, the odometer's speed at their times.
Consistent inputs give ratios near 1 and no verdict, also with the GPS velocity 0.3 s late; a
speed in km/h or mph, a yaw rate of the wrong sign or in deg/s, a GPS velocity with its axes
swapped, negated or in the body frame are named, with the unit or axes the ratio suggests; an
odometer 20 % off (a scale error the filter learns) is not; nothing is said before the evidence.
"""

import math
import re

import numpy as np
import pytest

from riss_kfpci.core.earth import meridian_radius_m, normal_radius_m
from riss_kfpci.core.plausibility import SensorPlausibility, SPEED_PAIRS
from riss_kfpci.core.problems import Problem

GYRO_DT_S = 0.01
LAT0_RAD = math.radians(44.23)


def drive(seed: int, duration_s: float = 600.0, speed_scale: float = 1.0,
          rate_scale: float = 1.0, gnss_late_s: float = 0.0, speed_mps: float | None = None,
          velocity_axes=lambda east, north: (east, north), antenna_forward_m: float = 0.0,
          gyro_late_s: float = 0.0):
    """Feed a synthetic drive to a SensorPlausibility; return it."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, GYRO_DT_S)
    # turns of 20-30 s, left and right, up to 0.3 rad/s; speed 4-14 m/s
    rate = 0.3 * np.sin(2.0 * math.pi * t / rng.uniform(20.0, 30.0)) * np.sign(
        np.sin(2.0 * math.pi * t / 97.0))
    speed = (np.full_like(t, speed_mps) if speed_mps is not None
             else 9.0 + 5.0 * np.sin(2.0 * math.pi * t / 61.0))
    azimuth = np.cumsum(-rate) * GYRO_DT_S  # the yaw rate is counter-clockwise
    east = np.cumsum(speed * np.sin(azimuth)) * GYRO_DT_S
    north = np.cumsum(speed * np.cos(azimuth)) * GYRO_DT_S
    lat = LAT0_RAD + north / meridian_radius_m(LAT0_RAD)
    lon = east / (normal_radius_m(LAT0_RAD) * math.cos(LAT0_RAD))
    checker = SensorPlausibility()
    per_second = round(1.0 / GYRO_DT_S)
    late = round(gnss_late_s / GYRO_DT_S)
    gyro_late = round(gyro_late_s / GYRO_DT_S)
    for k in range(t.size):
        measured = rate_scale * (rate[max(k - gyro_late, 0)] + 0.002 * rng.standard_normal())
        checker.observe_gyro(t[k], measured, GYRO_DT_S)
        if k % per_second == 0 and k >= late:
            j = k - late  # the GPS velocity of an earlier instant, arriving now
            checker.observe_fix(t[k], lat[j] + 1e-7 * rng.standard_normal(),
                                lon[j] + 1e-7 * rng.standard_normal())  # 0.6 m noise
            # an antenna ahead of the rear axle moves left at rate x L in a left turn
            sideways = rate[j] * antenna_forward_m
            v_east = (speed[j] * math.sin(azimuth[j]) - sideways * math.cos(azimuth[j])
                      + 0.07 * rng.standard_normal())
            v_north = (speed[j] * math.cos(azimuth[j]) + sideways * math.sin(azimuth[j])
                       + 0.07 * rng.standard_normal())
            checker.observe_velocity(t[k], *velocity_axes(v_east, v_north),
                                     speed_scale * speed[k])
    return checker


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_consistent_inputs_give_ratios_near_one_and_no_verdict(seed):
    """Ratios within 3 % of 1 (measured within 0.2 % over these seeds)."""
    checker = drive(seed)
    assert checker.speed_ratio() == pytest.approx(1.0, abs=0.03)
    assert checker.rate_ratio() == pytest.approx(1.0, abs=0.03)
    as_is, swapped, _ = checker.track_angle_rad()
    assert as_is < math.radians(3.0) < math.radians(30.0) < swapped  # 30 deg: the verdict's
    assert checker.verdicts() == []


def test_a_late_gps_velocity_keeps_the_rate_ratio():
    """0.3 s of GPS latency: windows of 5 epochs keep the ratio within 5 % of 1 (0.1 %)."""
    checker = drive(4, gnss_late_s=0.3)
    assert checker.rate_ratio() == pytest.approx(1.0, abs=0.05)
    assert checker.verdicts() == []


@pytest.mark.parametrize('late_s', [0.0, 0.3, 0.6])
def test_the_gps_stamps_delay_against_the_gyro_is_measured(late_s):
    """The GPS velocity stamped late_s after its instant: the delay within 0.05 s."""
    # measured within 0.014 s here; on simulated drives 0.006-0.015 s with none, 0.30-0.32 for 0.3
    delay = drive(11, gnss_late_s=late_s).delay
    assert delay.estimate_s() == pytest.approx(late_s, abs=0.05)
    verdict = delay.verdict(configured_s=0.1)
    if late_s == 0.0:
        assert verdict is None and delay.gain() < 0.01
    else:
        assert verdict.problem is Problem.GPS_STAMP_DELAY and delay.gain() > 0.3
        said = re.search(r'set gnss_stamp_delay_s: ([0-9.]+)$', verdict.message)
        assert float(said.group(1)) == pytest.approx(0.1 + late_s, abs=0.05)


@pytest.mark.parametrize('offset, first, key, value', [
    ({'antenna_forward_m': 3.0}, 'an antenna', 'gnss_antenna_forward_m', 3.0),
    ({'antenna_forward_m': 3.0, 'speed_mps': 6.0}, 'an antenna', 'gnss_antenna_forward_m', 3.0),
    ({'gyro_late_s': 0.4}, 'a gyro that lags', 'imu_stamp_delay_s', 0.4),
], ids=['antenna 3 m ahead', 'antenna, constant speed', 'gyro 0.4 s late'])
def test_a_course_that_leads_names_the_antenna_or_the_gyro_that_fits_better(offset, first, key,
                                                                            value):
    """
    An antenna ahead of the rear axle (its course leads by L w / v) or a gyro stamped late.

    The reading that fits the course changes better comes first, each with its value, and no
    GPS stamp shift is advised. The lead alone would not tell them apart (0.31 s for the
    antenna, 0.40 s for the gyro), the antenna's term, shrinking with the speed (and, on
    these synthetic drives, the yaw rate's steps at its sign flips), does: sums of squares
    0.24 against 0.60 (antenna), 0.25 against 0.13 (gyro).
    """
    delay = drive(12, **offset).delay
    assert delay.estimate_s() < -0.25
    verdict = delay.verdict(configured_s=0.0)
    assert verdict.problem is Problem.GPS_STAMP_DELAY
    assert f'it fits {first}' in verdict.message
    assert 'set gnss_stamp_delay_s' not in verdict.message
    said = float(re.search(key + r': ([0-9.]+)', verdict.message).group(1))
    assert said == pytest.approx(value, rel=0.1)
    # with the values in use, the values to set are theirs plus the residual
    in_use = delay.verdict(configured_s=0.0, configured_imu_s=0.1, configured_antenna_m=1.0)
    imu = float(re.search(r'imu_stamp_delay_s: ([0-9.]+)', in_use.message).group(1))
    antenna = float(re.search(r'gnss_antenna_forward_m: ([0-9.]+)', in_use.message).group(1))
    assert imu == pytest.approx(0.1 - delay.estimate_s(), abs=0.005)
    assert antenna == pytest.approx(1.0 + delay.lever_fit()[0], abs=0.05)


def test_an_antenna_behind_the_rear_axle_is_no_late_gps_stamps():
    """
    An antenna 3 m behind makes the course lag the gyro in turns, as late stamps would.

    It had been named (and riss_kfpci_calibrate had written it) as GPS stamps 0.42 s late;
    the antenna's term fits clearly better (sums of squares 0.19 against 0.32): named first,
    with its value, and no delay to set. GPS stamps 0.3 s late still are (0.12 against 0.23).
    """
    behind = drive(12, antenna_forward_m=-3.0).delay
    assert behind.estimate_s() > 0.25
    assert behind.delay_to_set_s() is None
    message = behind.verdict(configured_s=0.0).message
    assert 'it fits an antenna 3.1 m behind the rear axle' in message
    said = float(re.search(r'gnss_antenna_forward_m: (-?[0-9.]+)', message).group(1))
    assert said == pytest.approx(-3.0, abs=0.2)
    late = drive(12, gnss_late_s=0.3).delay
    assert late.delay_to_set_s() == pytest.approx(0.3, abs=0.02)


@pytest.mark.parametrize('scale, hint', [(3.6, 'km/h instead of m/s?'),
                                         (2.2369, 'mph instead of m/s?'),
                                         (0.5, '')])
def test_a_speed_in_another_unit_is_named(scale, hint):
    """The odometer's ratio to the GPS speed, and the unit it suggests."""
    (verdict,) = drive(5, speed_scale=scale).verdicts()
    assert verdict.problem is Problem.ODOMETER_SCALE_IMPLAUSIBLE
    said = re.match(r'the odometer reads ([0-9.]+) times the GPS speed', verdict.message)
    assert float(said.group(1)) == pytest.approx(scale, rel=0.02)
    assert (hint in verdict.message) if hint else '?' not in verdict.message


def test_an_odometer_stuck_at_zero_is_named_and_a_silent_one_is_not():
    (verdict,) = drive(5, speed_scale=0.0).verdicts()
    assert verdict.problem is Problem.ODOMETER_SCALE_IMPLAUSIBLE
    assert 'reads zero while the car moves' in verdict.message
    assert drive(5, speed_scale=math.nan).speed_ratio() is None  # no fresh reading: no pair


def test_a_scale_error_the_filter_learns_is_not_named():
    """An odometer 20 % fast is a scale error (the KF's state), not a wrong unit."""
    checker = drive(6, speed_scale=1.2)
    assert checker.speed_ratio() == pytest.approx(1.2, abs=0.03)
    assert checker.verdicts() == []


def test_a_yaw_rate_of_the_wrong_sign_is_named():
    """An IMU whose up is the axis taken as down: the rotation against the course."""
    checker = drive(7, rate_scale=-1.0)
    assert checker.rate_ratio() == pytest.approx(-1.0, abs=0.03)
    (verdict,) = checker.verdicts()
    assert verdict.problem is Problem.YAW_RATE_SIGN_WRONG
    assert 'imu_mount_roll_deg: 180' in verdict.message


def test_a_yaw_rate_in_deg_per_s_is_named():
    """57.3 times the course's rate: deg/s suggested."""
    (verdict,) = drive(8, rate_scale=math.degrees(1.0)).verdicts()
    assert verdict.problem is Problem.YAW_RATE_SCALE_IMPLAUSIBLE
    assert 'deg/s instead of rad/s?' in verdict.message


def test_nothing_is_said_before_the_evidence():
    """Too short a drive, or too slow for the courses: no ratio, no verdict."""
    short = drive(9, duration_s=float(SPEED_PAIRS - 5), speed_scale=3.6, rate_scale=-1.0)
    assert short.speed_ratio() is None and short.rate_ratio() is None
    assert short.verdicts() == []
    slow = drive(9, speed_mps=2.0, rate_scale=-1.0)  # under both speed thresholds
    assert slow.speed_ratio() is None and slow.rate_ratio() is None
    assert slow.verdicts() == []



@pytest.mark.parametrize('axes, why', [
    (lambda east, north: (north, east), 'east and north swapped'),
    (lambda east, north: (-east, -north), 'axes negated'),
    (lambda east, north: (math.hypot(east, north), 0.0), 'not the ENU velocity'),  # body frame
])
def test_a_gps_velocity_that_does_not_follow_the_fixes_is_named(axes, why):
    """Its axes swapped, negated or the body frame's: named, and the yaw rate not judged."""
    (verdict,) = drive(10, velocity_axes=axes).verdicts()
    assert verdict.problem is Problem.GPS_VELOCITY_AGAINST_FIXES
    assert why in verdict.message
