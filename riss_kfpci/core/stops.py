"""
Stop detection for the zero-angular-rate update (ZARU) and the heading hold.

The odometer alone cannot tell a stop: OBD speed reads zero below a few km/h while the car
still creeps and turns. The car counts as stopped only when

- the odometer has read still for ``stop_min_duration_s``: zero, or (an odometer that jitters at
  rest, a filtered wheel odometry) readings of at most ``STILL_READING_MAX_MPS`` whose mean over
  the last ``stop_window_s`` is at most ``STILL_MEAN_SPEED_MPS``,
- a recent GPS speed, if any, is below ``stop_gnss_speed_max_mps``, and
- the gyro's own statistics over the last ``stop_window_s`` say so: the window's mean rate, less
  the bias estimate and the Earth rate, lies within ``stop_test_sigmas`` of what the at-rest
  noise (averaged over the window) and the bias uncertainty allow, and the window's spread is
  within the chi-square bound of the at-rest noise.

The at-rest noise density is learned from stops that GPS confirms (``RestNoise``), starting
from the configured gyro noise density.

The zero-rate measurement and the heading hold take a sample only once it has left the window
still inside the stop: when a creep or a turn ends the stop, the window that showed it is
neither taken for gyro bias nor held, and the heading it turned is given back to the
mechanizations (``StopDetector.take_released``).
"""

from collections import deque
from dataclasses import dataclass
import math

import numpy as np

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.earth import EARTH_RATE_RADPS
from riss_kfpci.core.inputs import STANDSTILL_SPEED_MPS

GNSS_SPEED_MAX_AGE_S = 2.0  # a GPS speed older than this says nothing about a stop
REST_NOISE_PRIOR_BLOCKS = 10     # the configured density weighs as much as this many windows
REST_NOISE_MEMORY_BLOCKS = 600   # the learned density follows changes over this many windows
MIN_WINDOW_SAMPLES = 5  # a window spans at least this many gyro samples (a slow gyro)
# An odometer that never reads exactly zero at rest (noise of a few cm/s) is still when its
# readings stay small and average to under a few cm/s over the window; a real creep (OBD's 0.3-1
# m/s under the cut-off, a wheel odometer's) is above both.
STILL_READING_MAX_MPS = 0.2
STILL_MEAN_SPEED_MPS = 0.05


def chi_square_ratio(dof: int, sigmas: float) -> float:
    """
    chi2_dof(p) / dof at the upper tail probability of ``sigmas`` of a normal.

    Wilson-Hilferty: (chi2 / dof)^(1/3) is nearly normal with mean 1 - 2 / (9 dof) and
    variance 2 / (9 dof).
    """
    spread = 2.0 / (9.0 * dof)
    return (1.0 - spread + sigmas * math.sqrt(spread)) ** 3


class RestNoise:
    """
    The gyro's white noise density at rest (rad/s/sqrt(Hz)), learned from GPS-confirmed stops.

    Each window of a confirmed stop gives its sample variance times its mean sample interval;
    the density is their running mean, with the prior counted as ``REST_NOISE_PRIOR_BLOCKS``
    windows, and old windows forgotten beyond ``REST_NOISE_MEMORY_BLOCKS``.
    """

    def __init__(self, prior_density: float):
        self.blocks = 0
        self._density_squared = prior_density ** 2

    @property
    def density(self) -> float:
        """The current estimate (rad/s/sqrt(Hz))."""
        return math.sqrt(self._density_squared)

    def learn(self, variance: float, dt_s: float) -> None:
        """One confirmed window's rate variance ((rad/s)^2) at its mean sample interval."""
        self.blocks += 1
        weight = 1.0 / (min(self.blocks, REST_NOISE_MEMORY_BLOCKS) + REST_NOISE_PRIOR_BLOCKS)
        self._density_squared += weight * (variance * dt_s - self._density_squared)

    def restore(self, density: float, blocks: int) -> None:
        """Take a density saved earlier, as if learned from ``blocks`` windows."""
        self._density_squared, self.blocks = density ** 2, blocks


@dataclass(frozen=True)
class StopRecord:
    """A GPS-confirmed stop: the mean raw rate less the Earth rate over its held samples."""

    mid_stamp_ns: int
    mean_rate_radps: float
    duration_s: float


