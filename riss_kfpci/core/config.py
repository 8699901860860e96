"""
Engine configuration: one frozen dataclass with documented, range-checked defaults.

Here too is the one validator of typed, ranged dataclass fields (``param``, ``validate_fields``),
used by ``EngineConfig`` and ``core.pci.PciConfig``.

The same field names are the ROS parameters of the node and the keys of ``params.yaml``. A
field's annotation is its type: ``int`` fields take integers only (a count, a seed), ``float``
fields take any finite number, enums their values.
"""

from dataclasses import dataclass, Field, field, fields
import enum
import math
import numbers
from typing import Any, Mapping

import numpy as np

from riss_kfpci.core.constants import STANDARD_GRAVITY_MPS2

_NUMPY_BOOL = np.bool_
class ConfigError(ValueError):
    """A configuration value is unknown, of the wrong type or out of range."""


class ErrorModelKind(enum.Enum):
    """Which linearized error model the Kalman filter uses."""

    PAPER = 'paper'              # eqs. (1)-(5) as printed
    CLOSED_LOOP = 'closed_loop'  # stays correct with error feedback and reset (see error_model)


class PciInput(enum.Enum):
    """What the PCI model maps to the azimuth error (see core.training)."""

    PAPER = 'paper'  # input dA_KF, target dA_R = A_mech - dA_KF - A_GPS (eqs. 11-13)
    PAPER_FEED_FORWARD = 'paper_feed_forward'  # the same, dA_KF of a free mechanization
    RATE = 'rate'    # input the gyro rate, target the per-epoch azimuth error against the GPS
    PHYSICAL = 'physical'  # rate, acceleration, speed, time; targets from a smoother


class Method(enum.Enum):
    """What the engine publishes during GPS outages."""

    DR = 'dr'        # RISS dead reckoning with raw sensors (no KF sensor-error estimates)
    KF = 'kf'        # KF prediction (mechanization with the estimated sensor errors)
    KFPCI = 'kfpci'  # second RISS mechanization driven by the PCI-corrected azimuth (eq. 13)


def param(default: Any, description: str, low: float | None = None,
          high: float | None = None, unset_nan: bool = False) -> Any:
    """
    A dataclass field with its description and [low, high] range (None: unbounded).

    :param unset_nan: a float field that takes NaN for 'not set'.
    """
    return field(default=default, metadata={'description': description, 'range': (low, high),
                                            'unset_nan': unset_nan})


def coerce_value(f: Field, value: Any, error: type[Exception] = ValueError) -> Any:
    """
    One value checked against its field's type (the annotation) and range.

    :param error: the exception raised, with the reason (``ConfigError``, ``PciError``, ...).
    """
    kind = f.type
    if isinstance(kind, type) and issubclass(kind, enum.Enum):
        if isinstance(value, kind):
            return value
        try:
            return kind(value)
        except ValueError:
            choices = ', '.join(str(m.value) for m in kind)
            raise error(f'{f.name}: {value!r} is not one of {choices}') from None
    if kind is bool:
        if not isinstance(value, (bool, _NUMPY_BOOL)):
            raise error(f'{f.name}: expected a bool (true or false), got {value!r}')
        return bool(value)
    if isinstance(value, (bool, _NUMPY_BOOL)) or not isinstance(value, numbers.Real):
        raise error(f'{f.name}: expected a number, got {value!r}')
    if kind is int:
        if not isinstance(value, numbers.Integral):
            raise error(f'{f.name}: expected an integer, got {value!r}')
        number: int | float = int(value)
    else:
        number = float(value)
        if math.isnan(number) and f.metadata.get('unset_nan'):
            return math.nan  # the one NaN object: configs with it unset compare equal
        if not math.isfinite(number):
            raise error(f'{f.name}: must be finite, got {value!r}')
    low, high = f.metadata['range']
    if (low is not None and number < low) or (high is not None and number > high):
        raise error(f'{f.name}: {number} outside [{low}, {high}]')
    return number


def validate_fields(instance: Any, error: type[Exception] = ValueError) -> None:
    """Check and normalize every field of a frozen dataclass in place (``__post_init__``)."""
    for f in fields(instance):
        object.__setattr__(instance, f.name, coerce_value(f, getattr(instance, f.name), error))


