"""
A fixed-interval (Rauch-Tung-Striebel) smoother of the mechanization's heading error.

What the PCI of the ``physical`` formulation learns from: the heading error of mechanization I
over the training window, epoch by epoch, estimated from all of the window's GPS courses at once
(before and after each epoch), not from the filter's corrections at the epoch.

Per epoch k (one GPS velocity to the next) the caller gives the time the mechanization
integrated the heading (``heading_time_s``: zero while the heading is held at a stop), the angle
turned (``turn_rad``) and, when the car moved, the error of the heading H it integrated without
the KF's corrections (from the compensated gyro, so a residual bias remains), measured against
the GPS course, ``z_k = H_k - A_GPS,k`` (eq. 11), with its std (``course_std_rad``). The state is
x = (e, beta): the heading error e = H - A of the uncorrected heading and the residual gyro
bias beta (first-order Gauss-Markov, eq. 5):

    e_k = e_(k-1) + beta_(k-1) t_k + w_e,   beta_k = phi_k beta_(k-1) + w_beta,
    var(w_e) = N^2 t_k + (f turn_k)^2,      var(w_beta) = sigma^2 (1 - phi_k^2),

with t_k the heading time, phi_k = exp(-dt_k / tau), N the angle random walk and f a fraction of
each epoch's turn (what depends on the turn: scale factor, nonlinearity, g-sensitivity in the
curve). The forward pass is a Kalman filter with a chi-square gate on z; the backward pass
(Rauch, Tung and Striebel 1965) gives E[x_k | all z of the segment]. The error the mechanization
made in epoch k is then e_k - e_(k-1) (smoothed): a turn's error where the turn was, instead of
spread over the epochs after it as the filter's corrections are.

The turn fraction f is what the smoother lets a turn change the error by. It is wide
(``TURN_ERROR_FRACTION``, 10 % of the turn): a turn's error is then what the courses before and
after it say, not shrunk towards zero. The smoothed errors made are the targets of a
regression, and a tight f biases them: with f = 1 % (what the courses' likelihood chose on a
simulated MEMS drive whose turn errors are 1-2 % of the turn) the errors made in turns came out
at half their true size (regression slope 0.5 on the true structured error, 1.0 with f = 3 %,
1.2 with 10 % or 100 %), and so did the models fitted to them (docs/measurements.md).
"""

from dataclasses import dataclass
import math
from typing import NamedTuple

import numpy as np

GATE_SIGMA = 5.0  # a course further from the prediction than this many sigma is not used
# The GPS course is the direction of the antenna's velocity: in a turn it differs from the
# heading by about L w / v (antenna lever arm L from the rear axle, up to 2 m on a car: 5 deg
# at 20 deg/s and 5 m/s) and lags it by the velocity latency. That offset goes with the turn,
# as the errors the PCI is to learn do, so a course is used only where it cannot exceed a
# fraction of a degree (driving straight): a turn's error is then the change of the heading
# error from before the turn to after it.
COURSE_LEVER_ARM_M = 2.0
COURSE_LATENCY_S = 0.1
COURSE_TURN_OFFSET_MAX_RAD = math.radians(0.2)
COURSE_STD_FLOOR_RAD = math.radians(0.1)  # sideslip, vibration
TURN_ERROR_FRACTION = 0.1  # f: a turn's error from the courses around it (see above)


@dataclass(frozen=True)
class SmootherNoise:
    """Noise figures of the heading-error model (SI units, radians; f see the module)."""

    arw_rad_per_sqrt_s: float
    bias_std_radps: float
    bias_corr_time_s: float
    turn_error_fraction: float = TURN_ERROR_FRACTION
    initial_error_std_rad: float = math.radians(10.0)


def course_std_rad(velocity_std_mps: np.ndarray, speed_mps: np.ndarray,
                   rate_radps: np.ndarray) -> np.ndarray:
    """
    Std of the GPS course as a measurement of the heading; infinite in turns (see above).

    The velocity noise over the speed, the floor, and the largest offset of the turn allowed.
    """
    speed = np.maximum(speed_mps, 0.1)
    turn = np.abs(rate_radps) * (COURSE_LEVER_ARM_M / speed + COURSE_LATENCY_S)
    std = np.sqrt((velocity_std_mps / speed) ** 2 + turn ** 2 + COURSE_STD_FLOOR_RAD ** 2)
    return np.where(turn <= COURSE_TURN_OFFSET_MAX_RAD, std, math.inf)


class Smoothed(NamedTuple):
    """The smoother's estimates at every epoch's end."""

    error_rad: np.ndarray   # e_k
    bias_radps: np.ndarray  # beta_k


class _Forward(NamedTuple):
    filtered: list[tuple[float, ...]]   # e, beta, P_ee, P_eb, P_bb after each epoch's course
    predicted: list[tuple[float, ...]]  # the same before it
    transition: list[tuple[float, float]]  # t_k, phi_k of the step into epoch k


