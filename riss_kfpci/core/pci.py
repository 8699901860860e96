"""
Korenberg's parallel cascade identification (PCI), paper section 3, eqs. (6)-(10).

The model is a sum of K parallel LN cascades. Cascade k is a dynamic linear element L_k of memory
R + 1 (eq. 7, ``u_k(n) = sum_j g_k(j) x(n - j)``) followed by a static polynomial N_k of degree D.
Cascades are found one at a time on the current residual (eq. 6, ``y_k = y_{k-1} - z_k``).

Candidate L_k are slices of input/residual cross-correlations, averaged over n = R..T
(T - R + 1 terms, the paper's overbar), with the residual scaled by the RMS of the target:

- order 1: ``phi_xy(j)`` (item b);
- order 2: ``phi_xxy(j, A) +- c delta(j - A)``;
- order 3: ``phi_xxxy(j, A1, A2) +- c delta(j - A1) +- c delta(j - A2)`` (item c, which the
  paper prints as ``phi_xxy``), with ``c = mean(y_{k-1}^2) / mean(y^2)``, lags A uniform on
  0..R and independent random signs.

Slice orders cycle 1, 2, ..., max_order over successive candidates. The first-order slice has no
random part, so it is tested once per residual; after that, candidates are higher-order slices
until a cascade is accepted. Candidates are evaluated in batches of ``candidates_per_cascade``
on the same residual; the best one (largest mean square output, which for a least-squares fit
equals its MSE reduction) is kept if it passes eq. (10), ``mean(z_k^2) > 4 / (T - R + 1)
mean(y_{k-1}^2)``, and reduces the MSE by the threshold level of condition (4) (below).
A batch of one is the plain sequential scheme (test a candidate, keep it if it passes).

Each L is scaled so that ``mean(u^2) = 1`` (the paper's M / sqrt(M) step) and the D + 1
polynomial coefficients of eqs. (8)-(9) are fitted by least squares in a Chebyshev basis of u
(well conditioned, unlike the monomial moment equations (9)), then stored as the paper's
monomial coefficients a_kd. The input is optionally normalized to zero mean and unit standard
deviation; the target is scaled to unit mean square inside the fit (so ``c`` and the deltas are
dimensionless); the model stores the input normalization and predicts in original units.

Eq. (10) with the paper's factor 4 is a 2-sigma test for one fitted term. A cascade fits R + 1
kernel values and D + 1 coefficients to the residual, so on a residual independent of the input
its mean square output is about ``(R + D + 1) / (T - R + 1)`` of the residual's (measured for a
white input; less for a coloured one), and eq. (10) alone keeps chance cascades: 30 of 30 on
600 samples of pure noise with R = 20, D = 5 (held-out variance explained -0.27). The threshold
level of stopping condition (4) is therefore at least ``chance_multiple`` times that chance
level (default 1; 0 leaves eq. (10) alone, as printed) and ``min_relative_reduction`` of
``mean(y^2)``; a kept cascade passes eq. (10) and reduces the MSE by at least that level.

Building stops on the first of the paper's four conditions: (1) ``max_cascades`` added,
(2) ``max_candidates`` tested, (3) the MSE below ``min_relative_mse`` of ``mean(y^2)``,
(4) ``max_consecutive_rejections`` candidates in a row without an accepted cascade.

When predicting, each u_k is clipped to its range over the training data (an option, on by
default): a degree-D polynomial outside the data it was fitted on is not to be trusted, and on
the training data the clip changes nothing.
"""

from dataclasses import asdict, dataclass, fields
import enum
import json
import logging
import os
from pathlib import Path
from typing import Any, Mapping
import zipfile

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import ArrayLike

from riss_kfpci.core.config import param, validate_fields

_LOG = logging.getLogger(__name__)

FORMAT_VERSION = 1
_RANK_TOLERANCE = 1.0e-12  # Gram eigenvalue below this fraction of the largest: no direction


class PciError(ValueError):
    """Bad PCI configuration, training data, model input or model file."""


