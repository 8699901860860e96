"""Tests of the Kalman filter steps: closed-form updates, Joseph form, gating, NIS/NEES."""

import numpy as np
import pytest
from scipy.stats import chi2

from riss_kfpci.core.kalman import guard_psd, symmetrize, update


def test_scalar_update_closed_form():
    P, R, nu = 4.0, 1.0, 2.5
    result = update(np.array([0.3]), np.array([[P]]), np.array([nu]), np.array([[1.0]]),
                    np.array([[R]]))
    K = P / (P + R)
    assert result.accepted
    assert result.x[0] == pytest.approx(0.3 + K * nu)
    assert result.P[0, 0] == pytest.approx(P * R / (P + R))  # (1 - K) P
    assert result.S[0, 0] == pytest.approx(P + R)
    assert result.nis == pytest.approx(nu * nu / (P + R))
    np.testing.assert_array_equal(result.innovation, [nu])


def test_vector_update_matches_the_textbook_gain():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((4, 4))
    P = A @ A.T + 0.1 * np.eye(4)
    H = rng.standard_normal((2, 4))
    R = np.diag([0.5, 2.0])
    x = rng.standard_normal(4)
    nu = rng.standard_normal(2)
    result = update(x, P, nu, H, R)
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    np.testing.assert_allclose(result.x, x + K @ nu, rtol=1e-10)
    np.testing.assert_allclose(result.P, (np.eye(4) - K @ H) @ P, rtol=1e-9, atol=1e-12)
    assert result.nis == pytest.approx(float(nu @ np.linalg.solve(S, nu)))
    np.testing.assert_array_equal(result.P, result.P.T)


def test_joseph_form_keeps_a_near_singular_covariance_psd():
    """Two almost perfectly correlated states, a very precise measurement of one of them."""
    rho = 1.0 - 1e-12
    P = np.array([[1.0, rho], [rho, 1.0]]) * 1e4
    H = np.array([[1.0, 0.0]])
    R = np.array([[1e-10]])
    result = update(np.zeros(2), P, np.array([1.0]), H, R)
    assert result.accepted
    np.testing.assert_array_equal(result.P, result.P.T)
    assert np.linalg.eigvalsh(result.P).min() >= 0.0
    assert np.all(np.diag(result.P) >= 0.0)
    # the exact posterior: variance of x0 ~ R, of x1 ~ R + 2 (1 - rho) P
    assert result.P[0, 0] == pytest.approx(1e-10, rel=1e-3)
    assert result.P[1, 1] == pytest.approx(1e-10 + 2e-12 * 1e4, rel=1e-2)


def test_repeated_precise_updates_stay_psd():
    rng = np.random.default_rng(8)
    A = rng.standard_normal((5, 5))
    P = A @ A.T * 1e6 + np.eye(5) * 1e-9
    x = np.zeros(5)
    for _ in range(200):
        H = rng.standard_normal((2, 5))
        result = update(x, P, rng.standard_normal(2), H, np.eye(2) * 1e-12)
        x, P = result.x, result.P
        assert np.all(np.isfinite(P))
        assert np.linalg.eigvalsh(P).min() >= -1e-12 * np.abs(P).max()
        np.testing.assert_array_equal(P, P.T)


def test_gate_rejects_an_outlier_and_leaves_the_state_unchanged():
    x = np.array([1.0, 2.0])
    P = np.diag([1.0, 4.0])
    H = np.array([[1.0, 0.0]])
    R = np.array([[1.0]])
    gate = chi2.ppf(0.9999, 1)
    outlier = update(x, P, np.array([20.0]), H, R, nis_gate=gate)
    assert not outlier.accepted
    assert outlier.nis == pytest.approx(400.0 / 2.0)
    np.testing.assert_array_equal(outlier.x, x)
    np.testing.assert_array_equal(outlier.P, P)
    inlier = update(x, P, np.array([2.0]), H, R, nis_gate=gate)
    assert inlier.accepted and inlier.nis == pytest.approx(2.0)
    assert inlier.x[0] == pytest.approx(2.0)


def test_non_finite_innovation_is_rejected():
    x, P = np.zeros(2), np.eye(2)
    result = update(x, P, np.array([np.nan]), np.array([[1.0, 0.0]]), np.array([[1.0]]))
    assert not result.accepted
    np.testing.assert_array_equal(result.x, x)
    np.testing.assert_array_equal(result.P, P)


def test_predict():
    Phi = np.array([[1.0, 0.1], [0.0, 1.0]])
    Qd = np.array([[1e-4, 2e-3], [2e-3, 0.04]])
    x, P = predict(np.array([1.0, 2.0]), np.diag([1.0, 0.5]), Phi, Qd)
    np.testing.assert_allclose(x, [1.2, 2.0])
    np.testing.assert_allclose(P, Phi @ np.diag([1.0, 0.5]) @ Phi.T + Qd)
    np.testing.assert_array_equal(P, P.T)


def test_symmetrize():
    M = np.array([[1.0, 2.0], [0.0, 3.0]])
    np.testing.assert_array_equal(symmetrize(M), [[1.0, 1.0], [1.0, 3.0]])


