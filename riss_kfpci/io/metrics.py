"""
Evaluation metrics of the paper's section 5: horizontal error during simulated GPS outages.

A solution track is interpolated (linearly) to the reference times it covers; for each outage
window [t0, t0 + d) the reference times inside it give the RMS and max horizontal error, the time
until the error first reaches 5 m (Figs 18-19; the whole duration if it never does) and, where the
reference has a heading, the max absolute azimuth error (Fig. 10). Over the outages: mean and worst
values, and the improvement of method B over A, 1 - mean_max(B) / mean_max(A).

The outage windows are placed by ``io.outages``.
"""

from dataclasses import dataclass
import math
from typing import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.earth import horizontal_distance_m
from riss_kfpci.core.frames import wrap_pi
from riss_kfpci.core.gnss import OutageWindow
from riss_kfpci.core.samples import NavSolution, ReferencePose

ERROR_THRESHOLD_M = 5.0
DEFAULT_MAX_GAP_S = 2.0


@dataclass(frozen=True, eq=False)
class Track:
    """
    A time-ordered geodetic track (solutions or reference).

    Arrays of equal length; stamps int64 nanoseconds, strictly increasing; azimuth clockwise
    from north, NaN where unknown.
    """

    stamps_ns: np.ndarray
    lat_rad: np.ndarray
    lon_rad: np.ndarray
    azimuth_rad: np.ndarray

    def __post_init__(self) -> None:
        stamps = np.asarray(self.stamps_ns, dtype=np.int64)
        arrays = [np.asarray(a, dtype=float)
                  for a in (self.lat_rad, self.lon_rad, self.azimuth_rad)]
        if stamps.ndim != 1 or any(a.shape != stamps.shape for a in arrays):
            raise ValueError('track arrays must be one-dimensional and of equal length')
        if stamps.size > 1 and np.any(np.diff(stamps) <= 0):
            raise ValueError('track stamps must be strictly increasing')
        object.__setattr__(self, 'stamps_ns', stamps)
        for name, array in zip(('lat_rad', 'lon_rad', 'azimuth_rad'), arrays):
            object.__setattr__(self, name, array)

    def __len__(self) -> int:
        return int(self.stamps_ns.size)

    @property
    def has_azimuth(self) -> bool:
        return bool(np.any(np.isfinite(self.azimuth_rad)))


def track_from_poses(poses: Iterable[NavSolution | ReferencePose]) -> Track:
    """
    Build a track from NavSolution or ReferencePose objects.

    Poses with a non-finite position are left out; of poses with equal stamps the last is kept;
    the result is sorted by stamp.
    """
    by_stamp: dict[int, NavSolution | ReferencePose] = {}
    for pose in poses:
        if math.isfinite(pose.lat_rad) and math.isfinite(pose.lon_rad):
            by_stamp[int(pose.stamp_ns)] = pose
    ordered = [by_stamp[stamp] for stamp in sorted(by_stamp)]
    return Track(
        stamps_ns=np.array([p.stamp_ns for p in ordered], dtype=np.int64),
        lat_rad=np.array([p.lat_rad for p in ordered], dtype=float),
        lon_rad=np.array([p.lon_rad for p in ordered], dtype=float),
        azimuth_rad=np.array([p.azimuth_rad for p in ordered], dtype=float))


