"""
The PCI component of the engine (paper section 4): training pairs, models, outage correction.

Training pairs are made at the GPS epochs, models come from a trainer, and in outages they
correct the azimuth of mechanization II (eq. 13).

The engine calls a few methods and never branches on the method: ``NoPci`` (methods kf and dr)
does nothing, ``KfPci`` (method kfpci) does the work. The formulations, the safety gate and the
trainers are in ``core.training``; here are the epochs, the targets and the correctors.

An epoch runs from one GPS velocity to the next: the compensated gyro rate is integrated over it
(``gyro_step``) and the KF's azimuth corrections in it are summed (``on_feedback``). At the
velocity (``close_gnss_epoch``) one training pair is made:

- ``paper``: input the KF azimuth error estimate dA_KF, target dA_R = A_mech - dA_KF - A_GPS
  (eqs. 11-12), at every moving epoch;
- ``rate``: input the mean compensated rate of the epoch, target the azimuth error the
  mechanization made in it against the GPS course, (A_mech- - A_GPS)_k - (A_KF+ - A_GPS)_(k-1),
  as a rate, at gated moving epochs only, never across a segment break (an outage, a heading
  re-initialization, a gated or slow epoch).
"""

import logging
import math
from pathlib import Path
from typing import Protocol

from riss_kfpci.core import training
from riss_kfpci.core.config import EngineConfig, PciInput
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.frames import azimuth_from_velocity, wrap_pi, wrap_two_pi
from riss_kfpci.core.riss import RissState
from riss_kfpci.core.samples import GnssVelocity

_LOG = logging.getLogger(__name__)


class PciComponent(Protocol):
    """What the engine asks of the PCI part (see the module docstring)."""

    applied_correction_rad: float  # the correction of mechanization II in this outage

    def reconfigure(self, config: EngineConfig) -> None: ...
    def reset(self) -> None: ...
    def gyro_step(self, compensated_radps: float, dt_s: float) -> None: ...
    def on_feedback(self, azimuth_rad: float) -> None: ...
    def correct_with_gnss(self, nav: RissState, outage_active: bool) -> RissState: ...
    def close_gnss_epoch(self, velocity: GnssVelocity, gnss_speed_mps: float, accepted: bool,
                         mech_azimuth_rad: float, azimuth_estimate_rad: float,
                         azimuth_after_rad: float, gyro_bias_radps: float) -> None: ...
    def break_segment(self) -> None: ...
    def start_outage(self) -> None: ...
    def outage_step(self) -> float | None: ...
    def end_outage(self) -> None: ...
    def state(self) -> str: ...
    def score(self) -> float: ...
    def save_model(self, path: str | Path) -> None: ...
    def load_model(self, path: str | Path) -> None: ...
    def close(self) -> None: ...


class NoPci:
    """The PCI component of the methods without PCI (kf, dr): nothing to do."""

    applied_correction_rad = 0.0

    def reconfigure(self, config: EngineConfig) -> None:
        """No parameters to take."""

    def reset(self) -> None:
        """Nothing to forget."""

    def gyro_step(self, compensated_radps: float, dt_s: float) -> None:
        """No epochs."""

    def on_feedback(self, azimuth_rad: float) -> None:
        """No epochs."""

    def correct_with_gnss(self, nav: RissState, outage_active: bool) -> RissState:
        """No model: the azimuth as it is."""
        return nav

    def close_gnss_epoch(self, velocity: GnssVelocity, gnss_speed_mps: float, accepted: bool,
                         mech_azimuth_rad: float, azimuth_estimate_rad: float,
                         azimuth_after_rad: float, gyro_bias_radps: float) -> None:
        """No training."""

    def break_segment(self) -> None:
        """No training data."""

    def start_outage(self) -> None:
        """No correction."""

    def outage_step(self) -> float | None:
        """No correction."""
        return None

    def end_outage(self) -> None:
        """No correction."""

    def state(self) -> str:
        """Shown in diagnostics."""
        return 'disabled'

    def score(self) -> float:
        """No model, no score."""
        return math.nan

    def save_model(self, path: str | Path) -> None:
        """There is never a model."""
        raise ValueError('no PCI model has been trained yet')

    def load_model(self, path: str | Path) -> None:
        """Models are for method kfpci."""
        raise ValueError('PCI models are used with method kfpci only')

    def close(self) -> None:
        """No trainer."""


