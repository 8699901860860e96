"""
Seeded gyro error profiles of several grades added to a vertical gyro rate series.

Profile ``none`` adds nothing. The others share one model (below) with the figures of their
grade (``GYRO_SPECS``):

- ``adi`` (the paper's low-cost case, its default figures described below);
- ``tactical``: an HG1700-class gyro, bias and bias instability about 1 deg/h, ARW
  0.125 deg/sqrt(h), scale factor 150 ppm, no temperature drift or g-sensitivity;
- ``mems``: a consumer MEMS gyro, bias up to 0.5 deg/s, bias instability 0.03 deg/s
  (108 deg/h) at 100 s, ARW 3 deg/sqrt(h), scale factor 0.5 %, nonlinearity 0.1 % FS,
  temperature drift, and a g-sensitivity of up to 0.1 deg/s/g to the horizontal specific force;
- ``automotive``: a vehicle yaw-rate sensor, bias 0.1-0.3 deg/s, scale factor up to 2 %, bias
  instability 0.01 deg/s at 300 s, ARW 1.5 deg/sqrt(h), g-sensitivity up to 0.05 deg/s/g.

``GyroSpec.engine_parameters`` gives the matching ``EngineConfig`` noise figures (what a
hand-made profile of that sensor would set).

Profile ``adi`` follows the paper's Table 2 ADI gyro after lab
calibration (range +-150 deg/s, bias < 0.5 deg/s, bias instability 40 deg/h at 100 s, ARW
3 deg/sqrt(h), scale factor 0.1 %, nonlinearity 0.1 %) plus a temperature-like drift. With
omega the true rate (rad/s), t_k the stamps, t_0 = t_k[0] and dt_k = t_k - t_(k-1)
(dt_0 = dt_1), the measured rate is

    omega_m = omega + b_0 + s * omega + k_nl * omega**2 + b_GM(t) + b_T(t) + n
              + g_f f_fwd + g_l f_lat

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
  phase ~ U(0, 2 pi);
- g-sensitivity: g_f, g_l ~ U(-1, 1) * bound times the forward and lateral specific force
  f_fwd, f_lat (m/s^2; the caller gives them, zero if it does not), as low-cost MEMS gyros
  respond to acceleration (``adi``: none).

All draws come from ``numpy.random.default_rng(seed)`` in a fixed order (the g-sensitivity from
``default_rng([seed, 1])``, so the other terms of a seed do not depend on it): the same seed and
stamps give the same errors. A subset of the terms (``ERROR_TERMS``) can be applied for
ablations: the others keep the same realization.
"""

from dataclasses import dataclass, field
import math
from typing import Iterable, Sequence

import numpy as np

from riss_kfpci.core.constants import STANDARD_GRAVITY_MPS2

DEG = math.pi / 180.0
ERROR_TERMS = ('constant_bias', 'scale_factor', 'nonlinearity', 'bias_instability',
               'white_noise', 'thermal_drift', 'g_sensitivity')


@dataclass(frozen=True)
class GyroSpec:
    """The figures of one gyro grade (SI units, radians); defaults are the ``adi`` profile's."""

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
    g_sensitivity_radps_per_mps2: float = 0.0

    def engine_parameters(self) -> dict[str, float]:
        """
        The EngineConfig gyro noise figures of this grade (the "true noise" configuration).

        White noise density = ARW; the Gauss-Markov bias = the bias instability with its
        correlation time; the initial bias uncertainty = the bias bound.
        """
        return {'gyro_noise_radps': self.arw_rad_per_sqrt_s,
                'gyro_bias_std_radps': self.bias_instability_radps,
                'gyro_bias_corr_time_s': self.bias_corr_time_s,
                'gyro_bias_init_std_radps': self.bias_bound_radps}


