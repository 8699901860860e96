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
from typing import NamedTuple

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


class StateIndex(NamedTuple):
    """The State indices as plain ints, for per-sample code."""

    NORTH: int
    EAST: int
    VEL_EAST: int
    VEL_NORTH: int
    AZIMUTH: int
    ODO: int
    GYRO: int


# Indexing an array with an IntEnum member costs about five times as much as with an int
# (CPython 3.11): the per-sample code indexes with IDX.AZIMUTH, not State.AZIMUTH.
IDX = StateIndex(*(int(state) for state in State))


class LinearizationPoint:
    """
    The mechanization quantities F and H depend on (plain floats, no allocation).

    F is linear in the velocity V = v (sin A, cos A), the heading direction (sin A, cos A) and
    the odometer acceleration along it a (sin A, cos A): a point made ``over_interval`` from
    their time means gives the mean of the per-sample F over that interval.
    """

    __slots__ = ('lat_rad', 'alt_m', 'v_east_mps', 'v_north_mps', 'sin_a', 'cos_a',
                 'accel_east_mps2', 'accel_north_mps2', 'stationary')

    def __init__(self, lat_rad: float, alt_m: float, azimuth_rad: float, speed_mps: float,
                 accel_mps2: float = 0.0, stationary: bool = False):
        sin_a, cos_a = math.sin(azimuth_rad), math.cos(azimuth_rad)
        self.lat_rad = lat_rad
        self.alt_m = alt_m
        self.v_east_mps = speed_mps * sin_a
        self.v_north_mps = speed_mps * cos_a
        self.sin_a = sin_a
        self.cos_a = cos_a
        self.accel_east_mps2 = accel_mps2 * sin_a
        self.accel_north_mps2 = accel_mps2 * cos_a
        self.stationary = stationary

    @classmethod
    def over_interval(cls, lat_rad: float, alt_m: float, mean_velocity: tuple[float, float],
                      mean_direction: tuple[float, float], mean_accel: tuple[float, float],
                      stationary: bool) -> 'LinearizationPoint':
        """A point from interval means, each an (east, north) pair."""
        point = cls(lat_rad, alt_m, 0.0, 0.0, 0.0, stationary)
        point.v_east_mps, point.v_north_mps = mean_velocity
        point.sin_a, point.cos_a = mean_direction
        point.accel_east_mps2, point.accel_north_mps2 = mean_accel
        return point


def velocity_jacobian(point: LinearizationPoint) -> tuple[float, float, float, float]:
    """d(V_e, V_n) / d(A, k): (dVe/dA, dVe/dk, dVn/dA, dVn/dk) of V = v (1 + k)(sin A, cos A)."""
    return point.v_north_mps, point.v_east_mps, -point.v_east_mps, point.v_north_mps


