"""
Korenberg's parallel cascade identification (PCI), paper section 3, eqs. (6)-(10).

The model is a sum of K parallel LN cascades. Cascade k is a dynamic linear element L_k of memory
R + 1 (eq. 7, ``u_k(n) = sum_j g_k(j) x(n - j)``) followed by a static polynomial N_k of degree D.
Cascades are found one at a time on the current residual (eq. 6, ``y_k = y_{k-1} - z_k``).

Several inputs x_1..x_m (Korenberg 1991, the multiple-input cascade): the linear element of a
cascade has one impulse response per input, with a memory of its own (R_i + 1 values), and the
outputs are summed, ``u_k(n) = sum_i sum_{j=0..R_i} g_ki(j) x_i(n - j)``, before the polynomial;
so the polynomial's powers of u_k hold the cross terms of the inputs (a rate times a speed).
The lags of all inputs form one vector of P = sum_i (R_i + 1) values, and the slices below run
over it: the first-order slice of input i is ``phi_{x_i y}(j)``; a higher-order slice is taken
through a random (input, lag) point A of that vector, ``phi_{x_a x_i y}(A, j)``, for every input
i and lag j at once. With one input all of this is the single-input method, draw for draw.
Averages run over n = R..T with R = max_i R_i.

Candidate L_k are slices of input/residual cross-correlations, averaged over n = R..T
(T - R + 1 terms, the paper's overbar), with the residual scaled by the RMS of the target:

- order 1: ``phi_xy(j)`` (item b);
- order 2: ``phi_xxy(j, A) +- c delta(j - A)``;
- order 3: ``phi_xxxy(j, A1, A2) +- c delta(j - A1) +- c delta(j - A2)`` (item c, which the
  paper prints as ``phi_xxy``), with ``c = mean(y_{k-1}^2) / mean(y^2)``, lags A uniform on
  0..R and independent random signs.

Slice orders cycle 1, 2, ..., max_order over successive candidates. First-order slices have no
random part, so each is tested once per residual (with several inputs: the slice of every input
together, then of each input alone); after that, candidates are higher-order slices until a
cascade is accepted. Candidates are evaluated in batches of ``candidates_per_cascade``
on the same residual; the best one (largest mean square output, which for a least-squares fit
equals its MSE reduction) is kept if it passes eq. (10), ``mean(z_k^2) > 4 / (T - R + 1)
mean(y_{k-1}^2)``, and reduces the MSE by the threshold level of condition (4) (below).
A batch of one is the plain sequential scheme (test a candidate, keep it if it passes).

Each L is scaled so that ``mean(u^2) = 1`` (the paper's M / sqrt(M) step) and the D + 1
polynomial coefficients of eqs. (8)-(9) are fitted by least squares in a Chebyshev basis of u
(well conditioned, unlike the monomial moment equations (9)), then stored as the paper's
monomial coefficients a_kd. Each input is optionally normalized to zero mean and unit standard
deviation (a constant input is only centred: it contributes nothing); the target is scaled to unit
mean square inside the fit (so ``c`` and the deltas are dimensionless); the model stores the input
normalization and predicts in original units.

Eq. (10) with the paper's factor 4 is a 2-sigma test for one fitted term. A cascade fits P
kernel values (R + 1 for one input) and D + 1 coefficients to the residual, so on a residual
independent of the input its mean square output is about ``(P + D) / (T - R + 1)`` of the
residual's (measured for a white input; less for a coloured one), and eq. (10) alone keeps chance
cascades: 30 of 30 on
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
import numbers
import os
from pathlib import Path
from typing import Any, Mapping, Sequence
import zipfile

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import ArrayLike

from riss_kfpci.core.config import param, validate_fields

_LOG = logging.getLogger(__name__)

FORMAT_VERSION = 2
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

    ``memory_lengths[i]`` is R_i of input i; ``kernels[k]`` holds the scaled impulse responses
    g~_ki(j), input after input, j = 0..R_i, acting on the normalized inputs
    ``(x_i - input_mean[i]) / input_scale[i]``; ``coefficients[k, d]`` is a_kd of u_k^d (output
    units); ``u_low[k]``, ``u_high[k]`` bound u_k over the training data.
    """

    config: PciConfig
    input_mean: np.ndarray
    input_scale: np.ndarray
    memory_lengths: tuple[int, ...]
    kernels: np.ndarray
    coefficients: np.ndarray
    u_low: np.ndarray
    u_high: np.ndarray
    report: FitReport

    def __post_init__(self) -> None:
        memory = tuple(int(r) for r in self.memory_lengths)
        if not memory or min(memory) < 0:
            raise PciError(f'memory_lengths: {memory}, expected one R >= 0 per input')
        object.__setattr__(self, 'memory_lengths', memory)
        n_kernel = sum(r + 1 for r in memory)
        n_coef = self.config.polynomial_degree + 1
        arrays = {}
        for name in ('input_mean', 'input_scale', 'kernels', 'coefficients', 'u_low',
                     'u_high'):
            arrays[name] = np.array(getattr(self, name), dtype=float, ndmin=1)
        k = arrays['kernels'].shape[0] if arrays['kernels'].ndim == 2 else -1
        expected = {'input_mean': (len(memory),), 'input_scale': (len(memory),),
                    'kernels': (k, n_kernel), 'coefficients': (k, n_coef),
                    'u_low': (k,), 'u_high': (k,)}
        for name, value in arrays.items():
            if value.shape != expected[name]:
                raise PciError(f'{name}: shape {value.shape}, expected {expected[name]}')
            if not np.all(np.isfinite(value)):
                raise PciError(f'{name}: non-finite values')
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if not np.all(self.input_scale > 0.0):
            raise PciError('input normalization must have positive scales')

    @property
    def n_cascades(self) -> int:
        """Number of cascades K in the model."""
        return int(self.kernels.shape[0])

    @property
    def n_inputs(self) -> int:
        """Number of inputs m."""
        return len(self.memory_lengths)

    @property
    def memory_length(self) -> int:
        """R = max_i R_i: the output at n depends on the inputs at n - R..n."""
        return max(self.memory_lengths)

    def predict(self, x: ArrayLike) -> np.ndarray:
        """
        Model output for the input sequence x (same length as x).

        x is 1-D for a model of one input, else (samples, inputs). Samples before the start of x
        are taken as the training input means (zero after normalization), so the first R outputs
        are computed with the available history only. To continue a stream, pass the R samples
        before a chunk with it and drop the first R outputs.
        """
        inputs = _as_inputs(x, 0, self.n_inputs)
        out = np.zeros(inputs.shape[0])
        if self.n_cascades == 0 or out.size == 0:
            return out
        normalized = (inputs - self.input_mean) / self.input_scale
        history = np.zeros((self.memory_length, self.n_inputs))
        u = _lag_matrix(np.concatenate((history, normalized)), self.memory_lengths
                        ) @ self.kernels.T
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
                input_mean=self.input_mean,
                input_scale=self.input_scale,
                memory_lengths=np.array(self.memory_lengths, dtype=np.int64),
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
        """
        Read a model written by ``save``; a missing, corrupt or foreign file raises PciError.

        Files of format 1 (one input, its memory that of the config) load as well.
        """
        try:
            with np.load(path, allow_pickle=False) as data:
                version = int(data['format_version'])
                if version not in (1, FORMAT_VERSION):
                    raise PciError(f'{path}: format version {version}, expected {FORMAT_VERSION}')
                config = PciConfig.from_mapping(json.loads(str(data['config_json'])))
                memory = (tuple(int(r) for r in data['memory_lengths']) if version > 1
                          else (config.memory_length,))
                report = FitReport(
                    mse_history=tuple(float(v) for v in data['mse_history']),
                    cascade_orders=tuple(int(v) for v in data['cascade_orders']),
                    n_tested=int(data['n_tested']),
                    n_accepted=int(data['n_accepted']),
                    n_terms=int(data['n_terms']),
                    stop_reason=StopReason(str(data['stop_reason'])))
                return cls(config=config,
                           input_mean=data['input_mean'],
                           input_scale=data['input_scale'],
                           memory_lengths=memory,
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


def chance_level(residual_ms: float, n_terms: int, n_kernel_values: int, degree: int) -> float:
    """
    Typical mean square output of a cascade fitted to a residual independent of the input.

    :param n_kernel_values: P, the values of the linear element (R + 1 for one input).
    """
    return (n_kernel_values + degree) / n_terms * residual_ms


def fit(x: ArrayLike, y: ArrayLike, config: PciConfig, rng: np.random.Generator,
        memory_lengths: Sequence[int] | None = None) -> PciModel:
    """
    Identify a parallel cascade model of y from x (equal length, finite).

    x is 1-D (one input) or (samples, inputs). Averages run over n = R..T with R the largest
    memory, so at least R + D + 2 samples are needed. The result is a deterministic function
    of the data, the config and the state of ``rng``.
    :param memory_lengths: R_i of each input (default: ``config.memory_length`` for all).
    """
    if not isinstance(config, PciConfig):
        raise PciError(f'config must be a PciConfig, got {type(config).__name__}')
    if not isinstance(rng, np.random.Generator):
        raise PciError(f'rng must be a numpy.random.Generator, got {type(rng).__name__}')
    inputs = _as_inputs(x, 0, None)
    n_inputs = inputs.shape[1]
    memory = _memory_lengths(memory_lengths, config, n_inputs)
    mem = max(memory)
    degree = config.polynomial_degree
    if inputs.shape[0] < mem + degree + 2:
        raise PciError(f'x: {inputs.shape[0]} samples, need at least {mem + degree + 2}')
    y = _as_signal(y, 'y', mem + degree + 2)
    if inputs.shape[0] != y.size:
        raise PciError(f'x and y differ in length: {inputs.shape[0]} != {y.size}')
    spread = np.ptp(inputs, axis=0)
    if not np.any(spread > 0.0):
        raise PciError('x is constant: there is no dynamics to identify')
    input_mean, input_scale = np.zeros(n_inputs), np.ones(n_inputs)
    if config.normalize_input:
        input_mean = np.mean(inputs, axis=0)
        input_scale = np.where(spread > 0.0, np.std(inputs, axis=0), 1.0)
    lags = np.ascontiguousarray(_lag_matrix((inputs - input_mean) / input_scale, memory))
    target = y[mem:]
    n_terms = target.size
    y_ms = float(np.mean(target ** 2))
    builder = _Builder(config, lags, _input_blocks(memory),
                       target / np.sqrt(y_ms) if y_ms > 0.0 else target, rng)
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
    _LOG.debug('PCI fit: %d input(s), %d cascades, %d candidates tested, relative MSE %.3g, '
               'stop %s', n_inputs, k, builder.n_tested, report.relative_mse, stop_reason.value)
    return PciModel(
        config=config,
        input_mean=input_mean,
        input_scale=input_scale,
        memory_lengths=memory,
        kernels=np.reshape(builder.kernels, (k, lags.shape[1])),
        coefficients=np.reshape(builder.coefficients, (k, degree + 1)) * y_rms,
        u_low=np.array(builder.u_low),
        u_high=np.array(builder.u_high),
        report=report)


def _memory_lengths(memory_lengths: Sequence[int] | None, config: PciConfig,
                    n_inputs: int) -> tuple[int, ...]:
    """R_i of each input, checked like ``PciConfig.memory_length``."""
    if memory_lengths is None:
        return (config.memory_length,) * n_inputs
    memory = tuple(memory_lengths)
    if len(memory) != n_inputs:
        raise PciError(f'{len(memory)} memory lengths for {n_inputs} input(s)')
    low, high = _config_range('memory_length')
    for r in memory:
        if isinstance(r, bool) or not isinstance(r, numbers.Integral) or not low <= r <= high:
            raise PciError(f'memory lengths must be integers in [{low}, {high}], got {memory}')
    return tuple(int(r) for r in memory)


def _config_range(name: str) -> tuple[Any, Any]:
    """The [low, high] range of a PciConfig field."""
    return next(f for f in fields(PciConfig) if f.name == name).metadata['range']


def _input_blocks(memory_lengths: Sequence[int]) -> list[slice]:
    """The columns of each input in the stacked lag vector."""
    ends = np.cumsum([r + 1 for r in memory_lengths])
    return [slice(int(end) - r - 1, int(end)) for end, r in zip(ends, memory_lengths)]


class _Builder:
    """Builds the cascade array on a target scaled to unit mean square (so mean(y^2) = 1)."""

    def __init__(self, config: PciConfig, lags: np.ndarray, blocks: list[slice],
                 target: np.ndarray, rng: np.random.Generator):
        self.config = config
        self.lags = lags                # (N, P): row n - R holds x_i(n), ..., x_i(n - R_i)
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
        # The first-order slices: of all inputs together and, with several, of each alone.
        n_columns = lags.shape[1]
        self.first_order_masks = [np.ones(n_columns, dtype=bool)]
        if len(blocks) > 1:
            for block in blocks:
                mask = np.zeros(n_columns, dtype=bool)
                mask[block] = True
                self.first_order_masks.append(mask)
        self.first_order_untested = list(range(len(self.first_order_masks)))  # this residual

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
            orders, masks = self._next_orders(batch)
            if orders.size == 0:  # only the deterministic first-order slices, all rejected
                return StopReason.NO_REDUCTION
            self.n_tested += orders.size
            if self._try_batch(orders, masks):
                rejections = 0
                self.first_order_untested = list(range(len(self.first_order_masks)))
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
                                                      self.lags.shape[1],
                                                      cfg.polynomial_degree))

    def _next_orders(self, count: int) -> tuple[np.ndarray, list[int]]:
        """Slice orders of the next candidates, and the first-order mask of each (else 0)."""
        orders: list[int] = []
        masks: list[int] = []
        max_order = self.config.max_order
        while len(orders) < count:
            order = self.cycle_position % max_order + 1
            self.cycle_position += 1
            mask = 0
            if order == 1:
                if not self.first_order_untested:
                    if max_order == 1:
                        break
                    continue
                mask = self.first_order_untested.pop(0)
            orders.append(order)
            masks.append(mask)
        return np.array(orders, dtype=int), masks

    def _candidate_kernels(self, orders: np.ndarray, masks: list[int]) -> np.ndarray:
        """Cross-correlation slices (items b, c) plus the random deltas, one column each."""
        n_lags = self.lags.shape[1]
        columns = np.arange(orders.size)
        draws = self.rng.integers(0, 2 * n_lags, size=(2, orders.size))
        lag_a = draws % n_lags                                 # A1, A2 uniform on all lags
        signs = np.where(draws < n_lags, -1.0, 1.0)            # independent of the lags
        second, third = orders >= 2, orders >= 3
        weights = (self.residual[:, None]
                   * np.where(second, self.lags[:, lag_a[0]], 1.0)
                   * np.where(third, self.lags[:, lag_a[1]], 1.0))
        g = self.lags.T @ weights / self.n_terms
        c = self.mse_history[-1]  # mean(y_{k-1}^2) / mean(y^2), with mean(y^2) = 1
        g[lag_a[0], columns] += c * signs[0] * second
        g[lag_a[1], columns] += c * signs[1] * third
        for column, mask in enumerate(masks):
            if orders[column] == 1 and mask:
                g[~self.first_order_masks[mask], column] = 0.0
        return g

    def _try_batch(self, orders: np.ndarray, masks: list[int]) -> bool:
        g = self._candidate_kernels(orders, masks)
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


