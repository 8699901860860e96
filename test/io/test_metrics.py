"""Tests of the evaluation metrics: closed-form errors, interpolation, summaries."""

import math

import numpy as np
import pytest

from riss_kfpci.core.earth import meridian_radius_m, normal_radius_m
from riss_kfpci.core.gnss import OutageWindow
from riss_kfpci.core.samples import NavMode, NavSolution, ReferencePose
from riss_kfpci.io.metrics import (
    error_series,
    ErrorSeries,
    evaluate_method,
    gnss_available_error,
    improvement,
    interpolate_track,
    NS_PER_S,
    outage_result,
    path_length_m,
    ReferenceTimesTrack,
    summarize,
    time_improvement,
    Track,
    track_from_poses,
)

LAT0 = math.radians(44.23)
LON0 = math.radians(-76.49)
T0_NS = 1_000_000 * NS_PER_S  # a large epoch, as in real bags
SPEED_MPS = 10.0
EAST_SCALE = normal_radius_m(LAT0) * math.cos(LAT0)   # m per rad of longitude at LAT0
NORTH_SCALE = meridian_radius_m(LAT0)                 # m per rad of latitude at LAT0


def eastward_track(stamps_s, north_offset_m=None, azimuth_rad=None) -> Track:
    """Track of a car driving east along LAT0 at 10 m/s, displaced north by north_offset_m."""
    t = np.asarray(stamps_s, dtype=float)
    north = np.zeros_like(t) if north_offset_m is None else np.asarray(north_offset_m)
    azimuth = np.full_like(t, math.nan) if azimuth_rad is None else np.asarray(azimuth_rad)
    return Track(stamps_ns=T0_NS + np.round(t * NS_PER_S).astype(np.int64),
                 lat_rad=LAT0 + north / NORTH_SCALE, lon_rad=LON0 + SPEED_MPS * t / EAST_SCALE,
                 azimuth_rad=azimuth)


def window(start_s: float, duration_s: float) -> OutageWindow:
    return OutageWindow(T0_NS + int(start_s * NS_PER_S), int(duration_s * NS_PER_S))


def ramp_case(rate_mps=0.5, start_s=100.0, duration_s=60.0):
    """Make a 1 Hz reference and a 10 Hz solution drifting north at rate_mps in one window."""
    reference = eastward_track(np.arange(0.0, 400.0, 1.0), azimuth_rad=np.full(400, 0.5 * math.pi))
    t = np.arange(0.0, 400.0, 0.1)
    drift = rate_mps * np.clip(t - start_s, 0.0, None) * (t < start_s + duration_s)
    solution = eastward_track(t, drift, 0.5 * math.pi + 0.01 * drift)
    return solution, reference, window(start_s, duration_s)


def test_outage_errors_of_a_linear_drift_are_closed_form():
    rate_mps = 0.52
    solution, reference, outage = ramp_case(rate_mps)
    result = outage_result(error_series(solution, reference), outage, number=1)
    k = np.arange(60)  # reference times t0 + k inside [t0, t0 + 60)
    assert result.points == 60
    assert result.max_m == pytest.approx(rate_mps * 59, abs=1e-6)
    assert result.rms_m == pytest.approx(rate_mps * math.sqrt(np.mean(k ** 2.0)), abs=1e-6)
    assert result.final_m == pytest.approx(rate_mps * 59, abs=1e-6)
    # First error >= 5 m: 0.52 k >= 5 at k = 10; running RMS 0.52 sqrt(k (2k + 1) / 6) >= 5
    # first at k = 17 (k (2k + 1) >= 554.7).
    assert result.time_to_threshold_s == pytest.approx(10.0)
    assert result.time_to_threshold_rms_s == pytest.approx(17.0)
    assert result.reached_threshold
    # The azimuth error is 0.01 rad per metre of drift.
    assert result.max_abs_azimuth_error_rad == pytest.approx(0.01 * rate_mps * 59, abs=1e-9)


def test_time_to_threshold_is_the_duration_when_never_reached():
    solution, reference, outage = ramp_case(rate_mps=0.05)  # at most 2.95 m
    result = outage_result(error_series(solution, reference), outage, number=3)
    assert result.number == 3
    assert not result.reached_threshold
    assert result.time_to_threshold_s == 60.0
    assert result.time_to_threshold_rms_s == 60.0
    assert result.max_m == pytest.approx(0.05 * 59, abs=1e-6)


def test_error_outside_the_outage_is_zero_for_a_track_on_the_reference():
    solution, reference, outage = ramp_case()
    series = error_series(solution, reference)
    outside = ~((series.stamps_ns >= outage.start_ns) & (series.stamps_ns < outage.end_ns))
    assert np.max(series.horizontal_m[outside]) < 1e-6
    gnss = gnss_available_error(series, [outage])
    assert gnss.points == 400 - 60
    assert gnss.median_m < 1e-6


