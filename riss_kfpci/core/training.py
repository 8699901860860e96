"""
PCI azimuth-error models for KF-PCI (paper section 4).

Training data, training, the safety gate, the outage corrector, and the trainers (inline, and
in a background worker process with a model slot).

Two formulations (``PciInput``):

``paper`` (eqs. 11-13): one training pair per GPS epoch while the car moves, input the KF azimuth
error estimate dA_KF, target dA_R = A_mech - dA_KF - A_GPS. With closed-loop feedback the KF's
*predicted* dA is identically zero (the error is reset after every update), so the input used is
the update's estimate; during an outage the KF only predicts, dA_KF = 0, and the model gives a
constant dA_R: A_corr = A_mech - dA_R (eq. 13). Kept as printed; its score is reported, it is
not gated.

``rate`` (the project's): input the compensated gyro rate averaged over the epoch (the physics of
MEMS scale-factor and rate-nonlinearity errors, with PCI's memory as the rate history), target
the azimuth error the mechanization made in that epoch, measured against the GPS course:
(A_mech- - A_GPS)_k - (A_KF+ - A_GPS)_(k-1) (the KF's own per-epoch corrections spread a turn's
error over many epochs and into the bias). A model is used only when it reduced the cross-track
error of shadow outages (bias-frozen copies of the filter) on held-out recent GPS data; it then
corrects the azimuth of both mechanizations every epoch, so the KF's bias estimate is not
polluted by the rate-dependent error it cannot model, and the target adds the correction back
(the model always learns the whole rate-dependent error). Corrections are bounded per epoch
(a fraction of the turn) and per outage.
"""

from collections import deque
from dataclasses import dataclass, replace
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
from typing import Protocol

import numpy as np

from riss_kfpci.core import pci
from riss_kfpci.core.config import EngineConfig, PciInput

_LOG = logging.getLogger(__name__)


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
    max_rate_error_fraction: float
    max_total_correction_rad: float
    seed: int


SHADOW_SPACING_EPOCHS = 10  # held-out shadow outages start this many epochs apart
MIN_HELD_OUT_EPOCHS = 10    # fewer held-out epochs cannot say whether a model helps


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

    @property
    def n_cascades(self) -> int:
        return 0 if self.pci_model is None else self.pci_model.n_cascades

    @property
    def fitted(self) -> pci.PciModel:
        """The PCI model; ValueError when the training gave none."""
        if self.pci_model is None:
            raise ValueError(f'model {self.version} has no PCI model: {self.reason}')
        return self.pci_model


class TrainingBuffer:
    """
    A bounded window of 1 Hz-ish training epochs.

    Each epoch: input, target (``rate``: the azimuth error rate, rad/s; ``paper``: dA_R, rad),
    the KF's azimuth correction in the epoch (rad), GPS speed (m/s), the KF gyro bias estimate
    (rad/s), segment id. Shadow outages take epochs as 1 s long.
    """

    def __init__(self, max_epochs: int):
        self._epochs: deque[tuple[float, float, float, float, float, int]] = deque(
            maxlen=max_epochs)
        self._segment = 0

    def __len__(self) -> int:
        return len(self._epochs)

    def add(self, input_value: float, target: float, kf_correction_rad: float,
            speed_mps: float, gyro_bias_radps: float) -> None:
        self._epochs.append((input_value, target, kf_correction_rad, speed_mps,
                             gyro_bias_radps, self._segment))

    def break_segment(self) -> None:
        """The next epoch does not follow the previous one (an outage or a gap)."""
        self._segment += 1

    def arrays(self) -> 'TrainingData':
        data = np.array(self._epochs, dtype=float).reshape(-1, 6)
        return TrainingData(*(data[:, column].copy() for column in range(5)))

    def recent_inputs(self, count: int) -> np.ndarray:
        """The last ``count`` inputs of the current segment (the model's history)."""
        out: list[float] = []
        for epoch in reversed(self._epochs):
            if epoch[-1] != self._segment or len(out) >= count:
                break
            out.append(epoch[0])
        return np.array(out[::-1], dtype=float)


