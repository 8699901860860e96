"""
Online self-calibration: sensor figures the data tells, learned while driving, bounded and slow.

The configured values are a prior; what is learned replaces them only once enough is seen, and
only in the direction that keeps the filter honest:

- ``OdometerLag``: the odometer's latency against the GPS speed (least squares over a grid of
  lags), once enough epochs where the speed changes were seen; the odometer scale itself is a
  state of the filter.
- ``OdometerOffset``: an additive odometer error (GPS speed = k (odometer + offset)), from the
  steady epochs at speed, one point per 1 km/h cell of the odometer speed. OBD-II reports
  whole km/h; one that truncates reads 0.5 km/h (0.14 m/s) low at every speed, which the scale
  state cannot take: a 120 s outage of stop-and-go loses metres along the track. Applied at its
  lower confidence bound (estimate less two standard errors) while four standard errors away
  from zero.
- ``gyro_noise``: the white noise density at rest (``stops.RestNoise``, from GPS-confirmed
  stops) times ``DRIVING_NOISE_FACTOR`` (vibration and the unmodelled errors of driving), kept
  within [prior / 10, 10 prior].
- ``BiasInstability``: the Gauss-Markov bias std from the GPS-confirmed stops. Two stops Dt
  apart whose mean rates differ by d: E[d^2] = 2 sigma_b^2 (1 - exp(-Dt / tau)) + N^2 / T1 +
  N^2 / T2 (eq. 5's bias with the configured tau, N the at-rest density, T the stop lengths),
  so sigma_b^2 is a least-squares fit over consecutive pairs. Reported, not applied: the bias
  seen at rest lacks what the bias state absorbs while driving (the rate-dependent errors the
  model does not have); on a gyro with a strong rate nonlinearity the tightened bias model
  cost one 120 s outage 79.6 m instead of 27.9 m (docs/measurements.md).
- ``CourseBias``: the Gauss-Markov bias std the GPS courses say while driving, by maximum
  likelihood over a bank of heading-error filters, one per candidate std. Each sees the same
  data, the gyro integrated without any correction against the GPS course, so what the bias
  state has to absorb while driving (rate-dependent errors too) is in it. Applied to tighten
  only, with a margin (``COURSE_BIAS_MARGIN``): the defaults are a MEMS gyro's, and a tactical
  gyro held to them lets its azimuth follow the GPS velocity noise.
- ``InnovationScale``: the mean normalized innovation squared per dimension (NIS / m) of the
  accepted GPS position and velocity updates. Above 1 the receiver claims too much: its std is
  scaled up by sqrt(mean) (at most ``MAX_GNSS_NOISE_SCALE``). Below 1 nothing changes: GPS errors
  are correlated over tens of seconds, and a filter that believed the fixes more than the
  receiver says would be overconfident.
"""

from collections import deque
from dataclasses import dataclass
import json
import math
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.frames import wrap_pi
from riss_kfpci.core.smoother import course_std_rad
from riss_kfpci.core.thermal import PooledSums

LAG_STEP_S = 0.05
LAG_GRID_S = np.round(np.arange(-1.0, 1.0 + 1e-9, LAG_STEP_S), 10)
LAG_WINDOW_S = 4.0              # odometer readings kept (covers the grid around an epoch)
LAG_MAX_PENDING = 100           # GPS epochs waiting for the odometer to reach past them
LAG_MIN_SPEED_MPS = 2.0         # epochs at lower speeds say little (OBD quantization, cut-off)
LAG_MIN_ACCEL_MPS2 = 0.3        # only a speed that changes shows the lag
LAG_MIN_EPOCHS = 100            # accelerating epochs before the lag is used
LAG_MEMORY_EPOCHS = 3000        # older epochs fade (forgetting factor 1 - 1/memory)
LAG_MIN_SSE_GAIN = 0.02         # the best lag must cut SSE(prior lag) by this fraction
LAG_UPDATE_S = 0.05             # a learned lag this far from the one in use replaces it
# A drifting clock (the odometer's logger and the GPS receiver apart by ~100 ppm: Kingston's
# lag goes from -0.50 s to 0.00 s over the hour) moves the lag linearly in time: the lag of
# each chunk of the drive, a straight line through them, its value now.
LAG_CHUNK_S = 300.0             # the drive is cut into chunks this long
LAG_CHUNK_MIN_EPOCHS = 10       # accelerating epochs before a chunk's lag counts
LAG_DRIFT_MIN_CHUNKS = 3        # chunks before a drift is fitted (a line and its spread)
LAG_DRIFT_MAX_CHUNKS = 12       # the newest kept (an hour)
LAG_DRIFT_QUANTILE = 0.995      # a slope inside this two-sided Student t interval is no drift

OFFSET_CELL_MPS = 1.0 / 3.6     # odometer speed cells: OBD-II reports whole km/h
OFFSET_MAX_CHANGE_MPS = 0.4     # a steady epoch: the odometer moves less over the lag grid's 2 s
OFFSET_MAX_RESIDUAL_MPS = 0.5   # plus OFFSET_MAX_RESIDUAL_FRACTION of the speed: a GPS speed
OFFSET_MAX_RESIDUAL_FRACTION = 0.05  # further off the odometer is an outlier, not an offset
OFFSET_MIN_CELL_EPOCHS = 3      # epochs in a cell before it counts
OFFSET_MIN_CELLS = 10           # cells before the offset is estimated
OFFSET_MIN_SIGNIFICANCE = 4.0   # standard errors from zero while it is used (looked at often)
OFFSET_SHRINK_SIGMAS = 2.0      # used at its lower bound: the estimate less this many std
MAX_OFFSET_MPS = 0.5            # learned within +-this
OFFSET_UPDATE_MPS = 0.02        # a learned offset this far from the one in use replaces it

