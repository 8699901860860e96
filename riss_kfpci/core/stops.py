"""
Stop detection for the zero-angular-rate update (ZARU) and the heading hold.

The odometer alone cannot tell a stop: OBD speed reads zero while the car still creeps or turns.
The car counts as stopped only when the odometer has read zero for ``stop_min_duration_s``, the
compensated gyro rate is near the Earth rate, and a recent GPS speed (if any) is low. While
stopped, the gyro samples are collected into one zero-rate measurement per covariance interval.
"""

import math

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.earth import EARTH_RATE_RADPS
from riss_kfpci.core.inputs import STANDSTILL_SPEED_MPS

GNSS_SPEED_MAX_AGE_S = 2.0  # a GPS speed older than this says nothing about a stop


class StopDetector:
    """The stop test and the zero-rate samples collected while stopped."""

    def __init__(self, config: EngineConfig):
        self.config = config
        self.restart()

    def restart(self) -> None:
        """Forget the stop in progress and the samples collected (a restart of navigation)."""
        self.stationary = False
        self._zero_speed_since_ns: int | None = None
        self._gnss_speed: tuple[int, float] | None = None  # (stamp, m/s) of the last velocity
        self._rate_time_integral = 0.0  # zero-rate measurements not yet applied: sum of z dt,
        self._time_s = 0.0              # sum of dt
        self._dt_squared_s2 = 0.0       # sum of dt^2

    def observe_odometer(self, stamp_ns: int, speed_mps: float) -> None:
        """An accepted odometer reading (m/s, negative reversing)."""
        if abs(speed_mps) <= STANDSTILL_SPEED_MPS:
            if self._zero_speed_since_ns is None:
                self._zero_speed_since_ns = stamp_ns
        else:
            self._zero_speed_since_ns = None

    def observe_gnss_speed(self, stamp_ns: int, speed_mps: float) -> None:
        """The horizontal speed of a usable GPS velocity."""
        self._gnss_speed = (stamp_ns, speed_mps)

    def test(self, stamp_ns: int, compensated_rate_radps: float, lat_rad: float) -> bool:
        """Whether the car is stopped at ``stamp_ns`` (the caller stores it in ``stationary``)."""
        config = self.config
        if self._zero_speed_since_ns is None:
            return False
        if (stamp_ns - self._zero_speed_since_ns) / NS_PER_S < config.stop_min_duration_s:
            return False
        earth_rate = EARTH_RATE_RADPS * math.sin(lat_rad)
        if abs(compensated_rate_radps - earth_rate) > config.stop_gyro_rate_max_radps:
            return False
        if self._gnss_speed is not None:
            stamp, gnss_speed = self._gnss_speed
            if ((stamp_ns - stamp) / NS_PER_S <= GNSS_SPEED_MAX_AGE_S
                    and gnss_speed > config.stop_gnss_speed_max_mps):
                return False
        return True

    def collect(self, compensated_rate_radps: float, lat_rad: float, dt_s: float) -> None:
        """While stopped, the compensated rate is the Earth rate plus the bias error (ZARU)."""
        earth_rate = EARTH_RATE_RADPS * math.sin(lat_rad)
        self._rate_time_integral += (compensated_rate_radps - earth_rate) * dt_s
        self._time_s += dt_s
        self._dt_squared_s2 += dt_s * dt_s

    def take_collected(self) -> tuple[float, float, float] | None:
        """(sum z dt, sum dt, sum dt^2) collected since the last call, or None; then empty."""
        if self._time_s <= 0.0:
            return None
        collected = (self._rate_time_integral, self._time_s, self._dt_squared_s2)
        self._rate_time_integral = self._time_s = self._dt_squared_s2 = 0.0
        return collected