def test_interpolation_is_exact_for_linear_motion_and_limited_to_the_span():
    solution = eastward_track(np.arange(10.0, 50.0, 0.1) + 0.05)   # 10.05 ... 49.95 s
    query = T0_NS + (np.array([5.0, 10.05, 20.3, 33.333, 49.95, 60.0]) * NS_PER_S).astype(
        np.int64)
    result = interpolate_track(solution, query)
    expected = eastward_track(np.array([5.0, 10.05, 20.3, 33.333, 49.95, 60.0]))
    inside = np.array([False, True, True, True, True, False])
    assert np.array_equal(np.isfinite(result.lat_rad), inside)
    east_error_m = (result.lon_rad[inside] - expected.lon_rad[inside]) * EAST_SCALE
    assert np.max(np.abs(east_error_m)) < 1e-6


def test_interpolation_does_not_bridge_gaps_longer_than_the_limit():
    stamps = np.concatenate([np.arange(0.0, 10.0, 0.1), np.arange(20.0, 30.0, 0.1)])
    solution = eastward_track(stamps)
    query = T0_NS + (np.array([5.0, 15.0, 25.0]) * NS_PER_S).astype(np.int64)
    assert np.array_equal(np.isfinite(interpolate_track(solution, query, 2.0).lat_rad),
                          [True, False, True])
    assert np.all(np.isfinite(interpolate_track(solution, query, None).lat_rad))


def test_azimuth_interpolates_across_north_and_wraps_the_error():
    track = Track(stamps_ns=np.array([0, 2 * NS_PER_S]), lat_rad=np.array([LAT0, LAT0]),
                  lon_rad=np.array([LON0, LON0]),
                  azimuth_rad=np.array([2.0 * math.pi - 0.1, 0.1]))
    middle = interpolate_track(track, [NS_PER_S], None).azimuth_rad[0]
    assert math.cos(middle) == pytest.approx(1.0)  # through north, not south
    reference = Track(stamps_ns=np.array([0, NS_PER_S]), lat_rad=np.array([LAT0, LAT0]),
                      lon_rad=np.array([LON0, LON0]), azimuth_rad=np.array([0.05, 0.05]))
    errors = error_series(track, reference, None)
    assert errors.azimuth_rad == pytest.approx([-0.15, -0.05])


def test_track_from_poses_sorts_and_drops_non_finite_positions():
    poses = [ReferencePose(3, LAT0, LON0), ReferencePose(1, LAT0, LON0, azimuth_rad=1.0),
             ReferencePose(2, math.nan, LON0)]
    track = track_from_poses(poses)
    assert track.stamps_ns.tolist() == [1, 3]
    assert track.azimuth_rad[0] == 1.0 and math.isnan(track.azimuth_rad[1])
    with pytest.raises(ValueError):
        Track(np.array([2, 1]), np.zeros(2), np.zeros(2), np.zeros(2))


def test_window_without_coverage_is_nan_and_left_out_of_the_summary():
    solution, reference, outage = ramp_case()
    series = error_series(solution, reference)
    missing = outage_result(series, window(1000.0, 60.0), number=2)
    assert missing.points == 0 and math.isnan(missing.max_m)
    covered = outage_result(series, outage, number=1)
    summary = summarize('kf', [covered, missing], gnss_available_error(series, [outage]))
    assert (summary.outages, summary.evaluated) == (2, 1)
    assert summary.mean_max_m == pytest.approx(covered.max_m)


def series_with_max(values_m) -> tuple[ErrorSeries, list[OutageWindow]]:
    """Make a 1 Hz error series where outage i (60 s) rises linearly to values_m[i]."""
    stamps, errors, windows = [], [], []
    for i, peak in enumerate(values_m):
        start_s = 200.0 * i
        windows.append(window(start_s, 60.0))
        stamps += [T0_NS + int((start_s + k) * NS_PER_S) for k in range(60)]
        errors += [peak * k / 59.0 for k in range(60)]
    n = len(stamps)
    return ErrorSeries(np.array(stamps), np.array(errors), np.full(n, math.nan)), windows


