"""
Tests of the 7-state error models and their discretization.

The strongest test of the package: the closed-loop F against a finite-difference Jacobian of the
mechanization step ``riss.step``. Errors are mechanization minus truth. A truth state and
mechanized states perturbed by +-eps in one error (north/east metres, azimuth, odometer scale
error dk: speed * (1 + dk), gyro error d_omega: rate + d_omega) are stepped once by dt; the
central difference of the errors after the step is one column of the one-step transition, which
must equal exp(F dt) with F at the middle of the step (the truth may be turning).
"""

import math

import numpy as np
import pytest
from scipy.linalg import expm

from riss_kfpci.core import riss
from riss_kfpci.core.config import EngineConfig, ErrorModelKind
from riss_kfpci.core.earth import (
    EARTH_RATE_RADPS,
    ECCENTRICITY_SQ,
    meridian_radius_m,
    normal_radius_m,
)
from riss_kfpci.core.error_model import (
    ClosedLoopErrorModel,
    CovariancePredictor,
    LinearizationPoint,
    make_error_model,
    N_STATES,
    PaperErrorModel,
    State,
    velocity_jacobian,
)

CONFIG = EngineConfig()
ALT_M = 75.0
LON_RAD = math.radians(-76.4665)
DT_S = 0.01
CLOSED = ErrorModelKind.CLOSED_LOOP
PAPER = ErrorModelKind.PAPER
MODELS = {kind: make_error_model(CONFIG.replace(error_model=kind)) for kind in ErrorModelKind}


def system_matrix(kind, point):
    """F of one error model at a point."""
    return MODELS[kind].system_matrix(point)


def process_noise_density(kind, point):
    """Q of one error model at a point."""
    return MODELS[kind].process_noise_density(point.stationary)


def discretize(kind, point, dt_s):
    """(Phi, Qd) of one error model at a point (copies of the predictor's work arrays)."""
    phi, qd = CovariancePredictor(MODELS[kind]).transition(point, dt_s)
    return phi.copy(), qd.copy()

NAV_ROWS = (State.NORTH, State.EAST, State.AZIMUTH)
ERROR_COLUMNS = (State.NORTH, State.EAST, State.AZIMUTH, State.ODO, State.GYRO)
# Perturbations: large enough that the double rounding of lat/lon (~1e-9 m) stays far below the
# entries, small enough that the third-order terms of the central difference vanish.
EPSILON = {State.NORTH: 100.0, State.EAST: 100.0, State.AZIMUTH: 1e-2, State.ODO: 5e-2,
           State.GYRO: 5e-2}
# Rounding floor of each error row after one step: lat/lon doubles near 1 rad on the ellipsoid
# (north, east metres) and the azimuth double in [0, 2 pi).
ROUNDING = {State.NORTH: 4e-9, State.EAST: 4e-9, State.AZIMUTH: 4.0 * np.spacing(2.0 * math.pi)}
# dR_N/dlat is left out of the transport-rate derivative in F[AZIMUTH, NORTH]: at most
# e^2 sin^2 cos^2 / (1 - e^2 sin^2) = 0.17 % of that term.
RTOL = 5e-3

# (latitude deg, azimuth deg, speed m/s, true heading rate rad/s counter-clockwise)
OPERATING_POINTS = [
    (44.2325, 30.0, 15.0, 0.0),     # Kingston, straight north-east
    (44.2325, 135.0, 10.0, 0.3),    # left turn heading south-east
    (44.2325, 200.0, 4.0, -0.45),   # slow right turn heading south-south-west
    (-33.9, 250.0, 30.0, -0.05),    # southern hemisphere, fast, gentle right curve
    (60.0, 300.0, 5.0, 0.5),        # high latitude, sharp turn
    (0.0, 90.0, 20.0, 0.0),         # equator, east: no transport rate
    (10.0, 359.0, 1.0, 0.1),        # crawling, heading almost north
]


def sensed_rate(lat_rad, azimuth_rad, speed_mps, heading_rate_radps):
    """Return the z-up gyro reading of a heading rate: plus the Earth and transport rates."""
    v_east = speed_mps * math.sin(azimuth_rad)
    return (heading_rate_radps + EARTH_RATE_RADPS * math.sin(lat_rad)
            + v_east * math.tan(lat_rad) / (normal_radius_m(lat_rad) + ALT_M))