@dataclass(frozen=True)
class TrainingData:
    """A snapshot of the training window, one entry per epoch."""

    inputs: np.ndarray
    targets: np.ndarray
    kf_correction_rad: np.ndarray
    speed_mps: np.ndarray
    gyro_bias_radps: np.ndarray

    def __len__(self) -> int:
        return len(self.inputs)

    def tail(self, start: int) -> 'TrainingData':
        return TrainingData(self.inputs[start:], self.targets[start:],
                            self.kf_correction_rad[start:], self.speed_mps[start:],
                            self.gyro_bias_radps[start:])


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
        max_rate_error_fraction=config.pci_max_rate_error_fraction,
        max_total_correction_rad=config.pci_max_total_correction_rad,
        seed=config.pci_seed,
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


def shadow_cross_track(data: TrainingData, predicted: np.ndarray,
                       settings: TrainingSettings) -> tuple[np.ndarray, np.ndarray]:
    """
    Cross-track errors of shadow outages without and from the model's correction.

    A shadow outage over epochs [s, s + L) is a copy of the filter without GPS from s on: its
    gyro bias stays at the estimate of epoch s, so its per-epoch azimuth error is the KF's
    correction of that epoch minus the bias the KF learned since s (1 s epochs). The error
    accumulates, and the cross-track error grows as cumsum(speed * azimuth error). L is
    ``shadow_length_epochs``, or all of the data when that is shorter.
    :return: (shadows x L) cross-track error without a model, and the part the model removes.
    """
    length = min(settings.shadow_length_epochs, len(data))
    without, removed = [], []
    for start in range(0, max(len(data) - length, 0) + 1, settings.shadow_spacing_epochs):
        window = slice(start, start + length)
        frozen_bias = data.gyro_bias_radps[start]
        error = data.kf_correction_rad[window] - (data.gyro_bias_radps[window] - frozen_bias)
        speed = data.speed_mps[window]
        without.append(np.cumsum(speed * np.cumsum(error)))
        removed.append(np.cumsum(speed * np.cumsum(predicted[window])))
    return np.array(without).reshape(-1, length), np.array(removed).reshape(-1, length)


def shadow_score(data: TrainingData, predicted: np.ndarray,
                 settings: TrainingSettings) -> tuple[float, float]:
    """
    (score, gain) of a model on the held-out shadow outages; score <= 0: it does not help.

    The gain in [0, 1] scales the correction to minimize the cross-track SSE (least squares on
    the held-out shadows: a model that explains part of the error is trusted for that part).
    score = 1 - SSE(with gain * model) / SSE(without), and 0 unless the scaled model also helps
    in most shadows (median per-shadow reduction > 0).
    """
    without, removed = shadow_cross_track(data, predicted, settings)
    energy = float(np.sum(removed * removed))
    sse_without = float(np.sum(without * without))
    if energy <= 0.0 or sse_without <= 0.0:
        return 0.0, 0.0
    gain = min(max(float(np.sum(without * removed)) / energy, 0.0), 1.0)
    residual = without - gain * removed
    per_shadow_without = np.sum(without * without, axis=1)
    per_shadow_with = np.sum(residual * residual, axis=1)
    helped = per_shadow_with < per_shadow_without
    if gain <= 0.0 or np.mean(helped) <= 0.5:
        return 0.0, 0.0
    return 1.0 - float(np.sum(residual * residual)) / sse_without, gain


def _truncated(model: pci.PciModel, n_cascades: int) -> pci.PciModel:
    return replace(model, kernels=model.kernels[:n_cascades],
                   coefficients=model.coefficients[:n_cascades],
                   u_low=model.u_low[:n_cascades], u_high=model.u_high[:n_cascades])


def rate_error(model: pci.PciModel, rates: np.ndarray, settings: TrainingSettings) -> np.ndarray:
    """
    Azimuth error rate (rad/s) of each epoch predicted from its mean gyro rate.

    Zero at zero rate, bounded.

    The model's output for a car that does not turn is removed: a constant rate error is the gyro
    bias, which the KF estimates; PCI corrects only what depends on the rate (scale factor,
    nonlinearity, their dynamics). The error is at most ``max_rate_error_fraction`` of the rate.
    """
    at_rest = float(model.predict(np.zeros(model.memory_length + 1))[-1])
    limit = settings.max_rate_error_fraction * np.abs(rates)
    return np.clip(model.predict(rates) - at_rest, -limit, limit)