class KfPci:
    """
    KF-PCI: training pairs, models from ``trainer``, correctors with GPS and in outages.

    :param trainer: trains models from snapshots of the training window (``InlineTrainer``:
        at once and deterministically; ``BackgroundTrainer``: in a worker process).
    """

    def __init__(self, config: EngineConfig, trainer: training.Trainer):
        self.config = config
        self.settings = training.settings_from_config(config)
        self._trainer = trainer
        self._model_version = 0  # never reset: a model trained before a reset stays older
        self.reset()

    def reconfigure(self, config: EngineConfig) -> None:
        """Take new parameters that are not the training's (those need a new component)."""
        self.config = config

    def reset(self) -> None:
        """Forget the training data, the model and the epoch (the trainer stays)."""
        self._buffer = training.TrainingBuffer(self.settings.buffer_epochs)
        self._model: training.AzimuthModel | None = None
        self._last_training_ns: int | None = None
        self._epoch_rate_integral = 0.0  # sum of compensated rate * dt over the epoch
        self._epoch_time_s = 0.0
        self._epoch_correction_rad = 0.0  # the KF's azimuth corrections in the epoch
        self._outage_corrector: training.AzimuthCorrector | None = None
        self.applied_correction_rad = 0.0
        self._gps_heading_residual_rad: float | None = None  # A_KF+ - A_GPS, last epoch
        self._gnss_corrector: training.AzimuthCorrector | None = None  # rate model with GPS
        self._gnss_correction_rad = 0.0  # its correction in the current epoch

    # ------------------------------------------------------------------------------ epochs

    def gyro_step(self, compensated_radps: float, dt_s: float) -> None:
        """Integrate the compensated rate over the epoch."""
        self._epoch_rate_integral += compensated_radps * dt_s
        self._epoch_time_s += dt_s

    def on_feedback(self, azimuth_rad: float) -> None:
        """Count an azimuth correction of the KF into the epoch."""
        self._epoch_correction_rad += azimuth_rad

    def _reset_epoch(self) -> None:
        self._epoch_rate_integral = 0.0
        self._epoch_time_s = 0.0
        self._epoch_correction_rad = 0.0

    def correct_with_gnss(self, nav: RissState, outage_active: bool) -> RissState:
        """With GPS, a usable rate model corrects mechanization I's azimuth for the epoch."""
        self._gnss_correction_rad = 0.0
        if self._gnss_corrector is None or outage_active or self._epoch_time_s <= 0.0:
            return nav
        error = self._gnss_corrector.epoch_error(
            self._epoch_rate_integral / self._epoch_time_s, self._epoch_time_s)
        self._gnss_correction_rad = error
        return nav._replace(azimuth_rad=wrap_two_pi(nav.azimuth_rad - error))

    def close_gnss_epoch(self, velocity: GnssVelocity, gnss_speed_mps: float, accepted: bool,
                         mech_azimuth_rad: float, azimuth_estimate_rad: float,
                         azimuth_after_rad: float, gyro_bias_radps: float) -> None:
        """
        Close the epoch at a GPS velocity: one training pair while moving (section 4).

        For ``rate`` only when the velocity passed the gate (its course is the reference).

        :param mech_azimuth_rad: mechanization I's azimuth before the velocity update.
        :param azimuth_estimate_rad: the update's azimuth error estimate (0 when gated).
        :param azimuth_after_rad: mechanization I's azimuth after the update.
        """
        paper = self.settings.input_kind is PciInput.PAPER
        usable = ((accepted or paper)
                  and gnss_speed_mps >= self.config.heading_init_min_speed_mps)
        gps_azimuth = (azimuth_from_velocity(velocity.v_east_mps, velocity.v_north_mps)
                       if usable else math.nan)  # eq. (11)
        if self._epoch_time_s > 0.0 and usable:
            if paper:
                residual = wrap_pi(mech_azimuth_rad - azimuth_estimate_rad
                                   - gps_azimuth)  # eq. (12)
                self._buffer.add(azimuth_estimate_rad, residual, self._epoch_correction_rad,
                                 gnss_speed_mps, gyro_bias_radps)
            elif self._gps_heading_residual_rad is not None:
                # The azimuth error the mechanization made in this epoch, against the GPS
                # course: (A_mech- - A_GPS)_k - (A_KF+ - A_GPS)_(k-1), as a rate (rad/s).
                mean_rate = self._epoch_rate_integral / self._epoch_time_s
                made = (wrap_pi(wrap_pi(mech_azimuth_rad - gps_azimuth)
                                - self._gps_heading_residual_rad) + self._gnss_correction_rad)
                self._buffer.add(mean_rate, made / self._epoch_time_s,
                                 self._epoch_correction_rad + self._gnss_correction_rad,
                                 gnss_speed_mps, gyro_bias_radps)
        if usable:
            self._gps_heading_residual_rad = wrap_pi(azimuth_after_rad - gps_azimuth)
        else:
            self.break_segment()
        self._reset_epoch()
        self._take_trained_model()
        self._schedule_training(velocity.stamp_ns)

    def break_segment(self) -> None:
        """The next training epoch does not follow the last one (no error increment across)."""
        self._buffer.break_segment()
        self._gps_heading_residual_rad = None

    # ----------------------------------------------------------------------------- outages

    def start_outage(self) -> None:
        """Mechanization II starts: a usable model corrects it from now on."""
        self.applied_correction_rad = 0.0
        self._reset_epoch()
        self.break_segment()
        model = self._model
        if model is not None and model.usable:
            self._outage_corrector = self._new_corrector(model)
            _LOG.info('outage: PCI correction active (%s)', model.reason)

    def outage_step(self) -> float | None:
        """
        At the end of each 1 s outage epoch, the azimuth step off mechanization II (eq. 13).

        None between epochs or without a usable model.
        """
        corrector = self._outage_corrector
        if corrector is None or self._epoch_time_s < 1.0:
            return None
        total = corrector.epoch(self._epoch_rate_integral / self._epoch_time_s,
                                self._epoch_time_s)
        step = total - self.applied_correction_rad
        self.applied_correction_rad = total
        self._reset_epoch()
        return step

    def end_outage(self) -> None:
        """GPS is back: mechanization II and its correction end."""
        self._outage_corrector = None
        self.applied_correction_rad = 0.0

    # ------------------------------------------------------------------------------ models

    def _new_corrector(self, model: training.AzimuthModel) -> training.AzimuthCorrector:
        """A corrector for ``model`` that starts from the current segment's rate history."""
        history = self._buffer.recent_inputs(model.fitted.memory_length)
        return training.AzimuthCorrector(model, history, self.settings)

    def _schedule_training(self, stamp_ns: int) -> None:
        interval_ns = self.config.pci_train_interval_s * NS_PER_S
        if (self._last_training_ns is not None
                and stamp_ns - self._last_training_ns < interval_ns):
            return
        if len(self._buffer) < self.settings.min_epochs or self._trainer.busy:
            return
        self._last_training_ns = stamp_ns
        self._model_version += 1
        self._trainer.submit(self._buffer.arrays(), self._model_version)
        self._take_trained_model()

    def _take_trained_model(self) -> None:
        current = self._model.version if self._model is not None else 0
        model = self._trainer.take_newer(current)
        if model is not None:
            self._install(model)

    def _install(self, model: training.AzimuthModel) -> None:
        self._model = model
        if model.usable and model.input_kind is PciInput.RATE:
            self._gnss_corrector = self._new_corrector(model)
        else:
            self._gnss_corrector = None
        _LOG.info('PCI model %d: %s', model.version, model.reason)

    def save_model(self, path: str | Path) -> None:
        """Save the current model (ValueError if none was trained; OSError on I/O)."""
        if self._model is None or self._model.pci_model is None:
            raise ValueError('no PCI model has been trained yet')
        training.save_model(self._model, path)

    def load_model(self, path: str | Path) -> None:
        """Load a saved model and use it from the next outage on (ValueError, OSError)."""
        self._model_version += 1
        self._install(training.load_model(path, self._model_version))

    def state(self) -> str:
        """Shown in diagnostics: collecting, ready, not used (with the gate's reason), ..."""
        model = self._model
        if self._outage_corrector is not None:
            return 'correcting'
        if model is None:
            return f'collecting ({len(self._buffer)} epochs)'
        return ('ready: ' if model.usable else 'not used: ') + model.reason

    def score(self) -> float:
        """The held-out score of the latest model (NaN before the first)."""
        return self._model.score if self._model is not None else math.nan

    def close(self) -> None:
        """Stop the trainer (a worker process is joined)."""
        self._trainer.close()