class ReferenceTimesTrack:
    """
    The part of a solution stream that evaluation at the reference times needs, kept streaming.

    ``add`` takes the solutions as they come (one per gyro sample); only the two around each
    reference time are kept (the last at or before it and the first after it), so memory grows
    with the reference points, not the gyro rate, and ``track()`` interpolates to the reference
    times exactly as the whole track of ``track_from_poses`` does. Non-finite positions are left
    out; of equal stamps the last is kept; after a jump back in time the pointer restarts.

    :param reference_ns: the reference stamps (any order).
    """

    def __init__(self, reference_ns: ArrayLike) -> None:
        self._reference_ns = np.unique(np.asarray(reference_ns, dtype=np.int64))
        self._next = 0                      # index of the first reference stamp after _last
        self._last: NavSolution | None = None
        self._kept: dict[int, NavSolution] = {}
        self.count = 0

    def add(self, solution: NavSolution) -> None:
        """Take the next solution of the stream."""
        if not (math.isfinite(solution.lat_rad) and math.isfinite(solution.lon_rad)):
            return
        self.count += 1
        stamp_ns, last, reference = solution.stamp_ns, self._last, self._reference_ns
        if last is None or stamp_ns < last.stamp_ns:
            self._next = int(np.searchsorted(reference, stamp_ns, side='right'))
            if self._next > 0 and reference[self._next - 1] == stamp_ns:
                self._kept[stamp_ns] = solution
        elif stamp_ns == last.stamp_ns:
            if stamp_ns in self._kept:
                self._kept[stamp_ns] = solution
        elif self._next < reference.size and reference[self._next] <= stamp_ns:
            self._kept[last.stamp_ns] = last
            self._kept[stamp_ns] = solution
            self._next = int(np.searchsorted(reference, stamp_ns, side='right'))
        self._last = solution

    def track(self) -> Track:
        """The kept solutions as a Track."""
        return track_from_poses(self._kept.values())


def _coverage(stamps_ns: np.ndarray, query_ns: np.ndarray,
              max_gap_s: float | None) -> np.ndarray:
    """Mask of query times inside the track's span (and not inside a gap longer than max)."""
    if stamps_ns.size == 0:
        return np.zeros(query_ns.shape, dtype=bool)
    inside = (query_ns >= stamps_ns[0]) & (query_ns <= stamps_ns[-1])
    if max_gap_s is None or stamps_ns.size == 1:
        return inside
    right = np.clip(np.searchsorted(stamps_ns, query_ns, side='right'), 1, stamps_ns.size - 1)
    gap_ns = stamps_ns[right] - stamps_ns[right - 1]
    exact = query_ns == stamps_ns[right - 1]
    return inside & ((gap_ns <= max_gap_s * NS_PER_S) | exact)


def interpolate_track(track: Track, query_ns: ArrayLike,
                      max_gap_s: float | None = DEFAULT_MAX_GAP_S) -> Track:
    """
    Interpolate a track linearly to the query times (azimuth unwrapped, result in [-pi, pi)).

    Query times outside the track's span, or between two track points further apart than
    ``max_gap_s`` (None: no limit), get NaN. ``query_ns`` must be strictly increasing.
    """
    query = np.asarray(query_ns, dtype=np.int64)
    lat = np.full(query.shape, math.nan)
    lon = np.full(query.shape, math.nan)
    azimuth = np.full(query.shape, math.nan)
    valid = _coverage(track.stamps_ns, query, max_gap_s)
    if np.any(valid):
        origin = track.stamps_ns[0]
        t = (track.stamps_ns - origin).astype(float)
        tq = (query[valid] - origin).astype(float)
        lat[valid] = np.interp(tq, t, track.lat_rad)
        lon[valid] = np.interp(tq, t, track.lon_rad)
        known = np.isfinite(track.azimuth_rad)
        if np.any(known):
            az_valid = valid & _coverage(track.stamps_ns[known], query, max_gap_s)
            unwrapped = np.unwrap(track.azimuth_rad[known])
            azimuth[az_valid] = wrap_pi(np.interp((query[az_valid] - origin).astype(float),
                                                  t[known], unwrapped))
    return Track(stamps_ns=query, lat_rad=lat, lon_rad=lon, azimuth_rad=azimuth)


@dataclass(frozen=True, eq=False)
class ErrorSeries:
    """Solution minus reference at the reference times the solution covers."""

    stamps_ns: np.ndarray
    horizontal_m: np.ndarray
    azimuth_rad: np.ndarray  # wrapped to [-pi, pi); NaN where either azimuth is unknown

    def select(self, start_ns: int, end_ns: int) -> 'ErrorSeries':
        """Return the part with start_ns <= stamp < end_ns."""
        mask = (self.stamps_ns >= start_ns) & (self.stamps_ns < end_ns)
        return ErrorSeries(self.stamps_ns[mask], self.horizontal_m[mask],
                           self.azimuth_rad[mask])


