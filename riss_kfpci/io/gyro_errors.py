"""
Seeded MEMS gyro error profiles added to a vertical gyro rate series.

Profile ``none`` adds nothing. Profile ``adi`` follows the paper's Table 2 ADI gyro after lab
calibration (range +-150 deg/s, bias < 0.5 deg/s, bias instability 40 deg/h at 100 s, ARW
3 deg/sqrt(h), scale factor 0.1 %, nonlinearity 0.1 %) plus a temperature-like drift. With
omega the true rate (rad/s), t_k the stamps, t_0 = t_k[0] and dt_k = t_k - t_(k-1)
(dt_0 = dt_1), the measured rate is

    omega_m = omega + b_0 + s * omega + k_nl * omega**2 + b_GM(t) + b_T(t) + n

with

- constant bias b_0 = sign * U(0.5, 1) * 0.5 deg/s: always at least 0.25 deg/s, so the filter
  must estimate it, and within the 0.5 deg/s calibrated bound;
- scale factor error s ~ U(-0.1 %, +0.1 %): the component is s * omega;
- rate nonlinearity k_nl * omega**2 with k_nl = +-0.001 / FS (FS = 150 deg/s): the deviation
  reaches the spec's 0.1 % of full scale (0.15 deg/s) at full scale; even, so left and right
  turns do not cancel;
- bias instability: first-order Gauss-Markov, b_GM(t_k) = phi_k b_GM(t_(k-1)) +
  sigma sqrt(1 - phi_k**2) w_k, phi_k = exp(-dt_k / tau), w_k ~ N(0, 1), started from its
  stationary N(0, sigma**2), with sigma = 40 deg/h and tau = 100 s (the Table 2 figure and its
  averaging time);
- angle random walk: white n_k ~ N(0, N**2 / dt_k) with N = 3 deg/sqrt(h) = 0.05 deg/sqrt(s),
  i.e. the rate averaged over each sample interval of a white rate noise of PSD N**2, so the
  integrated angle grows as N sqrt(t);
- temperature-like drift that a first-order GM does not capture: a warm-up transient
  A_w exp(-(t - t_0) / tau_w), A_w = +-0.15 deg/s, tau_w = 600 s (mostly gone after 20 min),
  plus a slow sinusoid A_s sin(2 pi (t - t_0) / P + phase), A_s = 0.03 deg/s, P = 1800 s,
  phase ~ U(0, 2 pi).

All draws come from ``numpy.random.default_rng(seed)`` in a fixed order: the same seed and stamps
give the same errors. A subset of the terms (``ERROR_TERMS``) can be applied for ablations: the
others keep the same realization.
"""

from dataclasses import dataclass, field
import math
from typing import Iterable, Sequence

import numpy as np

DEG = math.pi / 180.0
PROFILES = ('none', 'adi')
ERROR_TERMS = ('constant_bias', 'scale_factor', 'nonlinearity', 'bias_instability',
               'white_noise', 'thermal_drift')


@dataclass(frozen=True)
class AdiGyroSpec:
    """The ``adi`` profile's figures (SI units, radians)."""

    full_scale_radps: float = 150.0 * DEG
    bias_bound_radps: float = 0.5 * DEG
    bias_min_fraction: float = 0.5
    scale_factor_bound: float = 0.001
    nonlinearity_fraction: float = 0.001
    bias_instability_radps: float = 40.0 * DEG / 3600.0
    bias_corr_time_s: float = 100.0
    arw_rad_per_sqrt_s: float = 3.0 * DEG / 60.0
    warmup_amplitude_radps: float = 0.15 * DEG
    warmup_time_constant_s: float = 600.0
    thermal_sine_amplitude_radps: float = 0.03 * DEG
    thermal_sine_period_s: float = 1800.0


@dataclass(frozen=True)
class GyroErrorComponents:
    """Each error term of one realization (arrays are per sample, rad/s)."""

    constant_bias_radps: float
    scale_factor: float
    nonlinearity_per_radps: float
    scale_error_radps: np.ndarray
    nonlinear_error_radps: np.ndarray
    bias_instability_radps: np.ndarray
    white_noise_radps: np.ndarray
    thermal_drift_radps: np.ndarray
    parameters: dict[str, float] = field(default_factory=dict)

    @property
    def total_radps(self) -> np.ndarray:
        """Sum of all terms: measured minus true rate."""
        return self.sum_of(ERROR_TERMS)

    def sum_of(self, terms: Sequence[str]) -> np.ndarray:
        """Sum of the named terms (``ERROR_TERMS``), rad/s per sample."""
        _check_terms(terms)
        values = {'constant_bias': self.constant_bias_radps,
                  'scale_factor': self.scale_error_radps,
                  'nonlinearity': self.nonlinear_error_radps,
                  'bias_instability': self.bias_instability_radps,
                  'white_noise': self.white_noise_radps,
                  'thermal_drift': self.thermal_drift_radps}
        total = np.zeros_like(self.scale_error_radps)
        for term in terms:
            total = total + values[term]
        return total