def errors_after_one_step(lat_rad, azimuth_rad, speed_mps, heading_rate_radps, error, dt_s,
                          stationary=False):
    """Return the (north m, east m, azimuth rad) errors after one step of both mechanizations."""
    rate = sensed_rate(lat_rad, azimuth_rad, speed_mps, heading_rate_radps)
    truth = riss.RissState(lat_rad, LON_RAD, ALT_M, azimuth_rad,
                           speed_mps * math.sin(azimuth_rad), speed_mps * math.cos(azimuth_rad))
    azimuth = azimuth_rad + error[State.AZIMUTH]
    speed = speed_mps * (1.0 + error[State.ODO])
    mechanized = riss.RissState(
        lat_rad + error[State.NORTH] / (meridian_radius_m(lat_rad) + ALT_M),
        LON_RAD + error[State.EAST] / ((normal_radius_m(lat_rad) + ALT_M) * math.cos(lat_rad)),
        ALT_M, azimuth, speed * math.sin(azimuth), speed * math.cos(azimuth))
    truth = riss.step(truth, rate, speed_mps, dt_s, hold_heading=stationary)
    mechanized = riss.step(mechanized, rate + error[State.GYRO], speed, dt_s,
                           hold_heading=stationary)
    lat = truth.lat_rad
    return np.array([
        (mechanized.lat_rad - lat) * (meridian_radius_m(lat) + ALT_M),
        (mechanized.lon_rad - truth.lon_rad) * (normal_radius_m(lat) + ALT_M) * math.cos(lat),
        math.remainder(mechanized.azimuth_rad - truth.azimuth_rad, 2.0 * math.pi),
    ])


def numerical_transition(lat_rad, azimuth_rad, speed_mps, heading_rate_radps, dt_s,
                         stationary=False):
    """Rows NAV_ROWS, columns ERROR_COLUMNS of the one-step transition, central differences."""
    phi = np.zeros((len(NAV_ROWS), len(ERROR_COLUMNS)))
    for k, column in enumerate(ERROR_COLUMNS):
        error = np.zeros(N_STATES)
        error[column] = EPSILON[column]
        plus = errors_after_one_step(lat_rad, azimuth_rad, speed_mps, heading_rate_radps, error,
                                     dt_s, stationary)
        minus = errors_after_one_step(lat_rad, azimuth_rad, speed_mps, heading_rate_radps,
                                      -error, dt_s, stationary)
        phi[:, k] = (plus - minus) / (2.0 * EPSILON[column])
    return phi


def mid_step_point(lat_rad, azimuth_rad, speed_mps, heading_rate_radps, dt_s, stationary=False):
    """Return the linearization point half a step along the truth trajectory."""
    azimuth = azimuth_rad if stationary else azimuth_rad - 0.5 * heading_rate_radps * dt_s
    lat = lat_rad + 0.5 * dt_s * speed_mps * math.cos(azimuth) / (
        meridian_radius_m(lat_rad) + ALT_M)
    return LinearizationPoint(lat, ALT_M, azimuth, speed_mps, stationary=stationary)


def held_sensor_errors(F):
    """F of the experiment: the sensor errors are held constant and there is no residual r."""
    F = F.copy()
    F[[State.VEL_EAST, State.VEL_NORTH, State.ODO, State.GYRO], :] = 0.0
    F[:, [State.VEL_EAST, State.VEL_NORTH]] = 0.0
    return F