DRIVING_NOISE_FACTOR = 2.0      # the gyro noise while driving over its density at rest
NOISE_MIN_BLOCKS = 30           # confirmed stop windows before the rest noise is used
NOISE_BOUND_FACTOR = 10.0       # learned noise within [prior / this, prior * this]
NOISE_UPDATE_FRACTION = 0.1     # a learned noise this far (relative) replaces the one in use

BIAS_MIN_PAIRS = 8              # consecutive pairs of confirmed stops before sigma_b is used
BIAS_MAX_PAIRS = 200            # the newest pairs kept
BIAS_MIN_STOP_S = 3.0           # a shorter stop's mean rate is too noisy to compare

# The bank's candidate bias stds (rad/s): 0.0004 (1.4 deg/h) to 0.1 deg/s, a factor 10^0.2 apart.
COURSE_BIAS_GRID_RADPS = np.radians(np.logspace(-3.4, -1.0, 13))
COURSE_MIN_SPEED_MPS = 3.0      # a slower car's course is too noisy (and may be reversing)
COURSE_GATE_SIGMA = 5.0         # a course further off than this counts as one at the gate
# At most one course a second: a 5-20 Hz receiver's velocity errors are correlated over
# fractions of a second, and counted as independent they would narrow the bound.
COURSE_MIN_INTERVAL_S = 0.95
COURSE_MIN_EPOCHS = 300         # courses used before the estimate is decided on
COURSE_MIN_SPAN_S = 600.0       # and the time they span (the bias wanders over minutes)
# The upper bound of the std: the likelihood ratio test at 95 % (chi-square, 1 degree of
# freedom: 2 dLL = 3.84). A tactical gyro's courses cannot tell 1 deg/h from 5: the bound, not
# the flat maximum, is what they say.
COURSE_BIAS_LOG_RATIO = 1.92
# The KF's bias state absorbs more than the bias the courses show (OBD errors, a turn's scale
# error): it is given this many times the bound, and never more than the prior.
COURSE_BIAS_MARGIN = 2.0
COURSE_BIAS_UPDATE_FRACTION = 0.25  # a learned std this far (relative) replaces the one in use

NIS_MEMORY_UPDATES = 300        # the innovation statistics' time constant (accepted updates)
NIS_MIN_UPDATES = 100           # updates before the scale is used
MAX_GNSS_NOISE_SCALE = 4.0      # of the variance (a std at most twice the receiver's)
NIS_UPDATE_FRACTION = 0.1       # a scale this far (relative) from the one in use replaces it
CALIBRATION_FILE_VERSION = 1