DEG = math.pi / 180.0


@dataclass(frozen=True)
class EngineConfig:
    """All tunable parameters of the navigation engine (SI units, radians)."""

    error_model: ErrorModelKind = param(
        ErrorModelKind.CLOSED_LOOP, 'KF error model: closed_loop (default) or paper')

    # Gyro (vertical axis) stochastic model, eq. (5).
    gyro_noise_radps: float = param(
        0.05 * DEG, 'white gyro noise per sample-rate-independent 1 s (rad/s/sqrt(Hz))', 0.0, 1.0)
    gyro_bias_std_radps: float = param(
        0.03 * DEG, 'Gauss-Markov gyro bias steady-state std sigma_z (rad/s); MEMS default',
        0.0, 1.0)
    gyro_bias_corr_time_s: float = param(
        300.0, 'Gauss-Markov gyro bias correlation time 1/beta_z (s)', 1.0, 1.0e6)
    gyro_bias_init_std_radps: float = param(
        0.5 * DEG, 'initial gyro bias uncertainty (rad/s)', 0.0, 1.0)
    gyro_temperature_coefficient_radps_per_k: float = param(
        math.nan, 'the gyro bias change per kelvin of the IMU temperature (rad/s/K), when known '
        '(a data sheet; riss_kfpci_calibrate); unset (NaN): with self_calibration, the one that '
        'earlier drives in the calibration state vouch for (core.thermal)', -0.01, 0.01,
        unset_nan=True)
    temperature_timeout_s: float = param(
        10.0, 'a temperature reading older than this is none: the compensation is held (s)',
        0.1, 3600.0)

    # Odometer stochastic model.
    odo_accel_std_mps2: float = param(
        0.1, 'paper model: Gauss-Markov std of odometer acceleration error sigma_od', 0.0, 10.0)
    odo_accel_corr_time_s: float = param(
        10.0, 'paper model: correlation time 1/gamma_od (s)', 0.01, 1.0e6)
    odo_scale_std: float = param(
        0.002, 'closed-loop model: Gauss-Markov std of the odometer scale-factor error', 0.0, 1.0)
    odo_scale_corr_time_s: float = param(
        3600.0, 'closed-loop model: scale-factor correlation time (s)', 1.0, 1.0e7)
    odo_scale_init_std: float = param(
        0.03, 'closed-loop model: initial odometer scale-factor uncertainty', 0.0, 1.0)
    odo_lag_s: float = param(
        0.0, 'odometer speed latency compensated by extrapolation (s); negative: it leads',
        -2.0, 2.0)
    odo_offset_mps: float = param(
        0.0, 'added to every odometer reading above zero (m/s; negative readings: subtracted): '
        'an odometer that truncates to whole units reads about half a unit low; '
        'riss_kfpci_calibrate measures it; the prior of the online estimate (self_calibration)',
        -2.0, 2.0)
    speed_noise_mps: float = param(
        0.15, 'odometer speed noise (m/s)', 0.0, 10.0)
    velocity_residual_std_mps: float = param(
        0.2, 'closed-loop model: std of unmodelled velocity error (lag, slip) (m/s)', 0.0, 10.0)
    velocity_residual_corr_time_s: float = param(
        2.0, 'closed-loop model: correlation time of the unmodelled velocity error (s)',
        0.01, 1000.0)

    # Covariance propagation.
    covariance_interval_s: float = param(
        1.0, 'the KF covariance is propagated over this much gyro time at once (and before '
        'every update); 0: at every gyro sample (s)', 0.0, 2.0)

    # Initial uncertainty.
    init_azimuth_std_rad: float = param(
        math.pi, 'azimuth std before the heading is initialized from GPS velocity', 0.0, 10.0)
    heading_init_min_speed_mps: float = param(
        3.0, 'GPS and odometer speed above which the azimuth is taken from GPS velocity',
        0.1, 50.0)
    heading_init_min_distance_m: float = param(
        10.0, 'the azimuth is taken from the track of the fixes once the vehicle has driven '
        'this far (with or without GPS velocity; any speed) (m)', 1.0, 1000.0)
    heading_init_max_std_rad: float = param(
        5.0 * DEG, 'the track gives the azimuth only once its std is below this (rad)',
        0.1 * DEG, 90.0 * DEG)
    fix_velocity_min_distance_m: float = param(
        5.0, 'without GPS velocity (none, or silent for gnss_timeout_s), a velocity from two '
        'fixes at least this far apart along the way (m)', 0.5, 1000.0)
    fix_velocity_max_baseline_s: float = param(
        5.0, 'the two fixes of a velocity from fixes are at most this far apart in time (s)',
        0.1, 60.0)

    # IMU mount (core.mount): the yaw rate is the angular velocity about the vehicle's up.
    imu_mount_roll_deg: float = param(
        math.nan, 'IMU roll in the vehicle frame (static transform base_link <- imu, deg); '
        'NaN (all three): unknown, learnt from gravity in linear_acceleration, else z up',
        -180.0, 180.0, unset_nan=True)
    imu_mount_pitch_deg: float = param(
        math.nan, 'IMU pitch in the vehicle frame (deg); NaN: see imu_mount_roll_deg',
        -90.0, 90.0, unset_nan=True)
    imu_mount_yaw_deg: float = param(
        math.nan, 'IMU yaw in the vehicle frame (deg; does not change the yaw rate); NaN: see '
        'imu_mount_roll_deg', -180.0, 180.0, unset_nan=True)

    detect_reversing: bool = param(
        True, 'an odometer that never reads negative (OBD-II) is unsigned: tell reversing from '
        'the GPS velocity, and in outages from the accelerometer at each pull-away '
        '(core.direction; needs linear_acceleration)')

    estimate_creep_speed: bool = param(
        True, 'when the odometer falls to zero (OBD-II reads 0 under a few km/h) and the stop '
        'test sees no stop, carry the speed on from the forward force of the accelerometer, '
        'within the cut-off, until a stop (core.direction; needs linear_acceleration)')

    # Online self-calibration (core.calibration).
    self_calibration: bool = param(
        True, 'learn the odometer lag and offset, the gyro noise (from stops), the gyro bias std '
        'the GPS courses allow (tightening only) and the GPS noise scale (from the innovations) '
        'while driving, the values above as the prior')
    learn_odo_lag: bool = param(
        False, 'with self_calibration false: learn the odometer lag (and its drift: clocks that '
        'run apart) online all the same, odo_lag_s as the prior; riss_kfpci_calibrate sets it '
        'when the lag drifts')

    # GPS measurements.
    gnss_position_std_floor_m: float = param(
        1.0, 'lower bound of the GPS position std (m)', 0.01, 1000.0)
    gnss_position_std_default_m: float = param(
        3.0, 'GPS position std when the receiver gives no covariance (m)', 0.01, 1000.0)
    gnss_velocity_std_floor_mps: float = param(
        0.1, 'lower bound of the GPS velocity std (m/s)', 0.001, 100.0)
    gnss_velocity_std_default_mps: float = param(
        0.1, 'GPS velocity std when none is reported (m/s)', 0.001, 100.0)
    gnss_gate_probability: float = param(
        0.9999, 'chi-square gate: probability that a consistent measurement passes', 0.5,
        0.999999999)
    gnss_timeout_s: float = param(
        1.5, 'no valid GPS for this long -> outage mode (s)', 0.1, 60.0)
    gnss_reanchor_count: int = param(
        10, 'consecutive gated fixes that agree with each other re-anchor the position '
        '(longer than a multipath jump)', 2, 1000)
    gnss_return_agreeing_fixes: int = param(
        3, 'after an outage, this many consecutive fixes must agree with each other before '
        'they move the filter (1: the first is used at once)', 1, 60)
    gnss_max_latency_s: float = param(
        0.5, 'GPS measurements older than the filter time by more than this are dropped (s)',
        0.0, 5.0)
    gnss_update_interval_s: float = param(
        1.0, 'one GPS fix and one velocity per this interval are used; those closer to the last '
        'used are skipped (a 5-10 Hz receiver: its errors are correlated over tens of seconds, '
        'its extra fixes add overconfidence, and the checks count epochs of about 1 s); 0: '
        'every one (s)', 0.0, 10.0)
    gnss_stamp_delay_s: float = param(
        0.0, 'the GPS stamps are this much later than the instant they measure (s; a driver '
        'that stamps on receipt: its latency), subtracted from them; negative: earlier',
        -1.0, 2.0)
    imu_stamp_delay_s: float = param(
        0.0, 'the IMU stamps are this much later than the instant its rates measure (s; a '
        'filtered or CAN yaw rate, a driver that stamps on receipt), subtracted from them '
        'before the inputs are put in stamp order; negative: earlier', -1.0, 1.0)
    gnss_antenna_forward_m: float = param(
        0.0, 'the GPS antenna lies this far ahead of the vehicle frame (m; base_link, the rear '
        'axle of a car, where the velocity points along the heading): fixes and velocities are '
        'moved to the vehicle frame (in turns the antenna moves sideways by yaw rate x this)',
        -20.0, 20.0)
    gnss_antenna_left_m: float = param(
        0.0, 'the GPS antenna lies this far left of the vehicle frame (m)', -20.0, 20.0)

    # Stop detection (zero angular rate update, heading hold).
    stop_min_duration_s: float = param(
        2.0, 'odometer must read still (zero, or a jitter of a few cm/s) this long before the '
        'car counts as stopped (s)', 0.0, 60.0)
    stop_window_s: float = param(
        1.0, 'the stop test looks at the gyro rate over this window: its mean and spread (s)',
        0.1, 10.0)
    stop_test_sigmas: float = param(
        3.0, 'a window whose mean rate or spread lies beyond this many sigma of the at-rest '
        'noise and the bias uncertainty is not a stop', 1.0, 10.0)
    stop_gyro_rate_max_radps: float = param(
        2.0 * DEG, 'a window mean rate (bias compensated) above this is never a stop, whatever '
        'the bias uncertainty (rad/s)', 0.0, 1.0)
    stop_gnss_speed_max_mps: float = param(
        0.3, 'GPS speed above which the car is not stopped (m/s)', 0.0, 10.0)
    zaru_std_radps: float = param(
        0.02 * DEG, 'noise of one zero-angular-rate update, per gyro sample (rad/s)',
        1e-9, 1.0)

    # Input handling.
    speed_timeout_s: float = param(
        3.0, 'no odometer speed for this long: speed held at zero-order, diagnostic raised (s)',
        0.1, 60.0)
    time_jump_back_s: float = param(
        1.0, 'a gyro stamp this far behind the filter time (a bag loop, a clock step) restarts '
        'the navigation from the next fixes once the next gyro stamp follows it (one alone is '
        'dropped: gyro_stamp_glitch); the sensor errors learned are kept (s)', 0.01, 1e6)
    time_jump_forward_s: float = param(
        10.0, 'a gyro stamp this far ahead of the filter time (a paused bag, a clock step) '
        'restarts the navigation from the next fixes once the next gyro stamp follows it; the '
        'sensor errors learned are kept (s)',
        1.0, 1e6)
    max_gyro_rate_radps: float = param(
        10.0, 'gyro readings beyond this magnitude are rejected (rad/s)', 0.1, 100.0)
    max_speed_mps: float = param(
        90.0, 'odometer readings beyond this are rejected (m/s)', 1.0, 300.0)
    max_reverse_speed_mps: float = param(
        20.0, 'negative odometer readings are reversing down to minus this; beyond, a sign or '
        'unit error, rejected (m/s; 0: no reversing)', 0.0, 300.0)
    max_gyro_gap_s: float = param(
        1.0, 'a longer gap between gyro samples is reported (gyro_gap) and the heading '
        'uncertainty grows with it (s)', 0.01, 60.0)

    # KF-PCI (method kfpci): training and the safety gate.
    pci_input: PciInput = param(
        PciInput.PHYSICAL, 'PCI formulation: physical or rate (gated), paper or '
        'paper_feed_forward (eqs. 11-13, not gated); see core.training')
    pci_memory_length: int = param(
        8, 'PCI linear element memory R (GPS epochs)', 0, 100)
    pci_polynomial_degree: int = param(
        3, 'PCI static polynomial degree D', 1, 12)
    pci_max_cascades: int = param(
        3, 'most PCI cascades per model (fewer are chosen on held-out data; more fit the noise '
        'of a 30 min window)', 1, 200)
    pci_train_interval_s: float = param(
        120.0, 'train a new model every this much GPS time (s)', 1.0, 1.0e5)
    pci_window_s: float = param(
        1800.0, 'training window: the most recent GPS epochs kept (s)', 60.0, 1.0e5)
    pci_min_train_s: float = param(
        450.0, 'GPS epochs needed before the first training (s)', 20.0, 1.0e5)
    pci_holdout_fraction: float = param(
        0.3, 'newest fraction of the window held out to score the model', 0.05, 0.9)
    pci_shadow_length_s: float = param(
        120.0, 'length of the held-out shadow outages that score a model (s): the longest '
        'outage it must not make worse (with 60 s shadows, models that passed made 120 s '
        'outages of a simulated MEMS drive 2x worse); rate does better with 60', 5.0, 1000.0)
    pci_min_score: float = param(
        0.3, 'a rate model is used only if it cut the held-out shadow cross-track SSE by this '
        'fraction (physical: its held-out errors made must be predicted, core.training)',
        0.0, 1.0)
    pci_max_shadow_ratio: float = param(
        1.5, 'nor if it made one held-out shadow outage in ten (or more) this many times worse '
        '(max error)', 1.0, 100.0)
    pci_max_gain: float = param(
        0.5, 'the largest fraction of the correction of a rate or physical model applied (its '
        'gain is the least-squares scale on the held-out shadows, or of the held-out errors '
        'made for physical, at most this): where the structured error had offset the bias '
        'drift, a full correction doubles single outages', 0.05, 1.0)
    pci_max_rate_error_fraction: float = param(
        0.1, "bound of the model's gyro error, as a fraction of the turn rate", 0.0, 1.0)
    pci_max_accel_error_radps_per_mps2: float = param(
        0.5 * DEG / STANDARD_GRAVITY_MPS2, 'physical: the bound adds this much gyro error per '
        'm/s^2 of forward acceleration (rad/s per m/s^2; 0.5 deg/s/g, 5 times a MEMS '
        'g-sensitivity)', 0.0, 1.0)

    pci_even_rate_part: bool = param(
        False, 'physical: also use the part of the model even in the rate (the same error for '
        'a left and a right turn): a gyro with a strong rate nonlinearity (k w^2) needs it; '
        'off, as on the real drive that part was not the gyro error (the reference shows none '
        'of it) and made single outages 3.5x worse')
    pci_max_total_correction_rad: float = param(
        5.0 * DEG, 'bound of the accumulated PCI azimuth correction in one outage (rad)',
        0.0, math.pi)
    pci_seed: int = param(0, 'seed of the PCI random candidates', 0, 2 ** 31)

    def __post_init__(self) -> None:
        validate_fields(self, ConfigError)

    @property
    def learns_online(self) -> bool:
        """The engine learns online: everything (``self_calibration``) or the odometer lag."""
        return self.self_calibration or self.learn_odo_lag

    @property
    def imu_mount_rpy_rad(self) -> tuple[float, float, float] | None:
        """The mount parameters (roll, pitch, yaw; unset ones 0), or None when none is set."""
        angles = (self.imu_mount_roll_deg, self.imu_mount_pitch_deg, self.imu_mount_yaw_deg)
        if all(math.isnan(angle) for angle in angles):
            return None
        roll, pitch, yaw = (0.0 if math.isnan(angle) else math.radians(angle)
                            for angle in angles)
        return roll, pitch, yaw

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> 'EngineConfig':
        """Build a config from a flat mapping (yaml, ROS parameters); unknown keys raise."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f'unknown parameter(s): {", ".join(unknown)}; '
                              f'known: {", ".join(sorted(known))}')
        return cls(**values)

    def to_mapping(self) -> dict[str, Any]:
        """Flat mapping of plain values (enums as their string value)."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = value.value if isinstance(value, enum.Enum) else value
        return out

    def replace(self, **changes: Any) -> 'EngineConfig':
        """A copy with some values changed (validated like from_mapping)."""
        merged = self.to_mapping()
        merged.update(changes)
        return EngineConfig.from_mapping(merged)