def _as_inputs(values: ArrayLike, min_length: int, n_inputs: int | None) -> np.ndarray:
    """Return x as a finite (samples, inputs) array; 1-D is one input."""
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PciError(f'x: not a numeric array ({exc})') from exc
    if array.ndim == 1:
        array = array[:, None]
    if array.ndim != 2 or array.shape[1] == 0:
        raise PciError(f'x: expected a 1-D array or (samples, inputs), got shape {array.shape}')
    if n_inputs is not None and array.shape[1] != n_inputs:
        raise PciError(f'x: {array.shape[1]} input(s), the model has {n_inputs}')
    if array.shape[0] < min_length:
        raise PciError(f'x: {array.shape[0]} samples, need at least {min_length}')
    if not np.all(np.isfinite(array)):
        bad = int(np.count_nonzero(~np.isfinite(array)))
        raise PciError(f'x: {bad} non-finite (NaN/Inf) sample(s)')
    return array


def _lag_matrix(x: np.ndarray, memory_lengths: Sequence[int]) -> np.ndarray:
    """
    Rows n = R..len-1 of [x_1(n), ..., x_1(n - R_1), x_2(n), ...], R = max R_i.

    x is (samples, inputs); with one input a strided view (no copy).
    """
    mem = max(memory_lengths)
    blocks = [sliding_window_view(x[mem - r:, i], r + 1)[:, ::-1]
              for i, r in enumerate(memory_lengths)]
    return blocks[0] if len(blocks) == 1 else np.concatenate(blocks, axis=1)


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