@dataclass
class StopCounts:
    """Why the odometer's still readings were or were not taken as stops (gyro samples)."""

    stopped: int = 0
    gyro_mean: int = 0    # the window's mean rate too large: turning
    gyro_spread: int = 0  # the window's spread too large: moving or vibrating
    gnss_speed: int = 0   # GPS says the car moves


class _Window:
    """Running sums of the raw rate over the last ``span_ns`` (at least MIN_WINDOW_SAMPLES)."""

    def __init__(self) -> None:
        self.samples: deque[tuple[int, float]] = deque()
        self.offset = 0.0  # the sums are of rate - offset (the first rate: no cancellation)
        self.sum = self.sum_squares = 0.0

    def clear(self) -> None:
        self.samples.clear()
        self.sum = self.sum_squares = 0.0

    def add(self, stamp_ns: int, rate: float, span_ns: int) -> None:
        samples = self.samples
        if not samples:
            self.offset = rate
        deviation = rate - self.offset
        samples.append((stamp_ns, deviation))
        self.sum += deviation
        self.sum_squares += deviation * deviation
        while len(samples) > MIN_WINDOW_SAMPLES and samples[0][0] <= stamp_ns - span_ns:
            _, old = samples.popleft()
            self.sum -= old
            self.sum_squares -= old * old

    def statistics(self) -> tuple[int, float, float, float]:
        """(count, mean rate, sample variance, mean sample interval s); needs 2 samples."""
        samples = self.samples
        n = len(samples)
        mean = self.sum / n
        variance = max(self.sum_squares - self.sum * mean, 0.0) / (n - 1)
        dt_s = (samples[-1][0] - samples[0][0]) / NS_PER_S / (n - 1)
        return n, mean + self.offset, variance, dt_s


class StillOdometer:
    """
    Whether the odometer reads still: zero, or a jitter of a few cm/s at rest.

    A reading at or below ``STANDSTILL_SPEED_MPS`` is still; one above ``STILL_READING_MAX_MPS``
    is motion; between the two the readings of the last ``window_s`` (this one included) must
    average at most ``STILL_MEAN_SPEED_MPS`` in magnitude. An OBD-II odometer (zero, or a km/h
    and more) reads still exactly when it reads zero.
    """

    def __init__(self, window_s: float):
        self.window_ns = round(window_s * NS_PER_S)
        self._readings: deque[tuple[int, float]] = deque()  # (stamp, |m/s|)
        self._sum_mps = 0.0

    def observe(self, stamp_ns: int, speed_mps: float) -> bool:
        """Take a reading (stamps increasing; m/s, negative reversing); whether it reads still."""
        magnitude = abs(speed_mps)
        readings = self._readings
        if magnitude > STILL_READING_MAX_MPS:
            readings.clear()
            self._sum_mps = 0.0
            return False
        readings.append((stamp_ns, magnitude))
        self._sum_mps += magnitude
        while len(readings) > 1 and readings[0][0] <= stamp_ns - self.window_ns:
            self._sum_mps -= readings.popleft()[1]
        return (magnitude <= STANDSTILL_SPEED_MPS
                or self._sum_mps / len(readings) <= STILL_MEAN_SPEED_MPS)


def still_readings(odo_t_s: np.ndarray, odo_mps: np.ndarray, window_s: float) -> np.ndarray:
    """``StillOdometer``'s verdict on each reading of a recorded drive (times in s)."""
    still = StillOdometer(window_s)
    return np.array([still.observe(round(t * NS_PER_S), float(v))
                     for t, v in zip(odo_t_s, odo_mps)], dtype=bool)