def train_model(data: TrainingData, settings: TrainingSettings, version: int) -> AzimuthModel:
    """
    Fit PCI on the older part of the window, choose the number of cascades on the newer part.

    ``paper`` models are fitted on the whole window and never gated (the paper has no gate);
    their held-out score is still computed and reported.
    """
    n = len(data)
    inputs, targets = data.inputs, data.targets
    rng = np.random.default_rng([settings.seed, version])

    def result(model: pci.PciModel | None, score: float, usable: bool, reason: str,
               gain: float = 1.0) -> AzimuthModel:
        return AzimuthModel(model, settings.input_kind, score, usable, gain, n, version, reason)

    if n < settings.min_epochs:
        return result(None, math.nan, False, f'only {n} epochs')
    split = int(round(n * (1.0 - settings.holdout_fraction)))
    if n - split < MIN_HELD_OUT_EPOCHS:
        return result(None, math.nan, False,
                      f'{n - split} held-out epochs are too few to score a model')
    config = pci_config(settings)
    try:
        if settings.input_kind is PciInput.PAPER:
            model = pci.fit(inputs, targets, config, rng)
            predicted = model.predict(inputs)[split:]
            score, _ = shadow_score(data.tail(split), predicted, settings)
            return result(model, score, model.n_cascades > 0, 'paper: no gate')
        model = pci.fit(inputs[:split], targets[:split], config, rng)
    except pci.PciError as error:
        return result(None, math.nan, False, f'PCI fit failed: {error}')
    best_k, best_score, best_gain = 0, 0.0, 0.0
    for k in range(1, model.n_cascades + 1):
        predicted = rate_error(_truncated(model, k), inputs, settings)[split:]
        score, gain = shadow_score(data.tail(split), predicted, settings)
        if score > best_score:
            best_k, best_score, best_gain = k, score, gain
    if best_k == 0 or best_score < settings.min_score:
        return result(None, best_score, False,
                      f'held-out shadow score {best_score:.3f} < {settings.min_score}')
    return result(_truncated(model, best_k), best_score, True,
                  f'{best_k} of {model.n_cascades} cascades, gain {best_gain:.2f}, '
                  f'held-out score {best_score:.3f}', best_gain)


class AzimuthCorrector:
    """
    A model's azimuth correction, one epoch at a time.

    In an outage (``epoch``), eq. (13): ``paper``: dA_R predicted from dA_KF = 0 (the KF
    prediction in an outage), a level; ``rate``: per-epoch errors predicted from the gyro rate
    history, accumulated. With GPS (``epoch_error``, ``rate`` only): the epoch's error alone.
    """

    def __init__(self, model: AzimuthModel, history: np.ndarray, settings: TrainingSettings):
        self._model = model
        self._settings = settings
        self._pci = model.fitted
        memory = self._pci.memory_length
        self._inputs = deque(history[-memory:].tolist(), maxlen=memory + 1)
        self.total_rad = 0.0

    def epoch_error(self, input_value: float, duration_s: float) -> float:
        """The azimuth error predicted for an epoch of this mean rate (rad, ``rate`` only)."""
        self._inputs.append(input_value)
        error_radps = float(rate_error(self._pci, np.array(self._inputs), self._settings)[-1])
        return self._model.gain * error_radps * duration_s

    def epoch(self, input_value: float, duration_s: float) -> float:
        """Close an outage epoch with its input; return the total correction so far (rad)."""
        settings = self._settings
        model = self._pci
        if self._model.input_kind is PciInput.PAPER:
            zeros = np.zeros(model.memory_length + 1)
            self.total_rad = float(model.predict(zeros)[-1])
        else:
            self.total_rad += self.epoch_error(input_value, duration_s)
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
    except (KeyError, TypeError, json.JSONDecodeError, pci.PciError) as error:
        raise ValueError(f'{path}: not a saved PCI model ({error})') from None


class Trainer(Protocol):
    """Trains models from snapshots of the training window; the engine polls for them."""

    @property
    def busy(self) -> bool:
        """True while a job is training (a new one would be dropped)."""
        ...

    def submit(self, data: 'TrainingData', version: int) -> bool:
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

    def submit(self, data: 'TrainingData', version: int) -> bool:
        self._model = train_model(data, self.settings, version)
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
        self._job: tuple[TrainingData, int] | None = None
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name='pci-trainer', daemon=True)
        self._thread.start()

    def submit(self, data: TrainingData, version: int) -> bool:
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
                connection = self._start_worker()
                if connection is None:
                    continue
                connection.send(job)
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