class ErrorModel:
    """
    One form of the error model: F, q, the velocity measurement, P0 and the feedback.

    No caller branches on the form: ``make_error_model`` picks it.
    """

    kind: ErrorModelKind
    fed_back_states: tuple[State, ...]  # applied to the mechanization, then reset to zero

    def __init__(self, config: EngineConfig):
        self.config = config
        # 0 for the states fed back (and reset), 1 for the others: x * mask is the reset x
        self.kept_after_feedback = np.ones(N_STATES)
        self.kept_after_feedback[list(self.fed_back_states)] = 0.0

    def system_matrix(self, point: LinearizationPoint,
                      out: np.ndarray | None = None) -> np.ndarray:
        """
        Continuous-time F of d(x)/dt = F x + G w (eqs. 2-5).

        :param out: an (N_STATES, N_STATES) array to fill and return instead of a new one.
        """
        if out is None:
            F = np.zeros((N_STATES, N_STATES))
        else:
            F = out
            F.fill(0.0)
        azimuth, gyro = IDX.AZIMUTH, IDX.GYRO
        # Azimuth error from the gyro bias error (eq. 4); nothing while the heading is held.
        if not point.stationary:
            F[azimuth, gyro] = -1.0
        # Eq. (5): first-order Gauss-Markov gyro error.
        F[gyro, gyro] = -1.0 / self.config.gyro_bias_corr_time_s
        self._fill_system_matrix(F, point)
        return F

    def _fill_system_matrix(self, F: np.ndarray, point: LinearizationPoint) -> None:
        raise NotImplementedError

    def process_noise_density(self, stationary: bool) -> np.ndarray:
        """Diagonal of the continuous white-noise density G Q G^T (eq. 5 and gyro noise)."""
        config = self.config
        q = np.zeros(N_STATES)
        if not stationary:
            q[State.AZIMUTH] = config.gyro_noise_radps ** 2
        q[State.GYRO] = 2.0 * config.gyro_bias_std_radps ** 2 / config.gyro_bias_corr_time_s
        self._fill_process_noise(q)
        return q

    def _fill_process_noise(self, q: np.ndarray) -> None:
        raise NotImplementedError

    def velocity_measurement_matrix(self, point: LinearizationPoint,
                                    out: np.ndarray | None = None) -> np.ndarray:
        """
        H of a GPS velocity update (E, N): z = V_mech - V_gps.

        :param out: a (2, N_STATES) array to fill and return instead of a new one.
        """
        H = np.zeros((2, N_STATES)) if out is None else out
        H[0, IDX.VEL_EAST] = 1.0
        H[1, IDX.VEL_NORTH] = 1.0
        return H

    def velocity_variance(self, point: LinearizationPoint, P: np.ndarray) -> float:
        """
        Mean variance of the two velocity components, trace(H P H^T) / 2.

        H is that of ``velocity_measurement_matrix``; in closed form (P symmetric).
        """
        return 0.5 * (P.item(IDX.VEL_EAST, IDX.VEL_EAST) + P.item(IDX.VEL_NORTH, IDX.VEL_NORTH))

    def initial_covariance(self, var_north_m2: float, var_east_m2: float,
                           var_azimuth_rad2: float, velocity_std_mps: float) -> np.ndarray:
        """P once the heading is known: position and azimuth given, the sensor errors' priors."""
        P = np.zeros((N_STATES, N_STATES))
        P[State.NORTH, State.NORTH] = var_north_m2
        P[State.EAST, State.EAST] = var_east_m2
        P[State.AZIMUTH, State.AZIMUTH] = var_azimuth_rad2
        P[State.GYRO, State.GYRO] = self.config.gyro_bias_init_std_radps ** 2
        var_velocity, var_odometer = self._initial_velocity_and_odometer(velocity_std_mps)
        P[State.VEL_EAST, State.VEL_EAST] = P[State.VEL_NORTH, State.VEL_NORTH] = var_velocity
        P[State.ODO, State.ODO] = var_odometer
        return P

    def _initial_velocity_and_odometer(self, velocity_std_mps: float) -> tuple[float, float]:
        raise NotImplementedError

    def odometer_scale_error(self, x: np.ndarray) -> float:
        """The odometer scale-factor error an estimate holds (0 where the form has none)."""
        return 0.0


class PaperErrorModel(ErrorModel):
    """
    Eqs. (1)-(5) as printed.

    dV is integrated from the odometer-acceleration error and the azimuth error (eq. 3). The
    mechanization recomputes V from speed and corrected azimuth, so dV is fed back (reset) too.
    """

    kind = ErrorModelKind.PAPER
    fed_back_states = (State.NORTH, State.EAST, State.VEL_EAST, State.VEL_NORTH, State.AZIMUTH,
                       State.GYRO)

    def _fill_system_matrix(self, F: np.ndarray, point: LinearizationPoint) -> None:
        north, east, vel_east, vel_north, azimuth, odo, _ = IDX
        F[north, vel_north] = 1.0   # eq. (2)
        F[east, vel_east] = 1.0
        F[vel_east, odo] = point.sin_a    # eq. (3)
        F[vel_east, azimuth] = point.accel_north_mps2   # a_od cos A
        F[vel_north, odo] = point.cos_a
        F[vel_north, azimuth] = -point.accel_east_mps2  # -a_od sin A
        F[odo, odo] = -1.0 / self.config.odo_accel_corr_time_s

    def _fill_process_noise(self, q: np.ndarray) -> None:
        config = self.config
        q[State.ODO] = 2.0 * config.odo_accel_std_mps2 ** 2 / config.odo_accel_corr_time_s
        # Odometer speed noise enters the integrated velocity directly.
        q[State.VEL_EAST] = q[State.VEL_NORTH] = config.speed_noise_mps ** 2

    def _initial_velocity_and_odometer(self, velocity_std_mps: float) -> tuple[float, float]:
        return velocity_std_mps ** 2, self.config.odo_accel_std_mps2 ** 2


