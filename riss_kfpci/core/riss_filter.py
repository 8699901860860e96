"""
The RISS Kalman filter: mechanization I, the 7-state error KF and closed-loop feedback.

Mechanization I runs with the KF's sensor-error estimates (paper sections 2 and 4).

The mechanization steps at every gyro sample; the covariance is propagated over the gyro time
counted since the last propagation, once per ``covariance_interval_s`` and before every update
(``propagate``), linearized at the interval means of what F is linear in. An accepted update
feeds the estimated errors back into the mechanization and resets them. The filter does not
decide when to propagate or update: the engine does, and passes what it needs.
"""

import logging
import math

import numpy as np

from riss_kfpci.core import kalman, riss
from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.error_model import (
    CovariancePredictor,
    ErrorModel,
    IDX,
    LinearizationPoint,
    N_STATES,
    State,
)
from riss_kfpci.core.frames import azimuth_from_velocity, wrap_two_pi
from riss_kfpci.core.measurements import Measurement
from riss_kfpci.core.samples import GnssFix, GnssVelocity

_LOG = logging.getLogger(__name__)

HEADING_INIT_EXTRA_STD_RAD = math.radians(2.0)
MAX_PROPAGATION_STEP_S = 2.0  # longer intervals (gaps) are propagated in steps of at most this