def error_series(solution: Track, reference: Track,
                 max_gap_s: float | None = DEFAULT_MAX_GAP_S) -> ErrorSeries:
    """Horizontal and azimuth error of the solution at every covered reference time."""
    at_reference = interpolate_track(solution, reference.stamps_ns, max_gap_s)
    covered = np.isfinite(at_reference.lat_rad)
    horizontal = horizontal_distance_m(reference.lat_rad[covered], reference.lon_rad[covered],
                                       at_reference.lat_rad[covered],
                                       at_reference.lon_rad[covered])
    azimuth = wrap_pi(at_reference.azimuth_rad[covered] - reference.azimuth_rad[covered])
    return ErrorSeries(stamps_ns=reference.stamps_ns[covered],
                       horizontal_m=np.asarray(horizontal, dtype=float),
                       azimuth_rad=np.asarray(azimuth, dtype=float))


@dataclass(frozen=True)
class OutageResult:
    """
    Error of one method during one outage window (NaN values when no reference point is covered).

    ``time_to_threshold_s``: from the window start to the first reference time whose error is
    at least ``threshold_m`` (so the running max reaches it; Fig. 19); the window duration if it
    never does. ``time_to_threshold_rms_s``: the same for the running RMS (Fig. 18). Resolution:
    the reference period.
    """

    number: int
    window: OutageWindow
    points: int
    rms_m: float
    max_m: float
    final_m: float
    threshold_m: float
    time_to_threshold_s: float
    time_to_threshold_rms_s: float
    reached_threshold: bool
    max_abs_azimuth_error_rad: float

    @property
    def duration_s(self) -> float:
        return self.window.duration_ns / NS_PER_S


def _time_to_threshold(stamps_ns: np.ndarray, values: np.ndarray, threshold_m: float,
                       window: OutageWindow) -> float:
    reached = np.flatnonzero(values >= threshold_m)
    if reached.size == 0:
        return window.duration_ns / NS_PER_S
    return (int(stamps_ns[reached[0]]) - window.start_ns) / NS_PER_S


def outage_result(series: ErrorSeries, window: OutageWindow, number: int,
                  threshold_m: float = ERROR_THRESHOLD_M) -> OutageResult:
    """Metrics of one outage window from the method's error series."""
    part = series.select(window.start_ns, window.end_ns)
    errors = part.horizontal_m
    if errors.size == 0:
        return OutageResult(number, window, 0, math.nan, math.nan, math.nan, threshold_m,
                            math.nan, math.nan, False, math.nan)
    running_rms = np.sqrt(np.cumsum(errors ** 2) / np.arange(1, errors.size + 1))
    azimuth = np.abs(part.azimuth_rad[np.isfinite(part.azimuth_rad)])
    return OutageResult(
        number=number, window=window, points=int(errors.size),
        rms_m=float(running_rms[-1]), max_m=float(errors.max()), final_m=float(errors[-1]),
        threshold_m=threshold_m,
        time_to_threshold_s=_time_to_threshold(part.stamps_ns, errors, threshold_m, window),
        time_to_threshold_rms_s=_time_to_threshold(part.stamps_ns, running_rms, threshold_m,
                                                   window),
        reached_threshold=bool(errors.max() >= threshold_m),
        max_abs_azimuth_error_rad=float(azimuth.max()) if azimuth.size else math.nan)


@dataclass(frozen=True)
class GnssAvailableError:
    """Horizontal error at the reference times outside every outage window."""

    points: int
    median_m: float
    p95_m: float


def gnss_available_error(series: ErrorSeries, windows: Sequence[OutageWindow]
                         ) -> GnssAvailableError:
    """Median and 95th percentile horizontal error while GPS is available (outside outages)."""
    outside = np.ones(series.stamps_ns.shape, dtype=bool)
    for window in windows:
        outside &= ~((series.stamps_ns >= window.start_ns) & (series.stamps_ns < window.end_ns))
    errors = series.horizontal_m[outside]
    if errors.size == 0:
        return GnssAvailableError(0, math.nan, math.nan)
    return GnssAvailableError(int(errors.size), float(np.median(errors)),
                              float(np.percentile(errors, 95.0)))