class ClosedLoopErrorModel(ErrorModel):
    """
    The algebraic velocity error of the closed-loop mechanization (module docstring).

    States 2-3 hold the velocity residual r, state 5 the odometer scale-factor error dk.
    """

    kind = ErrorModelKind.CLOSED_LOOP
    fed_back_states = (State.NORTH, State.EAST, State.AZIMUTH, State.ODO, State.GYRO)

    def _fill_system_matrix(self, F: np.ndarray, point: LinearizationPoint) -> None:
        config = self.config
        north, east, vel_east, vel_north, azimuth, odo, _ = IDX  # plain-int indices
        lat = point.lat_rad
        ve_a, ve_k, vn_a, vn_k = velocity_jacobian(point)
        # Eq. (2) with the algebraic velocity error of the closed-loop mechanization.
        F[north, azimuth] = vn_a
        F[north, odo] = vn_k
        F[north, vel_north] = 1.0
        F[east, azimuth] = ve_a
        F[east, odo] = ve_k
        F[east, vel_east] = 1.0
        # dE = (R_N + h) cos(phi) d(lambda): meridian convergence moves east errors with
        # latitude.
        radius_m = meridian_radius_m(lat) + point.alt_m
        tan_lat = math.tan(lat)
        tan_over_radius = tan_lat / radius_m
        F[east, north] = point.v_east_mps * tan_over_radius
        F[east, east] = -point.v_north_mps * tan_over_radius
        # Earth-rate and transport-rate coupling into the azimuth (the HO terms of eq. 4,
        # kept): A_dot = -w + w_ie sin(phi) + V_e tan(phi) / (R_N + h).
        if not point.stationary:
            radius_n = normal_radius_m(lat) + point.alt_m
            transport = tan_lat / radius_n
            F[azimuth, north] = (
                EARTH_RATE_RADPS * math.cos(lat)
                + point.v_east_mps / (radius_n * math.cos(lat) ** 2)) / radius_m
            F[azimuth, azimuth] = transport * ve_a
            F[azimuth, odo] = transport * ve_k
            F[azimuth, vel_east] = transport
        F[vel_east, vel_east] = -1.0 / config.velocity_residual_corr_time_s
        F[vel_north, vel_north] = -1.0 / config.velocity_residual_corr_time_s
        F[odo, odo] = -1.0 / config.odo_scale_corr_time_s

    def _fill_process_noise(self, q: np.ndarray) -> None:
        config = self.config
        q[State.ODO] = 2.0 * config.odo_scale_std ** 2 / config.odo_scale_corr_time_s
        residual = (2.0 * config.velocity_residual_std_mps ** 2
                    / config.velocity_residual_corr_time_s)
        q[State.VEL_EAST] = q[State.VEL_NORTH] = residual

    def velocity_measurement_matrix(self, point: LinearizationPoint,
                                    out: np.ndarray | None = None) -> np.ndarray:
        """H of the closed-loop velocity: h = e_V + (dV/dA) e_A + (dV/dk) e_k."""
        H = super().velocity_measurement_matrix(point, out)
        ve_a, ve_k, vn_a, vn_k = velocity_jacobian(point)
        H[0, IDX.AZIMUTH], H[0, IDX.ODO] = ve_a, ve_k
        H[1, IDX.AZIMUTH], H[1, IDX.ODO] = vn_a, vn_k
        return H

    def velocity_variance(self, point: LinearizationPoint, P: np.ndarray) -> float:
        """h_e = e_Ve + (dVe/dA) e_A + (dVe/dk) e_k and h_n likewise."""
        _, _, vel_east, vel_north, azimuth, odo, _ = IDX
        ve_a, ve_k, vn_a, vn_k = velocity_jacobian(point)
        p_aa, p_kk, p_ak = P.item(azimuth, azimuth), P.item(odo, odo), P.item(azimuth, odo)
        var_east = P.item(vel_east, vel_east)
        var_north = P.item(vel_north, vel_north)
        var_east += (2.0 * (ve_a * P.item(vel_east, azimuth) + ve_k * P.item(vel_east, odo)
                            + ve_a * ve_k * p_ak)
                     + ve_a * ve_a * p_aa + ve_k * ve_k * p_kk)
        var_north += (2.0 * (vn_a * P.item(vel_north, azimuth) + vn_k * P.item(vel_north, odo)
                             + vn_a * vn_k * p_ak)
                      + vn_a * vn_a * p_aa + vn_k * vn_k * p_kk)
        return 0.5 * (var_east + var_north)

    def _initial_velocity_and_odometer(self, velocity_std_mps: float) -> tuple[float, float]:
        config = self.config
        return config.velocity_residual_std_mps ** 2, config.odo_scale_init_std ** 2

    def odometer_scale_error(self, x: np.ndarray) -> float:
        return x.item(IDX.ODO)