class StopDetector:
    """The stop test, the learned at-rest noise, and the zero-rate samples of a stop."""

    def __init__(self, config: EngineConfig):
        self.config = config
        self.rest_noise = RestNoise(config.gyro_noise_radps)
        self.counts = StopCounts()
        self._window = _Window()
        self._block = _Window()  # the confirmed-stop samples of the rest noise being learned
        self._chi_square: dict[int, float] = {}
        self.restart()

    def restart(self) -> None:
        """Forget the stop in progress and the samples collected (a restart of navigation)."""
        self.stationary = False
        self._ended_by_gyro = False  # the last test failed on the gyro's statistics
        self._still_since_ns: int | None = None  # the odometer still since
        self._still = StillOdometer(self.config.stop_window_s)
        self._gnss_speed: tuple[int, float] | None = None  # (stamp, m/s) of the last velocity
        self._window.clear()
        self._block.clear()
        self._held: deque[tuple[int, float, float]] = deque()  # (stamp, (raw - earth) dt, dt)
        self._rate_time_integral = 0.0  # zero-rate measurements not yet applied: sum of z dt,
        self._time_s = 0.0              # sum of dt
        self._dt_squared_s2 = 0.0       # sum of dt^2
        self._stop_rate_integral = 0.0  # the stop's held samples: sum of (raw - earth) dt,
        self._stop_time_s = 0.0         # sum of dt,
        self._stop_start_ns = 0         # the first one's stamp
        self._stop_confirmed = True     # and whether GPS saw every one of them stopped

    @property
    def odometer_still(self) -> bool:
        """Whether the last odometer reading read still (``StillOdometer``)."""
        return self._still_since_ns is not None

    def reconfigure(self, config: EngineConfig) -> None:
        """Take new parameters (what was learned kept, the at-rest noise's prior too)."""
        self.config = config
        self._still.window_ns = round(config.stop_window_s * NS_PER_S)

    def observe_odometer(self, stamp_ns: int, speed_mps: float) -> None:
        """An accepted odometer reading as read (m/s, negative reversing; no offset added)."""
        if self._still.observe(stamp_ns, speed_mps):
            if self._still_since_ns is None:
                self._still_since_ns = stamp_ns
        else:
            self._still_since_ns = None
            self._window.clear()
            self._block.clear()

    def observe_gnss_speed(self, stamp_ns: int, speed_mps: float) -> None:
        """The horizontal speed of a usable GPS velocity."""
        self._gnss_speed = (stamp_ns, speed_mps)

    def _gnss_says(self, stamp_ns: int) -> bool | None:
        """Whether a recent GPS speed says stopped (None: no recent one)."""
        if self._gnss_speed is None:
            return None
        stamp, speed = self._gnss_speed
        if (stamp_ns - stamp) / NS_PER_S > GNSS_SPEED_MAX_AGE_S:
            return None
        return speed <= self.config.stop_gnss_speed_max_mps

    def test(self, stamp_ns: int, raw_rate_radps: float, bias_radps: float,
             bias_variance: float, lat_rad: float) -> bool:
        """
        Whether the car is stopped at ``stamp_ns`` (the caller stores it in ``stationary``).

        :param raw_rate_radps: the gyro's rate (z up); the window keeps it.
        :param bias_radps: the filter's gyro bias estimate, ``bias_variance`` its variance.
        """
        config = self.config
        since_ns = self._still_since_ns
        self._ended_by_gyro = False
        if since_ns is None:
            return False
        window = self._window
        window.add(stamp_ns, raw_rate_radps, round(config.stop_window_s * NS_PER_S))
        still_s = (stamp_ns - since_ns) / NS_PER_S
        if (still_s < config.stop_min_duration_s or still_s < config.stop_window_s
                or len(window.samples) < MIN_WINDOW_SAMPLES):
            return False
        n, mean, variance, dt_s = window.statistics()
        rest_variance = self.rest_noise.density ** 2 / dt_s
        gnss = self._gnss_says(stamp_ns)
        if gnss:
            self._learn_rest_noise(stamp_ns, raw_rate_radps, dt_s)
        else:
            self._block.clear()
        counts = self.counts
        if gnss is False:
            counts.gnss_speed += 1
            return False
        sigmas = config.stop_test_sigmas
        offset = mean - bias_radps - EARTH_RATE_RADPS * math.sin(lat_rad)
        if gnss:  # GPS sees the car stopped: the gyro only has to be plausible
            bound = config.stop_gyro_rate_max_radps
        else:
            # The bias may have wandered within its instability since the filter last saw it.
            bias_variance = max(bias_variance, config.gyro_bias_std_radps ** 2)
            bound = min(sigmas * math.sqrt(rest_variance / n + bias_variance),
                        config.stop_gyro_rate_max_radps)
        if abs(offset) > bound:
            counts.gyro_mean += 1
            self._ended_by_gyro = True
            return False
        if gnss:
            counts.stopped += 1
            return True
        ratio = self._chi_square.get(n - 1)
        if ratio is None:
            ratio = self._chi_square[n - 1] = chi_square_ratio(n - 1, sigmas)
        if variance > ratio * rest_variance:
            counts.gyro_spread += 1
            self._ended_by_gyro = True
            return False
        counts.stopped += 1
        return True

    def _learn_rest_noise(self, stamp_ns: int, raw_rate_radps: float, dt_s: float) -> None:
        block = self._block
        block.add(stamp_ns, raw_rate_radps, round(2.0 * self.config.stop_window_s * NS_PER_S))
        samples = block.samples
        if len(samples) >= 3 and samples[-1][0] - samples[0][0] >= round(
                self.config.stop_window_s * NS_PER_S):
            n, _, variance, block_dt_s = block.statistics()
            self.rest_noise.learn(variance, block_dt_s)
            block.clear()

    def hold(self, stamp_ns: int, raw_rate_radps: float, bias_radps: float, lat_rad: float,
             dt_s: float) -> None:
        """
        A stationary sample: held for one window, then taken for the zero-rate update.

        While stopped the compensated rate is the Earth rate plus the bias error (ZARU).
        """
        earth_rate = EARTH_RATE_RADPS * math.sin(lat_rad)
        self._held.append((stamp_ns, (raw_rate_radps - earth_rate) * dt_s, dt_s))
        self._collect(stamp_ns - round(self.config.stop_window_s * NS_PER_S), bias_radps,
                      confirmed=self._gnss_says(stamp_ns) is True)

    def _collect(self, oldest_ns: int, bias_radps: float, confirmed: bool) -> None:
        """Take the held samples up to ``oldest_ns`` for the zero-rate update."""
        held = self._held
        while held and held[0][0] <= oldest_ns:
            stamp, rate_dt, sample_dt = held.popleft()
            if self._stop_time_s == 0.0:
                self._stop_start_ns = stamp
            self._rate_time_integral += rate_dt - bias_radps * sample_dt
            self._time_s += sample_dt
            self._dt_squared_s2 += sample_dt * sample_dt
            self._stop_rate_integral += rate_dt
            self._stop_time_s += sample_dt
            self._stop_confirmed = self._stop_confirmed and confirmed

    def take_released(self, bias_radps: float) -> tuple[float, float]:
        """
        At the end of a stop: the rotation (rad, z up) released to the mechanizations, its time.

        A stop the gyro ended (a creep or a turn showed in the window's mean or spread): the
        samples still held were never stationary, the mechanizations turn by them now. A stop
        the odometer or GPS ended: the last window passed the gyro test, its samples go to the
        zero-rate update like the others (nothing released).
        """
        held = self._held
        if not self._ended_by_gyro:
            if held:
                self._collect(held[-1][0], bias_radps, confirmed=self._stop_confirmed)
            return 0.0, 0.0
        rotation = sum(rate_dt - bias_radps * dt for _, rate_dt, dt in held)
        time_s = sum(dt for _, _, dt in held)
        held.clear()
        return rotation, time_s

    def take_stop_record(self) -> StopRecord | None:
        """At the end of a stop: its record if GPS confirmed all of it, then forgotten."""
        record = None
        if self._stop_time_s > 0.0 and self._stop_confirmed:
            mid_ns = self._stop_start_ns + round(0.5 * self._stop_time_s * NS_PER_S)
            record = StopRecord(mid_ns, self._stop_rate_integral / self._stop_time_s,
                                self._stop_time_s)
        self._stop_rate_integral = self._stop_time_s = 0.0
        self._stop_confirmed = True
        return record

    def take_collected(self) -> tuple[float, float, float] | None:
        """(sum z dt, sum dt, sum dt^2) collected since the last call, or None; then empty."""
        if self._time_s <= 0.0:
            return None
        collected = (self._rate_time_integral, self._time_s, self._dt_squared_s2)
        self._rate_time_integral = self._time_s = self._dt_squared_s2 = 0.0
        return collected