class StopReason(enum.Enum):
    """Which of the paper's stopping conditions ended the building of the cascade array."""

    MAX_CASCADES = 'max_cascades'      # (1) a certain number of cascades added
    MAX_CANDIDATES = 'max_candidates'  # (2) a certain number of candidates tested
    MSE_SMALL = 'mse_small'            # (3) the MSE is sufficiently small
    NO_REDUCTION = 'no_reduction'      # (4) no candidate reduces the MSE enough


@dataclass(frozen=True)
class PciConfig:
    """PCI parameters; every value is validated on construction (PciError)."""

    memory_length: int = param(
        20, 'R: the linear elements see x(n - j) for j = 0..R (memory R + 1)', 0, 1000)
    polynomial_degree: int = param(
        5, 'D: degree of the static polynomial of each cascade', 1, 12)
    max_order: int = param(
        2, 'highest cross-correlation slice order used for candidate L (1..3)', 1, 3)
    max_cascades: int = param(
        30, 'stopping condition (1): cascades added', 1, 10000)
    max_candidates: int = param(
        400, 'stopping condition (2): candidates tested, accepted or not', 1, 1000000)
    min_relative_mse: float = param(
        1.0e-6, 'stopping condition (3): residual mean square / mean(y^2)', 0.0, 1.0)
    max_consecutive_rejections: int = param(
        48, 'stopping condition (4): candidates in a row without an accepted cascade',
        1, 1000000)
    min_relative_reduction: float = param(
        1.0e-4, 'a kept cascade reduces the MSE by at least this fraction of mean(y^2)',
        0.0, 1.0)
    chance_multiple: float = param(
        1.0, 'a kept cascade reduces the MSE by at least this multiple of the chance level '
        '(R + D + 1) / (T - R + 1) * mean(y_{k-1}^2); 0: eq. (10) alone', 0.0, 100.0)
    candidates_per_cascade: int = param(
        8, 'candidates evaluated together on one residual; the best may be kept', 1, 1000)
    threshold_factor: float = param(
        4.0, 'eq. (10): keep when mean(z^2) > factor / (T - R + 1) * mean(y_{k-1}^2)',
        0.0, 1.0e6)
    normalize_input: bool = param(
        True, 'scale the input to zero mean and unit std (stored in the model)')
    clip_to_training_range: bool = param(
        True, 'clip each u_k to its training range before the polynomial when predicting')

    def __post_init__(self) -> None:
        validate_fields(self, PciError)

    def to_mapping(self) -> dict[str, Any]:
        """Plain values by field name."""
        return asdict(self)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> 'PciConfig':
        """Build from a mapping of field names; unknown names raise PciError."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise PciError(f'unknown PCI parameter(s): {", ".join(unknown)}')
        return cls(**values)


@dataclass(frozen=True)
class FitReport:
    """
    Diagnostics of one fit.

    ``mse_history[0]`` is ``mean(y^2)`` and ``mse_history[k]`` the residual mean square after
    cascade k, both averaged over n = R..T (``n_terms = T - R + 1`` samples), in squared output
    units. ``cascade_orders[k - 1]`` is the slice order of cascade k.
    """

    mse_history: tuple[float, ...]
    cascade_orders: tuple[int, ...]
    n_tested: int
    n_accepted: int
    n_terms: int
    stop_reason: StopReason

    @property
    def relative_mse(self) -> float:
        """Final residual mean square over ``mean(y^2)`` (0 when y is all zero)."""
        if self.mse_history[0] == 0.0:
            return 0.0
        return self.mse_history[-1] / self.mse_history[0]


@dataclass(frozen=True, eq=False)
class PciModel:
    """
    An identified parallel cascade model; predicts in the original units of x and y.

    ``kernels[k]`` is the scaled impulse response g~_k(j), j = 0..R, acting on the normalized
    input ``(x - input_mean) / input_scale``; ``coefficients[k, d]`` is a_kd of u_k^d (output
    units); ``u_low[k]``, ``u_high[k]`` bound u_k over the training data.
    """

    config: PciConfig
    input_mean: float
    input_scale: float
    kernels: np.ndarray
    coefficients: np.ndarray
    u_low: np.ndarray
    u_high: np.ndarray
    report: FitReport

    def __post_init__(self) -> None:
        n_lags = self.config.memory_length + 1
        n_coef = self.config.polynomial_degree + 1
        arrays = {}
        for name in ('kernels', 'coefficients', 'u_low', 'u_high'):
            arrays[name] = np.array(getattr(self, name), dtype=float)
        k = arrays['kernels'].shape[0] if arrays['kernels'].ndim == 2 else -1
        expected = {'kernels': (k, n_lags), 'coefficients': (k, n_coef),
                    'u_low': (k,), 'u_high': (k,)}
        for name, value in arrays.items():
            if value.shape != expected[name]:
                raise PciError(f'{name}: shape {value.shape}, expected {expected[name]}')
            if not np.all(np.isfinite(value)):
                raise PciError(f'{name}: non-finite values')
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, 'input_mean', float(self.input_mean))
        object.__setattr__(self, 'input_scale', float(self.input_scale))
        if not (np.isfinite(self.input_mean) and np.isfinite(self.input_scale)
                and self.input_scale > 0.0):
            raise PciError('input normalization must be finite with a positive scale')

    @property
    def n_cascades(self) -> int:
        """Number of cascades K in the model."""
        return int(self.kernels.shape[0])

    @property
    def memory_length(self) -> int:
        """R: the output at n depends on x(n - R)..x(n)."""
        return self.config.memory_length

    def predict(self, x: ArrayLike) -> np.ndarray:
        """
        Model output for the input sequence x (same length as x).

        Samples before the start of x are taken as the training input mean (zero after
        normalization), so the first R outputs are computed with the available history only.
        To continue a stream, pass the R samples before a chunk with it and drop the first R
        outputs.
        """
        xn = (_as_signal(x, 'x', 0) - self.input_mean) / self.input_scale
        out = np.zeros(xn.size)
        if self.n_cascades == 0 or xn.size == 0:
            return out
        u = _lag_matrix(np.concatenate((np.zeros(self.memory_length), xn)),
                        self.memory_length) @ self.kernels.T
        if self.config.clip_to_training_range:
            u = np.clip(u, self.u_low, self.u_high)
        return _polyval_columns(self.coefficients, u).sum(axis=1)

    def save(self, path: str | Path) -> None:
        """Write the model to an .npz file (atomically: a temporary file, then a rename)."""
        path = Path(path)
        tmp = path.with_name(path.name + '.tmp')
        with open(tmp, 'wb') as stream:
            np.savez(
                stream,
                format_version=np.array(FORMAT_VERSION),
                config_json=np.array(json.dumps(self.config.to_mapping())),
                input_mean=np.array(self.input_mean),
                input_scale=np.array(self.input_scale),
                kernels=self.kernels,
                coefficients=self.coefficients,
                u_low=self.u_low,
                u_high=self.u_high,
                mse_history=np.array(self.report.mse_history, dtype=float),
                cascade_orders=np.array(self.report.cascade_orders, dtype=np.int64),
                n_tested=np.array(self.report.n_tested),
                n_accepted=np.array(self.report.n_accepted),
                n_terms=np.array(self.report.n_terms),
                stop_reason=np.array(self.report.stop_reason.value))
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | Path) -> 'PciModel':
        """Read a model written by ``save``; a missing, corrupt or foreign file raises PciError."""
        try:
            with np.load(path, allow_pickle=False) as data:
                version = int(data['format_version'])
                if version != FORMAT_VERSION:
                    raise PciError(f'{path}: format version {version}, expected {FORMAT_VERSION}')
                config = PciConfig.from_mapping(json.loads(str(data['config_json'])))
                report = FitReport(
                    mse_history=tuple(float(v) for v in data['mse_history']),
                    cascade_orders=tuple(int(v) for v in data['cascade_orders']),
                    n_tested=int(data['n_tested']),
                    n_accepted=int(data['n_accepted']),
                    n_terms=int(data['n_terms']),
                    stop_reason=StopReason(str(data['stop_reason'])))
                return cls(config=config,
                           input_mean=float(data['input_mean']),
                           input_scale=float(data['input_scale']),
                           kernels=data['kernels'],
                           coefficients=data['coefficients'],
                           u_low=data['u_low'],
                           u_high=data['u_high'],
                           report=report)
        except PciError:
            raise
        except (OSError, KeyError, ValueError, TypeError, zipfile.BadZipFile) as exc:
            raise PciError(f'cannot load PCI model from {path}: {exc}') from exc


def significance_threshold(residual_ms: float, n_terms: int, factor: float = 4.0) -> float:
    """Eq. (10): a cascade is kept when mean(z_k^2) exceeds factor / n_terms * mean(y_{k-1}^2)."""
    return factor / n_terms * residual_ms


def chance_level(residual_ms: float, n_terms: int, memory_length: int, degree: int) -> float:
    """Typical mean square output of a cascade fitted to a residual independent of the input."""
    return (memory_length + degree + 1) / n_terms * residual_ms


def fit(x: ArrayLike, y: ArrayLike, config: PciConfig, rng: np.random.Generator) -> PciModel:
    """
    Identify a parallel cascade model of y from x (1-D, equal length, finite).

    Averages run over n = R..T, so at least R + D + 2 samples are needed. The result is a
    deterministic function of the data, the config and the state of ``rng``.
    """
    if not isinstance(config, PciConfig):
        raise PciError(f'config must be a PciConfig, got {type(config).__name__}')
    if not isinstance(rng, np.random.Generator):
        raise PciError(f'rng must be a numpy.random.Generator, got {type(rng).__name__}')
    mem = config.memory_length
    degree = config.polynomial_degree
    x = _as_signal(x, 'x', mem + degree + 2)
    y = _as_signal(y, 'y', mem + degree + 2)
    if x.shape != y.shape:
        raise PciError(f'x and y differ in length: {x.size} != {y.size}')
    if np.ptp(x) == 0.0:
        raise PciError('x is constant: there is no dynamics to identify')
    input_mean, input_scale = 0.0, 1.0
    if config.normalize_input:
        input_mean, input_scale = float(np.mean(x)), float(np.std(x))
    lags = np.ascontiguousarray(_lag_matrix((x - input_mean) / input_scale, mem))
    target = y[mem:]
    n_terms = target.size
    y_ms = float(np.mean(target ** 2))
    builder = _Builder(config, lags, target / np.sqrt(y_ms) if y_ms > 0.0 else target, rng)
    stop_reason = builder.run() if y_ms > 0.0 else StopReason.MSE_SMALL
    k = len(builder.kernels)
    y_rms = np.sqrt(y_ms)
    report = FitReport(
        mse_history=tuple(float(m) * y_ms for m in builder.mse_history),
        cascade_orders=tuple(builder.orders),
        n_tested=builder.n_tested,
        n_accepted=k,
        n_terms=n_terms,
        stop_reason=stop_reason)
    _LOG.debug('PCI fit: %d cascades, %d candidates tested, relative MSE %.3g, stop %s',
               k, builder.n_tested, report.relative_mse, stop_reason.value)
    return PciModel(
        config=config,
        input_mean=input_mean,
        input_scale=input_scale,
        kernels=np.reshape(builder.kernels, (k, mem + 1)),
        coefficients=np.reshape(builder.coefficients, (k, degree + 1)) * y_rms,
        u_low=np.array(builder.u_low),
        u_high=np.array(builder.u_high),
        report=report)


class _Builder:
    """Builds the cascade array on a target scaled to unit mean square (so mean(y^2) = 1)."""

    def __init__(self, config: PciConfig, lags: np.ndarray, target: np.ndarray,
                 rng: np.random.Generator):
        self.config = config
        self.lags = lags                # (N, R + 1): row n - R holds x(n), ..., x(n - R)
        self.residual = target.copy()   # y_{k-1}(n), n = R..T
        self.rng = rng
        self.n_terms = target.size
        self.chebyshev_to_monomial = _chebyshev_to_monomial(config.polynomial_degree)
        self.mse_history = [float(np.mean(target ** 2))]
        self.kernels: list[np.ndarray] = []
        self.coefficients: list[np.ndarray] = []
        self.u_low: list[float] = []
        self.u_high: list[float] = []
        self.orders: list[int] = []
        self.n_tested = 0
        self.cycle_position = 0
        self.first_order_tested = False  # on the current residual

    def run(self) -> StopReason:
        cfg = self.config
        rejections = 0
        while True:
            if len(self.kernels) >= cfg.max_cascades:
                return StopReason.MAX_CASCADES
            if self.mse_history[-1] <= cfg.min_relative_mse:
                return StopReason.MSE_SMALL
            if rejections >= cfg.max_consecutive_rejections:
                return StopReason.NO_REDUCTION
            if self.n_tested >= cfg.max_candidates:
                return StopReason.MAX_CANDIDATES
            batch = min(cfg.candidates_per_cascade, cfg.max_candidates - self.n_tested,
                        cfg.max_consecutive_rejections - rejections)
            orders = self._next_orders(batch)
            if orders.size == 0:  # only the deterministic first-order slice, already rejected
                return StopReason.NO_REDUCTION
            self.n_tested += orders.size
            if self._try_batch(orders):
                rejections = 0
                self.first_order_tested = False
            else:
                rejections += orders.size

    def eq10_threshold(self) -> float:
        return significance_threshold(self.mse_history[-1], self.n_terms,
                                      self.config.threshold_factor)

    def reduction_level(self) -> float:
        """Threshold level of stopping condition (4), in units of mean(y^2)."""
        cfg = self.config
        return max(cfg.min_relative_reduction,
                   cfg.chance_multiple * chance_level(self.mse_history[-1], self.n_terms,
                                                      cfg.memory_length, cfg.polynomial_degree))

    def _next_orders(self, count: int) -> np.ndarray:
        orders: list[int] = []
        max_order = self.config.max_order
        while len(orders) < count:
            order = self.cycle_position % max_order + 1
            self.cycle_position += 1
            if order == 1:
                if self.first_order_tested:
                    if max_order == 1:
                        break
                    continue
                self.first_order_tested = True
            orders.append(order)
        return np.array(orders, dtype=int)

    def _candidate_kernels(self, orders: np.ndarray) -> np.ndarray:
        """Cross-correlation slices (items b, c) plus the random deltas, one column each."""
        n_lags = self.lags.shape[1]
        columns = np.arange(orders.size)
        draws = self.rng.integers(0, 2 * n_lags, size=(2, orders.size))
        lag_a = draws % n_lags                                 # A1, A2 uniform on 0..R
        signs = np.where(draws < n_lags, -1.0, 1.0)            # independent of the lags
        second, third = orders >= 2, orders >= 3
        weights = (self.residual[:, None]
                   * np.where(second, self.lags[:, lag_a[0]], 1.0)
                   * np.where(third, self.lags[:, lag_a[1]], 1.0))
        g = self.lags.T @ weights / self.n_terms
        c = self.mse_history[-1]  # mean(y_{k-1}^2) / mean(y^2), with mean(y^2) = 1
        g[lag_a[0], columns] += c * signs[0] * second
        g[lag_a[1], columns] += c * signs[1] * third
        return g

    def _try_batch(self, orders: np.ndarray) -> bool:
        g = self._candidate_kernels(orders)
        u = g.T @ self.lags.T                                # eq. (7): row b is candidate b
        mean_square = np.mean(u ** 2, axis=1)
        mean_square[~(mean_square > 0.0)] = 1.0              # u = 0: no direction, no reduction
        scale = 1.0 / np.sqrt(mean_square)                   # g~ = g / sqrt(M): mean(u^2) = 1
        u *= scale[:, None]
        g *= scale
        fits = _PolynomialFits(u, self.residual, self.config.polynomial_degree)
        best = int(np.argmax(fits.mean_square))
        chebyshev, z = fits.solve(best)
        z_ms = float(np.mean(z ** 2))    # = the MSE reduction of a least-squares fit
        if not (z_ms > self.eq10_threshold() and z_ms >= self.reduction_level()):
            return False
        self.residual = self.residual - z                    # eq. (6)
        self.mse_history.append(float(np.mean(self.residual ** 2)))
        self.kernels.append(g[:, best].copy())
        self.coefficients.append((self.chebyshev_to_monomial @ chebyshev)
                                 / fits.peak[best] ** np.arange(chebyshev.size))
        self.u_low.append(float(u[best].min()))
        self.u_high.append(float(u[best].max()))
        self.orders.append(int(orders[best]))
        return True


class _PolynomialFits:
    """
    Least-squares polynomials of degree D of each row of u to one target (eqs. 8-9).

    Solved in the Chebyshev basis of t = u / max|u|, which is well conditioned where the
    monomials u^0..u^D of eq. (9) are not: the small Gram matrix is inverted through its
    eigen-decomposition (a pseudo-inverse, which copes with a u of few distinct values).
    Tall LAPACK factorizations are avoided on purpose: multi-threaded OpenBLAS makes them
    10-50 times slower on a busy machine.
    """

    def __init__(self, u: np.ndarray, target: np.ndarray, degree: int):
        self.target = target
        self.peak = np.max(np.abs(u), axis=1)
        self.peak[~(self.peak > 0.0)] = 1.0
        self.basis = _chebyshev_rows(u / self.peak[:, None], degree)   # (batch, D + 1, N)
        eigenvalues, self.eigenvectors = np.linalg.eigh(
            self.basis @ self.basis.transpose(0, 2, 1))
        keep = eigenvalues > _RANK_TOLERANCE * eigenvalues[:, -1:]
        self.inverse = np.where(keep, 1.0 / np.where(keep, eigenvalues, 1.0), 0.0)
        coords = np.einsum('bji,bj->bi', self.eigenvectors, self.basis @ target)
        # Mean square of the fitted values, which for least squares is the MSE reduction.
        self.mean_square = np.sum(coords ** 2 * self.inverse, axis=1) / target.size

    def solve(self, row: int) -> tuple[np.ndarray, np.ndarray]:
        """Chebyshev coefficients in t and fitted values of one row (one refinement step)."""
        basis, vectors, inverse = self.basis[row], self.eigenvectors[row], self.inverse[row]

        def gram_solve(rhs: np.ndarray) -> np.ndarray:
            return vectors @ ((vectors.T @ rhs) * inverse)

        coefficients = gram_solve(basis @ self.target)
        coefficients += gram_solve(basis @ (self.target - coefficients @ basis))
        return coefficients, coefficients @ basis


def _as_signal(values: ArrayLike, name: str, min_length: int) -> np.ndarray:
    """Return values as a finite 1-D float array of at least ``min_length`` samples."""
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PciError(f'{name}: not a numeric array ({exc})') from exc
    if array.ndim != 1:
        raise PciError(f'{name}: expected a 1-D array, got shape {array.shape}')
    if array.size < min_length:
        raise PciError(f'{name}: {array.size} samples, need at least {min_length}')
    if not np.all(np.isfinite(array)):
        bad = int(np.count_nonzero(~np.isfinite(array)))
        raise PciError(f'{name}: {bad} non-finite (NaN/Inf) sample(s)')
    return array


def _lag_matrix(x: np.ndarray, memory_length: int) -> np.ndarray:
    """Rows n = R..len-1 of [x(n), x(n - 1), ..., x(n - R)] (a strided view, no copy)."""
    return sliding_window_view(x, memory_length + 1)[:, ::-1]


def _chebyshev_rows(t: np.ndarray, degree: int) -> np.ndarray:
    """Chebyshev polynomials T_0..T_degree of t (batch, N), stacked as (batch, degree + 1, N)."""
    out = np.empty((t.shape[0], degree + 1, t.shape[1]))
    out[:, 0] = 1.0
    out[:, 1] = t
    for d in range(2, degree + 1):
        out[:, d] = 2.0 * t * out[:, d - 1] - out[:, d - 2]
    return out


def _chebyshev_to_monomial(degree: int) -> np.ndarray:
    """Column d holds the monomial coefficients of T_d (T_d = 2 t T_{d-1} - T_{d-2})."""
    out = np.zeros((degree + 1, degree + 1))
    out[0, 0] = 1.0
    out[1, 1] = 1.0
    for d in range(2, degree + 1):
        out[1:, d] = 2.0 * out[:-1, d - 1]
        out[:, d] -= out[:, d - 2]
    return out


def _polyval_columns(coefficients: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Column k of the result is sum_d coefficients[k, d] u[:, k]^d (Horner's rule)."""
    out = np.broadcast_to(coefficients[:, -1], u.shape).copy()
    for d in range(coefficients.shape[1] - 2, -1, -1):
        out *= u
        out += coefficients[:, d]
    return out
