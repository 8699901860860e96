"""
What a recorded drive says about its sensors, from the inputs alone (the calibrate tool's maths).

- ``stationary_segments``: stretches at rest, where the odometer reads still, the GPS speed (where
  the bag has GPS velocity) is near zero and the gyro is steady (no 1 s block mean far from the
  stretch's median, in units of the blocks' own robust spread).
- ``odometer_lag``: the lag L and scale k with GPS speed ~ k |odometer(t + L)|, over a grid of
  lags at the GPS velocity epochs above a speed, refined by a parabola through the best three.
  L is ``odo_lag_s`` (positive: the odometer lags the GPS velocity).
- ``position_noise``: the GPS position error's structure from the fixes against the GPS velocity
  integrated between them (trapezoid): over a baseline of T seconds the difference
  d = p(t + T) - p(t) - integral v holds twice the position error variance not common to both
  ends plus the integrated velocity noise, var(d) = 2 s(T)^2 + sigma_v^2 T per axis; s(T) grows
  with T to the error's full std as its correlation dies. Robust (median absolute deviation),
  so multipath jumps weigh little.
"""

from dataclasses import dataclass
import math

import numpy as np

from riss_kfpci.core.calibration import (
    LAG_GRID_S,
    LAG_MIN_SPEED_MPS,
    OdometerOffset,
    OFFSET_MAX_CHANGE_MPS,
    OffsetEstimate,
    parabola_minimum,
)

ROBUST_STD = 1.4826  # std / median absolute deviation of a normal
BLOCK_S = 1.0
STEADY_SIGMAS = 5.0
EDGE_S = 1.0  # trimmed from each end of a stretch at rest (the odometer's and GPS's latency)
MIN_GPS_SPEED_MPS = LAG_MIN_SPEED_MPS  # the engine's: slower epochs say little
LAG_DRIFT_WINDOW_S = 900.0    # the drive cut into windows of GPS time for the lag's drift
LAG_DRIFT_MIN_EPOCHS = 200    # epochs at speed in a window before its lag counts
BASELINES_S = (1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 60.0)


def robust_std(values: np.ndarray) -> float:
    """ROBUST_STD times the median absolute deviation from the median."""
    values = np.asarray(values, dtype=float)
    return ROBUST_STD * float(np.median(np.abs(values - np.median(values))))