def compare_with_mechanization(F, F_rate, numerical, heading_rate_radps, dt_s):
    """
    Names of the entries where exp(F dt) and the finite-difference transition disagree.

    Tolerance, entry by entry: the rounding floor; RTOL of the first-order part F dt; the
    second-order terms dt^2 (|F|^2 + |dF/dt|) (the mechanization's own discretization differs
    from exp(F dt) there: e.g. it takes the transport rate from the previous step's velocity,
    half a step behind in a turn); and the third-order terms dt^3 (|F|^3 + r |F|^2 + r^2 |F|).
    A missing or wrong first-order term is larger than all of these by orders of magnitude.
    """
    identity = np.eye(N_STATES)[np.ix_(NAV_ROWS, ERROR_COLUMNS)]
    predicted = expm(F * dt_s)[np.ix_(NAV_ROWS, ERROR_COLUMNS)]
    magnitude = np.abs(F)
    r = abs(heading_rate_radps)
    second = (magnitude @ magnitude + np.abs(F_rate))[np.ix_(NAV_ROWS, ERROR_COLUMNS)]
    third = (magnitude @ magnitude @ magnitude + r * magnitude @ magnitude
             + r * r * magnitude)[np.ix_(NAV_ROWS, ERROR_COLUMNS)]
    floor = np.array([[ROUNDING[row] / (2.0 * EPSILON[column]) for column in ERROR_COLUMNS]
                      for row in NAV_ROWS])
    tolerance = (floor + RTOL * np.abs(predicted - identity) + dt_s ** 2 * second
                 + dt_s ** 3 * third)
    bad = np.abs(numerical - predicted) > tolerance
    return [f'd{row.name}/d{column.name}: F dt = {predicted[i, j] - identity[i, j]:.6g}, '
            f'mechanization {numerical[i, j] - identity[i, j]:.6g}'
            for i, row in enumerate(NAV_ROWS) for j, column in enumerate(ERROR_COLUMNS)
            if bad[i, j]]


@pytest.mark.parametrize('dt_s', [DT_S, 0.1 * DT_S])
@pytest.mark.parametrize('lat_deg, azimuth_deg, speed_mps, heading_rate_radps',
                         OPERATING_POINTS)
def test_closed_loop_F_is_the_jacobian_of_the_mechanization(lat_deg, azimuth_deg, speed_mps,
                                                            heading_rate_radps, dt_s):
    """The shorter step shrinks the second-order allowance ten times against F dt."""
    lat, azimuth = math.radians(lat_deg), math.radians(azimuth_deg)
    numerical = numerical_transition(lat, azimuth, speed_mps, heading_rate_radps, dt_s)
    point = mid_step_point(lat, azimuth, speed_mps, heading_rate_radps, dt_s)
    F = held_sensor_errors(system_matrix(CLOSED, point))
    # dF/dt along the truth: the azimuth changes at -r
    step_rad = 1e-6
    ahead, behind = (held_sensor_errors(system_matrix(CLOSED, LinearizationPoint(
        point.lat_rad, ALT_M, math.atan2(point.sin_a, point.cos_a) + sign * step_rad,
        speed_mps)))
        for sign in (1.0, -1.0))
    F_rate = -heading_rate_radps * (ahead - behind) / (2.0 * step_rad)
    mismatches = compare_with_mechanization(F, F_rate, numerical, heading_rate_radps, dt_s)
    assert not mismatches, '; '.join(mismatches)


@pytest.mark.parametrize('lat_deg, azimuth_deg', [(44.2325, 30.0), (-20.0, 100.0)])
def test_closed_loop_F_when_stationary(lat_deg, azimuth_deg):
    """Heading held, car stopped: the azimuth error is frozen, no gyro or Earth-rate coupling."""
    lat, azimuth = math.radians(lat_deg), math.radians(azimuth_deg)
    numerical = numerical_transition(lat, azimuth, 0.0, 0.0, DT_S, stationary=True)
    point = mid_step_point(lat, azimuth, 0.0, 0.0, DT_S, stationary=True)
    F = system_matrix(CLOSED, point)
    assert not np.any(F[State.AZIMUTH])
    mismatches = compare_with_mechanization(held_sensor_errors(F), np.zeros_like(F), numerical,
                                            0.0, DT_S)
    assert not mismatches, '; '.join(mismatches)
    np.testing.assert_allclose(numerical, np.eye(N_STATES)[np.ix_(NAV_ROWS, ERROR_COLUMNS)],
                               atol=1e-9)


