"""
PCI azimuth-error models for KF-PCI (paper section 4).

Training data, training, the safety gate, the outage corrector, and the trainers (inline, and
in a background worker process with a model slot).

Four formulations (``PciInput``):

``paper`` (eqs. 11-13): one training pair per GPS epoch while the car moves, input the KF azimuth
error estimate dA_KF, target dA_R = A_mech - dA_KF - A_GPS. With closed-loop feedback the KF's
*predicted* dA is identically zero (the error is reset after every update), so the input used is
the update's estimate; during an outage the KF only predicts, dA_KF = 0, and the model gives a
constant dA_R: A_corr = A_mech - dA_R (eq. 13). Kept as printed; its score is reported, it is
not gated.

``paper_feed_forward`` (eqs. 11-13 in the feed-forward reading, paper Figs. 3-4): the
mechanization A_mech runs free (the raw gyro, never corrected) and the KF's errors are not
reset, so its *predicted* azimuth error dA_KF = A_mech - A_KF- grows with the estimated bias,
in an outage too: the prediction carries information. Input dA_KF (predicted), target
dA_R = A_mech - dA_KF - A_GPS (eq. 12); in an outage, eq. (13) with dA_R predicted from the
dA_KF history. Not gated, like ``paper``.

``rate`` (the project's first): input the compensated gyro rate averaged over the epoch (the
physics of MEMS scale-factor and rate-nonlinearity errors, with PCI's memory as the rate
history), target the azimuth error the mechanization made in that epoch, measured against the
GPS course: (A_mech- - A_GPS)_k - (A_KF+ - A_GPS)_(k-1) (the KF's own per-epoch corrections
spread a turn's error over many epochs and into the bias). A model is used only when it reduced
the cross-track error of shadow outages (bias-frozen copies of the filter) on held-out recent
GPS data; it then corrects the azimuth of both mechanizations every epoch, so the KF's bias
estimate is not polluted by the rate-dependent error it cannot model, and the target adds the
correction back (the model always learns the whole rate-dependent error). Corrections are
bounded per epoch (a fraction of the turn) and per outage.

``physical``: the multiple-input PCI of four inputs with the physics of low-cost gyro errors
(``PHYSICAL_INPUTS``: the compensated rate and the odometer's forward acceleration with memory,
the speed and the time since start without), and targets from a fixed-interval smoother of the
heading error over the whole window (``core.smoother``): the error the mechanization made in
each epoch, where it made it, estimated from the GPS courses before and after it; epochs without
a usable course (slow, stopped, gated) stay in the sequence. Used as ``rate``: gated by the
shadow outages, every epoch with GPS and in outages; its correction is zero without rate and
acceleration (the bias and its drift are the KF's), of the turn only the part odd in the rate
unless ``pci_even_rate_part`` (``error_rate``), bounded by a fraction of the turn plus a
g-sensitivity bound times the acceleration.

The gate: shadow outages every ``shadow_spacing_epochs`` epochs of held-out data. ``rate``: on
the newest ``holdout_fraction`` of the window, a model fitted on the rest is used only if its
held-out score (the cross-track SSE it removes) reaches ``min_score``, the shadows are not worse
on average and the improvement is ``RATE_MIN_SIGNIFICANCE`` standard errors or more.
``physical``: each of three contiguous folds is held out in turn from a fit on the others; the
errors made in the held-out folds (smoothed, summed over blocks of about a turn) must be
predicted by the fold models, the t statistic of their regression on the predictions
``MIN_SIGNIFICANCE`` or more (``held_out_fit``); that regression's slope is the gain. The
held-out shadows, with the correction at that gain, must not be worse on average (mean of the
per-shadow max error), and not more than one shadow in ten may have its max error grown by
``max_shadow_ratio`` or more.
Why not the shadows' cross-track SSE for ``physical`` as for ``rate``: a shadow's error is mostly
the bias drift no model can predict, so even the exact structured error of a simulated MEMS gyro
removes 21-32 % of the SSE of 50-110 held-out shadows at gain 0.5, with the mean max reduction
at 0.9-1.7 standard errors: that gate refused every model of it. The errors made are what the
model predicts; the models used predict them at 3-17 standard errors there (docs/measurements.md).
The correction is scaled by the gain (``rate``: the least-squares scale on the held-out shadows),
at most ``max_gain`` (``shadow_result``).
Not the worst shadow: even the exact model of the structured error makes single outages worse,
where the structured error had cancelled the bias drift (the worst of some 50 held-out shadows
2-5x for the exact error of a simulated nonlinear gyro; the worst of 10 real outages 1.6-2.9x
with the structured terms removed, docs/measurements.md).
"""

from collections import deque
from dataclasses import dataclass, field, fields, replace
import json
import logging
import math
import multiprocessing
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
import os
from pathlib import Path
import signal
import threading
import traceback
from typing import Callable, NamedTuple, Protocol, Sequence

import numpy as np

from riss_kfpci.core import pci
from riss_kfpci.core.config import EngineConfig, PciInput
from riss_kfpci.core.smoother import (
    course_std_rad,
    filter_heading_error,
    smooth_heading_error,
    SmootherNoise,
)

_LOG = logging.getLogger(__name__)

PAPER_KINDS = (PciInput.PAPER, PciInput.PAPER_FEED_FORWARD)  # not gated
PHYSICAL_INPUTS = ('rate_radps', 'accel_mps2', 'speed_mps', 'time_s')
RATE_INPUT, ACCEL_INPUT = 0, 1  # their columns (the rate formulation has the first only)
SHADOW_FLOOR_M = 1.0  # per-shadow max errors below the GPS noise are not compared as ratios


@dataclass(frozen=True)
class TrainingSettings:
    """The training and safety knobs, from EngineConfig's ``pci_*`` fields (1 s GPS epochs)."""

    input_kind: PciInput
    memory_length: int
    polynomial_degree: int
    max_cascades: int
    buffer_epochs: int
    min_epochs: int
    holdout_fraction: float
    shadow_length_epochs: int
    shadow_spacing_epochs: int
    min_score: float
    max_shadow_ratio: float
    max_gain: float
    max_rate_error_fraction: float
    max_accel_error_radps_per_mps2: float
    max_total_correction_rad: float
    smoother_noise: SmootherNoise
    seed: int
    even_rate_part: bool = False  # physical: the model's part even in the rate used too

    @property
    def memory_lengths(self) -> tuple[int, ...]:
        """R of each input: the rate and acceleration with memory, the speed and time static."""
        if self.input_kind is PciInput.PHYSICAL:
            return (self.memory_length, self.memory_length, 0, 0)
        return (self.memory_length,)


