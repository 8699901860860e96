"""
The 7-state RISS error model, eqs. (1)-(5), in two forms, and its discretization.

Errors are mechanization minus truth. Position errors are carried in metres,
dN = (R_M + h) d(phi) and dE = (R_N + h) cos(phi) d(lambda): the same states as eq. (1) scaled
for numerical conditioning, so eq. (2) reads d(dN)/dt = dV_n, d(dE)/dt = dV_e.

``paper`` (eqs. 1-5 as printed): dV_e, dV_n are integrated from the odometer-acceleration error
and the azimuth error (eq. 3); d(dA)/dt = -d(omega_z) (eq. 4); first-order Gauss-Markov sensor
errors (eq. 5). After an update resets dV and dA to zero, a constant azimuth error produces no
velocity error again unless the car accelerates (a_od cos A dA), so the filter stops seeing it.

``closed_loop`` (default): the mechanization computes V = v (sin A, cos A) from the odometer, so
the velocity error is algebraic, dV_e = v cos A dA + v sin A dk + r_e and
dV_n = -v sin A dA + v cos A dk + r_n, with dk the odometer scale-factor error (the OBD speed
reads about 1 % low) and r a short-correlation velocity residual (odometer lag, slip). States 2-3
hold r, state 5 holds dk. Both reset-invariant: after feedback the model still maps a remaining
azimuth or scale error into position error at the right rate.
"""

import enum
import math

import numpy as np

from riss_kfpci.core.config import EngineConfig, ErrorModelKind
from riss_kfpci.core.earth import EARTH_RATE_RADPS, meridian_radius_m, normal_radius_m


class State(enum.IntEnum):
    """Error-state indices, in the order of eq. (1)."""

    NORTH = 0      # dN (m), from d(phi)
    EAST = 1       # dE (m), from d(lambda)
    VEL_EAST = 2   # dV_e (m/s); closed_loop: unmodelled velocity residual r_e
    VEL_NORTH = 3  # dV_n (m/s); closed_loop: r_n
    AZIMUTH = 4    # dA (rad)
    ODO = 5        # paper: d(a_od) (m/s^2); closed_loop: odometer scale-factor error dk
    GYRO = 6       # d(omega_z) (rad/s): gyro bias error


N_STATES = len(State)
NAV_STATES = (State.NORTH, State.EAST, State.AZIMUTH)


def fed_back_states(kind: ErrorModelKind) -> tuple[State, ...]:
    """States whose estimates are applied to the mechanization and then reset to zero."""
    if kind is ErrorModelKind.PAPER:
        # The mechanization recomputes V from speed and corrected azimuth: dV is reset too.
        return (State.NORTH, State.EAST, State.VEL_EAST, State.VEL_NORTH, State.AZIMUTH,
                State.GYRO)
    return (State.NORTH, State.EAST, State.AZIMUTH, State.ODO, State.GYRO)


class LinearizationPoint:
    """The mechanization quantities F and H depend on (plain floats, no allocation)."""

    __slots__ = ('lat_rad', 'alt_m', 'azimuth_rad', 'speed_mps', 'accel_mps2', 'stationary')

    def __init__(self, lat_rad: float, alt_m: float, azimuth_rad: float, speed_mps: float,
                 accel_mps2: float = 0.0, stationary: bool = False):
        self.lat_rad = lat_rad
        self.alt_m = alt_m
        self.azimuth_rad = azimuth_rad
        self.speed_mps = speed_mps
        self.accel_mps2 = accel_mps2
        self.stationary = stationary


def velocity_jacobian(point: LinearizationPoint) -> tuple[float, float, float, float]:
    """
    d(V_e, V_n) / d(A, k): (dVe/dA, dVe/dk, dVn/dA, dVn/dk) of V = v (1 + k)(sin A, cos A).
    """
    sin_a, cos_a = math.sin(point.azimuth_rad), math.cos(point.azimuth_rad)
    v = point.speed_mps
    return v * cos_a, v * sin_a, -v * sin_a, v * cos_a


