"""
The gyro bias against the IMU's temperature: compensated at all times, coefficient known or learnt.

A MEMS gyro's bias moves with its temperature (the warm-up after power-on, the cabin's changes),
some 0.01 deg/s per K; the KF's Gauss-Markov bias (eq. 5) follows it only with a lag and holds
it frozen through an outage. Given a temperature T, the yaw rate is compensated by

    c(t) = k (T(t) - T_0),

T_0 the first reading; the KF's bias keeps what c does not explain. k is the configured
``gyro_temperature_coefficient_radps_per_k`` when set (not NaN: a data sheet, an earlier
calibration), else, with ``self_calibration``, the coefficient learned on *earlier* drives of
this gyro (the calibration state, ``calibration_path``): a coefficient is the sensor's, and one
drive cannot vouch for it in time. On each drive the slope of the total bias (the KF's bias
plus c) on T is measured over block means of ``THERMAL_BLOCK_S`` of GPS time, weighted by the
KF's bias variance plus the prior's, each drive with its own intercept (its own turn-on bias);
the drives' sums pool. The KF's bias error is correlated over the bias correlation time tau, so
the slope's variance is that of n THERMAL_BLOCK_S / (2 tau) independent blocks, and the slope is
used shrunk by max(0, 1 - (THERMAL_T_MIN / t)^2) of its t statistic.

Measured on eight simulated 3600 s drives whose drift is exactly linear in a clean temperature
(docs/measurements.md, "A temperature at all times"): the true coefficient takes the whole thermal
headroom (`mems` +8.8 / +11.5 % at 60 / 120 s); learned and used within the same drive it takes
none and makes late outages worse (`mems` 24: a 60 s outage 2.02x), its first blocks (the warm-up,
1 K) giving an automotive gyro 7-9 times the true slope; hence from the next drive on. On the real
Kingston trajectory with the same profile the drift is no headroom: the true coefficient, like the
drive without the drift, makes the KF's 60 / 120 s outages -0.5 / -3.6 % worse (8 seeds).
"""

from dataclasses import dataclass
import math
from typing import Mapping

import numpy as np

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.problems import Problem

THERMAL_BLOCK_S = 60.0         # one block mean of the total bias and the temperature
THERMAL_BLOCK_MIN_EPOCHS = 30  # GPS epochs in a block for it to count
THERMAL_MAX_BLOCKS = 600       # a drive's blocks kept (10 h)
THERMAL_MIN_EFFECTIVE_BLOCKS = 4.0  # independent blocks before a slope counts
THERMAL_T_MIN = 2.0            # the shrinkage's t statistic (x (1 - (t_min / t)^2))
TEMPERATURE_RANGE_C = (-60.0, 150.0)  # readings outside are taken as broken
# The keys of the pooled sums in the calibration state.
STATE_KEYS = ('temperature_sxx', 'temperature_sxy', 'temperature_syy', 'temperature_weight',
              'temperature_blocks', 'temperature_drives')


@dataclass(frozen=True)
class SlopeFit:
    """The slope of the total bias on the temperature and its t statistic."""

    slope_radps_per_k: float
    t: float
    blocks: int
    drives: int

    @property
    def coefficient_radps_per_k(self) -> float:
        """The slope shrunk by its t statistic (0 while the data cannot vouch for it)."""
        if math.isnan(self.t) or self.t <= THERMAL_T_MIN:
            return 0.0
        return self.slope_radps_per_k * (1.0 - (THERMAL_T_MIN / self.t) ** 2)


@dataclass(frozen=True)
class ThermalState:
    """What ``GyroTemperature`` holds, for diagnostics."""

    coefficient_radps_per_k: float  # in use
    source: str                     # 'configured', 'earlier drives' or 'none'
    drive: SlopeFit                 # this drive's slope
    pooled: SlopeFit                # the earlier drives' and this one's
    temperature_c: float            # the last reading (NaN before one)
    compensation_radps: float       # c(t), removed from the yaw rate