def _mean(values: Iterable[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


def _worst(values: Iterable[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(max(finite)) if finite else math.nan


@dataclass(frozen=True)
class MethodSummary:
    """Summary of one method over the outages (means and worst over evaluated windows)."""

    method: str
    outages: int
    evaluated: int
    mean_max_m: float
    worst_max_m: float
    mean_rms_m: float
    worst_rms_m: float
    mean_time_to_threshold_s: float
    mean_time_to_threshold_rms_s: float
    mean_max_abs_azimuth_error_rad: float
    worst_max_abs_azimuth_error_rad: float
    gnss: GnssAvailableError


def summarize(method: str, results: Sequence[OutageResult],
              gnss: GnssAvailableError) -> MethodSummary:
    """Mean and worst per-outage figures; windows without reference coverage are left out."""
    return MethodSummary(
        method=method, outages=len(results),
        evaluated=sum(1 for r in results if r.points > 0),
        mean_max_m=_mean(r.max_m for r in results),
        worst_max_m=_worst(r.max_m for r in results),
        mean_rms_m=_mean(r.rms_m for r in results),
        worst_rms_m=_worst(r.rms_m for r in results),
        mean_time_to_threshold_s=_mean(r.time_to_threshold_s for r in results),
        mean_time_to_threshold_rms_s=_mean(r.time_to_threshold_rms_s for r in results),
        mean_max_abs_azimuth_error_rad=_mean(r.max_abs_azimuth_error_rad for r in results),
        worst_max_abs_azimuth_error_rad=_worst(r.max_abs_azimuth_error_rad for r in results),
        gnss=gnss)


def improvement(mean_a: float, mean_b: float) -> float:
    """Improvement of B over A for an error (lower is better): 1 - B / A; NaN if undefined."""
    if not (math.isfinite(mean_a) and math.isfinite(mean_b)) or mean_a <= 0.0:
        return math.nan
    return 1.0 - mean_b / mean_a


def time_improvement(mean_a_s: float, mean_b_s: float) -> float:
    """
    Improvement of B over A for a time to threshold (higher is better): 1 - A / B.

    This reading of the paper's "improvement in the duration" (section 5.3) keeps it in [0, 1)
    when B holds 5 m longer, like the error improvement; NaN if undefined.
    """
    return improvement(mean_b_s, mean_a_s)


@dataclass(frozen=True, eq=False)
class MethodEvaluation:
    """Everything measured for one method in one run: error series, outages, summary."""

    method: str
    track: Track
    errors: ErrorSeries
    outages: tuple[OutageResult, ...]
    summary: MethodSummary


def evaluate_method(method: str, solution: Track, reference: Track,
                    windows: Sequence[OutageWindow], threshold_m: float = ERROR_THRESHOLD_M,
                    max_gap_s: float | None = DEFAULT_MAX_GAP_S) -> MethodEvaluation:
    """Error series, per-outage results (numbered from 1 in time order) and their summary."""
    series = error_series(solution, reference, max_gap_s)
    ordered = sorted(windows, key=lambda w: w.start_ns)
    results = tuple(outage_result(series, window, number, threshold_m)
                    for number, window in enumerate(ordered, start=1))
    summary = summarize(method, results, gnss_available_error(series, ordered))
    return MethodEvaluation(method, solution, series, results, summary)


def path_length_m(track: Track, window: OutageWindow) -> float:
    """Distance travelled along the track's points inside the window (m)."""
    mask = (track.stamps_ns >= window.start_ns) & (track.stamps_ns < window.end_ns)
    if np.count_nonzero(mask) < 2:
        return 0.0
    lat, lon = track.lat_rad[mask], track.lon_rad[mask]
    return float(np.sum(horizontal_distance_m(lat[:-1], lon[:-1], lat[1:], lon[1:])))