class OdometerLag:
    """
    The odometer's lag against the GPS speed, by least squares over a grid of lags.

    An odometer that lags by L reports at t + L the speed of t: at each GPS velocity epoch t
    at speed, x(L) = the odometer readings interpolated at t + L (once they reach past
    t + max L) and y = the GPS speed; with each lag's least-squares scale s(L) = Sxy / Sxx the
    residual is SSE(L) = Syy - Sxy^2 / Sxx. Its minimum, refined by a parabola through the
    neighbours, is the lag (``odo_lag_s``; the engine extrapolates the readings that far).
    """

    def __init__(self) -> None:
        self._sums = _LagSums()  # forgetting over LAG_MEMORY_EPOCHS
        self._readings: deque[tuple[float, float]] = deque()  # (s, |m/s|), the last few s
        self._pending: deque[tuple[float, float]] = deque()   # GPS epochs waiting: (s, m/s)
        self.epochs = 0  # epochs used while the speed changed (where a lag shows)
        self.lag_in_use_s = 0.0  # where ``offset`` reads the odometer
        self.offset = OdometerOffset()  # fed the steady epochs
        self._chunk = _LagChunk()
        self._chunks: deque[_LagChunk] = deque(maxlen=LAG_DRIFT_MAX_CHUNKS)  # closed ones
        self.drift_s_per_s = 0.0  # the lag's drift in use (0: none found)
        self.latest_s = 0.0  # the newest epoch used

    def observe_odometer(self, time_s: float, speed_mps: float) -> None:
        """An odometer reading (s on any fixed origin); a step back in time starts over."""
        readings = self._readings
        if readings and time_s <= readings[-1][0]:
            readings.clear()
            self._pending.clear()
            self._chunk = _LagChunk()
            self._chunks.clear()
        readings.append((time_s, abs(speed_mps)))
        while readings[0][0] < time_s - LAG_WINDOW_S:
            readings.popleft()
        latest = LAG_GRID_S[-1]
        while self._pending and self._pending[0][0] + latest <= time_s:
            self._use(*self._pending.popleft())

    def observe_gnss_speed(self, time_s: float, speed_mps: float) -> None:
        """
        A GPS speed at ``time_s``: a velocity epoch's, or two fixes' mean at their middle.

        One not after the last waiting is skipped; a step back beyond the odometer window
        drops those waiting.
        """
        pending = self._pending
        if pending and time_s <= pending[-1][0]:
            if time_s < pending[-1][0] - LAG_WINDOW_S:
                pending.clear()
            else:
                return
        if speed_mps >= LAG_MIN_SPEED_MPS:
            self._pending.append((time_s, speed_mps))
            if len(self._pending) > LAG_MAX_PENDING:
                self._pending.popleft()

    def _use(self, time_s: float, gnss_mps: float) -> None:
        times = np.fromiter((t for t, _ in self._readings), float, len(self._readings))
        if times.size < 2 or times[0] > time_s + LAG_GRID_S[0]:
            return
        speeds = np.fromiter((v for _, v in self._readings), float, len(self._readings))
        predicted = np.interp(time_s + LAG_GRID_S, times, speeds)
        if predicted.min() < LAG_MIN_SPEED_MPS:
            return
        self._sums.add(predicted, gnss_mps, keep=1.0 - 1.0 / LAG_MEMORY_EPOCHS)
        step_s = float(LAG_GRID_S[-1] - LAG_GRID_S[0])
        change = abs(predicted[-1] - predicted[0])
        self._add_to_chunk(time_s, predicted, gnss_mps)
        if change >= LAG_MIN_ACCEL_MPS2 * step_s:
            self.epochs += 1
            self._chunk.epochs += 1
        elif change < OFFSET_MAX_CHANGE_MPS:
            self.offset.observe(float(np.interp(self.lag_in_use_s, LAG_GRID_S, predicted)),
                                gnss_mps)

    def _add_to_chunk(self, time_s: float, predicted: np.ndarray, gnss_mps: float) -> None:
        """The epoch into the current chunk; a chunk that is full is closed first."""
        chunk = self._chunk
        if chunk.start_s is not None and time_s - chunk.start_s >= LAG_CHUNK_S:
            if chunk.epochs >= LAG_CHUNK_MIN_EPOCHS:
                chunk.lag_s = parabola_minimum(LAG_GRID_S, chunk.sse())
                self._chunks.append(chunk)
            chunk = self._chunk = _LagChunk()
        chunk.add_epoch(time_s, predicted, gnss_mps)
        self.latest_s = time_s

    def sse(self) -> np.ndarray:
        """SSE(L) over ``LAG_GRID_S`` with each lag's least-squares scale."""
        return self._sums.sse()

    def drift(self) -> tuple[float, float] | None:
        """
        The lag now and its drift (s, s/s) from the closed chunks' lags, or None (no drift).

        The weighted (by accelerating epochs) least-squares line through the chunks' lags,
        at the newest epoch; None with fewer than ``LAG_DRIFT_MIN_CHUNKS`` chunks, a slope
        inside its ``LAG_DRIFT_QUANTILE`` Student t interval, or one that moved the lag by
        less than ``LAG_UPDATE_S`` over the chunks' span.
        """
        if len(self._chunks) < LAG_DRIFT_MIN_CHUNKS:
            return None
        times = np.array([chunk.mean_time_s for chunk in self._chunks])
        lags = np.array([chunk.lag_s for chunk in self._chunks])
        weights = np.array([chunk.epochs for chunk in self._chunks], dtype=float)
        weights /= np.sum(weights)
        centre = float(weights @ times)
        dt = times - centre
        sxx = float(weights @ dt ** 2)
        if not sxx > 0.0:
            return None
        mean = float(weights @ lags)
        slope = float(weights @ (dt * (lags - mean))) / sxx
        residual = lags - mean - slope * dt
        n_effective = 1.0 / float(weights @ weights)
        dof = len(lags) - 2
        standard_error = math.sqrt(float(weights @ residual ** 2) / dof / (sxx * n_effective))
        if abs(slope) * float(np.ptp(times)) < LAG_UPDATE_S:
            return None  # a drift too small to change the lag in use
        from scipy.special import stdtrit  # here: the node's --help imports this module
        if abs(slope) < float(stdtrit(dof, LAG_DRIFT_QUANTILE)) * standard_error:
            return None
        now = mean + slope * (self.latest_s - centre)
        return min(max(now, float(LAG_GRID_S[0])), float(LAG_GRID_S[-1])), slope

    def estimate_s(self, prior_s: float) -> float | None:
        """
        The lag (s), or None until enough is seen or when it does not beat the prior.

        With a drift (``drift``) the drift line's lag now, if the line beats the prior over
        the chunks (``LAG_MIN_SSE_GAIN``); else the best lag of the forgetting sums, if that
        beats the prior there.
        """
        self.drift_s_per_s = 0.0
        if self.epochs < LAG_MIN_EPOCHS:
            return None
        drift = self.drift()
        if drift is not None:
            now, slope = drift
            at_line = at_prior = 0.0
            for chunk in self._chunks:
                sse = chunk.sse()
                line_s = now + slope * (chunk.mean_time_s - self.latest_s)
                at_line += float(np.interp(line_s, LAG_GRID_S, sse))
                at_prior += float(np.interp(prior_s, LAG_GRID_S, sse))
            if _beats(at_line, at_prior):
                self.drift_s_per_s = slope
                return now
        sse = self.sse()
        if not _beats(float(np.min(sse)), float(np.interp(prior_s, LAG_GRID_S, sse))):
            return None
        return parabola_minimum(LAG_GRID_S, sse)


def _beats(sse_s2: float, prior_sse_s2: float) -> bool:
    """A lag's SSE at least ``LAG_MIN_SSE_GAIN`` below the prior lag's."""
    return prior_sse_s2 > 0.0 and sse_s2 <= (1.0 - LAG_MIN_SSE_GAIN) * prior_sse_s2