def check_profile(profile: str, terms: Iterable[str] = ERROR_TERMS) -> None:
    """Raise ValueError naming an unknown profile or error term."""
    if profile not in PROFILES:
        raise ValueError(f'unknown gyro error profile {profile!r}; known: {", ".join(PROFILES)}')
    _check_terms(terms)


def _check_terms(terms: Iterable[str]) -> None:
    unknown = set(terms) - set(ERROR_TERMS)
    if unknown:
        raise ValueError(f'unknown gyro error terms {sorted(unknown)}; '
                         f'known: {", ".join(ERROR_TERMS)}')


def sample_intervals_s(stamp_s: np.ndarray) -> np.ndarray:
    """dt_k = t_k - t_(k-1), with dt_0 = dt_1; raises ValueError unless stamps increase."""
    stamps = np.asarray(stamp_s, dtype=np.float64)
    if stamps.size < 2:
        raise ValueError('need at least two stamps')
    dt = np.diff(stamps)
    if not np.all(dt > 0.0):
        raise ValueError('stamps must be strictly increasing')
    return np.concatenate(([dt[0]], dt))


def gauss_markov(dt_s: np.ndarray, sigma: float, tau_s: float,
                 rng: np.random.Generator) -> np.ndarray:
    """First-order Gauss-Markov series (exact discretization), stationary from the start."""
    phi = np.exp(-dt_s / tau_s)
    drive = sigma * np.sqrt(1.0 - phi * phi) * rng.standard_normal(dt_s.size)
    out = np.empty(dt_s.size)
    out[0] = sigma * rng.standard_normal()
    for k in range(1, dt_s.size):
        out[k] = phi[k] * out[k - 1] + drive[k]
    return out


def gyro_error_components(stamp_s: np.ndarray, rate_radps: np.ndarray, profile: str, seed: int,
                          spec: AdiGyroSpec = AdiGyroSpec()) -> GyroErrorComponents:
    """Draw one realization of the error terms of ``profile`` for the given stamps and rates."""
    check_profile(profile)
    rate = np.asarray(rate_radps, dtype=np.float64)
    dt = sample_intervals_s(stamp_s)
    if rate.shape != dt.shape:
        raise ValueError(f'{rate.size} rates for {dt.size} stamps')
    zeros = np.zeros_like(rate)
    if profile == 'none':
        return GyroErrorComponents(0.0, 0.0, 0.0, zeros, zeros, zeros, zeros, zeros)
    rng = np.random.default_rng(seed)
    bias = (rng.choice((-1.0, 1.0)) * rng.uniform(spec.bias_min_fraction, 1.0)
            * spec.bias_bound_radps)
    scale = rng.uniform(-spec.scale_factor_bound, spec.scale_factor_bound)
    nonlinearity = rng.choice((-1.0, 1.0)) * spec.nonlinearity_fraction / spec.full_scale_radps
    warmup = rng.choice((-1.0, 1.0)) * spec.warmup_amplitude_radps
    phase = rng.uniform(0.0, 2.0 * math.pi)
    instability = gauss_markov(dt, spec.bias_instability_radps, spec.bias_corr_time_s, rng)
    white = spec.arw_rad_per_sqrt_s / np.sqrt(dt) * rng.standard_normal(dt.size)
    elapsed = np.asarray(stamp_s, dtype=np.float64) - float(stamp_s[0])
    thermal = (warmup * np.exp(-elapsed / spec.warmup_time_constant_s)
               + spec.thermal_sine_amplitude_radps
               * np.sin(2.0 * math.pi * elapsed / spec.thermal_sine_period_s + phase))
    return GyroErrorComponents(
        constant_bias_radps=float(bias), scale_factor=float(scale),
        nonlinearity_per_radps=float(nonlinearity),
        scale_error_radps=scale * rate, nonlinear_error_radps=nonlinearity * rate * rate,
        bias_instability_radps=instability, white_noise_radps=white,
        thermal_drift_radps=thermal,
        parameters={'warmup_amplitude_radps': float(warmup), 'thermal_phase_rad': float(phase)})


def apply_gyro_errors(stamp_s: np.ndarray, rate_radps: np.ndarray, profile: str,
                      seed: int, terms: Sequence[str] = ERROR_TERMS) -> np.ndarray:
    """Return the rates as the ``profile`` gyro would measure them, with these terms only."""
    components = gyro_error_components(stamp_s, rate_radps, profile, seed)
    return np.asarray(rate_radps, dtype=np.float64) + components.sum_of(terms)