GYRO_SPECS = {
    'adi': GyroSpec(),
    'tactical': GyroSpec(bias_bound_radps=1.0 * DEG / 3600.0, scale_factor_bound=150e-6,
                         nonlinearity_fraction=0.0, bias_instability_radps=1.0 * DEG / 3600.0,
                         bias_corr_time_s=300.0, arw_rad_per_sqrt_s=0.125 * DEG / 60.0,
                         warmup_amplitude_radps=0.0, thermal_sine_amplitude_radps=0.0),
    'mems': GyroSpec(scale_factor_bound=0.005, bias_instability_radps=0.03 * DEG,
                     warmup_amplitude_radps=0.1 * DEG,
                     g_sensitivity_radps_per_mps2=0.1 * DEG / STANDARD_GRAVITY_MPS2),
    'automotive': GyroSpec(full_scale_radps=100.0 * DEG, bias_bound_radps=0.3 * DEG,
                           bias_min_fraction=1.0 / 3.0, scale_factor_bound=0.02,
                           nonlinearity_fraction=0.0005, bias_instability_radps=0.01 * DEG,
                           bias_corr_time_s=300.0, arw_rad_per_sqrt_s=1.5 * DEG / 60.0,
                           warmup_amplitude_radps=0.05 * DEG,
                           thermal_sine_amplitude_radps=0.02 * DEG,
                           g_sensitivity_radps_per_mps2=0.05 * DEG / STANDARD_GRAVITY_MPS2),
}
PROFILES = ('none', *GYRO_SPECS)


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
    g_sensitivity_radps: np.ndarray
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
                  'thermal_drift': self.thermal_drift_radps,
                  'g_sensitivity': self.g_sensitivity_radps}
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
                          forward_accel_mps2: np.ndarray | None = None,
                          lateral_accel_mps2: np.ndarray | None = None) -> GyroErrorComponents:
    """
    Draw one realization of the error terms of ``profile`` for the given stamps and rates.

    :param forward_accel_mps2: the forward specific force at each stamp (g-sensitivity), or None.
    :param lateral_accel_mps2: the lateral (left) specific force, or None.
    """
    check_profile(profile)
    rate = np.asarray(rate_radps, dtype=np.float64)
    dt = sample_intervals_s(stamp_s)
    if rate.shape != dt.shape:
        raise ValueError(f'{rate.size} rates for {dt.size} stamps')
    zeros = np.zeros_like(rate)
    if profile == 'none':
        return GyroErrorComponents(0.0, 0.0, 0.0, zeros, zeros, zeros, zeros, zeros, zeros)
    spec = GYRO_SPECS[profile]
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
    g_forward, g_lateral = (np.random.default_rng([seed, 1]).uniform(-1.0, 1.0, 2)
                            * spec.g_sensitivity_radps_per_mps2)
    g_error = zeros.copy()
    for coefficient, accel in ((g_forward, forward_accel_mps2), (g_lateral, lateral_accel_mps2)):
        if accel is not None:
            g_error += coefficient * np.asarray(accel, dtype=np.float64)
    return GyroErrorComponents(
        constant_bias_radps=float(bias), scale_factor=float(scale),
        nonlinearity_per_radps=float(nonlinearity),
        scale_error_radps=scale * rate, nonlinear_error_radps=nonlinearity * rate * rate,
        bias_instability_radps=instability, white_noise_radps=white,
        thermal_drift_radps=thermal, g_sensitivity_radps=g_error,
        parameters={'warmup_amplitude_radps': float(warmup), 'thermal_phase_rad': float(phase),
                    'g_forward_radps_per_mps2': float(g_forward),
                    'g_lateral_radps_per_mps2': float(g_lateral)})


# The IMU temperature that drives the thermal drift (``imu_temperature_c``): the drift exactly
# linear in it, kinder than a real gyro's hysteresis.
TEMPERATURE_COEFFICIENT_RADPS_PER_K = 0.01 * DEG
TEMPERATURE_AMBIENT_C = 25.0
TEMPERATURE_NOISE_C = 0.05
TEMPERATURE_QUANTUM_C = 1.0 / 16.0


def imu_temperature_c(t_s: np.ndarray, stamp_s: np.ndarray, thermal_drift_radps: np.ndarray,
                      rng: np.random.Generator,
                      coefficient_radps_per_k: float = TEMPERATURE_COEFFICIENT_RADPS_PER_K,
                      ambient_c: float = TEMPERATURE_AMBIENT_C,
                      noise_c: float = TEMPERATURE_NOISE_C,
                      quantum_c: float = TEMPERATURE_QUANTUM_C) -> np.ndarray:
    """
    The temperature (deg C) at ``t_s`` whose change drives a realization's thermal drift.

    ambient + drift / coefficient, the drift interpolated from its gyro ``stamp_s``, plus white
    noise, quantized as a temperature sensor's register.
    """
    drift = np.interp(t_s, stamp_s, thermal_drift_radps)
    temperature = (ambient_c + drift / coefficient_radps_per_k
                   + noise_c * rng.standard_normal(np.size(t_s)))
    return np.round(temperature / quantum_c) * quantum_c


def apply_gyro_errors(stamp_s: np.ndarray, rate_radps: np.ndarray, profile: str,
                      seed: int, terms: Sequence[str] = ERROR_TERMS,
                      forward_accel_mps2: np.ndarray | None = None,
                      lateral_accel_mps2: np.ndarray | None = None) -> np.ndarray:
    """Return the rates as the ``profile`` gyro would measure them, with these terms only."""
    components = gyro_error_components(stamp_s, rate_radps, profile, seed, forward_accel_mps2,
                                       lateral_accel_mps2)
    return np.asarray(rate_radps, dtype=np.float64) + components.sum_of(terms)