def test_guard_psd_fixes_a_slightly_indefinite_matrix():
    rng = np.random.default_rng(2)
    Q, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    eigenvalues = np.array([2.0, 1.0, 1e-3, -1e-9])
    P = (Q * eigenvalues) @ Q.T
    P[0, 1] += 1e-15  # and a little asymmetric
    fixed = guard_psd(P)
    np.testing.assert_array_equal(fixed, fixed.T)
    assert np.linalg.eigvalsh(fixed).min() >= -1e-15
    np.testing.assert_allclose(fixed, symmetrize(P), atol=2e-9)
    np.linalg.cholesky(fixed + 1e-12 * np.eye(4))


def test_guard_psd_leaves_a_positive_definite_matrix_alone():
    P = np.array([[2.0, 0.3], [0.3, 1.0]])
    np.testing.assert_array_equal(guard_psd(P), P)


def test_guard_psd_floor():
    P = np.diag([1.0, -0.5])
    fixed = guard_psd(P, floor=1e-6)
    np.testing.assert_allclose(fixed, np.diag([1.0, 1e-6]))


def nees(error: np.ndarray, P: np.ndarray) -> float:
    """Normalized estimation error squared e^T P^-1 e."""
    return float(error @ np.linalg.solve(P, error))


def predict(x: np.ndarray, P: np.ndarray, Phi: np.ndarray, Qd: np.ndarray):
    """The textbook prediction (the filter's own is error_model.CovariancePredictor)."""
    return Phi @ x, symmetrize(Phi @ P @ Phi.T + Qd)


def constant_velocity_model(dt_s, q):
    Phi = np.array([[1.0, dt_s], [0.0, 1.0]])
    Qd = q * np.array([[dt_s ** 3 / 3.0, dt_s ** 2 / 2.0], [dt_s ** 2 / 2.0, dt_s]])
    return Phi, Qd


def test_nees_and_nis_consistency_on_a_linear_gaussian_model():
    """
    Constant velocity, position measured: a correct filter has E[NEES] = n and E[NIS] = m.

    Averaged over M seeded runs at each epoch, M * mean is chi-square with M n (M m) dof; the
    run-averaged values must lie inside the two-sided 99 % bounds at (nearly) every epoch, and
    the grand means close to n and m.
    """
    rng = np.random.default_rng(2024)
    dt_s, q, r = 1.0, 0.05, 4.0
    Phi, Qd = constant_velocity_model(dt_s, q)
    H = np.array([[1.0, 0.0]])
    R = np.array([[r]])
    runs, epochs = 60, 80
    P0 = np.diag([10.0, 1.0])
    nees_values = np.empty((runs, epochs))
    nis_values = np.empty((runs, epochs))
    L_Q = np.linalg.cholesky(Qd)
    for run in range(runs):
        truth = rng.multivariate_normal([0.0, 5.0], P0)
        x, P = np.array([0.0, 5.0]), P0.copy()
        for k in range(epochs):
            truth = Phi @ truth + L_Q @ rng.standard_normal(2)
            x, P = predict(x, P, Phi, Qd)
            z = H @ truth + np.sqrt(r) * rng.standard_normal(1)
            result = update(x, P, z - H @ x, H, R)
            x, P = result.x, result.P
            nis_values[run, k] = result.nis
            nees_values[run, k] = nees(x - truth, P)
    for values, dof in ((nees_values, 2), (nis_values, 1)):
        low, high = chi2.ppf([0.005, 0.995], runs * dof) / runs
        mean_per_epoch = values.mean(axis=0)
        inside = (mean_per_epoch >= low) & (mean_per_epoch <= high)
        assert np.mean(inside) >= 0.95
        assert values.mean() == pytest.approx(dof, rel=0.1)


def test_nees_exposes_an_overconfident_filter():
    """The same test fails when the filter's Q is 100 times too small."""
    rng = np.random.default_rng(7)
    dt_s, q, r = 1.0, 0.5, 1.0
    Phi, Qd = constant_velocity_model(dt_s, q)
    _, Qd_filter = constant_velocity_model(dt_s, q / 100.0)
    H = np.array([[1.0, 0.0]])
    R = np.array([[r]])
    L_Q = np.linalg.cholesky(Qd)
    values = np.empty((20, 60))
    for run in range(20):
        truth = np.array([0.0, 1.0])
        x, P = truth.copy(), np.eye(2) * 1e-6
        for k in range(60):
            truth = Phi @ truth + L_Q @ rng.standard_normal(2)
            x, P = predict(x, P, Phi, Qd_filter)
            z = H @ truth + np.sqrt(r) * rng.standard_normal(1)
            result = update(x, P, z - H @ x, H, R)
            x, P = result.x, result.P
            values[run, k] = nees(x - truth, P)
    high = chi2.ppf(0.995, 20 * 2) / 20
    assert np.mean(values[:, 30:].mean(axis=0) > high) > 0.9
    assert values[:, 30:].mean() > 3.0 * 2
