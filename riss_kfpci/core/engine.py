"""
The navigation engine: the one stateful orchestrator shared by the node and the offline replay.

Feed it samples in (roughly) stamp order through ``process``; it returns a ``NavSolution`` for
every gyro sample once the position is initialized. Inside: the primary RISS mechanization with
the KF's sensor-error estimates, the 7-state error-state KF (closed-loop feedback and reset),
GPS validity and chi-square gating, stop detection with a zero-angular-rate update and heading
hold, and, during GPS outages, an optional second mechanization (dead reckoning with raw sensors,
or the PCI-corrected azimuth of eq. 13).
"""

from dataclasses import dataclass, field, replace
import logging
import math
from typing import Mapping


from riss_kfpci.core import kalman, riss, training
from riss_kfpci.core.config import EngineConfig, Method, PciInput
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.error_model import IDX, make_error_model
from riss_kfpci.core.frames import azimuth_from_velocity, wrap_pi, wrap_two_pi
from riss_kfpci.core.gnss import GatedFixes
from riss_kfpci.core.inputs import GyroAdmission, InputGate, MAX_EXTRAPOLATION_S
from riss_kfpci.core.measurements import (Measurement, PositionMeasurements,
                                          VelocityMeasurements, ZeroRateMeasurements)
from riss_kfpci.core.problems import Problem, ProblemLog
from riss_kfpci.core.riss_filter import RissKalmanFilter
from riss_kfpci.core.samples import (GnssFix, GnssVelocity, GyroSample, NavMode, NavSolution,
                                     Sample, SpeedSample)
from riss_kfpci.core.stops import StopDetector

_LOG = logging.getLogger(__name__)

GAP_TURN_RATE_RADPS = 0.1      # turn rate assumed possible during a gyro gap
STALE_SPEED_ACCEL_MPS2 = 1.0   # acceleration assumed possible while the odometer is silent


@dataclass(frozen=True)
class EngineStatus:
    """A snapshot for diagnostics."""

    mode: NavMode
    initialized: bool
    heading_initialized: bool
    stamp_ns: int | None
    time_since_gnss_s: float
    distance_since_gnss_m: float
    gyro_bias_radps: float
    odometer_scale: float
    stationary: bool
    counts: Mapping[str, int] = field(default_factory=dict)
    problems: tuple[str, ...] = ()
    pci_state: str = 'disabled'
    pci_score: float = math.nan


