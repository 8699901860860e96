"""
The PCI component of the engine (paper section 4): training pairs, models, outage correction.

Training pairs are made at the GPS epochs, models come from a trainer, and in outages they
correct the azimuth of mechanization II (eq. 13).

The engine calls a few methods and never branches on the method: ``NoPci`` (methods kf and dr)
does nothing, ``KfPci`` (method kfpci) does the work. The formulations, the safety gate and the
trainers are in ``core.training``; here are the epochs, the targets and the correctors.

An epoch runs from one GPS velocity to the next: the gyro rate, the odometer speed and
acceleration are integrated over it (``gyro_step``) and the KF's azimuth corrections in it are
summed (``on_feedback``). At the velocity (``close_gnss_epoch``) one training epoch is made:

- ``paper``: input the KF azimuth error estimate dA_KF, target dA_R = A_mech - dA_KF - A_GPS
  (eqs. 11-12), at every moving epoch;
- ``paper_feed_forward``: the same with the feed-forward reading of the filter: A_mech is a
  mechanization of the raw gyro that is never corrected, dA_KF = A_mech - A_KF- the KF's
  predicted error of it, so that dA_R = A_KF- - A_GPS. The closed-loop filter is that
  feed-forward filter linearized at its best estimate, with the estimated errors applied at once
  instead of carried, so dA_KF is kept here as the sum of what mechanization I was corrected by:
  every azimuth correction, and the bias estimate times the time (the raw gyro integrated while
  the heading is held at a stop);
- ``rate``: input the mean compensated rate of the epoch, target the azimuth error the
  mechanization made in it against the GPS course, (A_mech- - A_GPS)_k - (A_KF+ - A_GPS)_(k-1),
  as a rate, at gated moving epochs only, never across a segment break (an outage, a heading
  re-initialization, a gated or slow epoch);
- ``physical``: inputs the mean compensated rate, odometer acceleration and speed of the epoch
  and the time since start; for the smoother, every epoch of the segment (slow and gated ones
  without a course): its duration, heading time, turn, and the error against the GPS course of
  the heading H the mechanization integrated without the KF's corrections (and without the
  model's), H_k = H_(k-1) + (A_mech-_k - A_KF+_(k-1)) + the corrections inside the epoch.
"""

from collections import deque
import logging
import math
from pathlib import Path
from typing import Any, Protocol

from riss_kfpci.core import training
from riss_kfpci.core.config import EngineConfig, PciInput
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.earth import EARTH_RATE_RADPS
from riss_kfpci.core.frames import azimuth_from_velocity, wrap_pi, wrap_two_pi
from riss_kfpci.core.riss import RissState
from riss_kfpci.core.samples import GnssVelocity

_LOG = logging.getLogger(__name__)

MAX_DECISIONS = 1000  # the gate decisions kept (one per training, every pci_train_interval_s)