def test_closed_loop_F_signs_in_closed_form():
    """Errors are mechanization minus truth: V = v (1 + dk)(sin A, cos A), A_dot = -(w + dw)."""
    lat, azimuth, speed = math.radians(44.0), math.radians(30.0), 12.0
    F = system_matrix(CLOSED, LinearizationPoint(lat, ALT_M, azimuth, speed))
    s, c = math.sin(azimuth), math.cos(azimuth)
    assert F[State.NORTH, State.AZIMUTH] == pytest.approx(-speed * s)
    assert F[State.EAST, State.AZIMUTH] == pytest.approx(speed * c)
    assert F[State.NORTH, State.ODO] == pytest.approx(speed * c)
    assert F[State.EAST, State.ODO] == pytest.approx(speed * s)
    assert F[State.NORTH, State.VEL_NORTH] == 1.0 and F[State.EAST, State.VEL_EAST] == 1.0
    assert F[State.AZIMUTH, State.GYRO] == -1.0
    transport = math.tan(lat) / (normal_radius_m(lat) + ALT_M)
    assert F[State.AZIMUTH, State.VEL_EAST] == pytest.approx(transport)
    assert F[State.AZIMUTH, State.AZIMUTH] == pytest.approx(transport * speed * c)
    # the velocity residuals and the sensor errors are first-order Gauss-Markov (eq. 5)
    assert F[State.VEL_EAST, State.VEL_EAST] == pytest.approx(
        -1.0 / CONFIG.velocity_residual_corr_time_s)
    assert F[State.VEL_NORTH, State.VEL_NORTH] == pytest.approx(
        -1.0 / CONFIG.velocity_residual_corr_time_s)
    assert F[State.ODO, State.ODO] == pytest.approx(-1.0 / CONFIG.odo_scale_corr_time_s)
    assert F[State.GYRO, State.GYRO] == pytest.approx(-1.0 / CONFIG.gyro_bias_corr_time_s)
    for row in (State.VEL_EAST, State.VEL_NORTH, State.ODO, State.GYRO):
        others = np.delete(F[row], row)
        assert not np.any(others)


def test_closed_loop_east_error_follows_the_meridian_convergence():
    """
    The east error rate has the HO terms of eq. (2) that the mechanization has.

    With dE = (R_N + h) cos(lat) d(lon):
    d(dE)/dt = dV_e + V_e (tan(lat) - R_N' / (R_N + h)) dN / (R_M + h)
    - V_n (tan(lat) - R_N' / (R_N + h)) dE / (R_M + h), R_N' = dR_N/dlat.

    At 15 m/s and 44 deg they are 1-2e-6 /s, far larger than the Earth-rate terms F keeps in the
    azimuth row (~1e-11 rad/m/s). R_N' / (R_N + h) is 0.3 % of tan(lat): F may leave it out.
    """
    lat, azimuth, speed = math.radians(44.2325), math.radians(30.0), 15.0
    numerical = numerical_transition(lat, azimuth, speed, 0.0, DT_S)
    rate = (numerical - np.eye(N_STATES)[np.ix_(NAV_ROWS, ERROR_COLUMNS)]) / DT_S
    s2 = math.sin(lat) ** 2
    r_n_prime = normal_radius_m(lat) * ECCENTRICITY_SQ * math.sin(lat) * math.cos(lat) / (
        1.0 - ECCENTRICITY_SQ * s2)
    convergence = (math.tan(lat) - r_n_prime / (normal_radius_m(lat) + ALT_M)) / (
        meridian_radius_m(lat) + ALT_M)
    east_north = speed * math.sin(azimuth) * convergence
    east_east = -speed * math.cos(azimuth) * convergence
    assert rate[1, 0] == pytest.approx(east_north, rel=1e-3)
    assert rate[1, 1] == pytest.approx(east_east, rel=1e-3)
    F = system_matrix(CLOSED, LinearizationPoint(lat, ALT_M, azimuth, speed))
    assert F[State.EAST, State.NORTH] == pytest.approx(east_north, rel=5e-3)
    assert F[State.EAST, State.EAST] == pytest.approx(east_east, rel=5e-3)