def test_summary_and_improvement_over_outages():
    series_a, windows = series_with_max([10.0, 30.0])
    series_b, _ = series_with_max([2.0, 4.0])
    results_a = [outage_result(series_a, w, i + 1) for i, w in enumerate(windows)]
    results_b = [outage_result(series_b, w, i + 1) for i, w in enumerate(windows)]
    gnss = gnss_available_error(series_a, windows)
    a, b = summarize('kf', results_a, gnss), summarize('kfpci', results_b, gnss)
    assert a.mean_max_m == pytest.approx(20.0) and a.worst_max_m == pytest.approx(30.0)
    rms_unit = math.sqrt(np.mean((np.arange(60) / 59.0) ** 2))
    assert a.mean_rms_m == pytest.approx(20.0 * rms_unit)
    assert a.worst_rms_m == pytest.approx(30.0 * rms_unit)
    assert improvement(a.mean_max_m, b.mean_max_m) == pytest.approx(1.0 - 3.0 / 20.0)
    assert improvement(a.mean_rms_m, b.mean_rms_m) == pytest.approx(1.0 - 3.0 / 20.0)
    # B never reaches 5 m (60 s); A reaches it at ceil(5 * 59 / peak) s: 30 and 10 s.
    assert a.mean_time_to_threshold_s == pytest.approx(20.0)
    assert b.mean_time_to_threshold_s == pytest.approx(60.0)
    assert time_improvement(a.mean_time_to_threshold_s, b.mean_time_to_threshold_s) == \
        pytest.approx(1.0 - 20.0 / 60.0)
    assert math.isnan(improvement(0.0, 1.0)) and math.isnan(improvement(math.nan, 1.0))


def test_gnss_available_error_percentiles_exclude_outages():
    stamps = T0_NS + np.arange(200) * NS_PER_S
    errors = np.concatenate([np.arange(1.0, 101.0), np.full(100, 1000.0)])
    series = ErrorSeries(stamps, errors, np.full(200, math.nan))
    gnss = gnss_available_error(series, [window(100.0, 100.0)])
    assert gnss.points == 100
    assert gnss.median_m == pytest.approx(50.5)
    assert gnss.p95_m == pytest.approx(95.05)


def test_evaluate_method_numbers_outages_in_time_order_and_path_length():
    solution, reference, outage = ramp_case()
    later = window(250.0, 60.0)
    evaluation = evaluate_method('kf', solution, reference, [later, outage])
    assert [r.window for r in evaluation.outages] == [outage, later]
    assert [r.number for r in evaluation.outages] == [1, 2]
    assert evaluation.outages[1].max_m < 1e-6
    assert path_length_m(reference, outage) == pytest.approx(59 * SPEED_MPS, rel=1e-9)


# Placement ---------------------------------------------------------------------------------


def solution_stream(rng, count: int, gap_after: int) -> list[NavSolution]:
    """100 Hz solutions of a wandering car, with one 3 s gap (longer than the 2 s max gap)."""
    stamps = T0_NS + np.cumsum(rng.integers(8, 12, count)) * 1_000_000
    stamps[gap_after:] += 3 * NS_PER_S
    north = np.cumsum(rng.normal(0.0, 0.05, count))
    azimuth = (np.cumsum(rng.normal(0.0, 0.02, count)) + 3.0) % (2 * math.pi)
    return [NavSolution(int(t), LAT0 + n / NORTH_SCALE, LON0 + k * 0.1 / EAST_SCALE, 80.0, 0.0,
                        0.0, float(a), 0.0, 1.0, 1.0, 0.1, 0.01, NavMode.GNSS)
            for k, (t, n, a) in enumerate(zip(stamps, north, azimuth))]


def test_reference_times_track_evaluates_exactly_as_the_whole_track():
    rng = np.random.default_rng(11)
    solutions = solution_stream(rng, 20000, 12000)
    solutions[500] = solutions[500]._replace(lat_rad=math.nan)  # left out, as by the whole
    solutions.insert(900, solutions[899]._replace(lon_rad=LON0))  # an equal stamp: the last
    reference_s = np.arange(-3.0, 240.0, 1.0) + 0.5
    reference = eastward_track(reference_s, azimuth_rad=np.full(reference_s.size, 3.0))
    kept = ReferenceTimesTrack(reference.stamps_ns)
    for solution in solutions:
        kept.add(solution)
    assert len(kept.track()) < 3 * len(reference)
    windows = [OutageWindow(T0_NS + 20 * NS_PER_S, 30 * NS_PER_S),
               OutageWindow(T0_NS + 110 * NS_PER_S, 30 * NS_PER_S)]
    whole = evaluate_method('kf', track_from_poses(solutions), reference, windows)
    part = evaluate_method('kf', kept.track(), reference, windows)
    np.testing.assert_array_equal(part.errors.stamps_ns, whole.errors.stamps_ns)
    np.testing.assert_array_equal(part.errors.horizontal_m, whole.errors.horizontal_m)
    np.testing.assert_allclose(part.errors.azimuth_rad, whole.errors.azimuth_rad, atol=1e-12)
    assert ([(o.points, o.max_m, o.rms_m) for o in part.outages]
            == [(o.points, o.max_m, o.rms_m) for o in whole.outages])
    assert whole.outages[0].points == 30 and 0 < whole.outages[1].points < 30  # the gap