class _LagSums:
    """Sxx(L), Sxy(L) and Syy of the lag fit (``OdometerLag``), optionally forgetting."""

    def __init__(self) -> None:
        self.sxx, self.sxy, self.syy = np.zeros(LAG_GRID_S.size), np.zeros(LAG_GRID_S.size), 0.0

    def add(self, predicted: np.ndarray, gnss_mps: float, keep: float = 1.0) -> None:
        """One epoch: the odometer at each grid lag and the GPS speed; older sums times keep."""
        self.sxx = keep * self.sxx + predicted * predicted
        self.sxy = keep * self.sxy + predicted * gnss_mps
        self.syy = keep * self.syy + gnss_mps * gnss_mps

    def sse(self) -> np.ndarray:
        """SSE(L) = Syy - Sxy(L)^2 / Sxx(L): the residual with each lag's least-squares scale."""
        safe = np.where(self.sxx > 0.0, self.sxx, 1.0)
        return self.syy - np.where(self.sxx > 0.0, self.sxy ** 2 / safe, 0.0)


class _LagChunk(_LagSums):
    """The lag sums of one chunk of the drive (``LAG_CHUNK_S``), without forgetting."""

    def __init__(self) -> None:
        super().__init__()
        self.start_s: float | None = None
        self.time_sum_s, self.count, self.epochs = 0.0, 0, 0
        self.lag_s = math.nan  # its best lag, once closed

    def add_epoch(self, time_s: float, predicted: np.ndarray, gnss_mps: float) -> None:
        if self.start_s is None:
            self.start_s = time_s
        self.add(predicted, gnss_mps)
        self.time_sum_s += time_s
        self.count += 1

    @property
    def mean_time_s(self) -> float:
        return self.time_sum_s / self.count


def parabola_minimum(grid_s: np.ndarray, cost: np.ndarray) -> float:
    """The grid lag of the least cost, refined by a parabola through it and its neighbours."""
    best = int(np.argmin(cost))
    lag = float(grid_s[best])
    if 0 < best < cost.size - 1:
        left, mid, right = (float(v) for v in cost[best - 1:best + 2])
        curvature = left - 2.0 * mid + right
        if curvature > 0.0:
            lag += 0.5 * float(grid_s[1] - grid_s[0]) * (left - right) / curvature
    return lag


@dataclass(frozen=True)
class OffsetEstimate:
    """GPS speed = k (odometer + offset_mps) over ``cells`` cells of the odometer speed."""

    offset_mps: float
    std_mps: float
    cells: int
    scale: float = 1.0  # k

    @property
    def significant(self) -> bool:
        """At least ``OFFSET_MIN_SIGNIFICANCE`` standard errors from zero: used."""
        return abs(self.offset_mps) >= OFFSET_MIN_SIGNIFICANCE * self.std_mps

    @property
    def lower_bound_mps(self) -> float:
        """The offset less ``OFFSET_SHRINK_SIGMAS`` standard errors, toward zero, bounded."""
        size = min(abs(self.offset_mps) - OFFSET_SHRINK_SIGMAS * self.std_mps, MAX_OFFSET_MPS)
        return math.copysign(max(size, 0.0), self.offset_mps)


