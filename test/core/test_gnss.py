"""Tests of GPS validity checks, chi-square gates and simulated outages."""

import math

import numpy as np
import pytest
from scipy.stats import chi2

from riss_kfpci.core.earth import horizontal_distance_m, LocalTangentPlane
from riss_kfpci.core.gnss import (
    chi_square_gate,
    drop_gnss_in_outages,
    fix_at_vehicle,
    fix_problem,
    GatedFixes,
    GnssDecimator,
    in_any_outage,
    OutageWindow,
    ReturningFixes,
    STATUS_FIX,
    velocity_at_vehicle,
    velocity_problem,
)
from riss_kfpci.core.problems import Problem
from riss_kfpci.core.samples import GnssFix, GnssVelocity, GyroSample, SpeedSample

LAT = math.radians(44.2325)
LON = math.radians(-76.4665)
S = 1_000_000_000


def fix(**changes):
    values = dict(stamp_ns=10 * S, lat_rad=LAT, lon_rad=LON, alt_m=75.0, status=0,
                  std_east_m=1.3, std_north_m=1.3)
    values.update(changes)
    return GnssFix(**values)


def velocity(**changes):
    values = dict(stamp_ns=10 * S, v_east_mps=3.0, v_north_mps=-4.0, std_mps=0.08)
    values.update(changes)
    return GnssVelocity(**values)


def test_a_good_fix_has_no_problem():
    assert STATUS_FIX == 0
    assert fix_problem(fix()) is None
    assert fix_problem(fix(status=2)) is None  # GBAS fix
    assert fix_problem(fix(std_east_m=math.nan, std_north_m=math.nan)) is None  # no covariance
    assert fix_problem(fix(lat_rad=0.0, lon_rad=1e-9)) is None  # on the equator: a place
    assert fix_problem(fix(lat_rad=-1e-9, lon_rad=0.0)) is None  # on the prime meridian


@pytest.mark.parametrize('changes, problem', [
    ({'status': -1}, 'no_fix_status'),        # STATUS_NO_FIX
    ({'status': -2}, 'no_fix_status'),        # STATUS_UNKNOWN, the Jazzy default
    ({'lat_rad': math.nan}, 'non_finite_fix'),
    ({'lon_rad': math.inf}, 'non_finite_fix'),
    ({'lat_rad': 1.6}, 'fix_out_of_range'),
    ({'lon_rad': -7.0}, 'fix_out_of_range'),
    ({'lon_rad': math.radians(200.0)}, 'fix_out_of_range'),  # passed as < 2 pi before
    ({'lat_rad': 0.0, 'lon_rad': 0.0}, 'fix_at_zero_zero'),  # a driver's placeholder
    ({'std_east_m': 0.0}, 'fix_covariance_out_of_range'),
    ({'std_north_m': -1.0}, 'fix_covariance_out_of_range'),
    ({'std_north_m': 1e5}, 'fix_covariance_out_of_range'),
    ({'std_east_m': math.inf}, 'fix_covariance_out_of_range'),
])
def test_fix_problems(changes, problem):
    assert fix_problem(fix(**changes)) is Problem(problem)


def test_status_is_checked_first():
    assert fix_problem(fix(status=-1, lat_rad=math.nan)) is Problem.NO_FIX_STATUS


def test_a_good_velocity_has_no_problem():
    assert velocity_problem(velocity()) is None
    assert velocity_problem(velocity(std_mps=math.nan)) is None


@pytest.mark.parametrize('changes, problem', [
    ({'v_east_mps': math.nan}, 'non_finite_velocity'),
    ({'v_north_mps': -math.inf}, 'non_finite_velocity'),
    ({'v_east_mps': 80.0, 'v_north_mps': 80.0}, 'velocity_out_of_range'),
    ({'std_mps': 0.0}, 'bad_velocity_covariance'),
    ({'std_mps': -0.1}, 'bad_velocity_covariance'),
    ({'std_mps': 5e3}, 'bad_velocity_covariance'),
])
def test_velocity_problems(changes, problem):
    assert velocity_problem(velocity(**changes)) is Problem(problem)