class PooledSums:
    """Weighted sums of blocks centred per drive, pooled over drives (the slope's statistics)."""

    def __init__(self, values: Mapping[str, float] | None = None) -> None:
        self.sums = np.zeros(len(STATE_KEYS))  # in STATE_KEYS order
        if values is not None:
            for i, key in enumerate(STATE_KEYS):
                value = values.get(key, 0.0)
                if not (isinstance(value, (int, float)) and math.isfinite(value)
                        and (value >= 0.0 or key == 'temperature_sxy')):
                    raise ValueError(f'{key}: {value!r} is not a finite sum')
                self.sums[i] = value

    @classmethod
    def of_blocks(cls, blocks: list[tuple[float, float, float]]) -> 'PooledSums':
        """The sums of one drive's blocks (temperature, total bias, weight)."""
        pooled = cls()
        if len(blocks) < 3:
            return pooled
        temperature, bias, weight = np.array(blocks).T
        x = temperature - float(weight @ temperature) / float(weight.sum())
        y = bias - float(weight @ bias) / float(weight.sum())
        pooled.sums[:] = (float(weight @ (x * x)), float(weight @ (x * y)),
                          float(weight @ (y * y)), float(weight.sum()), len(blocks), 1)
        return pooled

    def __add__(self, other: 'PooledSums') -> 'PooledSums':
        out = PooledSums()
        out.sums = self.sums + other.sums
        return out

    def state(self) -> dict[str, float]:
        """For the calibration state (JSON)."""
        return {key: float(value) for key, value in zip(STATE_KEYS, self.sums)}

    def fit(self, corr_time_s: float) -> SlopeFit:
        """The pooled slope, with n THERMAL_BLOCK_S / (2 tau) effective blocks."""
        sxx, sxy, syy, weight, blocks, drives = self.sums
        effective = blocks * THERMAL_BLOCK_S / (2.0 * corr_time_s)
        dof = blocks - drives - 1  # an intercept per drive, the slope
        if sxx <= 0.0 or weight <= 0.0 or dof < 1 or effective < THERMAL_MIN_EFFECTIVE_BLOCKS:
            return SlopeFit(math.nan, math.nan, int(blocks), int(drives))
        slope = sxy / sxx
        # the weighted residual variance of one block, and the slope's with correlated blocks
        variance = max(syy - slope * sxy, 0.0) / weight * blocks / dof
        se = math.sqrt(variance / (sxx * blocks / weight) * blocks / effective)
        t = abs(slope) / se if se > 0.0 else (math.inf if slope != 0.0 else 0.0)
        return SlopeFit(slope, t, int(blocks), int(drives))