def _forward(heading_time_s: np.ndarray, duration_s: np.ndarray, turn_rad: np.ndarray,
             z_rad: np.ndarray, z_std_rad: np.ndarray, noise: SmootherNoise) -> _Forward:
    """The Kalman filter of the model above over one segment (the smoother's forward pass)."""
    n = len(z_rad)
    arw2 = noise.arw_rad_per_sqrt_s ** 2
    sigma2 = noise.bias_std_radps ** 2
    tau = noise.bias_corr_time_s
    fraction2 = noise.turn_error_fraction ** 2
    gate2 = GATE_SIGMA * GATE_SIGMA
    filt: list[tuple[float, ...]] = []
    pred: list[tuple[float, ...]] = []
    transition = [(0.0, 1.0)] * n
    e, b = 0.0, 0.0
    pee, peb, pbb = noise.initial_error_std_rad ** 2, 0.0, sigma2
    times, durations, turns = heading_time_s.tolist(), duration_s.tolist(), turn_rad.tolist()
    courses, course_stds = z_rad.tolist(), z_std_rad.tolist()
    for k in range(n):
        if k > 0:
            t = times[k]
            phi = math.exp(-durations[k] / tau)
            transition[k] = (t, phi)
            # x = F x with F = [[1, t], [0, phi]]; P = F P F^T + Q
            e, b = e + t * b, phi * b
            pee, peb, pbb = (pee + 2.0 * t * peb + t * t * pbb
                             + arw2 * t + fraction2 * turns[k] ** 2,
                             phi * (peb + t * pbb),
                             phi * phi * pbb + sigma2 * (1.0 - phi * phi))
        pred.append((e, b, pee, peb, pbb))
        z = courses[k]
        if not math.isnan(z) and course_stds[k] < math.inf:
            s = pee + course_stds[k] ** 2
            innovation = z - e
            if innovation * innovation <= gate2 * s:
                ke, kb = pee / s, peb / s
                e, b = e + ke * innovation, b + kb * innovation
                pee, peb, pbb = (1.0 - ke) * pee, (1.0 - ke) * peb, pbb - kb * peb
        filt.append((e, b, pee, peb, pbb))
    return _Forward(filt, pred, transition)


def filter_heading_error(heading_time_s: np.ndarray, duration_s: np.ndarray,
                         turn_rad: np.ndarray, z_rad: np.ndarray, z_std_rad: np.ndarray,
                         noise: SmootherNoise) -> tuple[np.ndarray, np.ndarray]:
    """Filtered (causal) e_k and beta_k after each epoch's course: what a KF knows then."""
    filtered = np.array(_forward(heading_time_s, duration_s, turn_rad, z_rad, z_std_rad,
                                 noise).filtered).reshape(-1, 5)
    return filtered[:, 0], filtered[:, 1]


def smooth_heading_error(heading_time_s: np.ndarray, duration_s: np.ndarray,
                         turn_rad: np.ndarray, z_rad: np.ndarray, z_std_rad: np.ndarray,
                         noise: SmootherNoise) -> Smoothed:
    """
    Smoothed heading error e_k (rad) and residual bias beta_k (rad/s) at every epoch's end.

    One segment. ``z_rad`` is NaN (or its std infinite) where the epoch has no course; the
    state starts at the end of the first epoch (its heading time and turn are not used). Arrays
    are per epoch, all of one length.
    """
    n = len(z_rad)
    out, out_bias = np.zeros(n), np.zeros(n)
    if n == 0:
        return Smoothed(out, out_bias)
    filt, pred, transition = _forward(heading_time_s, duration_s, turn_rad, z_rad, z_std_rad,
                                      noise)
    # Backward pass: x_s(k) = x_f(k) + C_k (x_s(k+1) - x_p(k+1)), C_k = P_f(k) F^T P_p(k+1)^-1.
    se, sb = filt[n - 1][0], filt[n - 1][1]
    out[n - 1], out_bias[n - 1] = se, sb
    for k in range(n - 2, -1, -1):
        fe, fb, fee, feb, fbb = filt[k]
        pe, pb, qee, qeb, qbb = pred[k + 1]
        t, phi = transition[k + 1]
        # P_f F^T = [[fee + t feb, phi feb], [feb + t fbb, phi fbb]]
        a11, a12 = fee + t * feb, phi * feb
        a21, a22 = feb + t * fbb, phi * fbb
        det = qee * qbb - qeb * qeb
        if det <= 0.0:
            se, sb = fe, fb
        else:
            i11, i12, i22 = qbb / det, -qeb / det, qee / det
            de, db = se - pe, sb - pb
            se = fe + (a11 * i11 + a12 * i12) * de + (a11 * i12 + a12 * i22) * db
            sb = fb + (a21 * i11 + a22 * i12) * de + (a21 * i12 + a22 * i22) * db
        out[k], out_bias[k] = se, sb
    return Smoothed(out, out_bias)