class OdometerOffset:
    """
    An additive odometer error by least squares over the cell means of steady epochs.

    Each steady epoch at speed (odometer x, GPS speed y) goes to the 1 km/h cell of x. A cell's
    mean (x, y) is one point: the epochs of one cruise share their quantization error, the
    cells do not. Over the cells, y = a + b x; the offset is a / b, its standard error from the
    cells' scatter. An odometer that rounds gives about zero; one that truncates, 0.14 m/s.
    """

    def __init__(self) -> None:
        self._cells: dict[int, list[float]] = {}  # cell: [epochs, sum x, sum y]

    def observe(self, odometer_mps: float, gnss_mps: float) -> None:
        """A steady epoch at speed; a GPS speed too far from the odometer is skipped."""
        limit = OFFSET_MAX_RESIDUAL_MPS + OFFSET_MAX_RESIDUAL_FRACTION * odometer_mps
        if not abs(gnss_mps - odometer_mps) < limit:
            return
        sums = self._cells.setdefault(int(odometer_mps // OFFSET_CELL_MPS), [0.0, 0.0, 0.0])
        sums[0] += 1.0
        sums[1] += odometer_mps
        sums[2] += gnss_mps

    @property
    def mean_speed_mps(self) -> float:
        """The mean odometer speed of the steady epochs seen (nan: none)."""
        epochs = sum(v[0] for v in self._cells.values())
        return sum(v[1] for v in self._cells.values()) / epochs if epochs else math.nan

    def cell_means(self) -> tuple[np.ndarray, np.ndarray]:
        """The mean odometer and GPS speed of each cell with enough epochs (m/s)."""
        sums = np.array([v for v in self._cells.values() if v[0] >= OFFSET_MIN_CELL_EPOCHS])
        if sums.size == 0:
            return np.empty(0), np.empty(0)
        return sums[:, 1] / sums[:, 0], sums[:, 2] / sums[:, 0]

    def estimate(self) -> OffsetEstimate | None:
        """The offset and its standard error, or None until enough cells."""
        x, y = self.cell_means()
        if x.size < OFFSET_MIN_CELLS:
            return None
        design = np.column_stack((np.ones_like(x), x))
        (intercept, slope), *_ = np.linalg.lstsq(design, y, rcond=None)
        residual = y - design @ (intercept, slope)
        variance = float(residual @ residual) / (x.size - 2)
        intercept_var = variance * float(np.linalg.inv(design.T @ design)[0, 0])
        if not slope > 0.0:
            return None
        return OffsetEstimate(float(intercept / slope), math.sqrt(intercept_var) / float(slope),
                              int(x.size), float(slope))


def scale_error_after_offset(scale_error: float, mean_speed_mps: float, old_mps: float,
                             new_mps: float) -> float:
    """
    The odometer scale error s' that keeps the speed at the mean speed v across an offset change.

    The scale state took what it could of the offset before it was known: (1 + s) (v + old) =
    (1 + s') (v + new), or the two would count it twice until GPS pulls s back (Kingston, seeds
    0-3, without this: 4.24 / 5.75 m at 60 / 120 s, with it 3.63 / 4.55). Unchanged without a
    mean speed.
    """
    if new_mps == old_mps or not mean_speed_mps > 0.0:
        return scale_error
    return (1.0 + scale_error) * (mean_speed_mps + old_mps) / (mean_speed_mps + new_mps) - 1.0


class BiasInstability:
    """Pairs of consecutive GPS-confirmed stops: (Dt s, d^2, noise variance of d)."""

    def __init__(self) -> None:
        self._pairs: deque[tuple[float, float, float]] = deque(maxlen=BIAS_MAX_PAIRS)
        self._last: tuple[float, float, float] | None = None  # (mid s, mean rad/s, length s)

    @property
    def pairs(self) -> int:
        return len(self._pairs)

    def observe_stop(self, mid_s: float, mean_rate_radps: float, duration_s: float,
                     rest_density_radps: float) -> None:
        """A confirmed stop: its mid time, mean rate (raw less Earth), length; the rest noise."""
        if duration_s < BIAS_MIN_STOP_S or not math.isfinite(mean_rate_radps):
            return
        last = self._last
        if last is not None and mid_s > last[0]:
            noise = rest_density_radps ** 2 * (1.0 / duration_s + 1.0 / last[2])
            self._pairs.append((mid_s - last[0], (mean_rate_radps - last[1]) ** 2, noise))
        self._last = (mid_s, mean_rate_radps, duration_s)

    def estimate_radps(self, corr_time_s: float) -> float | None:
        """sigma_b (rad/s) for the correlation time, or None until enough pairs."""
        if len(self._pairs) < BIAS_MIN_PAIRS:
            return None
        pairs = np.array(self._pairs)
        gain = 2.0 * -np.expm1(-pairs[:, 0] / corr_time_s)
        excess = pairs[:, 1] - pairs[:, 2]
        variance = float(gain @ excess / (gain @ gain))
        return math.sqrt(max(variance, 0.0))


class CourseBias:
    """
    The gyro bias std the GPS courses say, by maximum likelihood over a bank of filters.

    Every candidate sigma of ``COURSE_BIAS_GRID_RADPS`` has a filter of the error e of the
    azimuth integrated from the raw yaw rate (no bias compensation, no KF correction), with a
    constant bias b0 and a first-order Gauss-Markov bias g (eq. 5, the configured tau):

        e_k = e_(k-1) + (b0 + g_(k-1)) dt,  g_k = phi g_(k-1) + w,  var(w) = sigma^2 (1 - phi^2),

    plus the angle random walk N^2 dt in e. Its measurement is z = A_free - A_GPS at each GPS
    velocity above ``COURSE_MIN_SPEED_MPS`` whose course is a heading (``course_std_rad``: not
    in a turn), at most one a second. The log likelihood of the courses (the innovations'
    normal density, a course beyond the gate counting as one at it) ranks the candidates; a
    parabola in log sigma through the best and its neighbours refines the maximum.
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget everything (a clock step back)."""
        n = COURSE_BIAS_GRID_RADPS.size
        self._azimuth_rad = 0.0     # the raw yaw rate integrated (azimuth sense: clockwise)
        self._epoch_turn_rad = 0.0  # since the last GPS velocity
        self._epoch_s: float | None = None  # of the last GPS velocity
        self._time_s: float | None = None  # of the last course used
        self._state: np.ndarray | None = None  # e, b0, g per candidate: (3, n)
        self._cov = np.zeros((3, 3, n))
        self.log_likelihood = np.zeros(n)
        self.epochs = 0
        self._first_s = math.nan

    def observe_gyro(self, rate_radps: float, dt_s: float) -> None:
        """An admitted gyro sample's yaw rate (counter-clockwise about up) over dt_s."""
        self.observe_rotation(rate_radps * dt_s)

    def observe_rotation(self, rotation_rad: float) -> None:
        """The yaw rate integrated over some interval (rad, counter-clockwise about up)."""
        self._azimuth_rad -= rotation_rad
        self._epoch_turn_rad -= rotation_rad

    def observe_course(self, time_s: float, v_east_mps: float, v_north_mps: float,
                       velocity_std_mps: float, noise: EngineConfig) -> None:
        """
        A GPS velocity (s on any fixed origin) with its std.

        ``noise`` gives the ARW, tau and the initial bias std. Slow or turning epochs only
        carry the integration on.
        """
        previous, last = self._epoch_s, self._time_s
        if previous is not None and time_s <= previous:
            if time_s < previous:
                self.reset()
            return
        turn, self._epoch_s, self._epoch_turn_rad = self._epoch_turn_rad, time_s, 0.0
        speed = math.hypot(v_east_mps, v_north_mps)
        if previous is None or speed < COURSE_MIN_SPEED_MPS or (
                last is not None and time_s - last < COURSE_MIN_INTERVAL_S):
            return
        rate = turn / (time_s - previous)
        std = float(course_std_rad(np.array(velocity_std_mps), np.array(speed),
                                   np.array(rate)))
        if not math.isfinite(std):
            return
        z = self._azimuth_rad - math.atan2(v_east_mps, v_north_mps)
        if self._state is None:
            self._start(z, std, noise)
            self._first_s = time_s
        else:
            assert last is not None
            self._predict(time_s - last, noise)
            self._update(z, std)
        self._time_s = time_s
        self.epochs += 1

    def _start(self, z_rad: float, std_rad: float, noise: EngineConfig) -> None:
        n = COURSE_BIAS_GRID_RADPS.size
        self._state = np.zeros((3, n))
        self._state[0] = z_rad
        self._cov = np.zeros((3, 3, n))
        self._cov[0, 0] = std_rad ** 2
        self._cov[1, 1] = noise.gyro_bias_init_std_radps ** 2
        self._cov[2, 2] = COURSE_BIAS_GRID_RADPS ** 2

    def _predict(self, dt_s: float, noise: EngineConfig) -> None:
        phi = math.exp(-dt_s / noise.gyro_bias_corr_time_s)
        x, P = self._state, self._cov
        assert x is not None
        F = np.array([[1.0, dt_s, dt_s], [0.0, 1.0, 0.0], [0.0, 0.0, phi]])
        x[:] = F @ x
        P[:] = np.einsum('ij,jkn,lk->iln', F, P, F)
        P[0, 0] += noise.gyro_noise_radps ** 2 * dt_s
        P[2, 2] += COURSE_BIAS_GRID_RADPS ** 2 * (1.0 - phi * phi)

    def _update(self, z_rad: float, std_rad: float) -> None:
        x, P = self._state, self._cov
        assert x is not None
        innovation = wrap_pi(z_rad - x[0])
        s = P[0, 0] + std_rad ** 2
        ratio = innovation * innovation / s
        gate = COURSE_GATE_SIGMA ** 2
        self.log_likelihood -= 0.5 * (np.minimum(ratio, gate) + np.log(2.0 * math.pi * s))
        inside = ratio <= gate
        gain = P[:, 0] / s  # (3, n)
        x += np.where(inside, gain * innovation, 0.0)
        P -= np.where(inside, np.einsum('in,jn->ijn', gain, P[0]), 0.0)

    @property
    def ready(self) -> bool:
        """Enough courses seen, over long enough, to decide on."""
        return (self.epochs >= COURSE_MIN_EPOCHS and self._time_s is not None
                and self._time_s - self._first_s >= COURSE_MIN_SPAN_S)

    def estimate_radps(self) -> float | None:
        """The maximum-likelihood bias std (rad/s), or None until enough courses are seen."""
        if not self.ready:
            return None
        ll = self.log_likelihood
        best = int(np.argmax(ll))
        log_sigma = math.log(COURSE_BIAS_GRID_RADPS[best])
        if 0 < best < ll.size - 1:
            left, mid, right = (float(v) for v in ll[best - 1:best + 2])
            curvature = left - 2.0 * mid + right
            if curvature < 0.0:
                step = math.log(COURSE_BIAS_GRID_RADPS[1] / COURSE_BIAS_GRID_RADPS[0])
                log_sigma += 0.5 * step * (left - right) / curvature
        return math.exp(log_sigma)

    def upper_bound_radps(self) -> float | None:
        """
        The largest bias std the courses do not reject (rad/s), or None.

        Where the log likelihood falls ``COURSE_BIAS_LOG_RATIO`` below its maximum above it
        (linear in log sigma between the candidates); None before the estimate or when it is
        above the grid.
        """
        if not self.ready:
            return None
        ll = self.log_likelihood
        floor = float(ll.max()) - COURSE_BIAS_LOG_RATIO
        log_grid = np.log(COURSE_BIAS_GRID_RADPS)
        for i in range(int(np.argmax(ll)), ll.size - 1):
            if ll[i + 1] < floor:
                fraction = (ll[i] - floor) / (ll[i] - ll[i + 1])
                return math.exp(log_grid[i] + fraction * (log_grid[i + 1] - log_grid[i]))
        return None

    def tightened_radps(self, prior_radps: float) -> float | None:
        """The bias std to use in place of the prior (margin times the bound), or None."""
        bound = self.upper_bound_radps()
        if bound is None or COURSE_BIAS_MARGIN * bound >= prior_radps:
            return None
        return COURSE_BIAS_MARGIN * bound


class InnovationScale:
    """Mean NIS per dimension of accepted updates (an exponential mean) and the R scale."""

    def __init__(self) -> None:
        self.mean = 1.0
        self.updates = 0

    def observe(self, nis: float, dimension: int) -> None:
        """One accepted update's NIS (of the scaled R) and the measurement's dimension."""
        self.updates += 1
        weight = 1.0 / min(self.updates, NIS_MEMORY_UPDATES)
        self.mean += weight * (nis / dimension - self.mean)

    def variance_scale(self, in_use: float) -> float:
        """
        The variance scale to use: the one in use times the mean NIS, at least 1.

        The NIS is of the scaled R, so the product converges where the mean NIS is 1.
        """
        if self.updates < NIS_MIN_UPDATES:
            return in_use
        return min(max(in_use * self.mean, 1.0), MAX_GNSS_NOISE_SCALE)


@dataclass(frozen=True)
class LearnedValues:
    """What the calibration learned (None: not yet), for EngineStatus and the diagnostics."""

    odo_lag_s: float | None = None
    lag_epochs: int = 0
    lag_drift_ppm: float = 0.0                     # the lag's drift in use (0: none found)
    odo_offset_mps: float | None = None            # in use (the estimate's lower bound)
    odo_offset_estimate: OffsetEstimate | None = None
    gyro_noise_radps: float | None = None
    gyro_bias_std_radps: float | None = None
    bias_stop_pairs: int = 0
    course_bias_std_radps: float | None = None    # the GPS courses' maximum likelihood
    course_bias_bound_radps: float | None = None  # and its 95 % upper bound
    course_epochs: int = 0
    rest_noise_radps: float = math.nan
    rest_noise_blocks: int = 0
    gnss_position_variance_scale: float = 1.0
    gnss_velocity_variance_scale: float = 1.0
    gnss_position_nis: float = math.nan
    gnss_velocity_nis: float = math.nan


class OnlineCalibration:
    """
    The engine's self-calibration: observes, decides, and gives the effective configuration.

    The engine feeds ``lag``, ``position_nis`` and ``velocity_nis`` and calls ``decide``
    periodically; ``effective(prior)`` is the user's configuration with the learned values in
    place of the prior ones (after a runtime reconfiguration too).
    """

    def __init__(self) -> None:
        self.lag = OdometerLag()
        self.bias = BiasInstability()
        self.courses = CourseBias()
        self.position_nis = InnovationScale()
        self.velocity_nis = InnovationScale()
        self.position_scale = 1.0  # in use: variance multiplier of the GPS fixes
        self.velocity_scale = 1.0  # and of the GPS velocities
        self._lag_s: float | None = None
        self._offset_mps: float | None = None
        self._gyro_noise: float | None = None
        self._bias_std: float | None = None
        self._course_bias: float | None = None
        self.rest_noise_radps = math.nan
        self.rest_noise_blocks = 0

    def observe_rest_noise(self, density_radps: float, blocks: int) -> None:
        """The at-rest noise density learned so far (stops.RestNoise) and its window count."""
        self.rest_noise_radps, self.rest_noise_blocks = density_radps, blocks

    def decide(self, in_use: EngineConfig, prior: EngineConfig) -> EngineConfig | None:
        """
        Decide on what was learned: a new effective configuration, or None if nothing moved.

        ``in_use``: the effective configuration now; ``prior``: the user's, whose values are
        the priors and bound the learned ones. The GPS noise scales change in place. With
        ``prior.self_calibration`` false (and ``learn_odo_lag``) the odometer lag alone.
        """
        changes: dict[str, float] = {}
        lag = self.lag.estimate_s(prior.odo_lag_s)
        if lag is not None:
            self._lag_s = lag
            if abs(lag - in_use.odo_lag_s) >= LAG_UPDATE_S:
                changes['odo_lag_s'] = lag
        self.lag.lag_in_use_s = changes.get('odo_lag_s', in_use.odo_lag_s)
        if not prior.self_calibration:  # learn_odo_lag: the lag alone
            return in_use.replace(**changes) if changes else None
        offset = self.lag.offset.estimate()
        if offset is not None:  # back to the prior when no longer significant
            self._offset_mps = offset.lower_bound_mps if offset.significant else None
            value = prior.odo_offset_mps if self._offset_mps is None else self._offset_mps
            if abs(value - in_use.odo_offset_mps) >= OFFSET_UPDATE_MPS:
                changes['odo_offset_mps'] = value
        if self.rest_noise_blocks >= NOISE_MIN_BLOCKS and math.isfinite(self.rest_noise_radps):
            bound = prior.gyro_noise_radps
            noise = min(max(DRIVING_NOISE_FACTOR * self.rest_noise_radps,
                            bound / NOISE_BOUND_FACTOR), bound * NOISE_BOUND_FACTOR)
            self._gyro_noise = noise
            current = in_use.gyro_noise_radps
            if abs(noise - current) > NOISE_UPDATE_FRACTION * current:
                changes['gyro_noise_radps'] = noise
        self._bias_std = self.bias.estimate_radps(prior.gyro_bias_corr_time_s)  # reported
        if self.courses.ready:
            self._course_bias = self.courses.tightened_radps(prior.gyro_bias_std_radps)
            bias = self._course_bias or prior.gyro_bias_std_radps
            current = in_use.gyro_bias_std_radps
            if abs(bias - current) > COURSE_BIAS_UPDATE_FRACTION * current:
                changes['gyro_bias_std_radps'] = bias
        for name, stats in (('position', self.position_nis), ('velocity', self.velocity_nis)):
            in_use_scale = getattr(self, f'{name}_scale')
            scale = stats.variance_scale(in_use_scale)
            if abs(scale - in_use_scale) > NIS_UPDATE_FRACTION * in_use_scale:
                setattr(self, f'{name}_scale', scale)
        if not changes:
            return None
        return in_use.replace(**changes)

    def effective(self, prior: EngineConfig) -> EngineConfig:
        """The user's configuration with what was learned so far."""
        changes: dict[str, float] = {}
        if self._lag_s is not None:
            changes['odo_lag_s'] = self._lag_s
        if not prior.self_calibration:  # learn_odo_lag: the lag alone
            return prior.replace(**changes) if changes else prior
        if self._offset_mps is not None:
            changes['odo_offset_mps'] = self._offset_mps
        if self._gyro_noise is not None:
            changes['gyro_noise_radps'] = self._gyro_noise
        if self._course_bias is not None:
            changes['gyro_bias_std_radps'] = min(self._course_bias, prior.gyro_bias_std_radps)
        return prior.replace(**changes) if changes else prior

    def learned(self) -> LearnedValues:
        """A snapshot of what was learned."""
        return LearnedValues(
            odo_lag_s=self._lag_s, lag_epochs=self.lag.epochs,
            lag_drift_ppm=1e6 * self.lag.drift_s_per_s,
            odo_offset_mps=self._offset_mps, odo_offset_estimate=self.lag.offset.estimate(),
            gyro_noise_radps=self._gyro_noise, gyro_bias_std_radps=self._bias_std,
            bias_stop_pairs=self.bias.pairs,
            course_bias_std_radps=self.courses.estimate_radps(),
            course_bias_bound_radps=self.courses.upper_bound_radps(),
            course_epochs=self.courses.epochs, rest_noise_radps=self.rest_noise_radps,
            rest_noise_blocks=self.rest_noise_blocks,
            gnss_position_variance_scale=self.position_scale,
            gnss_velocity_variance_scale=self.velocity_scale,
            gnss_position_nis=self.position_nis.mean if self.position_nis.updates else math.nan,
            gnss_velocity_nis=self.velocity_nis.mean if self.velocity_nis.updates else math.nan)

    def state(self) -> dict[str, float | int | None]:
        """What a restart needs (JSON-able): the values in use, not the raw statistics."""
        return {'version': CALIBRATION_FILE_VERSION, 'odo_lag_s': self._lag_s,
                'odo_offset_mps': self._offset_mps,
                'gyro_noise_radps': self._gyro_noise, 'gyro_bias_std_radps': self._bias_std,
                'gyro_bias_std_from_courses_radps': self._course_bias,
                'gnss_position_variance_scale': self.position_scale,
                'gnss_velocity_variance_scale': self.velocity_scale}

    def restore(self, state: Mapping[str, Any]) -> None:
        """
        Take a state saved earlier (``state``); ValueError when it is not one.

        The statistics start again: a value learned now replaces the restored one once enough
        is seen.
        """
        if not isinstance(state, Mapping) or state.get('version') != CALIBRATION_FILE_VERSION:
            raise ValueError(f'not a calibration state of version {CALIBRATION_FILE_VERSION}')
        lag, noise = state.get('odo_lag_s'), state.get('gyro_noise_radps')
        offset = state.get('odo_offset_mps')  # absent from files written before it was learned
        bias = state.get('gyro_bias_std_radps')
        course_bias = state.get('gyro_bias_std_from_courses_radps')
        scales = [state.get('gnss_position_variance_scale', 1.0),
                  state.get('gnss_velocity_variance_scale', 1.0)]
        for name, value, low, high in (('odo_lag_s', lag, LAG_GRID_S[0], LAG_GRID_S[-1]),
                                       ('odo_offset_mps', offset, -MAX_OFFSET_MPS,
                                        MAX_OFFSET_MPS),
                                       ('gyro_noise_radps', noise, 0.0, 1.0),
                                       ('gyro_bias_std_radps', bias, 0.0, 1.0),
                                       ('gyro_bias_std_from_courses_radps', course_bias,
                                        0.0, 1.0)):
            if value is not None and not (isinstance(value, (int, float))
                                          and low <= value <= high):
                raise ValueError(f'{name}: {value!r} is not a value in [{low:g}, {high:g}]')
        for value in scales:
            if not (isinstance(value, (int, float)) and 1.0 <= value <= MAX_GNSS_NOISE_SCALE):
                raise ValueError(f'a GPS noise scale {value!r} is not in '
                                 f'[1, {MAX_GNSS_NOISE_SCALE:g}]')
        self._lag_s = None if lag is None else float(lag)
        self._offset_mps = None if offset is None else float(offset)
        self._gyro_noise = None if noise is None else float(noise)
        self._bias_std = None if bias is None else float(bias)
        self._course_bias = None if course_bias is None else float(course_bias)
        self.position_scale, self.velocity_scale = (float(v) for v in scales)


def save_state(path: str | Path, state: Mapping[str, Any]) -> None:
    """Write a state as JSON under a temporary name, renamed when complete (OSError)."""
    target = Path(path)
    staging = target.with_name(f'.{target.name}.partial')
    staging.write_text(json.dumps(state, indent=1) + '\n', encoding='utf-8')
    os.replace(staging, target)


def load_state(path: str | Path) -> dict[str, Any]:
    """Read a saved state; ValueError naming the file if it is not one (OSError)."""
    try:
        state = json.loads(Path(path).read_text(encoding='utf-8'))
    except json.JSONDecodeError as error:
        raise ValueError(f'{path}: not a calibration file ({error})') from None
    try:
        OnlineCalibration().restore(state)
        rest_noise_of(state)
        PooledSums(state)  # the gyro temperature's sums (core.thermal)
    except ValueError as error:
        raise ValueError(f'{path}: {error}') from None
    return state


def rest_noise_of(state: Mapping[str, Any]) -> tuple[float | None, int]:
    """The saved at-rest noise density and its window count (None: not saved); ValueError."""
    density, blocks = state.get('rest_noise_radps'), state.get('rest_noise_blocks', 0)
    if density is None:
        return None, 0
    if not (isinstance(density, (int, float)) and 0.0 < density < 1.0
            and isinstance(blocks, int) and blocks >= 0):
        raise ValueError(f'rest noise {density!r} ({blocks!r} windows) is not a saved density')
    return float(density), blocks