class NavigationEngine:
    """
    RISS/GPS integration with a 7-state error-state KF, KF-only or KF-PCI.

    :param config: all tunable parameters (defaults documented in ``EngineConfig``).
    :param method: what drives the solution during outages (``Method``).
    :param background_training: train PCI in a worker process (live use); otherwise train inline
        on a fixed schedule of GPS time, so offline replays are reproducible.
    :param problems: the problem log to report into (default: one of its own).
    """

    def __init__(self, config: EngineConfig | None = None, method: Method = Method.KF,
                 background_training: bool = False, problems: ProblemLog | None = None):
        self.config = config or EngineConfig()
        self.method = method
        self._pci_settings = training.settings_from_config(self.config)
        self._trainer = (training.BackgroundTrainer(self._pci_settings)
                         if method is Method.KFPCI and background_training else None)
        self._model = make_error_model(self.config)
        self._positions = PositionMeasurements(self.config)
        self._velocities = VelocityMeasurements(self.config, self._model)
        self._zero_rates = ZeroRateMeasurements(self.config)
        self.problems = problems if problems is not None else ProblemLog()
        self.reset()

    # ----------------------------------------------------------------------------------- API

    def reset(self) -> None:
        """Forget the navigation state; start over from the next samples (counts are kept)."""
        self._gate = InputGate(self.config, self.problems)
        self._filter = RissKalmanFilter(self.config, self._model)
        self._secondary: riss.RissState | None = None
        self._stops = StopDetector(self.config)
        self._last_gnss_ns: int | None = None
        self._distance_since_gnss_m = 0.0
        self._gated_fixes = GatedFixes(self.config.gnss_reanchor_count)
        self._compensated_rate = 0.0
        self.problems.forget_recent()
        # KF-PCI: training epochs (one per GPS velocity), the model, the outage corrector.
        self._training = (training.TrainingBuffer(self._pci_settings.buffer_epochs)
                          if self.method is Method.KFPCI else None)
        self._azimuth_model: training.AzimuthModel | None = None
        self._model_version = 0
        self._last_training_ns: int | None = None
        self._epoch_rate_sum = 0.0
        self._epoch_time_s = 0.0
        self._epoch_correction_rad = 0.0
        self._corrector: training.AzimuthCorrector | None = None
        self._applied_correction_rad = 0.0
        self._gps_heading_residual_rad: float | None = None  # A_KF+ - A_GPS, last epoch
        self._gnss_corrector: training.AzimuthCorrector | None = None  # rate model with GPS
        self._gnss_correction_rad = 0.0  # its correction in the current epoch

    def process(self, sample: Sample) -> NavSolution | None:
        """Consume one sample; return the solution at gyro samples once initialized."""
        if isinstance(sample, GyroSample):
            return self._on_gyro(sample)
        if isinstance(sample, SpeedSample):
            self._on_speed(sample)
        elif isinstance(sample, GnssFix):
            self._on_fix(sample)
            self._filter.refresh_stds()
        elif isinstance(sample, GnssVelocity):
            self._on_velocity(sample)
            self._filter.refresh_stds()
        else:
            raise TypeError(f'not a sample: {sample!r}')
        return None

    @property
    def mode(self) -> NavMode:
        if self._filter.nav is None or self._gate.stamp_ns is None:
            return NavMode.INITIALIZING
        if self._time_since_gnss_s() <= self.config.gnss_timeout_s:
            return NavMode.GNSS if self._filter.heading_initialized else NavMode.INITIALIZING
        return NavMode.OUTAGE

    def status(self) -> EngineStatus:
        """Diagnostics snapshot."""
        now = self._gate.stamp_ns
        return EngineStatus(
            mode=self.mode,
            initialized=self._filter.nav is not None,
            heading_initialized=self._filter.heading_initialized,
            stamp_ns=now,
            time_since_gnss_s=self._time_since_gnss_s(),
            distance_since_gnss_m=self._distance_since_gnss_m,
            gyro_bias_radps=self._filter.gyro_bias_radps,
            odometer_scale=1.0 + self._filter.odometer_scale_error,
            stationary=self._stops.stationary,
            counts=self.problems.named_counts(),
            problems=tuple(problem.value for problem in self.problems.recent(now)),
            pci_state=self._pci_state(),
            pci_score=self._azimuth_model.score if self._azimuth_model else math.nan,
        )

    @property
    def azimuth_model(self) -> training.AzimuthModel | None:
        """The latest trained PCI azimuth model (usable or not), if any."""
        return self._azimuth_model

    def save_pci_model(self, path) -> None:
        """Save the current PCI model (ValueError if none was trained; OSError on I/O)."""
        model = self._azimuth_model
        if model is None or model.pci_model is None:
            raise ValueError('no PCI model has been trained yet')
        training.save_model(model, path)

    def load_pci_model(self, path) -> None:
        """Load a saved PCI model and use it from the next outage on (ValueError, OSError)."""
        if self._training is None:
            raise ValueError('PCI models are used with method kfpci only')
        self._model_version += 1
        self._install(training.load_model(path, self._model_version))

    def close(self) -> None:
        """Stop and join the background trainer, if any."""
        if self._trainer is not None:
            self._trainer.close()
            self._trainer = None

    # ------------------------------------------------------------------------------- inputs

    def _on_gyro(self, sample: GyroSample) -> NavSolution | None:
        cfg = self.config
        filter_ns = self._gate.stamp_ns
        dt_s = self._gate.admit_gyro(sample)
        if dt_s is GyroAdmission.JUMPED_BACK:
            _LOG.warning('time jumped back by %.3f s: resetting the engine',
                         (filter_ns - sample.stamp_ns) / NS_PER_S)
            self.reset()
            self.problems.report(Problem.TIME_JUMP_BACK, sample.stamp_ns)
            self._gate.admit_gyro(sample)  # the clock starts again here
            return None
        if dt_s is GyroAdmission.FIRST:
            return self._solution()  # a fix may have come first
        if dt_s is GyroAdmission.REJECTED or self._filter.nav is None:
            return None
        if dt_s > cfg.max_gyro_gap_s:
            # Carry on through the gap with this rate and the odometer, and say what a turn
            # unseen by the gyro may have done to the heading.
            self.problems.report(Problem.GYRO_GAP, sample.stamp_ns)
            if self._filter.heading_initialized:
                self._catch_up()
                self._filter.add_variance((IDX.AZIMUTH,), (GAP_TURN_RATE_RADPS * dt_s) ** 2)
        self._propagate(sample.stamp_ns, sample.rate_z_radps, dt_s)
        return self._solution()

    def _on_speed(self, sample: SpeedSample) -> None:
        if self._gate.admit_speed(sample):
            self._stops.observe_odometer(sample.stamp_ns, self._gate.odometer.last_mps)

    def _on_fix(self, fix: GnssFix) -> None:
        cfg = self.config
        if not self._gate.admit_fix(fix):
            return
        std_north = _std_or_default(fix.std_north_m, cfg.gnss_position_std_default_m,
                                    cfg.gnss_position_std_floor_m)
        std_east = _std_or_default(fix.std_east_m, cfg.gnss_position_std_default_m,
                                   cfg.gnss_position_std_floor_m)
        kf = self._filter
        if not math.isfinite(fix.alt_m):
            # 2D navigation: keep the previous altitude (it only scales the Earth radii).
            self.problems.report(Problem.NON_FINITE_ALTITUDE, fix.stamp_ns)
            fix = replace(fix, alt_m=kf.nav.alt_m if kf.nav is not None else 0.0)
        if kf.nav is None or not kf.heading_initialized:
            kf.initialize_position(fix, std_north, std_east)
            self._mark_gnss(fix.stamp_ns)
            return
        lag_s = self._gate.latency_s(fix.stamp_ns)
        if lag_s is None:
            return
        result = self._update(self._positions.of_fix(kf.nav, fix, std_north, std_east, lag_s))
        if not result.accepted:
            self.problems.report(Problem.GPS_FIX_REJECTED_BY_GATE, fix.stamp_ns)
            if not self._gated_fixes.agree(result.innovation, max(std_north, std_east),
                                           self._stops.stationary):
                return
            _LOG.warning('%d consecutive GPS fixes agree with each other but not with the '
                         'filter: re-anchoring the position', len(self._gated_fixes))
            self.problems.report(Problem.GPS_REANCHOR, fix.stamp_ns)
            kf.reanchor(fix, std_north, std_east)
        self._gated_fixes.clear()
        kf.set_altitude(fix.alt_m)
        self._mark_gnss(fix.stamp_ns)

    def _on_velocity(self, velocity: GnssVelocity) -> None:
        cfg = self.config
        if not self._gate.admit_velocity(velocity):
            return
        gnss_speed = math.hypot(velocity.v_east_mps, velocity.v_north_mps)
        self._stops.observe_gnss_speed(velocity.stamp_ns, gnss_speed)
        kf, odometer = self._filter, self._gate.odometer
        if kf.nav is None:
            return
        std = _std_or_default(velocity.std_mps, cfg.gnss_velocity_std_default_mps,
                              cfg.gnss_velocity_std_floor_mps)
        if not kf.heading_initialized:
            if (gnss_speed >= cfg.heading_init_min_speed_mps
                    and odometer.at(velocity.stamp_ns) >= cfg.heading_init_min_speed_mps):
                kf.initialize_heading(velocity, gnss_speed, std)
                if self._training is not None:
                    self._break_training_segment()
            return
        if self._gate.latency_s(velocity.stamp_ns) is None:
            return
        self._apply_rate_model()
        speed = odometer.at(velocity.stamp_ns) * (1.0 + kf.odometer_scale_error)
        nav = kf.nav
        point = kf.point(speed, odometer.accel_mps2, self._stops.stationary)
        result = self._update(self._velocities.of_velocity(nav, velocity, speed, point, std))
        azimuth_estimate = 0.0
        if result.accepted:
            azimuth_estimate = float(result.x[IDX.AZIMUTH])
        else:
            self.problems.report(Problem.GPS_VELOCITY_REJECTED_BY_GATE, velocity.stamp_ns)
        if self._training is not None and self._secondary is None:
            self._close_training_epoch(velocity, gnss_speed, result.accepted, nav.azimuth_rad,
                                       azimuth_estimate)

    # ---------------------------------------------------------------------------- the filter

    def _catch_up(self) -> None:
        """Propagate P over the gyro time not yet propagated; then the zero-rate update."""
        if not self._filter.propagate(self._stops.stationary):
            return
        collected = self._stops.take_collected()
        if collected is not None:
            self._apply_update(self._zero_rates.of_interval(*collected))

    def _propagate(self, stamp_ns: int, rate_radps: float, dt_s: float) -> None:
        kf, odometer, stops = self._filter, self._gate.odometer, self._stops
        odometer_mps = odometer.at(stamp_ns)
        speed_age_s = odometer.age_s(stamp_ns)
        if speed_age_s > self.config.speed_timeout_s:
            self.problems.report(Problem.SPEED_TIMEOUT, stamp_ns)
        # Plain floats: the estimates fed back from x are numpy scalars, slow in scalar maths.
        speed = float(odometer_mps * (1.0 + kf.odometer_scale_error))
        compensated = float(rate_radps - kf.gyro_bias_radps)
        self._compensated_rate = compensated
        stationary = stops.test(stamp_ns, compensated, kf.nav.lat_rad)
        if stationary != stops.stationary:
            self._catch_up()  # F and Q differ while stopped: one kind per interval
        stops.stationary = stationary
        self._epoch_rate_sum += compensated * dt_s
        self._epoch_time_s += dt_s
        if self._secondary is not None or self._should_start_secondary():
            self._step_secondary(rate_radps, odometer_mps, compensated, speed, dt_s)
        self._distance_since_gnss_m += speed * dt_s
        if kf.mechanize(compensated, speed, dt_s, stationary, odometer.accel_mps2,
                        self._distance_since_gnss_m):
            self._catch_up()
        if not kf.heading_initialized:
            return
        if speed_age_s > MAX_EXTRAPOLATION_S:
            # A silent odometer: the speed is held, the car may be speeding up or braking.
            self._catch_up()
            kf.add_variance((IDX.VEL_EAST, IDX.VEL_NORTH), STALE_SPEED_ACCEL_MPS2 ** 2 * dt_s)
        if stationary:
            stops.collect(compensated, kf.nav.lat_rad, dt_s)

    def _update(self, measurement: Measurement) -> kalman.UpdateResult:
        """Catch the covariance up to now, then update (and feed back) with ``measurement``."""
        self._catch_up()
        return self._apply_update(measurement)

    def _apply_update(self, measurement: Measurement) -> kalman.UpdateResult:
        result = self._filter.update(measurement)
        if result.accepted:
            x = result.x
            north, east, azimuth = x.item(IDX.NORTH), x.item(IDX.EAST), x.item(IDX.AZIMUTH)
            if self._secondary is not None and self.method is Method.KFPCI:
                # Updates inside an outage (the zero-rate update at stops) correct
                # mechanization II as well: it differs from the KF's only by the PCI correction.
                self._secondary = riss.corrected(self._secondary, north, east, azimuth)
            self._epoch_correction_rad += azimuth
        return result

    def _mark_gnss(self, stamp_ns: int) -> None:
        # Back from an outage the KF's own mechanization continues: its covariance describes
        # its error, so the returning fixes are gated against the right uncertainty.
        self._secondary = None
        self._corrector = None
        self._applied_correction_rad = 0.0
        self._last_gnss_ns = stamp_ns
        self._distance_since_gnss_m = 0.0

    def _time_since_gnss_s(self) -> float:
        if self._last_gnss_ns is None or self._gate.stamp_ns is None:
            return math.inf
        return (self._gate.stamp_ns - self._last_gnss_ns) / NS_PER_S

    # ------------------------------------------------------------------ outage mechanization

    def _should_start_secondary(self) -> bool:
        return (self.method is not Method.KF and self._filter.heading_initialized
                and self.mode is NavMode.OUTAGE)

    def _step_secondary(self, rate_radps: float, odometer_mps: float, compensated: float,
                        speed_mps: float, dt_s: float) -> None:
        if self._secondary is None:
            self._start_outage()
        if self.method is Method.DR:
            # Dead reckoning: the raw sensors, without the KF's sensor-error estimates.
            self._secondary = riss.step(self._secondary, rate_radps, odometer_mps, dt_s)
            return
        # RISS mechanization II (paper Fig. 4), driven by the corrected azimuth of eq. (13).
        self._secondary = riss.step(self._secondary, compensated, speed_mps, dt_s,
                                    hold_heading=self._stops.stationary)
        if self._corrector is not None and self._epoch_time_s >= 1.0:
            mean_rate = self._epoch_rate_sum / self._epoch_time_s
            total = self._corrector.epoch(mean_rate, self._epoch_time_s)
            step = total - self._applied_correction_rad
            self._applied_correction_rad = total
            self._secondary = self._secondary._replace(
                azimuth_rad=wrap_two_pi(self._secondary.azimuth_rad - step))
            self._reset_epoch()

    def _start_outage(self) -> None:
        self._secondary = self._filter.nav
        self._applied_correction_rad = 0.0
        self._reset_epoch()
        if self._training is None:
            return
        self._break_training_segment()
        model = self._azimuth_model
        if model is not None and model.usable:
            self._corrector = self._new_corrector(model)
            _LOG.info('outage: PCI correction active (%s)', model.reason)

    # ------------------------------------------------------------------------------- KF-PCI

    def _break_training_segment(self) -> None:
        """The next training epoch does not follow the last one (no error increment across)."""
        self._training.break_segment()
        self._gps_heading_residual_rad = None

    def _new_corrector(self, model: training.AzimuthModel) -> training.AzimuthCorrector:
        """A corrector for ``model`` that starts from the current segment's rate history."""
        history = self._training.recent_inputs(model.pci_model.memory_length)
        return training.AzimuthCorrector(model, history, self._pci_settings)

    def _reset_epoch(self) -> None:
        self._epoch_rate_sum = 0.0
        self._epoch_time_s = 0.0
        self._epoch_correction_rad = 0.0

    def _close_training_epoch(self, velocity: GnssVelocity, gnss_speed: float, accepted: bool,
                              mech_azimuth_rad: float, azimuth_estimate_rad: float) -> None:
        """
        One training pair per GPS velocity epoch while moving (section 4); for ``rate`` also
        only when the velocity passed the gate (its course is the reference).
        """
        paper = self._pci_settings.input_kind is PciInput.PAPER
        usable = (accepted or paper) and gnss_speed >= self.config.heading_init_min_speed_mps
        gps_azimuth = (azimuth_from_velocity(velocity.v_east_mps, velocity.v_north_mps)
                       if usable else math.nan)  # eq. (11)
        if self._epoch_time_s > 0.0 and usable:
            if paper:
                residual = wrap_pi(mech_azimuth_rad - azimuth_estimate_rad
                                   - gps_azimuth)  # eq. (12)
                self._training.add(azimuth_estimate_rad, residual, self._epoch_correction_rad,
                                   gnss_speed, self._filter.gyro_bias_radps)
            elif self._gps_heading_residual_rad is not None:
                # The azimuth error the mechanization made in this epoch, against the GPS
                # course: (A_mech- - A_GPS)_k - (A_KF+ - A_GPS)_(k-1), as a rate (rad/s).
                mean_rate = self._epoch_rate_sum / self._epoch_time_s
                made = wrap_pi(wrap_pi(mech_azimuth_rad - gps_azimuth)
                               - self._gps_heading_residual_rad) + self._gnss_correction_rad
                self._training.add(mean_rate, made / self._epoch_time_s,
                                   self._epoch_correction_rad + self._gnss_correction_rad,
                                   gnss_speed, self._filter.gyro_bias_radps)
        if usable:
            self._gps_heading_residual_rad = wrap_pi(self._filter.nav.azimuth_rad - gps_azimuth)
        else:
            self._break_training_segment()
        self._reset_epoch()
        self._poll_trainer()
        self._schedule_training(velocity.stamp_ns)

    def _apply_rate_model(self) -> None:
        """With GPS, a usable rate model corrects mechanization I's azimuth for the epoch."""
        self._gnss_correction_rad = 0.0
        if (self._gnss_corrector is None or self._secondary is not None
                or self._epoch_time_s <= 0.0):
            return
        error = self._gnss_corrector.epoch_error(self._epoch_rate_sum / self._epoch_time_s,
                                                 self._epoch_time_s)
        self._gnss_correction_rad = error
        self._filter.nav = self._filter.nav._replace(azimuth_rad=wrap_two_pi(self._filter.nav.azimuth_rad - error))

    def _schedule_training(self, stamp_ns: int) -> None:
        interval_ns = self.config.pci_train_interval_s * NS_PER_S
        if self._last_training_ns is not None and stamp_ns - self._last_training_ns < interval_ns:
            return
        if len(self._training) < self._pci_settings.min_epochs:
            return
        if self._trainer is not None and self._trainer.busy:
            return
        self._last_training_ns = stamp_ns
        self._model_version += 1
        data = self._training.arrays()
        if self._trainer is not None:
            self._trainer.submit(data, self._model_version)
        else:
            self._install(training.train_model(data, self._pci_settings, self._model_version))

    def _poll_trainer(self) -> None:
        if self._trainer is None:
            return
        current = self._azimuth_model.version if self._azimuth_model is not None else 0
        model = self._trainer.slot.take_newer(current)
        if model is not None:
            self._install(model)

    def _install(self, model: training.AzimuthModel) -> None:
        self._azimuth_model = model
        if model.usable and model.input_kind is PciInput.RATE:
            self._gnss_corrector = self._new_corrector(model)
        else:
            self._gnss_corrector = None
        _LOG.info('PCI model %d: %s', model.version, model.reason)

    def _pci_state(self) -> str:
        if self._training is None:
            return 'disabled'
        model = self._azimuth_model
        if self._corrector is not None:
            return 'correcting'
        if model is None:
            return f'collecting ({len(self._training)} epochs)'
        return ('ready: ' if model.usable else 'not used: ') + model.reason

    # ------------------------------------------------------------------------------- output

    def _solution(self) -> NavSolution | None:
        nav = self._secondary if self._secondary is not None else self._filter.nav
        stamp_ns = self._gate.stamp_ns
        if nav is None or stamp_ns is None:
            return None
        std_east, std_north, std_velocity, std_azimuth = self._filter.published_stds(
            nav, self._gate.odometer.accel_mps2, self._stops.stationary)
        return NavSolution(stamp_ns, nav.lat_rad, nav.lon_rad, nav.alt_m, nav.v_east_mps,
                           nav.v_north_mps, nav.azimuth_rad, self._compensated_rate, std_east,
                           std_north, std_velocity, std_azimuth, self.mode,
                           self._stops.stationary, self._applied_correction_rad)


def _std_or_default(std: float, default: float, floor: float) -> float:
    """The reported std (floored), or the default when none was reported."""
    if math.isnan(std):
        return max(default, floor)
    return max(std, floor)