class GyroTemperature:
    """
    The compensation c(t) and its coefficient (module docstring).

    :param config: the user's parameters (``reconfigure``).
    """

    def __init__(self, config: EngineConfig):
        self._earlier = PooledSums()
        self.reconfigure(config)
        self.compensation_radps = 0.0
        self._temperature_c = math.nan
        self._stamp_ns: int | None = None
        self._first_c = math.nan  # T_0
        self._block_start_ns: int | None = None
        self._sums = np.zeros(4)  # T, total bias, weight of one epoch, epochs
        self._blocks: list[tuple[float, float, float]] = []  # (T, total bias, weight)

    def reconfigure(self, config: EngineConfig) -> None:
        """
        Take the user's parameters; what was read and learned stays.

        The known coefficient (NaN: unknown), ``self_calibration`` (use the coefficient of
        earlier drives when none is known), the bias correlation time (the effective blocks), the
        bias's Gauss-Markov std (the blocks' weight floor) and the timeout of a reading.
        """
        self._configured = config.gyro_temperature_coefficient_radps_per_k
        self._learn = config.self_calibration
        self._corr_time_s = config.gyro_bias_corr_time_s
        self._prior_var = config.gyro_bias_std_radps ** 2
        self._timeout_ns = round(config.temperature_timeout_s * NS_PER_S)
        self.coefficient_radps_per_k = self._coefficient()

    def _coefficient(self) -> float:
        if not math.isnan(self._configured):
            return self._configured
        if self._learn:
            return self._earlier.fit(self._corr_time_s).coefficient_radps_per_k
        return 0.0

    @property
    def active(self) -> bool:
        """A temperature has been read (the compensation runs)."""
        return not math.isnan(self._first_c)

    def restart_clock(self) -> None:
        """The stamps jumped (a bag looped, a clock step): take readings of any stamp again."""
        self._stamp_ns = self._block_start_ns = None
        self._sums[:] = 0.0

    def observe_temperature(self, stamp_ns: int, temperature_c: float) -> Problem | None:
        """Take one reading; the problem when it is not used (not finite, implausible, older)."""
        low, high = TEMPERATURE_RANGE_C
        if not math.isfinite(temperature_c):
            return Problem.NON_FINITE_TEMPERATURE
        if not low <= temperature_c <= high:
            return Problem.TEMPERATURE_OUT_OF_RANGE
        if self._stamp_ns is not None and stamp_ns <= self._stamp_ns:
            return Problem.OUT_OF_ORDER_TEMPERATURE
        if math.isnan(self._first_c):
            self._first_c = temperature_c
        self._stamp_ns, self._temperature_c = stamp_ns, temperature_c
        return None

    def compensation_at(self, stamp_ns: int) -> float:
        """c(t) at a gyro sample (rad/s, to subtract from the yaw rate); held when stale."""
        stamp = self._stamp_ns
        if stamp is not None and stamp_ns - stamp <= self._timeout_ns:
            self.compensation_radps = (self.coefficient_radps_per_k
                                       * (self._temperature_c - self._first_c))
        return self.compensation_radps

    def observe_bias(self, stamp_ns: int, kf_bias_radps: float, kf_bias_var: float) -> None:
        """The KF's bias at a GPS epoch; every THERMAL_BLOCK_S one block of this drive."""
        if self._stamp_ns is None or stamp_ns - self._stamp_ns > self._timeout_ns:
            return
        if self._block_start_ns is None:
            self._block_start_ns = stamp_ns
        self._sums += (self._temperature_c, kf_bias_radps + self.compensation_radps,
                       1.0 / (kf_bias_var + self._prior_var), 1.0)
        if stamp_ns - self._block_start_ns < THERMAL_BLOCK_S * NS_PER_S:
            return
        temperature, bias, weight, epochs = self._sums
        if epochs >= THERMAL_BLOCK_MIN_EPOCHS:
            self._blocks.append((temperature / epochs, bias / epochs, weight / epochs))
            del self._blocks[:-THERMAL_MAX_BLOCKS]
        self._sums[:] = 0.0
        self._block_start_ns = stamp_ns

    def pooled(self) -> PooledSums:
        """The earlier drives' sums and this drive's (what a restart should start from)."""
        return self._earlier + PooledSums.of_blocks(self._blocks)

    def restore(self, earlier: PooledSums) -> None:
        """Take the sums of earlier drives (a saved calibration state); the coefficient anew."""
        self._earlier = earlier
        self.coefficient_radps_per_k = self._coefficient()

    def state(self) -> ThermalState:
        """The coefficient in use, where it came from, the slopes so far."""
        source = ('configured' if not math.isnan(self._configured)
                  else 'earlier drives' if self.coefficient_radps_per_k != 0.0 else 'none')
        drive = PooledSums.of_blocks(self._blocks)
        return ThermalState(self.coefficient_radps_per_k, source, drive.fit(self._corr_time_s),
                            (self._earlier + drive).fit(self._corr_time_s), self._temperature_c,
                            self.compensation_radps)