class PciComponent(Protocol):
    """What the engine asks of the PCI part (see the module docstring)."""

    applied_correction_rad: float  # the correction of mechanization II in this outage

    def reconfigure(self, config: EngineConfig) -> None: ...
    def reset(self) -> None: ...
    def gyro_step(self, raw_radps: float, compensated_radps: float, dt_s: float,
                  speed_mps: float, accel_mps2: float, stationary: bool) -> None: ...
    def on_feedback(self, azimuth_rad: float) -> None: ...
    def turn(self, rotation_rad: float, time_s: float) -> None: ...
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
    def gate(self) -> tuple[tuple[str, Any], ...]: ...
    def decisions(self) -> list[dict[str, Any]]: ...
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

    def gyro_step(self, raw_radps: float, compensated_radps: float, dt_s: float,
                  speed_mps: float, accel_mps2: float, stationary: bool) -> None:
        """No epochs."""

    def on_feedback(self, azimuth_rad: float) -> None:
        """No epochs."""

    def turn(self, rotation_rad: float, time_s: float) -> None:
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

    def gate(self) -> tuple[tuple[str, Any], ...]:
        """No gate."""
        return ()

    def decisions(self) -> list[dict[str, Any]]:
        """No models."""
        return []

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
        self._kind = self.settings.input_kind
        self._trainer = trainer
        self._model_version = 0  # never reset: a model trained before a reset stays older
        # The models installed (the last MAX_DECISIONS), with the gate's decision on each.
        self._decisions: deque[dict[str, Any]] = deque(maxlen=MAX_DECISIONS)
        self._n_installed = 0
        self._n_used = 0
        self.reset()

    def reconfigure(self, config: EngineConfig) -> None:
        """Take new parameters that are not the training's (those need a new component)."""
        self.config = config

    def reset(self) -> None:
        """Forget the training data, the model and the epoch (the trainer stays)."""
        self._buffer = training.TrainingBuffer(self.settings.buffer_epochs)
        self._model: training.AzimuthModel | None = None
        self._last_training_ns: int | None = None
        self._elapsed_s = 0.0  # gyro time since the start (the slow thermal input)
        self._epoch_rate_integral = 0.0  # sum of compensated rate * dt over the epoch
        self._epoch_time_s = 0.0
        self._epoch_heading_time_s = 0.0  # the part of it with the heading integrated
        self._epoch_speed_integral = 0.0
        self._epoch_accel_integral = 0.0
        self._epoch_correction_rad = 0.0  # the KF's azimuth corrections in the epoch
        self._outage_corrector: training.AzimuthCorrector | None = None
        self.applied_correction_rad = 0.0
        self._gps_heading_residual_rad: float | None = None  # A_KF+ - A_GPS, last epoch
        self._gnss_corrector: training.AzimuthCorrector | None = None  # with GPS
        self._gnss_correction_rad = 0.0  # its correction in the current epoch
        self._feed_forward_error_rad = 0.0  # dA_KF of the free mechanization (feed-forward)
        self._earth_rate_radps = 0.0  # vertical Earth rate at the last GPS epoch
        self._azimuth_after_rad: float | None = None  # A_KF+ of the last epoch (physical)
        self._free_heading_rad = 0.0  # H: the heading without corrections (physical)
        self._course_residual_rad = 0.0  # the last H - A_GPS (its unwrapping)

    # ------------------------------------------------------------------------------ epochs

    def gyro_step(self, raw_radps: float, compensated_radps: float, dt_s: float,
                  speed_mps: float, accel_mps2: float, stationary: bool) -> None:
        """
        Integrate the rate, speed and acceleration over the epoch; dA_KF of the free gyro.

        Mechanization I turns by the compensated rate, or not at all at a stop; the free
        mechanization by the raw rate (less the vertical Earth rate).
        """
        self._epoch_rate_integral += compensated_radps * dt_s
        self._epoch_time_s += dt_s
        self._epoch_speed_integral += speed_mps * dt_s
        self._epoch_accel_integral += accel_mps2 * dt_s
        self._elapsed_s += dt_s
        if stationary:
            self._feed_forward_error_rad -= (raw_radps - self._earth_rate_radps) * dt_s
        else:
            self._epoch_heading_time_s += dt_s
            self._feed_forward_error_rad -= (raw_radps - compensated_radps) * dt_s

    def on_feedback(self, azimuth_rad: float) -> None:
        """Count an azimuth correction of the KF into the epoch (and into dA_KF)."""
        self._epoch_correction_rad += azimuth_rad
        self._feed_forward_error_rad += azimuth_rad

    def turn(self, rotation_rad: float, time_s: float) -> None:
        """
        Mechanization I turned by a rotation a stop held back (``time_s`` of samples, z up).

        Those samples were taken as held at ``gyro_step``: now they count as integrated.
        """
        self._feed_forward_error_rad += rotation_rad
        self._epoch_heading_time_s = min(self._epoch_heading_time_s + time_s,
                                         self._epoch_time_s)

    def _reset_epoch(self) -> None:
        self._epoch_rate_integral = 0.0
        self._epoch_time_s = 0.0
        self._epoch_heading_time_s = 0.0
        self._epoch_speed_integral = 0.0
        self._epoch_accel_integral = 0.0
        self._epoch_correction_rad = 0.0

    def _epoch_inputs(self) -> tuple[float, ...]:
        """The PCI inputs of the current epoch (its means; dA_KF as it is now)."""
        time_s = self._epoch_time_s
        if self._kind is PciInput.PHYSICAL:
            return (self._epoch_rate_integral / time_s, self._epoch_accel_integral / time_s,
                    self._epoch_speed_integral / time_s, self._elapsed_s)
        if self._kind is PciInput.PAPER_FEED_FORWARD:
            return (self._feed_forward_error_rad,)
        return (self._epoch_rate_integral / time_s,)

    def correct_with_gnss(self, nav: RissState, outage_active: bool) -> RissState:
        """With GPS, a usable rate or physical model corrects mechanization I for the epoch."""
        self._gnss_correction_rad = 0.0
        self._earth_rate_radps = EARTH_RATE_RADPS * math.sin(nav.lat_rad)
        if self._gnss_corrector is None or outage_active or self._epoch_time_s <= 0.0:
            return nav
        error = self._gnss_corrector.epoch_error(self._epoch_inputs(), self._epoch_time_s)
        self._gnss_correction_rad = error
        return nav._replace(azimuth_rad=wrap_two_pi(nav.azimuth_rad - error))

    def close_gnss_epoch(self, velocity: GnssVelocity, gnss_speed_mps: float, accepted: bool,
                         mech_azimuth_rad: float, azimuth_estimate_rad: float,
                         azimuth_after_rad: float, gyro_bias_radps: float) -> None:
        """
        Close the epoch at a GPS velocity: one training epoch (section 4).

        ``rate`` and ``physical`` take the course only when the velocity passed the gate (its
        course is the reference).

        :param mech_azimuth_rad: mechanization I's azimuth before the velocity update.
        :param azimuth_estimate_rad: the update's azimuth error estimate (0 when gated).
        :param azimuth_after_rad: mechanization I's azimuth after the update.
        """
        paper = self._kind in training.PAPER_KINDS
        usable = ((accepted or paper)
                  and gnss_speed_mps >= self.config.heading_init_min_speed_mps)
        gps_azimuth = (azimuth_from_velocity(velocity.v_east_mps, velocity.v_north_mps)
                       if usable else math.nan)  # eq. (11)
        if self._epoch_time_s > 0.0:
            if self._kind is PciInput.PHYSICAL:
                self._add_physical_epoch(velocity, gnss_speed_mps, gps_azimuth,
                                         mech_azimuth_rad, azimuth_estimate_rad,
                                         azimuth_after_rad, gyro_bias_radps)
            elif usable:
                self._add_epoch(gnss_speed_mps, gps_azimuth, mech_azimuth_rad,
                                azimuth_estimate_rad, gyro_bias_radps)
        if usable:
            self._gps_heading_residual_rad = wrap_pi(azimuth_after_rad - gps_azimuth)
        elif self._kind is not PciInput.PHYSICAL:
            self._break()
        self._reset_epoch()
        self._take_trained_model(velocity.stamp_ns)
        self._schedule_training(velocity.stamp_ns)

    def _add_epoch(self, gnss_speed_mps: float, gps_azimuth: float, mech_azimuth_rad: float,
                   azimuth_estimate_rad: float, gyro_bias_radps: float) -> None:
        """A training epoch of ``paper``, ``paper_feed_forward`` or ``rate``."""
        kind = self._kind
        if kind is PciInput.PAPER:
            residual = wrap_pi(mech_azimuth_rad - azimuth_estimate_rad - gps_azimuth)  # (12)
            self._buffer.add(training.Epoch(
                (azimuth_estimate_rad,), residual, self._epoch_correction_rad, gnss_speed_mps,
                gyro_bias_radps))
        elif kind is PciInput.PAPER_FEED_FORWARD:
            # dA_KF predicted (before this update's correction); A_mech - dA_KF = A_KF-.
            predicted = self._feed_forward_error_rad - azimuth_estimate_rad
            self._buffer.add(training.Epoch(
                (predicted,), wrap_pi(mech_azimuth_rad - gps_azimuth), self._epoch_correction_rad,
                gnss_speed_mps, gyro_bias_radps))
        elif self._gps_heading_residual_rad is not None:
            # The azimuth error the mechanization made in this epoch, against the GPS
            # course: (A_mech- - A_GPS)_k - (A_KF+ - A_GPS)_(k-1), as a rate (rad/s).
            made = (wrap_pi(wrap_pi(mech_azimuth_rad - gps_azimuth)
                            - self._gps_heading_residual_rad) + self._gnss_correction_rad)
            self._buffer.add(training.Epoch(
                self._epoch_inputs(), made / self._epoch_time_s,
                self._epoch_correction_rad + self._gnss_correction_rad, gnss_speed_mps,
                gyro_bias_radps))

    def _add_physical_epoch(self, velocity: GnssVelocity, gnss_speed_mps: float,
                            gps_azimuth: float, mech_azimuth_rad: float,
                            azimuth_estimate_rad: float, azimuth_after_rad: float,
                            gyro_bias_radps: float) -> None:
        """A training epoch of ``physical``: the uncorrected heading's error for the smoother."""
        # The corrections inside the epoch before this velocity's update, and the model's.
        corrections = (self._epoch_correction_rad - azimuth_estimate_rad
                       + self._gnss_correction_rad)
        if self._azimuth_after_rad is None:  # the segment starts
            self._free_heading_rad = mech_azimuth_rad + corrections
            self._course_residual_rad = 0.0
        else:
            self._free_heading_rad += (wrap_pi(mech_azimuth_rad - self._azimuth_after_rad)
                                       + corrections)
        self._azimuth_after_rad = azimuth_after_rad
        residual = math.nan
        if not math.isnan(gps_azimuth):
            residual = self._course_residual_rad + wrap_pi(
                self._free_heading_rad - gps_azimuth - self._course_residual_rad)
            self._course_residual_rad = residual
        config = self.config
        velocity_std = velocity.std_mps
        if math.isnan(velocity_std):
            velocity_std = config.gnss_velocity_std_default_mps
        self._buffer.add(training.Epoch(
            self._epoch_inputs(), math.nan, self._epoch_correction_rad + self._gnss_correction_rad,
            gnss_speed_mps, gyro_bias_radps, self._epoch_time_s, self._epoch_heading_time_s,
            self._epoch_rate_integral, residual,
            max(velocity_std, config.gnss_velocity_std_floor_mps)))

    def _break(self) -> None:
        """The next training epoch does not follow the last one (no error increment across)."""
        self._buffer.break_segment()
        self._gps_heading_residual_rad = None
        self._azimuth_after_rad = None

    def break_segment(self) -> None:
        """The heading was (re-)initialized: a new segment, and a new free mechanization."""
        self._break()
        self._feed_forward_error_rad = 0.0

    # ----------------------------------------------------------------------------- outages

    def start_outage(self) -> None:
        """Mechanization II starts: a usable model corrects it from now on."""
        self.applied_correction_rad = 0.0
        self._reset_epoch()
        self._break()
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
        total = corrector.epoch(self._epoch_inputs(), self._epoch_time_s)
        step = total - self.applied_correction_rad
        self.applied_correction_rad = total
        self._reset_epoch()
        return step

    def end_outage(self) -> None:
        """
        GPS is back: mechanization II and its correction end, and so does the outage's epoch.

        Without a usable model nothing closed 1 s epochs in the outage; kept, the first training
        epoch after it would span the outage, its error made the residual bias times its length
        (1-3.5 deg against 0.05 deg rms after 120 s outages: README).
        """
        self._reset_epoch()
        self._outage_corrector = None
        self.applied_correction_rad = 0.0

    # ------------------------------------------------------------------------------ models

    def _new_corrector(self, model: training.AzimuthModel) -> training.AzimuthCorrector:
        """A corrector for ``model`` that starts from the current segment's input history."""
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
        self._trainer.submit(self._buffer.snapshot(), self._model_version)
        self._take_trained_model(stamp_ns)

    def _take_trained_model(self, stamp_ns: int) -> None:
        current = self._model.version if self._model is not None else 0
        model = self._trainer.take_newer(current)
        if model is not None:
            self._install(model, stamp_ns)

    def _install(self, model: training.AzimuthModel, stamp_ns: int | None) -> None:
        self._model = model
        if model.usable and self._kind in (PciInput.RATE, PciInput.PHYSICAL):
            self._gnss_corrector = self._new_corrector(model)
        else:
            self._gnss_corrector = None
        shadows = model.shadows
        self._n_installed += 1
        self._n_used += model.usable
        self._decisions.append({
            'version': model.version, 'stamp_ns': stamp_ns, 'input': model.input_kind.value,
            'epochs': model.n_epochs, 'cascades': model.n_cascades, 'usable': model.usable,
            'score': model.score, 'gain': model.gain, 'reason': model.reason,
            'shadows': shadows.n_shadows if shadows else 0,
            'shadow_mean_max_without_m': shadows.mean_max_without_m if shadows else math.nan,
            'shadow_mean_max_with_m': shadows.mean_max_with_m if shadows else math.nan,
            'shadow_ratio_p90': shadows.ratio_p90 if shadows else math.nan,
            'shadow_worst_ratio': shadows.worst_ratio if shadows else math.nan})
        _LOG.info('PCI model %d: %s', model.version, model.reason)

    def save_model(self, path: str | Path) -> None:
        """Save the current model (ValueError if none was trained; OSError on I/O)."""
        if self._model is None or self._model.pci_model is None:
            raise ValueError('no PCI model has been trained yet')
        training.save_model(self._model, path)

    def load_model(self, path: str | Path) -> None:
        """Load a saved model and use it from the next outage on (ValueError, OSError)."""
        model = training.load_model(path, self._model_version + 1)
        if model.input_kind is not self._kind:
            raise ValueError(f'{path}: a {model.input_kind.value} model, the engine uses '
                             f'pci_input {self._kind.value}')
        self._model_version += 1
        self._install(model, None)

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

    def gate(self) -> tuple[tuple[str, Any], ...]:
        """The gate's decisions so far and the latest model's held-out shadows (diagnostics)."""
        decisions = self._decisions
        latest = decisions[-1] if decisions else {}
        return (('pci_input', self._kind.value),
                ('pci_models_trained', self._n_installed),
                ('pci_models_used', self._n_used),
                ('pci_usable', bool(latest.get('usable', False))),
                ('pci_gain', latest.get('gain', math.nan)),
                ('pci_held_out_shadows', latest.get('shadows', 0)),
                ('pci_held_out_mean_max_kf_m', latest.get('shadow_mean_max_without_m', math.nan)),
                ('pci_held_out_mean_max_kfpci_m', latest.get('shadow_mean_max_with_m',
                                                             math.nan)),
                ('pci_held_out_ratio_p90', latest.get('shadow_ratio_p90', math.nan)),
                ('pci_held_out_worst_ratio', latest.get('shadow_worst_ratio', math.nan)))

    def decisions(self) -> list[dict[str, Any]]:
        """The models installed (the last MAX_DECISIONS), with the gate's decision on each."""
        return list(self._decisions)

    def close(self) -> None:
        """Stop the trainer (a worker process is joined)."""
        self._trainer.close()