def make_error_model(config: EngineConfig) -> ErrorModel:
    """The error model of ``config.error_model``."""
    if config.error_model is ErrorModelKind.PAPER:
        return PaperErrorModel(config)
    return ClosedLoopErrorModel(config)


TAYLOR_ORDER = 5  # terms of the series of e^B below; the remainder is O(|B|^6 / 6!)


class CovariancePredictor:
    """
    The KF prediction of one error model, in preallocated arrays.

    ``transition(point, dt_s)`` gives Phi = e^(F dt) and Qd = int_0^dt e^(F s) Q e^(F^T s) ds by
    Van Loan's method: e^B of B = [[-F, Q], [0, F^T]] dt is [[e^(-F dt), Phi^-1 Qd],
    [0, Phi^T]] (Van Loan 1978), e^B by its Taylor series to TAYLOR_ORDER in Horner form,
    T = I + B T / k for k = order .. 1 (T = I to start). Fifth order keeps an interval of a
    second within 1e-4 of the exact result for correlation times down to 2 s (the velocity
    residual's), so the covariance can be propagated at a fraction of the gyro rate.
    ``predict(x, P, point, dt_s)`` returns Phi x and overwrites P with Phi P Phi^T + Qd
    (symmetrized). One per filter: the work arrays are reused from call to call (the returned
    Phi and Qd are views of them).
    """

    def __init__(self, model: ErrorModel):
        self.model = model
        n = N_STATES
        self._F = np.zeros((n, n))
        self._B = np.zeros((2 * n, 2 * n))
        self._B_q = self._B.reshape(-1)[n::2 * n + 1][:n]  # view: the diagonal of B[:n, n:]
        self._identity = np.eye(2 * n)
        self._series = np.zeros((2 * n, 2 * n))
        self._term = np.zeros((2 * n, 2 * n))
        self._phi = np.zeros((n, n))
        self._qd = np.zeros((n, n))
        self._work = np.zeros((n, n))
        self._product = np.zeros((n, n))
        # q depends on the linearization point only through the stationary flag.
        self._q = {stationary: model.process_noise_density(stationary)
                   for stationary in (False, True)}

    def transition(self, point: LinearizationPoint,
                   dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(Phi, Qd) over ``dt_s`` at ``point`` (views of work arrays: copy to keep them)."""
        n = N_STATES
        F = self.model.system_matrix(point, out=self._F)
        B, T, term, phi, qd = self._B, self._series, self._term, self._phi, self._qd
        np.multiply(F, -dt_s, out=B[:n, :n])
        np.multiply(self._q[point.stationary], dt_s, out=self._B_q)
        np.multiply(F.T, dt_s, out=B[n:, n:])
        np.multiply(B, 1.0 / TAYLOR_ORDER, out=T)  # T = I + B / order, then I + B T / k
        np.add(self._identity, T, out=T)
        for k in range(TAYLOR_ORDER - 1, 0, -1):
            np.dot(B, T, out=term)
            np.multiply(term, 1.0 / k, out=term)
            np.add(self._identity, term, out=T)
        np.copyto(phi, T[n:, n:].T)
        np.dot(phi, T[:n, n:], out=qd)
        return phi, qd

    def predict(self, x: np.ndarray, P: np.ndarray, point: LinearizationPoint,
                dt_s: float) -> np.ndarray:
        """Return Phi x; P becomes Phi P Phi^T + Qd, symmetrized (in place)."""
        phi, qd = self.transition(point, dt_s)
        work, product = self._work, self._product
        np.dot(phi, P, out=work)
        np.dot(work, phi.T, out=product)
        product += qd
        np.add(product, product.T, out=P)
        P *= 0.5
        return np.dot(phi, x)