class RissKalmanFilter:
    """
    Mechanization I, x and P, and the sensor-error estimates fed back so far.

    Before the first fix there is no navigation state (``nav`` None); between the first fix and
    the heading (``heading_initialized``) the position is held at the fix and its std grows
    with the distance driven.
    """

    def __init__(self, config: EngineConfig, model: ErrorModel):
        self.config = config
        self.model = model
        self._predictor = CovariancePredictor(model)
        self.nav: riss.RissState | None = None
        self.heading_initialized = False
        self.x = np.zeros(N_STATES)
        self.P = np.zeros((N_STATES, N_STATES))
        self.gyro_bias_radps = 0.0
        self.odometer_scale_error = 0.0  # the speed used is odometer * (1 + this)
        self._init_fix_std_m = 0.0
        self.position_std_floor_m = config.gnss_position_std_floor_m  # of the published std
        self._stds: tuple[float, float, float, float] | None = None  # published_stds, of P
        # Gyro time not yet propagated into P and, over it, the time integrals of
        # mechanization I's velocity, heading direction and odometer acceleration (E, N).
        self._pending_dt_s = 0.0
        self._pending_sums = [0.0] * 6
        self._pending_position_variance = [0.0, 0.0, 0.0]  # (N N, N E, E E), m^2

    # ----------------------------------------------------------------------- initialization

    def initialize_position(self, fix: GnssFix, std_north_m: float, std_east_m: float) -> None:
        """Put the position at the fix (before the heading is known)."""
        azimuth = self.nav.azimuth_rad if self.nav is not None else 0.0
        self.nav = riss.RissState(fix.lat_rad, fix.lon_rad, fix.alt_m, azimuth)
        self.P[State.NORTH, State.NORTH] = std_north_m ** 2
        self.P[State.EAST, State.EAST] = std_east_m ** 2
        self._init_fix_std_m = max(std_north_m, std_east_m)
        self._stds = None

    def initialize_heading(self, velocity: GnssVelocity, gnss_speed_mps: float,
                           std_mps: float, reversing: bool = False) -> None:
        """
        The azimuth from a GPS velocity (eq. 11); P re-seeded with the sensor priors.

        :param reversing: the odometer says the vehicle backs up: the heading is opposite to
            the course.
        """
        azimuth = azimuth_from_velocity(velocity.v_east_mps, velocity.v_north_mps)
        if reversing:
            azimuth = wrap_two_pi(azimuth + math.pi)
        self._initialize_azimuth(azimuth, (std_mps / gnss_speed_mps) ** 2,
                                 velocity.v_east_mps, velocity.v_north_mps, std_mps,
                                 'GPS velocity')

    def initialize_heading_from_track(self, offset_rad: float, std_rad: float,
                                      speed_mps: float, velocity_std_mps: float) -> None:
        """The azimuth from the track of the fixes: the mechanization's plus ``offset_rad``."""
        azimuth = wrap_two_pi(self.state().azimuth_rad + offset_rad)
        self._initialize_azimuth(azimuth, std_rad ** 2, speed_mps * math.sin(azimuth),
                                 speed_mps * math.cos(azimuth), velocity_std_mps,
                                 'the track of the fixes')

    def _initialize_azimuth(self, azimuth: float, variance_rad2: float, v_east_mps: float,
                            v_north_mps: float, std_mps: float, source: str) -> None:
        nav = self.state()
        self.nav = riss.RissState(nav.lat_rad, nav.lon_rad, nav.alt_m, azimuth, v_east_mps,
                                  v_north_mps)
        self.P = self.model.initial_covariance(
            self.P[State.NORTH, State.NORTH], self.P[State.EAST, State.EAST],
            variance_rad2 + HEADING_INIT_EXTRA_STD_RAD ** 2, std_mps)
        self.x[:] = 0.0
        self.heading_initialized = True
        self._stds = None
        _LOG.info('heading initialized from %s: azimuth %.1f deg (std %.1f deg)', source,
                  math.degrees(azimuth), math.degrees(math.sqrt(variance_rad2)))

    def reanchor(self, fix: GnssFix, std_north_m: float, std_east_m: float) -> None:
        """Re-initialize from the fix; the heading comes again from the next GPS velocity."""
        self.nav = riss.RissState(fix.lat_rad, fix.lon_rad, fix.alt_m,
                                  self.state().azimuth_rad)
        self.P[:] = 0.0
        self.P[State.NORTH, State.NORTH] = std_north_m ** 2
        self.P[State.EAST, State.EAST] = std_east_m ** 2
        self.x[:] = 0.0
        self._init_fix_std_m = max(std_north_m, std_east_m)
        self.heading_initialized = False
        self._stds = None

    def move_position(self, fix: GnssFix, std_north_m: float, std_east_m: float) -> None:
        """Put the position at the fix with its covariance; heading and sensor errors kept."""
        nav = self.state()
        self.nav = nav._replace(lat_rad=fix.lat_rad, lon_rad=fix.lon_rad, alt_m=fix.alt_m)
        for index in (State.NORTH, State.EAST):
            self.P[index, :] = 0.0
            self.P[:, index] = 0.0
            self.x[index] = 0.0
        self.P[State.NORTH, State.NORTH] = std_north_m ** 2
        self.P[State.EAST, State.EAST] = std_east_m ** 2
        self._stds = None

    def reconfigure(self, config: EngineConfig, model: ErrorModel) -> None:
        """
        Take new parameters at runtime, the navigation state kept.

        A new error model form gives the error states other meanings: x is dropped and P is
        seeded again from the position and azimuth variances it had (the rest from the priors).
        """
        if model.kind is not self.model.kind and self.heading_initialized:
            P = self.P
            self.P = model.initial_covariance(
                P[State.NORTH, State.NORTH], P[State.EAST, State.EAST],
                P[State.AZIMUTH, State.AZIMUTH], config.gnss_velocity_std_default_mps)
            self.x[:] = 0.0
        self.config = config
        self.model = model
        self._predictor = CovariancePredictor(model)
        self.position_std_floor_m = max(self.position_std_floor_m,
                                        config.gnss_position_std_floor_m)
        self._stds = None

    def carry_sensor_errors(self, other: 'RissKalmanFilter') -> None:
        """Start from what another filter learned of the sensors (gyro bias, odometer scale)."""
        self.gyro_bias_radps = other.gyro_bias_radps
        self.odometer_scale_error = other.odometer_scale_error

    def set_altitude(self, alt_m: float) -> None:
        """Take the altitude of a fix (2D navigation: it only scales the Earth radii)."""
        self.nav = self.state()._replace(alt_m=alt_m)

    # -------------------------------------------------------------------------- time steps

    def mechanize(self, compensated_radps: float, speed_mps: float, dt_s: float,
                  stationary: bool, accel_mps2: float, distance_since_fix_m: float) -> bool:
        """
        One gyro sample of mechanization I; True when the covariance propagation is due.

        Before the heading is known the position is held at the last fix, and its std grows
        with the distance driven since (``distance_since_fix_m``).
        """
        nav = self.nav
        if nav is None:
            raise ValueError('the filter has no position yet (no valid fix)')
        if not self.heading_initialized:
            if speed_mps != 0.0:
                growth = self._init_fix_std_m + distance_since_fix_m
                north, east = IDX.NORTH, IDX.EAST
                self.P[north, north] = self.P[east, east] = growth ** 2
                self._stds = None
            self.nav = nav._replace(azimuth_rad=riss.step(
                nav, compensated_radps, 0.0, dt_s, hold_heading=stationary).azimuth_rad)
            return False
        self.nav = nav = riss.step(nav, compensated_radps, speed_mps, dt_s,
                                   hold_heading=stationary)
        sin_dt, cos_dt = math.sin(nav.azimuth_rad) * dt_s, math.cos(nav.azimuth_rad) * dt_s
        sums = self._pending_sums
        sums[0] += nav.v_east_mps * dt_s
        sums[1] += nav.v_north_mps * dt_s
        sums[2] += sin_dt
        sums[3] += cos_dt
        sums[4] += accel_mps2 * sin_dt
        sums[5] += accel_mps2 * cos_dt
        self._pending_dt_s += dt_s
        return self._pending_dt_s >= self.config.covariance_interval_s

    def propagate(self, stationary: bool) -> bool:
        """
        Propagate x and P over the gyro time counted since the last propagation.

        Linearized at the interval means of the quantities F is linear in
        (LinearizationPoint), so the F used is the mean of the per-sample ones.
        :return: False when there was nothing to propagate.
        """
        dt_s = self._pending_dt_s
        if dt_s <= 0.0:
            return False
        v_east, v_north, sin_a, cos_a, accel_east, accel_north = (
            total / dt_s for total in self._pending_sums)
        nav = self.state()
        point = LinearizationPoint.over_interval(
            nav.lat_rad, nav.alt_m, (v_east, v_north), (sin_a, cos_a),
            (accel_east, accel_north), stationary)
        # The series of CovariancePredictor is accurate for up to ~2 s: a gap goes in steps.
        steps = max(1, math.ceil(dt_s / MAX_PROPAGATION_STEP_S))
        for _ in range(steps):
            self.x = self._predictor.predict(self.x, self.P, point, dt_s / steps)
        pending = self._pending_position_variance
        if pending[0] or pending[2]:
            north, east = IDX.NORTH, IDX.EAST
            self.P[north, north] += pending[0]
            self.P[north, east] += pending[1]
            self.P[east, north] += pending[1]
            self.P[east, east] += pending[2]
            self._pending_position_variance = [0.0, 0.0, 0.0]
        self._stds = None
        self._pending_dt_s = 0.0
        self._pending_sums = [0.0] * 6
        return True

    def add_along_track_variance(self, variance_m2: float) -> None:
        """Grow the position variance along the current azimuth at the next propagation."""
        azimuth = self.state().azimuth_rad
        north, east = math.cos(azimuth), math.sin(azimuth)
        pending = self._pending_position_variance
        pending[0] += variance_m2 * north * north
        pending[1] += variance_m2 * north * east
        pending[2] += variance_m2 * east * east

    @property
    def gyro_bias_variance(self) -> float:
        """The variance of the gyro bias estimate ((rad/s)^2, as of the last propagation)."""
        return self.P.item(IDX.GYRO, IDX.GYRO)

    def turn(self, rotation_rad: float, time_s: float) -> None:
        """
        Turn the azimuth by a bias-compensated gyro rotation held back ``time_s`` (z up).

        Its variance is what those samples' noise and the bias uncertainty give (propagate
        first).
        """
        nav = self.state()
        self.nav = nav._replace(azimuth_rad=wrap_two_pi(nav.azimuth_rad - rotation_rad))
        variance = (self.config.gyro_noise_radps ** 2 * time_s
                    + self.gyro_bias_variance * time_s ** 2)
        self.add_variance((IDX.AZIMUTH,), variance)

    def add_variance(self, states: tuple[int, ...], variance: float) -> None:
        """Grow P's diagonal for what the model does not see (propagate first)."""
        for index in states:
            self.P[index, index] += variance
        self._stds = None

    # ----------------------------------------------------------------------------- updates

    def update(self, measurement: Measurement) -> kalman.UpdateResult:
        """The one update path: Joseph-form update, gated; accepted errors are fed back."""
        z, H, R, gate = measurement
        result = kalman.update(self.x, self.P, z - H @ self.x, H, R, gate)
        if result.accepted:
            x = result.x
            idx = IDX  # plain-int indices; item() gives plain floats
            self.nav = riss.corrected(self.state(), x.item(idx.NORTH), x.item(idx.EAST),
                                      x.item(idx.AZIMUTH))
            self.gyro_bias_radps += x.item(idx.GYRO)
            self.odometer_scale_error -= self.model.odometer_scale_error(x)
            self.x, self.P = x * self.model.kept_after_feedback, result.P
            self._stds = None
        return result

    # ------------------------------------------------------------------------------ output

    def point(self, speed_mps: float, accel_mps2: float,
              stationary: bool) -> LinearizationPoint:
        """The linearization point of mechanization I at a speed."""
        nav = self.state()
        return LinearizationPoint(nav.lat_rad, nav.alt_m, nav.azimuth_rad, speed_mps,
                                  accel_mps2, stationary)

    def state(self) -> riss.RissState:
        """Mechanization I's state (ValueError before the first fix: no position yet)."""
        nav = self.nav
        if nav is None:
            raise ValueError('the filter has no position yet (no valid fix)')
        return nav

    def refresh_stds(self) -> None:
        """
        Recompute the published stds at the next solution even if P did not change.

        The engine does after every GPS sample, so the velocity std follows the speed then.
        """
        self._stds = None

    def published_stds(self, solution: riss.RissState, accel_mps2: float,
                       stationary: bool) -> tuple[float, float, float, float]:
        """
        (east, north, velocity, azimuth) std of the solution's state, from P.

        Kept until P changes: P changes at the updates and once per ``covariance_interval_s``,
        the solution at every gyro sample. The position std is floored by
        ``position_std_floor_m`` (the engine keeps it at the std the recent fixes reported, at
        least the configured floor): the filter treats fixes as independent, but real GPS
        errors are correlated over tens of seconds, so the KF's own std under GPS is too small
        by that much, and it cannot know the position better than the fixes say they are.
        """
        if self._stds is not None:
            return self._stds
        P = self.P
        config = self.config
        if self.heading_initialized:
            std_azimuth = math.sqrt(max(P.item(IDX.AZIMUTH, IDX.AZIMUTH), 0.0))
            point = self.point(math.hypot(solution.v_east_mps, solution.v_north_mps),
                               accel_mps2, stationary)
            variance = self.model.velocity_variance(point, P)  # trace(H P H^T) / 2
            std_velocity = math.sqrt(max(variance, 0.0))
        else:
            std_azimuth = config.init_azimuth_std_rad
            std_velocity = config.gnss_velocity_std_default_mps
        floor = self.position_std_floor_m
        self._stds = (max(math.sqrt(max(P.item(IDX.EAST, IDX.EAST), 0.0)), floor),
                      max(math.sqrt(max(P.item(IDX.NORTH, IDX.NORTH), 0.0)), floor),
                      std_velocity, std_azimuth)
        return self._stds
