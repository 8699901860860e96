"""
The Kalman filter update: Joseph form, innovation and NIS gate, PSD guard.

The prediction is ``error_model.CovariancePredictor``.
"""

import math
from typing import NamedTuple

import numpy as np
from scipy.linalg.lapack import dpotrf


class UpdateResult(NamedTuple):
    """Outcome of one measurement update."""

    x: np.ndarray
    P: np.ndarray
    innovation: np.ndarray
    S: np.ndarray
    nis: float
    accepted: bool


def update(x: np.ndarray, P: np.ndarray, innovation: np.ndarray, H: np.ndarray,
           R: np.ndarray, nis_gate: float = np.inf) -> UpdateResult:
    """
    Measurement update with innovation ``z - H x`` given.

    The normalized innovation squared NIS = nu^T S^-1 nu is tested against ``nis_gate``
    (a chi-square quantile); a rejected measurement leaves x and P unchanged.
    Joseph form P = (I - K H) P (I - K H)^T + K R K^T keeps P symmetric positive definite.
    (``ndarray.dot`` rather than ``@``: a third faster on these small matrices.)
    """
    PHt = P.dot(H.T)
    S, S_inv = _symmetrized_inverse(H.dot(PHt) + R)
    nis = float(innovation.dot(S_inv.dot(innovation)))
    if not math.isfinite(nis) or nis > nis_gate:
        return UpdateResult(x, P, innovation, S, nis, False)
    K = PHt.dot(S_inv)  # K = P H^T S^-1
    x = x + K.dot(innovation)
    I_KH = _identity(P.shape[0]) - K.dot(H)
    P = I_KH.dot(P).dot(I_KH.T) + K.dot(R).dot(K.T)
    return UpdateResult(x, guard_psd(P), innovation, S, nis, True)


def _symmetrized_inverse(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    (S + S^T) / 2 and its inverse, in closed form for one or two rows.

    Raises numpy.linalg.LinAlgError when S is singular, as numpy.linalg.inv does.
    """
    if S.shape == (1, 1):
        s = S.item(0, 0)
        if s == 0.0:
            raise np.linalg.LinAlgError('Singular matrix')
        return S, np.array([[1.0 / s]])
    if S.shape == (2, 2):
        a, b, c, d = S.ravel().tolist()
        b = 0.5 * (b + c)
        det = a * d - b * b
        if det == 0.0:
            raise np.linalg.LinAlgError('Singular matrix')
        return np.array([[a, b], [b, d]]), np.array([[d / det, -b / det], [-b / det, a / det]])
    S = symmetrize(S)
    return S, np.linalg.inv(S)


_IDENTITIES: dict[int, np.ndarray] = {}


def _identity(n: int) -> np.ndarray:
    """A shared read-only n x n identity."""
    identity = _IDENTITIES.get(n)
    if identity is None:
        identity = _IDENTITIES[n] = np.eye(n)
        identity.flags.writeable = False
    return identity


def symmetrize(P: np.ndarray) -> np.ndarray:
    """(P + P^T) / 2."""
    return 0.5 * (P + P.T)


def guard_psd(P: np.ndarray, floor: float = 0.0) -> np.ndarray:
    """Symmetrize; if a diagonal or eigenvalue went negative, clip eigenvalues to ``floor``."""
    P = symmetrize(P)
    if math.isfinite(P.sum()):  # a NaN or an inf makes the sum so
        _, info = dpotrf(P, lower=1)  # LAPACK Cholesky, as numpy.linalg.cholesky: info 0 if PD
        if info == 0 and (floor <= 0.0 or P.diagonal().min() > floor):
            return P
    eigenvalues, eigenvectors = np.linalg.eigh(P)
    eigenvalues = np.maximum(eigenvalues, floor)
    return symmetrize((eigenvectors * eigenvalues) @ eigenvectors.T)