def test_closed_loop_velocity_measurement_is_the_jacobian_of_the_velocity():
    """H of z = V_mech - V_gps against central differences of V = v (1 + k)(sin A, cos A)."""
    def velocity(azimuth, k, speed):
        return np.array([speed * (1 + k) * math.sin(azimuth), speed * (1 + k) * math.cos(azimuth)])

    reused = np.zeros((2, N_STATES))
    for azimuth_deg, speed in ((0.0, 10.0), (30.0, 12.0), (135.0, 4.0), (250.0, 25.0),
                               (359.0, 0.5)):
        azimuth = math.radians(azimuth_deg)
        point = LinearizationPoint(math.radians(44.0), ALT_M, azimuth, speed)
        H = MODELS[CLOSED].velocity_measurement_matrix(point)
        assert MODELS[CLOSED].velocity_measurement_matrix(point, out=reused) is reused
        np.testing.assert_array_equal(reused, H)
        eps = 1e-6
        d_azimuth = (velocity(azimuth + eps, 0.0, speed)
                     - velocity(azimuth - eps, 0.0, speed)) / (2 * eps)
        d_scale = (velocity(azimuth, eps, speed) - velocity(azimuth, -eps, speed)) / (2 * eps)
        np.testing.assert_allclose(H[:, State.AZIMUTH], d_azimuth, rtol=1e-7, atol=1e-8)
        np.testing.assert_allclose(H[:, State.ODO], d_scale, rtol=1e-7, atol=1e-8)
        np.testing.assert_array_equal(H[:, [State.VEL_EAST, State.VEL_NORTH]], np.eye(2))
        assert not np.any(H[:, [State.NORTH, State.EAST, State.GYRO]])
        # velocity_jacobian is the same derivative: (dVe/dA, dVe/dk, dVn/dA, dVn/dk)
        assert velocity_jacobian(point) == pytest.approx(
            (d_azimuth[0], d_scale[0], d_azimuth[1], d_scale[1]), rel=1e-7, abs=1e-8)


def test_closed_loop_velocity_measurement_matches_the_mechanized_velocity():
    """The velocity riss.step publishes responds to azimuth and scale errors as H says."""
    lat, azimuth, speed = math.radians(44.0), math.radians(70.0), 11.0
    rate = EARTH_RATE_RADPS * math.sin(lat)
    H = MODELS[CLOSED].velocity_measurement_matrix(LinearizationPoint(lat, ALT_M, azimuth, speed))
    eps = 1e-5

    def velocity(azimuth_error, scale_error):
        state = riss.RissState(lat, LON_RAD, ALT_M, azimuth + azimuth_error)
        state = riss.step(state, rate, speed * (1.0 + scale_error), 1e-6)
        return np.array([state.v_east_mps, state.v_north_mps])

    d_azimuth = (velocity(eps, 0.0) - velocity(-eps, 0.0)) / (2 * eps)
    d_scale = (velocity(0.0, eps) - velocity(0.0, -eps)) / (2 * eps)
    np.testing.assert_allclose(H[:, State.AZIMUTH], d_azimuth, rtol=1e-6)
    np.testing.assert_allclose(H[:, State.ODO], d_scale, rtol=1e-6)


# ------------------------------------------------------------------------------ paper model


def test_paper_F_is_eqs_2_to_5_as_printed():
    lat, azimuth, speed, accel = math.radians(44.0), math.radians(30.0), 12.0, 0.8
    F = system_matrix(PAPER, LinearizationPoint(lat, ALT_M, azimuth, speed, accel))
    s, c = math.sin(azimuth), math.cos(azimuth)
    expected = np.zeros((N_STATES, N_STATES))
    # eq. (2) in metres: d(dN)/dt = dV_n, d(dE)/dt = dV_e
    expected[State.NORTH, State.VEL_NORTH] = 1.0
    expected[State.EAST, State.VEL_EAST] = 1.0
    # eq. (3)
    expected[State.VEL_EAST, State.ODO] = s
    expected[State.VEL_EAST, State.AZIMUTH] = accel * c
    expected[State.VEL_NORTH, State.ODO] = c
    expected[State.VEL_NORTH, State.AZIMUTH] = -accel * s
    # eq. (4)
    expected[State.AZIMUTH, State.GYRO] = -1.0
    # eq. (5)
    expected[State.ODO, State.ODO] = -1.0 / CONFIG.odo_accel_corr_time_s
    expected[State.GYRO, State.GYRO] = -1.0 / CONFIG.gyro_bias_corr_time_s
    np.testing.assert_allclose(F, expected, rtol=1e-12, atol=0.0)
    # when stopped with the heading held, eq. (4) is switched off
    held = system_matrix(PAPER, LinearizationPoint(lat, ALT_M, azimuth, 0.0, 0.0, True))
    assert held[State.AZIMUTH, State.GYRO] == 0.0


