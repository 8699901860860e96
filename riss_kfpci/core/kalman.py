"""
Kalman filter predict and update: Joseph-form update, innovation and NIS, PSD guard.
"""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class UpdateResult:
    """Outcome of one measurement update."""

    x: np.ndarray
    P: np.ndarray
    innovation: np.ndarray
    S: np.ndarray
    nis: float
    accepted: bool


def predict(x: np.ndarray, P: np.ndarray, Phi: np.ndarray,
            Qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x = Phi x, P = Phi P Phi^T + Qd (symmetrized)."""
    x = Phi @ x
    P = Phi @ P @ Phi.T + Qd
    return x, symmetrize(P)


def update(x: np.ndarray, P: np.ndarray, innovation: np.ndarray, H: np.ndarray,
           R: np.ndarray, nis_gate: float = np.inf) -> UpdateResult:
    """
    Measurement update with innovation ``z - H x`` given.

    The normalized innovation squared NIS = nu^T S^-1 nu is tested against ``nis_gate``
    (a chi-square quantile); a rejected measurement leaves x and P unchanged.
    Joseph form P = (I - K H) P (I - K H)^T + K R K^T keeps P symmetric positive definite.
    """
    S = H @ P @ H.T + R
    S = symmetrize(S)
    S_inv_nu = np.linalg.solve(S, innovation)
    nis = float(innovation @ S_inv_nu)
    if not np.isfinite(nis) or nis > nis_gate:
        return UpdateResult(x, P, innovation, S, nis, False)
    K = np.linalg.solve(S, H @ P).T  # K = P H^T S^-1, with S and P symmetric
    x = x + K @ innovation
    I_KH = np.eye(P.shape[0]) - K @ H
    P = I_KH @ P @ I_KH.T + K @ R @ K.T
    return UpdateResult(x, guard_psd(P), innovation, S, nis, True)


def symmetrize(P: np.ndarray) -> np.ndarray:
    """(P + P^T) / 2."""
    return 0.5 * (P + P.T)


def guard_psd(P: np.ndarray, floor: float = 0.0) -> np.ndarray:
    """Symmetrize; if a diagonal or eigenvalue went negative, clip eigenvalues to ``floor``."""
    P = symmetrize(P)
    if np.all(np.diag(P) > floor) and np.all(np.isfinite(P)):
        try:
            np.linalg.cholesky(P)
            return P
        except np.linalg.LinAlgError:
            pass
    eigenvalues, eigenvectors = np.linalg.eigh(P)
    eigenvalues = np.maximum(eigenvalues, floor)
    return symmetrize((eigenvectors * eigenvalues) @ eigenvectors.T)


def nees(error: np.ndarray, P: np.ndarray) -> float:
    """Normalized estimation error squared e^T P^-1 e."""
    return float(error @ np.linalg.solve(P, error))