def _last_at_or_before(stamps: np.ndarray, values: np.ndarray, at: np.ndarray,
                       max_age_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The last value at or before each of ``at`` and whether it is at most max_age_s old."""
    index = np.searchsorted(stamps, at, side='right') - 1
    valid = index >= 0
    index = np.maximum(index, 0)
    fresh = valid & (at - stamps[index] <= max_age_s)
    return values[index], fresh


def at_rest_mask(gyro_t: np.ndarray, odo_t: np.ndarray, odo_still: np.ndarray,
                 gps_t: np.ndarray | None, gps_speed_mps: np.ndarray | None,
                 gps_speed_max_mps: float, max_age_s: float) -> np.ndarray:
    """
    Gyro samples at rest by the odometer and the GPS speed.

    At rest: between two odometer readings that read still (``odo_still``, per reading:
    ``core.stops.still_readings``) and, with GPS velocity, between two GPS speeds at most
    ``gps_speed_max_mps`` (readings at most ``max_age_s`` apart from the sample).
    """
    before, fresh = _last_at_or_before(odo_t, odo_still, gyro_t, max_age_s)
    after, fresh_after = _last_at_or_before(-odo_t[::-1], odo_still[::-1], -gyro_t, max_age_s)
    mask = before & fresh & after & fresh_after
    if gps_t is not None and gps_speed_mps is not None and gps_t.size:
        slow = gps_speed_mps <= gps_speed_max_mps
        before, fresh = _last_at_or_before(gps_t, slow, gyro_t, max_age_s)
        after, fresh_after = _last_at_or_before(-gps_t[::-1], slow[::-1], -gyro_t, max_age_s)
        mask &= before & fresh & after & fresh_after
    return mask


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index ranges where ``mask`` is True."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)))


def stationary_segments(gyro_t: np.ndarray, rate_radps: np.ndarray, at_rest: np.ndarray,
                        dt_s: float, min_length_s: float) -> list[tuple[int, int]]:
    """
    [start, end) ranges of steady gyro samples at rest, each at least ``min_length_s`` long.

    A stretch at rest is trimmed by EDGE_S at both ends and cut at gyro gaps longer than 1.5 dt;
    then its 1 s blocks whose mean lies more than STEADY_SIGMAS robust spreads of the block means
    (at least the white noise a block mean has) from their median are cut out (a creep, a turn).
    """
    gaps = np.flatnonzero(np.diff(gyro_t) > 1.5 * dt_s) + 1
    mask = at_rest.copy()
    mask[gaps] = False  # a gap ends a stretch
    edge = int(round(EDGE_S / dt_s))
    block = max(2, int(round(BLOCK_S / dt_s)))
    min_samples = int(math.ceil(min_length_s / dt_s))
    out = []
    for start, end in _runs(mask):
        start, end = start + edge, end - edge
        blocks = (end - start) // block
        if blocks < 2:
            continue
        rate = rate_radps[start:start + blocks * block].reshape(blocks, block)
        means = rate.mean(axis=1)
        white = robust_std(rate - means[:, None]) / math.sqrt(block)
        spread = max(robust_std(means), white)
        steady = np.abs(means - np.median(means)) <= STEADY_SIGMAS * spread
        for first, last in _runs(steady):
            a, b = start + first * block, start + last * block
            if b - a >= min_samples:
                out.append((a, b))
    return out


@dataclass(frozen=True)
class LagFit:
    """Odometer lag and scale against GPS speed."""

    lag_s: float
    scale: float            # k: GPS speed / odometer speed
    rms_mps: float          # residual at the best grid lag
    epochs: int
    grid_s: np.ndarray
    cost: np.ndarray        # mean squared residual per grid lag (m/s)^2
    offset: OffsetEstimate | None  # GPS speed = k (odometer + offset), as the engine learns it
    offset_cells_mps: tuple[np.ndarray, np.ndarray]  # its points: cell means, odometer and GPS

    @property
    def odometer_error(self) -> float:
        """The odometer's scale error: it reads (1 + error) times the GPS speed."""
        return 1.0 / self.scale - 1.0


def odometer_lag(odo_t: np.ndarray, odo_mps: np.ndarray, gps_t: np.ndarray,
                 gps_speed_mps: np.ndarray, max_gap_s: float,
                 grid_s: np.ndarray = LAG_GRID_S) -> LagFit | None:
    """
    The lag and least-squares scale of the odometer against GPS speed (None: no epoch fits).

    At each lag L the odometer is interpolated at t + L (linearly, only between readings at most
    ``max_gap_s`` apart), at the GPS epochs above MIN_GPS_SPEED_MPS whose t + L lies inside the
    odometer's record for every L of the grid (the same epochs for every L).
    """
    search = _lag_search(odo_t, odo_mps, gps_t, gps_speed_mps, max_gap_s, grid_s)
    if search is None:
        return None
    t, speed, lag, cost = search
    magnitude = np.abs(odo_mps)
    odo = np.interp(t + lag, odo_t, magnitude)
    scale = float(odo @ speed) / float(odo @ odo)
    offset = _odometer_offset(t, speed, odo, odo_t, magnitude)
    return LagFit(lag_s=lag, scale=scale, rms_mps=math.sqrt(float(np.min(cost))),
                  epochs=int(t.size), grid_s=grid_s, cost=cost, offset=offset.estimate(),
                  offset_cells_mps=offset.cell_means())


def _lag_search(odo_t: np.ndarray, odo_mps: np.ndarray, gps_t: np.ndarray,
                gps_speed_mps: np.ndarray, max_gap_s: float, grid_s: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray] | None:
    """``odometer_lag``'s epochs (t, GPS speed), lag and cost per grid lag; None: too few."""
    fast = gps_speed_mps > MIN_GPS_SPEED_MPS
    t, speed = gps_t[fast], gps_speed_mps[fast]
    usable = np.ones(t.size, dtype=bool)
    for lag in (grid_s[0], grid_s[-1]):
        index = np.searchsorted(odo_t, t + lag)
        inside = (index > 0) & (index < odo_t.size)
        index = np.clip(index, 1, max(odo_t.size - 1, 1))
        usable &= inside & (odo_t[index] - odo_t[index - 1] <= max_gap_s)
    t, speed = t[usable], speed[usable]
    if t.size < 10:
        return None
    magnitude = np.abs(odo_mps)
    cost = np.empty(grid_s.size)
    for k, lag in enumerate(grid_s):
        odo = np.interp(t + lag, odo_t, magnitude)
        power = float(odo @ odo)
        if power == 0.0:
            return None  # the odometer reads zero while GPS moves: no scale, no lag
        cost[k] = float(np.mean((speed - float(odo @ speed) / power * odo) ** 2))
    return t, speed, parabola_minimum(grid_s, cost), cost


@dataclass(frozen=True)
class LagWindow:
    """The odometer lag over one window of the drive (``lag_drift``)."""

    start_s: float
    end_s: float
    lag_s: float
    epochs: int


def lag_drift(odo_t: np.ndarray, odo_mps: np.ndarray, gps_t: np.ndarray,
              gps_speed_mps: np.ndarray, max_gap_s: float,
              window_s: float = LAG_DRIFT_WINDOW_S) -> tuple[LagWindow, ...]:
    """
    ``odometer_lag`` over consecutive windows of ``window_s`` of GPS time.

    Only windows with at least LAG_DRIFT_MIN_EPOCHS epochs at speed count. An odometer
    logger's clock that drifts against the GPS makes the lag change over a drive (Kingston's:
    -0.50 s in its first 15 min, 0.00 s in its last), which one lag for the whole drive averages.
    """
    if gps_t.size == 0:
        return ()
    out = []
    for start in np.arange(float(gps_t[0]), float(gps_t[-1]), window_s):
        inside = (gps_t >= start) & (gps_t < start + window_s)
        search = _lag_search(odo_t, odo_mps, gps_t[inside], gps_speed_mps[inside], max_gap_s,
                             LAG_GRID_S)
        if search is not None and search[0].size >= LAG_DRIFT_MIN_EPOCHS:
            out.append(LagWindow(float(start), float(min(start + window_s, gps_t[-1])),
                                 search[2], int(search[0].size)))
    return tuple(out)


def _odometer_offset(t: np.ndarray, gps_mps: np.ndarray, odo_at_lag_mps: np.ndarray,
                     odo_t: np.ndarray, odo_mps: np.ndarray) -> OdometerOffset:
    """
    The engine's odometer offset statistics (``core.calibration``) over the whole drive.

    Its steady epochs: the odometer at speed and changing less than OFFSET_MAX_CHANGE_MPS
    from t - 1 s to t + 1 s; the odometer read at the lag.
    """
    before, after = np.interp(t - 1.0, odo_t, odo_mps), np.interp(t + 1.0, odo_t, odo_mps)
    steady = ((np.abs(after - before) < OFFSET_MAX_CHANGE_MPS)
              & (np.minimum(np.minimum(before, after), odo_at_lag_mps) >= MIN_GPS_SPEED_MPS))
    offset = OdometerOffset()
    for odo, gps in zip(odo_at_lag_mps[steady], gps_mps[steady]):
        offset.observe(float(odo), float(gps))
    return offset


@dataclass(frozen=True)
class PositionNoise:
    """The GPS position error per axis from fixes against integrated GPS velocity."""

    baselines_s: tuple[float, ...]
    std_m: tuple[float, ...]   # s(T) per baseline (mean of east and north)
    pairs: tuple[int, ...]

    @property
    def white_m(self) -> float:
        """The s(T) of the shortest baseline: the error that changes from one fix to the next."""
        return self.std_m[0]

    @property
    def total_m(self) -> float:
        """
        The largest s(T): the error's full std once its correlation has died.

        A bound from below when the error lasts longer than the longest baseline.
        """
        return max(self.std_m)


def position_noise(t_s: np.ndarray, east_m: np.ndarray, north_m: np.ndarray,
                   v_east_mps: np.ndarray, v_north_mps: np.ndarray, velocity_std_mps: float,
                   max_interval_s: float, baselines_s: tuple[float, ...] = BASELINES_S
                   ) -> PositionNoise | None:
    """
    s(T) of the GPS position error (see the module docstring); None without a usable baseline.

    Fixes and velocities are at the same epochs ``t_s``; a baseline spans no interval longer
    than ``max_interval_s``; ``velocity_std_mps`` (per axis, white) is taken out of var(d).
    """
    if t_s.size < 3:
        return None
    dt = np.diff(t_s)
    integral_e = np.concatenate(([0.0], np.cumsum(0.5 * (v_east_mps[1:] + v_east_mps[:-1]) * dt)))
    integral_n = np.concatenate(([0.0], np.cumsum(0.5 * (v_north_mps[1:] + v_north_mps[:-1])
                                                  * dt)))
    broken = np.concatenate(([0], np.cumsum(dt > max_interval_s)))  # the interval count so far
    kept, stds, pairs = [], [], []
    for baseline in baselines_s:
        end = np.searchsorted(t_s, t_s + baseline - 1e-6)
        ok = end < t_s.size
        start = np.flatnonzero(ok)
        end = end[ok]
        ok = (broken[end] == broken[start]) & (np.abs(t_s[end] - t_s[start] - baseline) < 0.5)
        start, end = start[ok], end[ok]
        if start.size < 10:
            continue
        span = t_s[end] - t_s[start]
        variances = []
        for p, integral in ((east_m, integral_e), (north_m, integral_n)):
            d = p[end] - p[start] - (integral[end] - integral[start])
            variances.append(max(robust_std(d) ** 2 - velocity_std_mps ** 2
                                 * float(np.mean(span)), 0.0) / 2.0)
        kept.append(baseline)
        stds.append(math.sqrt(0.5 * (variances[0] + variances[1])))
        pairs.append(int(start.size))
    if not kept:
        return None
    return PositionNoise(tuple(kept), tuple(stds), tuple(pairs))