def test_paper_F_is_not_the_mechanization_jacobian():
    """
    Documents where the printed model differs from the linearized mechanization.

    With V = v (sin A, cos A) the velocity error is v cos A dA (east): an azimuth error maps into
    position error directly, and d(dV_e)/dt = a cos A dA + v cos A d(dA)/dt = a cos A dA
    - v cos A d_omega. Eq. (3) keeps only a cos A dA: no position error from a constant azimuth
    error at constant speed unless dV is integrated, no v cos A d_omega term, and no Earth-rate
    coupling in eq. (4).
    """
    lat, azimuth, speed = math.radians(44.0), math.radians(30.0), 12.0
    point = LinearizationPoint(lat, ALT_M, azimuth, speed, accel_mps2=0.0)
    paper = system_matrix(PAPER, point)
    closed = system_matrix(CLOSED, point)
    c = math.cos(azimuth)
    # no azimuth -> velocity coupling at constant speed
    assert paper[State.VEL_EAST, State.AZIMUTH] == 0.0
    assert paper[State.VEL_EAST, State.GYRO] == 0.0
    assert paper[State.EAST, State.AZIMUTH] == 0.0
    # ... which the mechanization has
    numerical = numerical_transition(lat, azimuth, speed, 0.0, DT_S)
    east_per_azimuth = (numerical[1, ERROR_COLUMNS.index(State.AZIMUTH)]) / DT_S
    assert east_per_azimuth == pytest.approx(speed * c, rel=1e-4)
    assert closed[State.EAST, State.AZIMUTH] == pytest.approx(speed * c)
    # no Earth-rate or transport-rate terms in the paper's azimuth row
    assert not np.any(np.delete(paper[State.AZIMUTH], State.GYRO))
    assert closed[State.AZIMUTH, State.NORTH] > 0.0


def test_paper_velocity_measurement_is_the_velocity_error_states():
    point = LinearizationPoint(math.radians(44.0), ALT_M, math.radians(30.0), 12.0)
    H = MODELS[PAPER].velocity_measurement_matrix(point)
    expected = np.zeros((2, N_STATES))
    expected[0, State.VEL_EAST] = expected[1, State.VEL_NORTH] = 1.0
    np.testing.assert_array_equal(H, expected)


@pytest.mark.parametrize('kind', [CLOSED, PAPER])
def test_velocity_variance_is_that_of_the_velocity_measurement(kind):
    """velocity_variance in closed form is trace(H P H^T) / 2 of the measurement's H."""
    rng = np.random.default_rng(5)
    a = rng.normal(size=(N_STATES, N_STATES))
    P = a @ a.T
    point = LinearizationPoint(math.radians(44.0), ALT_M, math.radians(130.0), 12.0)
    H = MODELS[kind].velocity_measurement_matrix(point)
    assert MODELS[kind].velocity_variance(point, P) == pytest.approx(
        0.5 * np.trace(H @ P @ H.T), rel=1e-12)


def test_make_error_model_follows_the_config():
    assert isinstance(make_error_model(CONFIG), ClosedLoopErrorModel)
    assert isinstance(make_error_model(CONFIG.replace(error_model='paper')), PaperErrorModel)


@pytest.mark.parametrize('kind', [CLOSED, PAPER])
def test_initial_covariance_holds_the_priors(kind):
    model = MODELS[kind]
    P = model.initial_covariance(4.0, 9.0, 1e-3, 0.2)
    assert np.count_nonzero(P - np.diag(np.diag(P))) == 0
    assert (P[State.NORTH, State.NORTH], P[State.EAST, State.EAST]) == (4.0, 9.0)
    assert P[State.AZIMUTH, State.AZIMUTH] == 1e-3
    assert P[State.GYRO, State.GYRO] == CONFIG.gyro_bias_init_std_radps ** 2
    velocity = 0.2 ** 2 if kind is PAPER else CONFIG.velocity_residual_std_mps ** 2
    odometer = (CONFIG.odo_accel_std_mps2 if kind is PAPER else CONFIG.odo_scale_init_std) ** 2
    assert P[State.VEL_EAST, State.VEL_EAST] == P[State.VEL_NORTH, State.VEL_NORTH] == velocity
    assert P[State.ODO, State.ODO] == odometer