SHADOW_SPACING_EPOCHS = 10  # held-out shadow outages start this many epochs apart
ERROR_BLOCK_EPOCHS = 10     # physical: held-out errors made are compared summed over blocks
MIN_SIGNIFICANCE = 3.0      # physical: t statistic of the held-out errors made on the model
RATE_MIN_SIGNIFICANCE = 0.7  # rate: standard errors of its held-out shadows' reduction
MIN_HELD_OUT_EPOCHS = 10    # fewer held-out epochs cannot say whether a model helps


@dataclass(frozen=True)
class ShadowResult:
    """
    What a model did to the held-out shadow outages (gain applied).

    For ``physical`` models, score, gain and significance are those of ``held_out_fit``.
    """

    score: float              # 1 - cross-track SSE with / without
    gain: float               # the least-squares scale of the correction, in [0, max_gain]
    n_shadows: int
    mean_max_without_m: float  # mean of the per-shadow max |cross-track error|
    mean_max_with_m: float
    ratio_p90: float          # 90th percentile of per-shadow (max with + 1) / (max without + 1)
    worst_ratio: float        # their largest
    significance: float       # mean per-shadow reduction of the max error / its standard error


@dataclass(frozen=True)
class AzimuthModel:
    """A trained model with its held-out score; ``usable`` models drive the outage solution."""

    pci_model: pci.PciModel | None
    input_kind: PciInput
    score: float
    usable: bool
    gain: float
    n_epochs: int
    version: int
    reason: str
    shadows: ShadowResult | None = None

    @property
    def n_cascades(self) -> int:
        return 0 if self.pci_model is None else self.pci_model.n_cascades

    @property
    def fitted(self) -> pci.PciModel:
        """The PCI model; ValueError when the training gave none."""
        if self.pci_model is None:
            raise ValueError(f'model {self.version} has no PCI model: {self.reason}')
        return self.pci_model


class Epoch(NamedTuple):
    """
    One training epoch, from one GPS velocity to the next (1 s at 1 Hz GPS).

    ``inputs``: the formulation's PCI inputs; ``target``: ``rate`` the azimuth error rate made
    (rad/s), ``paper`` kinds dA_R (rad), ``physical`` NaN (the smoother gives it); the KF's
    azimuth correction in the epoch (rad), the GPS speed (m/s), the KF gyro bias (rad/s); for
    the smoother: the epoch's duration, the time the heading was integrated (not held), the
    angle turned, the uncorrected heading's error against the GPS course (NaN without a usable
    course) and the GPS velocity std.
    """

    inputs: tuple[float, ...]
    target: float
    kf_correction_rad: float
    speed_mps: float
    gyro_bias_radps: float
    duration_s: float = 1.0
    heading_time_s: float = 1.0
    turn_rad: float = 0.0
    course_residual_rad: float = math.nan
    velocity_std_mps: float = math.nan


class TrainingBuffer:
    """A bounded window of training epochs, in segments (no epoch follows one of another)."""

    def __init__(self, max_epochs: int):
        self._epochs: deque[tuple[Epoch, int]] = deque(maxlen=max_epochs)
        self._segment = 0

    def __len__(self) -> int:
        return len(self._epochs)

    def add(self, epoch: Epoch) -> None:
        self._epochs.append((epoch, self._segment))

    def break_segment(self) -> None:
        """The next epoch does not follow the previous one (an outage or a gap)."""
        self._segment += 1

    def snapshot(self) -> 'EpochSnapshot':
        """The window as it is now: a list copy (microseconds), its arrays built later."""
        return EpochSnapshot(list(self._epochs))

    def recent_inputs(self, count: int) -> list[tuple[float, ...]]:
        """The inputs of the last ``count`` epochs of the current segment (model history)."""
        out: list[tuple[float, ...]] = []
        for epoch, segment in reversed(self._epochs):
            if segment != self._segment or len(out) >= count:
                break
            out.append(epoch.inputs)
        return out[::-1]


@dataclass(frozen=True)
class EpochSnapshot:
    """
    A copy of the training window's (epoch, segment) pairs, for a trainer.

    Building the arrays takes about 1 ms for 1800 epochs: the trainers do it off the filter's
    callback (``BackgroundTrainer`` in its thread), which only copies the list.
    """

    epochs: list[tuple[Epoch, int]]

    def __len__(self) -> int:
        return len(self.epochs)

    def arrays(self) -> 'TrainingData':
        return TrainingData.from_epochs([epoch for epoch, _ in self.epochs],
                                        [segment for _, segment in self.epochs])


def _unset() -> np.ndarray:
    """A TrainingData field not given (filled with its default in ``__post_init__``)."""
    return np.zeros(0)