def test_chi_square_gate():
    assert chi_square_gate(2, 0.99) == pytest.approx(9.2103, abs=1e-4)
    assert chi_square_gate(1, 0.95) == pytest.approx(3.8415, abs=1e-4)
    assert chi_square_gate(2, 0.9999) == pytest.approx(chi2.ppf(0.9999, 2))
    # for 2 dof the quantile is -2 ln(1 - p)
    assert chi_square_gate(2, 0.9999) == pytest.approx(-2.0 * math.log(1e-4))


def test_outage_window_contains_is_half_open():
    window = OutageWindow(start_ns=100 * S, duration_ns=60 * S)
    assert window.end_ns == 160 * S
    assert window.contains(100 * S)
    assert window.contains(159 * S + S - 1)
    assert not window.contains(160 * S)
    assert not window.contains(100 * S - 1)
    empty = OutageWindow(start_ns=5 * S, duration_ns=0)
    assert not empty.contains(5 * S)


def test_in_any_outage():
    windows = [OutageWindow(10 * S, 5 * S), OutageWindow(30 * S, 5 * S)]
    assert in_any_outage(12 * S, windows)
    assert in_any_outage(34 * S, windows)
    assert not in_any_outage(20 * S, windows)
    assert not in_any_outage(12 * S, [])