def test_process_noise_density_is_eq_5():
    point = LinearizationPoint(math.radians(44.0), ALT_M, 0.3, 10.0)
    cfg = CONFIG
    for kind in (PAPER, CLOSED):
        q = process_noise_density(kind, point)
        assert q.shape == (N_STATES,)
        assert q[State.GYRO] == pytest.approx(
            2.0 * cfg.gyro_bias_std_radps ** 2 / cfg.gyro_bias_corr_time_s)
        assert q[State.AZIMUTH] == pytest.approx(cfg.gyro_noise_radps ** 2)
        assert q[State.NORTH] == 0.0 and q[State.EAST] == 0.0
    paper = process_noise_density(PAPER, point)
    assert paper[State.ODO] == pytest.approx(
        2.0 * cfg.odo_accel_std_mps2 ** 2 / cfg.odo_accel_corr_time_s)
    closed = process_noise_density(CLOSED, point)
    assert closed[State.ODO] == pytest.approx(
        2.0 * cfg.odo_scale_std ** 2 / cfg.odo_scale_corr_time_s)
    assert closed[State.VEL_EAST] == pytest.approx(
        2.0 * cfg.velocity_residual_std_mps ** 2 / cfg.velocity_residual_corr_time_s)
    stationary = LinearizationPoint(math.radians(44.0), ALT_M, 0.3, 0.0, stationary=True)
    assert process_noise_density(CLOSED, stationary)[State.AZIMUTH] == 0.0


def test_gauss_markov_states_keep_their_steady_state_variance():
    """Phi P Phi^T + Qd leaves the eq. (5) steady state sigma^2 of the bias unchanged."""
    point = LinearizationPoint(math.radians(44.0), ALT_M, 0.3, 10.0)
    phi, qd = discretize(CLOSED, point, 0.01)
    for index, sigma in ((State.GYRO, CONFIG.gyro_bias_std_radps),
                         (State.ODO, CONFIG.odo_scale_std),
                         (State.VEL_EAST, CONFIG.velocity_residual_std_mps)):
        variance = phi[index, index] ** 2 * sigma ** 2 + qd[index, index]
        assert variance == pytest.approx(sigma ** 2, rel=1e-4)


# ----------------------------------------------------------------------------- discretize


def van_loan(F, q_diag, dt_s):
    """Exact Phi and Qd = int_0^dt e^(F s) Q e^(F^T s) ds (Van Loan 1978)."""
    n = F.shape[0]
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n] = -F
    block[:n, n:] = np.diag(q_diag)
    block[n:, n:] = F.T
    exp_block = expm(block * dt_s)
    phi = exp_block[n:, n:].T
    return phi, phi @ exp_block[:n, n:]


def relative_errors(kind, dt_s):
    """Largest |Phi - exact| and |Qd - exact| relative to the scale of each element."""
    point = LinearizationPoint(math.radians(44.0), ALT_M, math.radians(120.0), 14.0, 0.9)
    F = system_matrix(kind, point)
    q = process_noise_density(kind, point)
    phi, qd = discretize(kind, point, dt_s)
    exact_phi, exact_qd = van_loan(F, q, dt_s)
    # (the truncated product is symmetric only to the truncation error: P is symmetrized)
    assert np.linalg.eigvalsh(0.5 * (qd + qd.T)).min() >= -1e-12 * np.abs(qd).max()
    phi_scale = np.maximum(np.abs(exact_phi), 1.0)
    qd_scale = np.sqrt(np.outer(np.diag(exact_qd), np.diag(exact_qd)))
    qd_error = np.abs(qd - exact_qd)
    return ((np.abs(phi - exact_phi) / phi_scale).max(),
            (qd_error[qd_scale > 0.0] / qd_scale[qd_scale > 0.0]).max())


# (dt, Phi bound, Qd bound): about three times the closed-loop figures measured with fifth
# order (the paper model's are smaller): 4e-17 / 2e-12, 4e-11 / 2e-8, 4e-5 / 3e-4, 2e-3 / 1e-2.
DISCRETIZATION_BOUNDS = [(0.01, 1e-15, 1e-11), (0.1, 1.5e-10, 1e-7), (1.0, 1.5e-4, 1e-3),
                         (2.0, 6e-3, 3e-2)]