@dataclass(frozen=True)
class TrainingData:
    """
    A snapshot of the training window, one entry per epoch (fields of ``Epoch``).

    ``inputs`` is (epochs, inputs); given 1-D it is one input. Fields after
    ``gyro_bias_radps`` default to 1 s epochs integrated throughout, without turns or courses,
    all in one segment.
    """

    inputs: np.ndarray
    targets: np.ndarray
    kf_correction_rad: np.ndarray
    speed_mps: np.ndarray
    gyro_bias_radps: np.ndarray
    duration_s: np.ndarray = field(default_factory=_unset)
    heading_time_s: np.ndarray = field(default_factory=_unset)
    turn_rad: np.ndarray = field(default_factory=_unset)
    course_residual_rad: np.ndarray = field(default_factory=_unset)
    velocity_std_mps: np.ndarray = field(default_factory=_unset)
    segment: np.ndarray = field(default_factory=_unset)

    def __post_init__(self) -> None:
        n = len(self.targets)
        defaults = {'duration_s': 1.0, 'heading_time_s': 1.0, 'turn_rad': 0.0,
                    'course_residual_rad': math.nan, 'velocity_std_mps': math.nan,
                    'segment': 0.0}
        for name, value in defaults.items():
            if getattr(self, name).size == 0 < n:
                object.__setattr__(self, name, np.full(n, value))
        inputs = np.asarray(self.inputs, dtype=float)
        object.__setattr__(self, 'inputs',
                           inputs.reshape(n, inputs.shape[1] if inputs.ndim == 2 else 1))

    @classmethod
    def from_epochs(cls, epochs: Sequence[Epoch], segments: Sequence[int]) -> 'TrainingData':
        n = len(epochs)
        columns = np.array([epoch[1:] for epoch in epochs], dtype=float).reshape(
            n, len(Epoch._fields) - 1)
        width = len(epochs[0].inputs) if epochs else 1
        names = [f.name for f in fields(cls)][1:len(Epoch._fields)]  # targets .. velocity
        return cls(inputs=np.array([epoch.inputs for epoch in epochs],
                                   dtype=float).reshape(n, width),
                   segment=np.array(segments, dtype=float),
                   **{name: columns[:, c].copy() for c, name in enumerate(names)})

    def __len__(self) -> int:
        return len(self.targets)


TrainingWindow = TrainingData | EpochSnapshot  # what a trainer is given


def training_data(window: TrainingWindow) -> TrainingData:
    """The arrays of a window given either way."""
    return window.arrays() if isinstance(window, EpochSnapshot) else window


def settings_from_config(config: EngineConfig) -> TrainingSettings:
    """TrainingSettings from the engine's ``pci_*`` parameters (1 s GPS epochs)."""
    return TrainingSettings(
        input_kind=config.pci_input,
        memory_length=config.pci_memory_length,
        polynomial_degree=config.pci_polynomial_degree,
        max_cascades=config.pci_max_cascades,
        buffer_epochs=int(config.pci_window_s),
        min_epochs=int(config.pci_min_train_s),
        holdout_fraction=config.pci_holdout_fraction,
        shadow_length_epochs=int(config.pci_shadow_length_s),
        shadow_spacing_epochs=SHADOW_SPACING_EPOCHS,
        min_score=config.pci_min_score,
        max_shadow_ratio=config.pci_max_shadow_ratio,
        max_gain=config.pci_max_gain,
        max_rate_error_fraction=config.pci_max_rate_error_fraction,
        max_accel_error_radps_per_mps2=config.pci_max_accel_error_radps_per_mps2,
        max_total_correction_rad=config.pci_max_total_correction_rad,
        smoother_noise=SmootherNoise(
            arw_rad_per_sqrt_s=config.gyro_noise_radps,
            bias_std_radps=config.gyro_bias_std_radps,
            bias_corr_time_s=config.gyro_bias_corr_time_s),
        seed=config.pci_seed,
        even_rate_part=config.pci_even_rate_part,
    )


def pci_config(settings: TrainingSettings) -> pci.PciConfig:
    """
    PCI as printed: cascades kept by the eq. (10) test alone (chance_multiple 0).

    The targets are noisy per-epoch errors of which a turn explains little; the held-out shadow
    gate, not a stricter in-sample test, decides whether a model is used.
    """
    return pci.PciConfig(memory_length=settings.memory_length,
                         polynomial_degree=settings.polynomial_degree,
                         max_cascades=settings.max_cascades, chance_multiple=0.0)


def _segments(data: TrainingData) -> list[slice]:
    """The epochs of each segment of the window."""
    starts = np.flatnonzero(np.diff(data.segment, prepend=math.nan) != 0.0)
    return [slice(int(start), int(end))
            for start, end in zip(starts, np.append(starts[1:], len(data)))]


def smoothed_errors(data: TrainingData, settings: TrainingSettings
                    ) -> tuple[np.ndarray, np.ndarray]:
    """
    The smoothed heading error e_k of the uncorrected heading, and the error made (rad).

    The error made in epoch k is e_k - e_(k-1) within a segment, and at a segment's first
    epoch the drift of the smoothed residual bias (nothing before it is known).
    """
    made, error = np.zeros(len(data)), np.zeros(len(data))
    for part in _segments(data):
        segment = smooth_heading_error(*_course_arrays(data, part), settings.smoother_noise)
        error[part] = segment.error_rad
        made[part] = np.concatenate(([segment.bias_radps[0] * data.heading_time_s[part][0]],
                                     np.diff(segment.error_rad)))
    return error, made