def system_matrix(kind: ErrorModelKind, point: LinearizationPoint,
                  config: EngineConfig) -> np.ndarray:
    """Continuous-time F of d(x)/dt = F x + G w (eqs. 2-5)."""
    F = np.zeros((N_STATES, N_STATES))
    sin_a, cos_a = math.sin(point.azimuth_rad), math.cos(point.azimuth_rad)
    lat = point.lat_rad
    # Azimuth error from the gyro bias error (eq. 4); nothing while the heading is held.
    if not point.stationary:
        F[State.AZIMUTH, State.GYRO] = -1.0
    # Eq. (5): first-order Gauss-Markov sensor errors.
    F[State.GYRO, State.GYRO] = -1.0 / config.gyro_bias_corr_time_s
    if kind is ErrorModelKind.PAPER:
        F[State.NORTH, State.VEL_NORTH] = 1.0   # eq. (2)
        F[State.EAST, State.VEL_EAST] = 1.0
        F[State.VEL_EAST, State.ODO] = sin_a    # eq. (3)
        F[State.VEL_EAST, State.AZIMUTH] = point.accel_mps2 * cos_a
        F[State.VEL_NORTH, State.ODO] = cos_a
        F[State.VEL_NORTH, State.AZIMUTH] = -point.accel_mps2 * sin_a
        F[State.ODO, State.ODO] = -1.0 / config.odo_accel_corr_time_s
        return F
    ve_a, ve_k, vn_a, vn_k = velocity_jacobian(point)
    # Eq. (2) with the algebraic velocity error of the closed-loop mechanization.
    F[State.NORTH, State.AZIMUTH] = vn_a
    F[State.NORTH, State.ODO] = vn_k
    F[State.NORTH, State.VEL_NORTH] = 1.0
    F[State.EAST, State.AZIMUTH] = ve_a
    F[State.EAST, State.ODO] = ve_k
    F[State.EAST, State.VEL_EAST] = 1.0
    # dE = (R_N + h) cos(phi) d(lambda): meridian convergence moves east errors with latitude.
    tan_over_radius = math.tan(lat) / (meridian_radius_m(lat) + point.alt_m)
    F[State.EAST, State.NORTH] = point.speed_mps * sin_a * tan_over_radius
    F[State.EAST, State.EAST] = -point.speed_mps * cos_a * tan_over_radius
    # Earth-rate and transport-rate coupling into the azimuth (the HO terms of eq. 4, kept):
    # A_dot = -w + w_ie sin(phi) + V_e tan(phi) / (R_N + h).
    if not point.stationary:
        radius_m = meridian_radius_m(lat) + point.alt_m
        radius_n = normal_radius_m(lat) + point.alt_m
        transport = math.tan(lat) / radius_n
        v_east = point.speed_mps * sin_a
        F[State.AZIMUTH, State.NORTH] = (
            EARTH_RATE_RADPS * math.cos(lat) + v_east / (radius_n * math.cos(lat) ** 2)
        ) / radius_m
        F[State.AZIMUTH, State.AZIMUTH] = transport * ve_a
        F[State.AZIMUTH, State.ODO] = transport * ve_k
        F[State.AZIMUTH, State.VEL_EAST] = transport
    F[State.VEL_EAST, State.VEL_EAST] = -1.0 / config.velocity_residual_corr_time_s
    F[State.VEL_NORTH, State.VEL_NORTH] = -1.0 / config.velocity_residual_corr_time_s
    F[State.ODO, State.ODO] = -1.0 / config.odo_scale_corr_time_s
    return F


def process_noise_density(kind: ErrorModelKind, point: LinearizationPoint,
                          config: EngineConfig) -> np.ndarray:
    """Diagonal of the continuous white-noise spectral density G Q G^T (eq. 5 and gyro noise)."""
    q = np.zeros(N_STATES)
    if not point.stationary:
        q[State.AZIMUTH] = config.gyro_noise_radps ** 2
    q[State.GYRO] = 2.0 * config.gyro_bias_std_radps ** 2 / config.gyro_bias_corr_time_s
    if kind is ErrorModelKind.PAPER:
        q[State.ODO] = 2.0 * config.odo_accel_std_mps2 ** 2 / config.odo_accel_corr_time_s
        # Odometer speed noise enters the integrated velocity directly.
        q[State.VEL_EAST] = q[State.VEL_NORTH] = config.speed_noise_mps ** 2
    else:
        q[State.ODO] = 2.0 * config.odo_scale_std ** 2 / config.odo_scale_corr_time_s
        residual = 2.0 * config.velocity_residual_std_mps ** 2 / config.velocity_residual_corr_time_s
        q[State.VEL_EAST] = q[State.VEL_NORTH] = residual
    return q


def discretize(F: np.ndarray, q_diag: np.ndarray, dt_s: float,
               out_phi: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """
    Phi = I + F dt + (F dt)^2 / 2 and Qd = (Phi Q Phi^T + Q) dt / 2 (trapezoidal).

    Second order is exact to well below the noise for gyro rates of 10-100 Hz.
    """
    Fdt = F * dt_s
    phi = np.eye(N_STATES) if out_phi is None else out_phi
    if out_phi is not None:
        phi[:] = 0.0
        np.fill_diagonal(phi, 1.0)
    phi += Fdt
    phi += 0.5 * (Fdt @ Fdt)
    q_dt = q_diag * dt_s
    qd = 0.5 * ((phi * q_dt) @ phi.T)
    qd[np.diag_indices(N_STATES)] += 0.5 * q_dt
    return phi, qd


def position_measurement_matrix() -> np.ndarray:
    """H of a GPS position update in metres (N, E)."""
    H = np.zeros((2, N_STATES))
    H[0, State.NORTH] = 1.0
    H[1, State.EAST] = 1.0
    return H


def velocity_measurement_matrix(kind: ErrorModelKind, point: LinearizationPoint) -> np.ndarray:
    """H of a GPS velocity update (E, N): z = V_mech - V_gps."""
    H = np.zeros((2, N_STATES))
    H[0, State.VEL_EAST] = 1.0
    H[1, State.VEL_NORTH] = 1.0
    if kind is ErrorModelKind.CLOSED_LOOP:
        ve_a, ve_k, vn_a, vn_k = velocity_jacobian(point)
        H[0, State.AZIMUTH], H[0, State.ODO] = ve_a, ve_k
        H[1, State.AZIMUTH], H[1, State.ODO] = vn_a, vn_k
    return H


def zero_rate_measurement_matrix() -> np.ndarray:
    """H of a zero angular rate update while stationary: z = compensated rate - Earth rate."""
    H = np.zeros((1, N_STATES))
    H[0, State.GYRO] = 1.0
    return H