@pytest.mark.parametrize('kind', [CLOSED, PAPER])
@pytest.mark.parametrize('dt_s, phi_bound, qd_bound', DISCRETIZATION_BOUNDS)
def test_discretize_against_the_matrix_exponential(kind, dt_s, phi_bound, qd_bound):
    """The series stays close to Van Loan's exact result up to the longest interval (2 s)."""
    phi_error, qd_error = relative_errors(kind, dt_s)
    assert phi_error <= phi_bound
    assert qd_error <= qd_bound


def test_predictor_propagates_with_its_transition():
    """Predict gives Phi x and Phi P Phi^T + Qd (symmetrized) of ``transition``, in place."""
    rng = np.random.default_rng(3)
    for kind in (CLOSED, PAPER):
        predictor = CovariancePredictor(MODELS[kind])
        for stationary in (False, True):
            a = rng.normal(size=(N_STATES, N_STATES))
            P, x = a @ a.T, rng.normal(size=N_STATES)
            point = LinearizationPoint(0.77, ALT_M, 2.0, 14.0, 0.9, stationary)
            phi, qd = discretize(kind, point, 0.7)
            expected_P = phi @ P @ phi.T + qd
            in_place = P.copy()
            np.testing.assert_array_equal(predictor.predict(x, in_place, point, 0.7), phi @ x)
            np.testing.assert_allclose(in_place, 0.5 * (expected_P + expected_P.T),
                                       rtol=1e-14, atol=1e-14 * np.abs(expected_P).max())
            np.testing.assert_array_equal(in_place, in_place.T)


def test_point_over_an_interval_gives_the_mean_of_f():
    """F is linear in the point's quantities: the point of interval means gives the mean F."""
    lat = math.radians(44.0)
    samples = [(math.radians(a), v, acc) for a, v, acc in
               ((10.0, 12.0, 0.5), (25.0, 13.0, 0.9), (45.0, 13.5, -0.4), (70.0, 14.0, 0.0))]
    for kind in (CLOSED, PAPER):
        mean_F = np.mean([system_matrix(kind, LinearizationPoint(lat, ALT_M, a, v, acc))
                          for a, v, acc in samples], axis=0)
        means = np.mean([(v * math.sin(a), v * math.cos(a), math.sin(a), math.cos(a),
                          acc * math.sin(a), acc * math.cos(a)) for a, v, acc in samples], axis=0)
        point = LinearizationPoint.over_interval(lat, ALT_M, tuple(means[:2]), tuple(means[2:4]),
                                                 tuple(means[4:]), False)
        np.testing.assert_allclose(system_matrix(kind, point), mean_F, rtol=1e-12,
                                   atol=1e-18)


@pytest.mark.parametrize('kind', [CLOSED, PAPER])
def test_discretized_covariance_accumulates_to_the_exact_one(kind):
    """100 steps of 0.01 s give the covariance of one exact 1 s step (constant F)."""
    point = LinearizationPoint(math.radians(44.0), ALT_M, math.radians(120.0), 14.0, 0.9)
    F = system_matrix(kind, point)
    q = process_noise_density(kind, point)
    phi, qd = discretize(kind, point, 0.01)
    P = np.diag([1.0, 1.0, 0.04, 0.04, 1e-4, 1e-4, 1e-6])
    exact_phi, exact_qd = van_loan(F, q, 1.0)
    exact = exact_phi @ P @ exact_phi.T + exact_qd
    for _ in range(100):
        P = phi @ P @ phi.T + qd
    scale = np.sqrt(np.outer(np.diag(exact), np.diag(exact)))
    assert np.all(np.abs(P - exact) <= 1e-3 * scale)


def test_discretize_small_dt_gives_q_dt():
    point = LinearizationPoint(math.radians(44.0), ALT_M, 0.3, 10.0)
    q = process_noise_density(CLOSED, point)
    dt_s = 1e-4
    phi, qd = discretize(CLOSED, point, dt_s)
    driven = q > 0.0
    np.testing.assert_allclose(np.diag(qd)[driven], q[driven] * dt_s, rtol=1e-4)
    # what is not driven directly (position) is O(dt^3), the couplings O(dt^2)
    assert np.all(np.diag(qd)[~driven] <= 1e-6 * np.max(q * dt_s))
    off_diagonal = qd - np.diag(np.diag(qd))
    assert np.abs(off_diagonal).max() <= 1e-2 * np.abs(qd).max()
    assert np.linalg.eigvalsh(qd).min() >= -1e-12 * np.abs(qd).max()