def _course_arrays(data: TrainingData, part: slice, correction_rad: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The smoother's arguments for one segment; the courses of a heading corrected by it."""
    courses = data.course_residual_rad[part]
    if correction_rad is not None:
        courses = courses - np.cumsum(correction_rad[part])
    return (data.heading_time_s[part], data.duration_s[part], data.turn_rad[part], courses,
            course_std_rad(data.velocity_std_mps[part], data.speed_mps[part],
                           data.inputs[part, RATE_INPUT]))


def filter_shadows(data: TrainingData, error_rad: np.ndarray, correction_rad: np.ndarray,
                   epochs: slice, settings: TrainingSettings,
                   uncorrected: Sequence[tuple[np.ndarray, np.ndarray]] | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """
    Cross-track errors of shadow outages of an emulated KF, without and from a correction.

    For ``physical``, where the smoother knows the heading error ``error_rad`` of the
    uncorrected heading over the window. The KF's heading channel is emulated by the
    smoother's forward pass without its turn term (the engine KF's gyro model: angle random
    walk and Gauss-Markov bias) on the window's courses: once on the uncorrected heading, once
    on the heading corrected by the model from the window's start on (so its bias estimate no
    longer takes in the part of the error the model removes). A shadow outage from the end of
    epoch s (inside ``epochs``, every ``shadow_spacing_epochs``, within one segment) keeps the
    emulated KF's heading and bias of epoch s; its heading error then grows as the error of
    the (corrected) heading less the frozen estimates, and the cross-track error as the sum
    of speed * duration * heading error. L = ``shadow_length_epochs``. ``uncorrected``: the
    emulated KF on the uncorrected heading, per segment (``emulated_kf``), when already known.
    :return: (shadows x L) cross-track error without the correction, and the part it removes.
    """
    noise = _emulated_kf_noise(settings)
    length = settings.shadow_length_epochs
    without, removed = [], []
    parts = _segments(data)
    for part, plain in zip(parts, uncorrected or emulated_kf(data, settings)):
        first, last = max(part.start, epochs.start), min(part.stop, epochs.stop)
        if last - first <= length:
            continue
        offset = part.start
        corrected = np.cumsum(correction_rad[part])
        plain_error, plain_bias = plain
        model_error, model_bias = plain if not np.any(correction_rad[part]) else (
            filter_heading_error(*_course_arrays(data, part, correction_rad), noise))
        heading_time = np.cumsum(data.heading_time_s[part])
        along = data.speed_mps[part] * data.duration_s[part]
        error = error_rad[part]
        for s in range(first - offset, last - offset - length, settings.shadow_spacing_epochs):
            window = slice(s + 1, s + 1 + length)
            elapsed = heading_time[window] - heading_time[s]
            error_without = error[window] - plain_error[s] - plain_bias[s] * elapsed
            error_with = (error[window] - corrected[window] - model_error[s]
                          - model_bias[s] * elapsed)
            without.append(np.cumsum(along[window] * error_without))
            removed.append(np.cumsum(along[window] * (error_without - error_with)))
    return np.array(without).reshape(-1, length), np.array(removed).reshape(-1, length)


def _emulated_kf_noise(settings: TrainingSettings) -> SmootherNoise:
    """The engine KF's gyro model: the smoother's without the turn term."""
    return replace(settings.smoother_noise, turn_error_fraction=0.0)


def emulated_kf(data: TrainingData, settings: TrainingSettings
                ) -> list[tuple[np.ndarray, np.ndarray]]:
    """The emulated KF's heading error and bias on the uncorrected heading, per segment."""
    noise = _emulated_kf_noise(settings)
    return [filter_heading_error(*_course_arrays(data, part), noise)
            for part in _segments(data)]


def shadow_cross_track(data: TrainingData, made_rad: np.ndarray, correction_rad: np.ndarray,
                       settings: TrainingSettings, accumulate: bool = True
                       ) -> tuple[np.ndarray, np.ndarray]:
    """
    Cross-track errors of shadow outages without and from the model's correction.

    A shadow outage over epochs [s, s + L) is a copy of the filter without GPS from s on: its
    gyro bias stays at the estimate of epoch s, so its per-epoch azimuth error is the error
    mechanization I made in that epoch (``made_rad``) minus the bias the KF learned since s,
    times the heading time. The error accumulates, and the cross-track error grows as the sum
    of speed * duration * azimuth error. ``correction_rad`` is the model's azimuth correction
    of each epoch, summed over the shadow (``accumulate``, as the corrector of ``rate`` and
    ``physical`` does) or a level (``paper`` kinds). L is ``shadow_length_epochs``, or all of
    the data when that is shorter.
    :return: (shadows x L) cross-track error without a model, and the part the model removes.
    """
    length = min(settings.shadow_length_epochs, len(data))
    without, removed = [], []
    for start in range(0, max(len(data) - length, 0) + 1, settings.shadow_spacing_epochs):
        window = slice(start, start + length)
        frozen_bias = data.gyro_bias_radps[start]
        error = made_rad[window] - ((data.gyro_bias_radps[window] - frozen_bias)
                                    * data.heading_time_s[window])
        along = data.speed_mps[window] * data.duration_s[window]
        correction = correction_rad[window]
        without.append(np.cumsum(along * np.cumsum(error)))
        removed.append(np.cumsum(along * (np.cumsum(correction) if accumulate else correction)))
    return np.array(without).reshape(-1, length), np.array(removed).reshape(-1, length)


def shadow_result(without: np.ndarray, removed: np.ndarray,
                  independence: float = 1.0, max_gain: float = 1.0,
                  fixed_gain: float | None = None) -> ShadowResult:
    """
    The gain, score and per-shadow figures of a correction on the shadow outages.

    The gain in [0, ``max_gain``] scales the correction to minimize the cross-track SSE (least
    squares on the held-out shadows: a model that explains part of the error is trusted for that
    part; ``max_gain`` below 1 bounds what a model can undo where the error it removes had
    offset the bias drift: with an exact model, gain g keeps 1 - (1 - g)^2 of the SSE it removes
    and g of the harm).
    score = 1 - SSE(with gain * model) / SSE(without), and 0 (gain 0) unless the scaled model
    also helps in most shadows (median per-shadow reduction > 0). The significance is the mean
    reduction of the per-shadow max error over its standard error, the shadows counted as
    ``independence`` times as many independent ones (overlapping shadows share their errors).
    A ``fixed_gain`` (chosen elsewhere, ``held_out_fit``) is applied as it is. No shadows: no
    gain, NaN means.
    """
    if len(without) == 0:
        return ShadowResult(score=0.0, gain=0.0, n_shadows=0, mean_max_without_m=math.nan,
                            mean_max_with_m=math.nan, ratio_p90=1.0, worst_ratio=1.0,
                            significance=0.0)
    energy = float(np.sum(removed * removed))
    sse_without = float(np.sum(without * without))
    gain = 0.0 if fixed_gain is None else fixed_gain
    if fixed_gain is None and energy > 0.0 and sse_without > 0.0:
        gain = min(max(float(np.sum(without * removed)) / energy, 0.0), max_gain)
    residual = without - gain * removed
    helped = np.sum(residual * residual, axis=1) < np.sum(without * without, axis=1)
    if fixed_gain is None and (gain <= 0.0 or np.mean(helped) <= 0.5):
        gain = 0.0
        residual = without
    score = 1.0 - float(np.sum(residual * residual)) / sse_without if gain > 0.0 else 0.0
    max_without = np.max(np.abs(without), axis=1, initial=0.0)
    max_with = np.max(np.abs(residual), axis=1, initial=0.0)
    ratios = (max_with + SHADOW_FLOOR_M) / (max_without + SHADOW_FLOOR_M)
    reduction = max_without - max_with
    spread = float(np.std(reduction, ddof=1)) if reduction.size > 1 else 0.0
    n_independent = max(independence * reduction.size, 1.0)
    significance = 0.0
    if gain > 0.0:
        significance = (math.inf if spread == 0.0
                        else float(np.mean(reduction)) / (spread / math.sqrt(n_independent)))
    return ShadowResult(score, gain, len(without), float(np.mean(max_without)),
                        float(np.mean(max_with)),
                        float(np.percentile(ratios, 90.0)), float(np.max(ratios)), significance)


def _truncated(model: pci.PciModel, n_cascades: int) -> pci.PciModel:
    return replace(model, kernels=model.kernels[:n_cascades],
                   coefficients=model.coefficients[:n_cascades],
                   u_low=model.u_low[:n_cascades], u_high=model.u_high[:n_cascades])


def error_rate(model: pci.PciModel, inputs: np.ndarray, settings: TrainingSettings
               ) -> np.ndarray:
    """
    Azimuth error rate (rad/s) of each epoch predicted from its inputs (rows, with history).

    Zero without rate (and acceleration), bounded.

    The model's output for a car that does not turn (``rate``) or turns and accelerates not
    (``physical``: the same speed and time, zero rate and acceleration) is removed: an error
    without them is the gyro bias, which the KF estimates; PCI corrects what depends on the
    motion (scale factor, nonlinearity, g-sensitivity, their dynamics). ``physical`` keeps of
    the turn only the part odd in the rate (half the output less that of the mirrored turn),
    and adds what the acceleration alone gives, unless ``even_rate_part``: an error the same
    for a left and a right turn is a gyro's only with a strong rate nonlinearity (a scale
    factor is odd; 0.1 % of full scale is 0.003 deg/s at 20 deg/s), yet the smoothed errors
    made of the real drive carry one of 0.3-0.7 % of every turn where the reference shows a few
    tenths of a percent of either sign (docs/measurements.md). The error is at most
    ``max_rate_error_fraction`` of the rate, plus for ``physical``
    ``max_accel_error_radps_per_mps2`` times the acceleration.
    """
    inputs = np.asarray(inputs, dtype=float).reshape(len(inputs), -1)
    rates = inputs[:, RATE_INPUT]
    limit = settings.max_rate_error_fraction * np.abs(rates)
    if settings.input_kind is PciInput.PHYSICAL:
        at_rest = inputs.copy()
        at_rest[:, (RATE_INPUT, ACCEL_INPUT)] = 0.0
        limit = limit + settings.max_accel_error_radps_per_mps2 * np.abs(inputs[:, ACCEL_INPUT])
        if settings.even_rate_part:
            return np.clip(model.predict(inputs) - model.predict(at_rest), -limit, limit)
        mirrored, no_turn = inputs.copy(), inputs.copy()
        mirrored[:, RATE_INPUT] *= -1.0
        no_turn[:, RATE_INPUT] = 0.0
        odd_in_rate = 0.5 * (model.predict(inputs) - model.predict(mirrored))
        accel_alone = model.predict(no_turn) - model.predict(at_rest)
        return np.clip(odd_in_rate + accel_alone, -limit, limit)
    rest = float(model.predict(np.zeros(model.memory_length + 1))[-1])
    return np.clip(model.predict(inputs) - rest, -limit, limit)


class HeldOutFit(NamedTuple):
    """How well fold models predict the errors made in their held-out folds (``held_out_fit``)."""

    gain: float          # the least-squares scale of the predictions, in [0, max_gain]
    score: float         # 1 - SSE(errors made - gain * predicted) / SSE(errors made)
    significance: float  # the unclipped scale over its standard error


def held_out_fit(made_rad: np.ndarray, corrections_rad: Sequence[np.ndarray],
                 folds: Sequence[slice], max_gain: float) -> HeldOutFit:
    """
    The smoothed errors made in each held-out fold against its fold model's prediction.

    Both summed over blocks of ``ERROR_BLOCK_EPOCHS`` epochs (the smoother moves an error
    between neighbouring epochs; a block is about one turn), then the regression through the
    origin of the errors made on the predictions over all held-out blocks: its slope is the
    gain, its t statistic the significance. A model of what the gyro does in turns predicts
    the smoothed errors made with a slope near 1 and a t statistic of 3-17 on a MEMS drive
    (docs/measurements.md); a model of noise predicts nothing held out.
    """
    made, predicted = [], []
    for fold, correction in zip(folds, corrections_rad):
        count = (fold.stop - fold.start) // ERROR_BLOCK_EPOCHS * ERROR_BLOCK_EPOCHS
        made.append(made_rad[fold][:count].reshape(-1, ERROR_BLOCK_EPOCHS).sum(axis=1))
        predicted.append(correction[fold][:count].reshape(-1, ERROR_BLOCK_EPOCHS).sum(axis=1))
    errors, prediction = np.concatenate(made), np.concatenate(predicted)
    energy, total = float(prediction @ prediction), float(errors @ errors)
    if not (math.isfinite(energy) and math.isfinite(total)) or energy <= 0.0 or total <= 0.0 \
            or errors.size < 3:
        return HeldOutFit(0.0, 0.0, 0.0)  # nothing to scale, or not a number: no model
    slope = float(errors @ prediction) / energy
    residual = errors - slope * prediction
    standard_error = math.sqrt(float(residual @ residual) / (errors.size - 1) / energy)
    gain = min(max(slope, 0.0), max_gain)
    score = 1.0 - float(np.sum((errors - gain * prediction) ** 2)) / total
    return HeldOutFit(gain, score, slope / standard_error if standard_error > 0.0 else math.inf)


def _physical_gate(shadows: ShadowResult, settings: TrainingSettings) -> str | None:
    """
    Why a ``physical`` model is not used, or None.

    ``shadows`` carries the held-out fit's gain, score and significance (``held_out_fit``) and
    the held-out shadows of the correction at that gain.
    """
    if shadows.gain <= 0.0 or shadows.significance < MIN_SIGNIFICANCE:
        return (f'held-out errors made not predicted ({shadows.significance:.1f} standard '
                f'errors < {MIN_SIGNIFICANCE:g})')
    if shadows.mean_max_with_m > shadows.mean_max_without_m:
        return (f'held-out shadows worse on average ({shadows.mean_max_without_m:.2f} -> '
                f'{shadows.mean_max_with_m:.2f} m)')
    if shadows.ratio_p90 > settings.max_shadow_ratio:
        return (f'one held-out shadow in ten {shadows.ratio_p90:.2f}x worse or more '
                f'(> {settings.max_shadow_ratio})')
    return None


def _rate_gate(shadows: ShadowResult, settings: TrainingSettings,
               min_significance: float) -> str | None:
    """
    Why a ``rate`` model is not used (its score, its mean, its significance), or None.

    Not the ratio of one shadow in ten: on the newest part alone those ratios are noisy
    (1.9-2.8 for the models of the strongly nonlinear gyro whose real outages they improve,
    the worst 1.46x), and the test refused them all. The significance refuses a model whose
    held-out gain is the luck of a few shadows: on Kingston's HG1700 one such model cost the
    120 s outages 2.9 %; a threshold of 1 would also refuse one MEMS model (1.0 SE, -1.2 %)
    but takes two thirds of the gain on the strongly nonlinear gyro (docs/measurements.md).
    """
    if shadows.score < settings.min_score:
        return f'held-out shadow score {shadows.score:.3f} < {settings.min_score}'
    if shadows.mean_max_with_m > shadows.mean_max_without_m:
        return (f'held-out shadows worse on average ({shadows.mean_max_without_m:.2f} -> '
                f'{shadows.mean_max_with_m:.2f} m)')
    if shadows.significance < min_significance:
        return (f'held-out improvement not significant ({shadows.significance:.1f} standard '
                f'errors < {min_significance:g})')
    return None


def _describe_physical(shadows: ShadowResult) -> str:
    return (f'held-out errors made: score {shadows.score:.3f}, {shadows.significance:.1f} '
            f'standard errors; {shadows.n_shadows} held-out shadows, mean max '
            f'{shadows.mean_max_without_m:.2f} -> {shadows.mean_max_with_m:.2f} m, ratio p90 '
            f'{shadows.ratio_p90:.2f}, worst {shadows.worst_ratio:.2f}')


def _describe(shadows: ShadowResult) -> str:
    return (f'held-out score {shadows.score:.3f} on {shadows.n_shadows} shadows, mean max '
            f'{shadows.mean_max_without_m:.2f} -> {shadows.mean_max_with_m:.2f} m '
            f'({shadows.significance:.1f} SE), ratio p90 {shadows.ratio_p90:.2f}, worst '
            f'{shadows.worst_ratio:.2f}')


def train_model(data: TrainingData, settings: TrainingSettings, version: int) -> AzimuthModel:
    """
    Fit PCI on the window, with the number of cascades, the gain and the gate.

    ``rate``: fitted on the older part, judged on the newest ``holdout_fraction`` of the window
    (``_newest_part_gate``). ``physical``: the window is cut into contiguous folds of about
    ``holdout_fraction`` of it; each is held out in turn from a fit on the others, and the
    errors made in all the held-out folds together choose the number of cascades and the
    gain (``held_out_fit``); with their shadow outages they decide the gate.
    The model used is fitted on the whole window. ``paper`` kinds are fitted on the whole
    window and never gated (the paper has no gate); their shadows on the newest fold (in
    sample) are reported.
    """
    n = len(data)
    kind = settings.input_kind
    rng = np.random.default_rng([settings.seed, version])

    def result(model: pci.PciModel | None, usable: bool, reason: str,
               shadows: ShadowResult | None = None, gain: float = 1.0) -> AzimuthModel:
        score = shadows.score if shadows is not None else math.nan
        return AzimuthModel(model, kind, score, usable, gain, n, version, reason, shadows)

    if n < settings.min_epochs:
        return result(None, False, f'only {n} epochs')
    n_folds = max(2, int(round(1.0 / settings.holdout_fraction)))
    bounds = np.linspace(0, n, n_folds + 1).round().astype(int)
    folds = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
    if folds[-1].stop - folds[-1].start < MIN_HELD_OUT_EPOCHS:
        return result(None, False, f'{n // n_folds} held-out epochs are too few to score a model')
    config = pci_config(settings)
    memory = settings.memory_lengths
    independence = min(settings.shadow_spacing_epochs / settings.shadow_length_epochs, 1.0)
    try:
        if kind in PAPER_KINDS:
            model = pci.fit(data.inputs, data.targets, config, rng, memory)
            newest = folds[-1]
            level = model.predict(data.inputs)[newest]  # the corrector's dA_R, a level
            part = _part(data, newest)
            shadows = shadow_result(*shadow_cross_track(part, part.kf_correction_rad, level,
                                                        settings, accumulate=False),
                                    independence)
            return result(model, model.n_cascades > 0, f'{kind.value}: no gate; '
                          f'{_describe(shadows)}', shadows)
        if kind is PciInput.RATE:
            older = slice(0, folds[-1].start)
            model = pci.fit(data.inputs[older], data.targets[older], config, rng, memory)
            return _newest_part_gate(model, data, folds[-1], settings, independence, result)
        heading_error, made = smoothed_errors(data, settings)
        uncorrected = emulated_kf(data, settings)
        targets = made / data.duration_s
        fold_models = []
        for fold in folds:
            kept = np.r_[0:fold.start, fold.stop:n]
            fold_models.append(pci.fit(data.inputs[kept], targets[kept], config, rng, memory))
        model = pci.fit(data.inputs, targets, config, rng, memory)
    except pci.PciError as error:
        return result(None, False, f'PCI fit failed: {error}')

    def held_out_shadows(corrections: list[np.ndarray],
                         fixed_gain: float | None = None) -> ShadowResult:
        """The shadows of every fold, each with its fold model's correction (rad/epoch)."""
        without, removed = [], []
        for fold, correction in zip(folds, corrections):
            w, r = filter_shadows(data, heading_error, correction, fold, settings, uncorrected)
            without.append(w)
            removed.append(r)
        return shadow_result(np.concatenate(without), np.concatenate(removed), independence,
                             settings.max_gain, fixed_gain)

    zero = held_out_shadows([np.zeros(n)] * n_folds)
    if zero.n_shadows == 0:
        return result(None, False, 'no held-out shadow outage fits the window')
    best: tuple[int, ShadowResult] | None = None
    best_rejected = (0, zero, 'no cascade')
    for k in range(1, max(m.n_cascades for m in fold_models) + 1):
        corrections = [error_rate(_truncated(m, k), data.inputs, settings) * data.duration_s
                       for m in fold_models]
        fit = held_out_fit(made, corrections, folds, settings.max_gain)
        shadows = replace(held_out_shadows(corrections, fit.gain), score=fit.score,
                          significance=fit.significance)  # the gain: fit.gain already
        why_not = _physical_gate(shadows, settings)
        if why_not is None:
            if best is None or shadows.score > best[1].score:
                best = (k, shadows)
        elif best_rejected[0] == 0 or shadows.score > best_rejected[1].score:
            best_rejected = (k, shadows, why_not)
    if best is None or model.n_cascades == 0:
        k, shadows, why_not = best_rejected
        return result(None, False, f'{why_not} (best of {n_folds} folds x up to '
                      f'{model.n_cascades} cascades: {k}; {_describe_physical(shadows)})',
                      shadows)
    k, shadows = best
    k = min(k, model.n_cascades)
    return result(_truncated(model, k), True,
                  f'{k} of {model.n_cascades} cascades, gain {shadows.gain:.2f}, '
                  f'{_describe_physical(shadows)}', shadows, shadows.gain)


def _newest_part_gate(model: pci.PciModel, data: TrainingData, newest: slice,
                      settings: TrainingSettings, independence: float,
                      result: Callable[..., AzimuthModel]) -> AzimuthModel:
    """
    ``rate``: a model fitted on the older part, its cascade count and gain from the newest.

    Gated by ``_rate_gate`` (score, mean, a lower significance than ``physical``'s): the KF's
    per-epoch corrections that the rate model is fitted to are the filter's own, so its
    shadows (bias-frozen copies of the filter) judge it without a smoother; the folds and the
    ratio test of ``physical`` refused the rate models of a strongly nonlinear gyro that cut
    its outage errors by a third (docs/measurements.md).
    """
    part = _part(data, newest)
    made = data.kf_correction_rad[newest]
    best: tuple[int, ShadowResult] | None = None
    for k in range(1, model.n_cascades + 1):
        correction = (error_rate(_truncated(model, k), data.inputs, settings)[newest]
                      * part.duration_s)
        shadows = shadow_result(*shadow_cross_track(part, made, correction, settings),
                                independence, settings.max_gain)
        if best is None or shadows.score > best[1].score:
            best = (k, shadows)
    if best is None:
        return result(None, False, 'no cascade')
    k, shadows = best
    why_not = _rate_gate(shadows, settings, RATE_MIN_SIGNIFICANCE)
    if why_not is not None:
        return result(None, False, f'{why_not} (newest part, best of {model.n_cascades} '
                      f'cascades: {k}; {_describe(shadows)})', shadows)
    return result(_truncated(model, k), True, f'{k} of {model.n_cascades} cascades, gain '
                  f'{shadows.gain:.2f}, {_describe(shadows)}', shadows, shadows.gain)


def _part(data: TrainingData, epochs: slice) -> TrainingData:
    """The epochs of a slice of the window."""
    return replace(data, **{f.name: getattr(data, f.name)[epochs] for f in fields(data)})


class AzimuthCorrector:
    """
    A model's azimuth correction, one epoch at a time.

    In an outage (``epoch``), eq. (13): ``paper``: dA_R predicted from dA_KF = 0 (the KF
    prediction in an outage), a level; ``paper_feed_forward``: dA_R predicted from the history
    of the KF's predicted dA_KF, a level; ``rate``, ``physical``: per-epoch errors predicted from
    the input history, accumulated. With GPS (``epoch_error``, ``rate`` and ``physical``): the
    epoch's error alone.
    """

    def __init__(self, model: AzimuthModel, history: Sequence[tuple[float, ...]],
                 settings: TrainingSettings):
        self._model = model
        self._settings = settings
        self._pci = model.fitted
        memory = self._pci.memory_length
        self._inputs: deque[tuple[float, ...]] = deque(list(history)[len(history) - memory:],
                                                       maxlen=memory + 1)
        self.total_rad = 0.0

    def epoch_error(self, inputs: tuple[float, ...], duration_s: float) -> float:
        """The azimuth error predicted for an epoch of these inputs (rad, rate and physical)."""
        self._inputs.append(inputs)
        error_radps = float(error_rate(self._pci, np.array(self._inputs), self._settings)[-1])
        # A model saved under a higher cap is applied under the one in use.
        gain = min(self._model.gain, self._settings.max_gain)
        return gain * error_radps * duration_s

    def epoch(self, inputs: tuple[float, ...], duration_s: float) -> float:
        """Close an outage epoch with its inputs; return the total correction so far (rad)."""
        settings = self._settings
        model = self._pci
        kind = self._model.input_kind
        if kind is PciInput.PAPER:
            zeros = np.zeros(model.memory_length + 1)
            self.total_rad = float(model.predict(zeros)[-1])
        elif kind is PciInput.PAPER_FEED_FORWARD:
            self._inputs.append(inputs)
            self.total_rad = float(model.predict(np.array(self._inputs))[-1])
        else:
            self.total_rad += self.epoch_error(inputs, duration_s)
        limit = settings.max_total_correction_rad
        self.total_rad = min(max(self.total_rad, -limit), limit)
        return self.total_rad


def save_model(model: AzimuthModel, path: str | Path) -> None:
    """Write the PCI model (.npz) and its gate result (a .json beside it)."""
    path = Path(path)
    model.fitted.save(path)
    meta = {'input_kind': model.input_kind.value, 'score': model.score, 'usable': model.usable,
            'gain': model.gain, 'n_epochs': model.n_epochs, 'reason': model.reason}
    path.with_suffix('.json').write_text(json.dumps(meta, indent=1))


def load_model(path: str | Path, version: int) -> AzimuthModel:
    """Read a model written by ``save_model``; ValueError on a bad file."""
    path = Path(path)
    try:
        meta = json.loads(path.with_suffix('.json').read_text())
        pci_model = pci.PciModel.load(path)
        return AzimuthModel(pci_model, PciInput(meta['input_kind']), float(meta['score']),
                            bool(meta['usable']), float(meta['gain']), int(meta['n_epochs']),
                            version, f'loaded from {path}: {meta["reason"]}')
    except (KeyError, TypeError, ValueError, json.JSONDecodeError, pci.PciError) as error:
        raise ValueError(f'{path}: not a saved PCI model ({error})') from None


class Trainer(Protocol):
    """Trains models from snapshots of the training window; the engine polls for them."""

    @property
    def busy(self) -> bool:
        """True while a job is training (a new one would be dropped)."""
        ...

    def submit(self, data: 'TrainingWindow', version: int) -> bool:
        """Train a model of this version on ``data``; False when the job was dropped."""
        ...

    def take_newer(self, version: int) -> AzimuthModel | None:
        """The latest trained model if it is newer than ``version``."""
        ...

    def close(self) -> None:
        """Stop training."""
        ...


class InlineTrainer:
    """Trains each job at once in the caller's thread: deterministic, for replay and tests."""

    busy = False

    def __init__(self, settings: TrainingSettings):
        self.settings = settings
        self._model: AzimuthModel | None = None

    def submit(self, data: 'TrainingWindow', version: int) -> bool:
        self._model = train_model(training_data(data), self.settings, version)
        return True

    def take_newer(self, version: int) -> AzimuthModel | None:
        if self._model is not None and self._model.version > version:
            return self._model
        return None

    def close(self) -> None:
        """Nothing runs in the background."""


class ModelSlot:
    """Hands a trained model from the trainer's thread to the filter thread (lock + version)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._model: AzimuthModel | None = None

    def put(self, model: AzimuthModel) -> None:
        with self._lock:
            if self._model is None or model.version > self._model.version:
                self._model = model

    def take_newer(self, version: int) -> AzimuthModel | None:
        with self._lock:
            if self._model is not None and self._model.version > version:
                return self._model
            return None


class BackgroundTrainer:
    """
    Trains on snapshots in one worker process.

    The filter waits neither for the training nor for the interpreter lock while PCI fits (a
    trainer thread made callbacks wait for it).

    The worker is spawned ('spawn': the node has DDS threads, so never fork; the main module
    must be safe to import) at the first job, runs on idle CPU time only and calls
    ``train_model``; a thread of this process sends it the job and puts the model it sends back
    into ``slot``. ``submit`` drops a job while the previous one is still training. A
    training that raises is logged and the worker goes on; if the worker dies, that is logged
    once and no more jobs are taken (the engine keeps the model it has, or the KF). ``close``
    stops the worker (terminated mid-job) and joins it and the thread.
    """

    def __init__(self, settings: TrainingSettings):
        self.settings = settings
        self.slot = ModelSlot()
        self._context = multiprocessing.get_context('spawn')
        self._connection: Connection | None = None  # this process's end of the pipe
        self._process: BaseProcess | None = None
        self._process_lock = threading.Lock()  # the worker's start and stop
        self._stopping = False
        self._dead = False
        self._wake = threading.Event()
        self._job: tuple[TrainingWindow, int] | None = None
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name='pci-trainer', daemon=True)
        self._thread.start()

    def submit(self, data: 'TrainingWindow', version: int) -> bool:
        with self._lock:
            if self._job is not None or self._dead:
                return False
            self._job = (data, version)
        self._wake.set()
        return True

    @property
    def busy(self) -> bool:
        with self._lock:
            return self._job is not None

    def take_newer(self, version: int) -> AzimuthModel | None:
        """The latest model the worker sent back, if newer than ``version``."""
        return self.slot.take_newer(version)

    def _start_worker(self) -> Connection | None:
        """Spawn the worker if it is not running yet; its pipe, or None when closing."""
        with self._process_lock:
            if self._stopping:
                return None
            if self._process is None or self._connection is None:
                self._connection, worker_end = self._context.Pipe()
                self._process = self._context.Process(
                    target=_train_in_worker, args=(worker_end, self.settings),
                    name='pci-trainer', daemon=True)
                self._process.start()
                worker_end.close()
            return self._connection

    def _run(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            with self._lock:
                job = self._job
            if self._stopping:
                return
            if job is None:
                continue
            try:
                arrays = training_data(job[0])
            except Exception:  # noqa: B902 - a window that cannot be built is one failed job
                _LOG.error('PCI training of model %d failed:\n%s', job[1], traceback.format_exc())
                with self._lock:
                    self._job = None
                continue
            try:
                connection = self._start_worker()
                if connection is None:
                    continue
                connection.send((arrays, job[1]))
                kind, result = connection.recv()
            except (EOFError, OSError) as error:
                with self._lock:
                    self._dead, self._job = True, None
                if not self._stopping:
                    _LOG.error('PCI trainer process died (%s): no more PCI training',
                               error or type(error).__name__)
                return
            if kind == 'model':
                self.slot.put(result)
            else:
                _LOG.error('PCI training of model %d failed:\n%s', job[1], result)
            with self._lock:
                self._job = None

    def close(self) -> None:
        with self._process_lock:
            self._stopping = True
            process = self._process
        if process is not None:
            process.terminate()
            process.join()
        self._wake.set()
        self._thread.join()
        if self._connection is not None:
            self._connection.close()
        with self._lock:
            self._job = None


def _train_in_worker(connection: Connection, settings: TrainingSettings) -> None:
    """The worker process: train each job received, send back the model or the traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C reaches the node, which closes us
    _yield_cpu_to_the_filter()
    while True:
        try:
            data, version = connection.recv()
        except EOFError:
            return
        reply: tuple[str, AzimuthModel | str]
        try:
            reply = ('model', train_model(data, settings, version))
        except Exception:  # noqa: B902 - a failed training must not stop the worker
            reply = ('failed', traceback.format_exc())
        try:
            connection.send(reply)
        except OSError:
            return  # the trainer is gone


def _yield_cpu_to_the_filter() -> None:
    """
    Run the worker only on otherwise idle CPU time (Linux SCHED_IDLE).

    With normal priority (or nice 19) a woken filter callback still waited for a CPU behind the
    fitting worker on 2 busy cores (wake-up lateness p99 4-8 ms against 2 ms idle, measured);
    SCHED_IDLE gave the idle figure. On a machine with no idle time, training waits.
    """
    if hasattr(os, 'SCHED_IDLE'):  # Linux; elsewhere the worker keeps the normal priority
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
