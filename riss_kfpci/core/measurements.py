"""
The measurements of the filter, each as (z, H, R, gate): GPS position, GPS velocity, zero rate.

z is mechanization minus measurement (the errors are mechanization minus truth), so the
innovation is z - H x. The gate is the chi-square NIS threshold of its dimension. The one update
path that uses them is ``RissKalmanFilter.update``.
"""

import math
from typing import NamedTuple

import numpy as np

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.earth import meridian_radius_m, normal_radius_m
from riss_kfpci.core.error_model import ErrorModel, LinearizationPoint, N_STATES, State
from riss_kfpci.core.gnss import chi_square_gate
from riss_kfpci.core.riss import RissState
from riss_kfpci.core.samples import GnssFix, GnssVelocity


class Measurement(NamedTuple):
    """One measurement for the Kalman update."""

    z: np.ndarray
    H: np.ndarray
    R: np.ndarray
    gate: float


class PositionMeasurements:
    """GPS position updates in metres (N, E)."""

    def __init__(self, config: EngineConfig):
        self.H = np.zeros((2, N_STATES))
        self.H[0, State.NORTH] = 1.0
        self.H[1, State.EAST] = 1.0
        self.gate = chi_square_gate(2, config.gnss_gate_probability)

    def of_fix(self, nav: RissState, fix: GnssFix, std_north_m: float, std_east_m: float,
               lag_s: float) -> Measurement:
        """Mechanization minus fix, the mechanization taken back ``lag_s`` to the fix's stamp."""
        north_scale = meridian_radius_m(nav.lat_rad) + nav.alt_m
        east_scale = (normal_radius_m(nav.lat_rad) + nav.alt_m) * math.cos(nav.lat_rad)
        z = np.array([
            (nav.lat_rad - fix.lat_rad) * north_scale - nav.v_north_mps * lag_s,
            (nav.lon_rad - fix.lon_rad) * east_scale - nav.v_east_mps * lag_s,
        ])
        R = np.array([[std_north_m ** 2, 0.0], [0.0, std_east_m ** 2]])
        return Measurement(z, self.H, R, self.gate)


class VelocityMeasurements:
    """GPS velocity updates (E, N) against the odometer speed along the azimuth."""

    def __init__(self, config: EngineConfig, model: ErrorModel):
        self.model = model
        self._H = np.zeros((2, N_STATES))  # refilled at each update
        self.gate = chi_square_gate(2, config.gnss_gate_probability)

    def of_velocity(self, nav: RissState, velocity: GnssVelocity, speed_mps: float,
                    point: LinearizationPoint, std_mps: float) -> Measurement:
        """
        V_mech - V_gps, V_mech = speed (sin A, cos A).

        The returned H is a buffer reused by the next call.
        """
        z = np.array([speed_mps * math.sin(nav.azimuth_rad) - velocity.v_east_mps,
                      speed_mps * math.cos(nav.azimuth_rad) - velocity.v_north_mps])
        H = self.model.velocity_measurement_matrix(point, out=self._H)
        R = np.array([[std_mps ** 2, 0.0], [0.0, std_mps ** 2]])
        return Measurement(z, H, R, self.gate)


class ZeroRateMeasurements:
    """Zero-angular-rate updates while stationary: z = compensated rate - Earth rate."""

    def __init__(self, config: EngineConfig):
        self.config = config
        self.H = np.zeros((1, N_STATES))
        self.H[0, State.GYRO] = 1.0
        self.gate = chi_square_gate(1, config.gnss_gate_probability)

    def of_interval(self, rate_time_integral: float, time_s: float,
                    dt_squared_sum_s2: float) -> Measurement:
        """
        One update from the stationary gyro samples of an interval.

        Each sample i measures the bias error with variance n^2 / dt_i + s^2 (n the gyro noise
        density, s ``zaru_std_radps``); their time-weighted mean z = sum(z_i dt_i) / T has the
        variance (n^2 T + s^2 sum(dt_i^2)) / T^2, which is what the per-sample updates would
        add up to for a bias that does not change within the interval.
        """
        config = self.config
        z = np.array([rate_time_integral / time_s])
        variance = (config.gyro_noise_radps ** 2 * time_s
                    + config.zaru_std_radps ** 2 * dt_squared_sum_s2) / time_s ** 2
        return Measurement(z, self.H, np.array([[variance]]), self.gate)