def test_drop_gnss_in_outages_keeps_everything_else():
    samples = []
    for second in range(0, 20):
        stamp = second * S
        samples += [GyroSample(stamp, 0.01), SpeedSample(stamp, 5.0),
                    fix(stamp_ns=stamp), velocity(stamp_ns=stamp)]
    windows = [OutageWindow(5 * S, 3 * S), OutageWindow(15 * S, 2 * S)]
    kept = list(drop_gnss_in_outages(iter(samples), windows))
    dropped = [s for s in samples if s not in kept]
    assert all(isinstance(s, (GnssFix, GnssVelocity)) for s in dropped)
    assert sorted({s.stamp_ns // S for s in dropped}) == [5, 6, 7, 15, 16]
    assert len(dropped) == 2 * 5
    assert sum(isinstance(s, GyroSample) for s in kept) == 20
    assert sum(isinstance(s, SpeedSample) for s in kept) == 20
    assert [s for s in samples if s in kept] == kept  # order kept
    assert list(drop_gnss_in_outages(samples, [])) == samples


def test_gated_fixes_agree_after_a_smooth_run_of_innovations():
    fixes = GatedFixes(max_count=10)
    assert not fixes.agree(np.array([20.0, 0.0]), 1.0, stationary=False, count=3)
    assert not fixes.agree(np.array([20.5, 0.0]), 1.0, stationary=False, count=3)
    assert fixes.agree(np.array([21.0, 0.5]), 1.0, stationary=False, count=3)
    assert len(fixes) == 3
    assert not fixes.agree(np.array([21.0, 0.5]), 1.0, stationary=False, count=5)
    fixes.clear()
    assert len(fixes) == 0


def test_gated_fixes_that_scatter_or_repeat_at_a_stop_do_not_agree():
    scattered = GatedFixes(max_count=3)
    for innovation in ([20.0, 0.0], [-15.0, 4.0], [30.0, -10.0]):
        assert not scattered.agree(np.array(innovation), 1.0, stationary=False, count=3)
    stopped = GatedFixes(max_count=2)
    for _ in range(4):
        assert not stopped.agree(np.array([20.0, 0.0]), 1.0, stationary=True, count=2)


def test_returning_fixes_wait_for_a_run_that_agrees():
    returning = ReturningFixes(count=3)
    burst = np.array([-25.0, 3.0])  # 20 m of multipath on a drift of 5 m
    assert returning.add(burst, 4.0) == (False, 0)
    assert returning.add(burst + 0.4, 4.0) == (False, 0)
    drift = np.array([-5.0, 3.0])
    assert returning.add(drift, 1.3) == (False, 2)  # the burst's two fixes are dropped
    assert returning.add(drift + 0.3, 1.3) == (False, 0)
    assert returning.add(drift + 0.5, 1.3) == (True, 0)
    assert len(returning) == 3
    returning.clear()
    assert len(returning) == 0 and ReturningFixes(count=1).add(drift, 1.3) == (True, 0)


def test_a_faster_receiver_is_decimated_to_about_the_interval():
    """10 Hz: every eighth kept (0.8 s apart); 1 Hz with stamp jitter: every one."""
    ten_hz = GnssDecimator(1.0)
    kept = [k for k in range(100) if ten_hz.keep(k * 100_000_000)]
    assert kept == list(range(0, 100, 8)) and ten_hz.skipped == 100 - len(kept)
    one_hz = GnssDecimator(1.0)
    jitter = np.random.default_rng(3).uniform(-0.1, 0.1, 60)  # a stamp on receipt
    assert all(one_hz.keep(round((k + jitter[k]) * 1e9)) for k in range(60))
    every = GnssDecimator(0.0)
    assert all(every.keep(k * 100_000_000) for k in range(20))
    loop = GnssDecimator(1.0)
    assert loop.keep(50 * 1_000_000_000) and loop.keep(10 * 1_000_000_000)  # older: kept
    assert not loop.keep(10 * 1_000_000_000 + 100_000_000)


@pytest.mark.parametrize('azimuth_deg', [0.0, 37.0, 90.0, 200.0])
def test_a_fix_moves_from_the_antenna_to_the_vehicle_frame(azimuth_deg):
    """1.5 m ahead and 0.4 m left of the vehicle frame: back by that, turned by the heading."""
    antenna = GnssFix(0, math.radians(44.23), math.radians(-76.5), 90.0)
    vehicle = fix_at_vehicle(antenna, math.radians(azimuth_deg), 1.5, 0.4)
    plane = LocalTangentPlane(vehicle.lat_rad, vehicle.lon_rad, vehicle.alt_m)
    east, north = plane.to_enu(antenna.lat_rad, antenna.lon_rad)[:2]
    a = math.radians(azimuth_deg)
    forward = east * math.sin(a) + north * math.cos(a)
    left = -east * math.cos(a) + north * math.sin(a)
    assert (forward, left) == pytest.approx((1.5, 0.4), abs=1e-6)
    assert horizontal_distance_m(antenna.lat_rad, antenna.lon_rad, vehicle.lat_rad,
                                 vehicle.lon_rad) == pytest.approx(math.hypot(1.5, 0.4), rel=1e-4)


@pytest.mark.parametrize('alt_m', [math.nan, -6.4e6, 1e300])
def test_a_fix_with_an_altitude_the_engine_mends_still_moves_to_the_vehicle_frame(alt_m):
    """The altitude plays no part: a NaN one had made the moved fix NaN (then rejected)."""
    antenna = GnssFix(0, math.radians(44.23), math.radians(-76.5), alt_m)
    vehicle = fix_at_vehicle(antenna, 0.0, 1.5, 0.0)
    assert horizontal_distance_m(antenna.lat_rad, antenna.lon_rad, vehicle.lat_rad,
                                 vehicle.lon_rad) == pytest.approx(1.5, rel=1e-4)


def test_a_velocity_loses_the_antennas_turning_about_the_vehicle_frame():
    """Turning left at 0.3 rad/s facing north, an antenna 1.5 m ahead moves west at 0.45 m/s."""
    antenna = GnssVelocity(0, -0.45, 5.0, 0.1)
    vehicle = velocity_at_vehicle(antenna, 0.0, 0.3, 1.5, 0.0)
    assert (vehicle.v_east_mps, vehicle.v_north_mps) == pytest.approx((0.0, 5.0), abs=1e-12)
    # 1 m left of the frame, turning left: the antenna lags, 0.3 m/s slower forward
    beside = velocity_at_vehicle(GnssVelocity(0, 0.0, 4.7, 0.1), 0.0, 0.3, 0.0, 1.0)
    assert (beside.v_east_mps, beside.v_north_mps) == pytest.approx((0.0, 5.0), abs=1e-12)
    assert vehicle.std_mps == 0.1
