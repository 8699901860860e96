"""
The navigation engine: the one stateful orchestrator shared by the node and the offline replay.

Feed it samples in (roughly) stamp order through ``process``; it returns a ``NavSolution`` for
every gyro sample once the position is initialized. It only orchestrates its parts:

- the input gate (``inputs``): validation, time order, the odometer speed between readings;
- the RISS Kalman filter (``riss_filter``): mechanization I, deferred covariance propagation,
  feedback, with the measurements of ``measurements`` through its one update path;
- the stop detector (``stops``): zero-angular-rate update and heading hold;
- the travel direction (``direction``): the sign of an odometer that reports magnitudes only,
  and the speed under its cut-off;
- the outage solver (``outage``): the KF, dead reckoning, or mechanization II corrected by the
  PCI component (``kfpci``: ``NoPci`` for kf and dr), whose trainer is injected.

Problems go to one ``ProblemLog``, shared with the node when it passes its own.
"""

from dataclasses import asdict, dataclass, field, replace
import logging
import math
from pathlib import Path
from typing import Any, Callable, Mapping, TypeVar

from riss_kfpci.core import kalman, track, training
from riss_kfpci.core.calibration import (
    LearnedValues,
    load_state,
    OnlineCalibration,
    rest_noise_of,
    save_state,
    scale_error_after_offset,
)
from riss_kfpci.core.config import EngineConfig, Method
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.direction import TravelDirection
from riss_kfpci.core.error_model import IDX, make_error_model
from riss_kfpci.core.frames import azimuth_from_velocity
from riss_kfpci.core.gnss import (
    altitude_problem,
    fix_at_vehicle,
    GatedFixes,
    GnssDecimator,
    ReturningFixes,
    std_or_default,
    velocity_at_vehicle,
)
from riss_kfpci.core.inputs import (
    GyroAdmission,
    InputGate,
    MAX_EXTRAPOLATION_S,
)
from riss_kfpci.core.kfpci import KfPci, NoPci, PciComponent
from riss_kfpci.core.measurements import (
    Measurement,
    PositionMeasurements,
    VelocityMeasurements,
    ZeroRateMeasurements,
)
from riss_kfpci.core.mount import ImuMount, up_from_rpy, UpAxis
from riss_kfpci.core.outage import OutageSolver
from riss_kfpci.core.plausibility import SensorPlausibility, Verdict
from riss_kfpci.core.problems import Problem, ProblemLog, Severity
from riss_kfpci.core.riss_filter import RissKalmanFilter
from riss_kfpci.core.samples import (
    GnssFix,
    GnssVelocity,
    GyroSample,
    NavMode,
    NavSolution,
    Sample,
    SpeedSample,
    TemperatureSample,
)
from riss_kfpci.core.stops import StopDetector
from riss_kfpci.core.thermal import GyroTemperature, PooledSums, ThermalState

_LOG = logging.getLogger(__name__)
GnssT = TypeVar('GnssT', GnssFix, GnssVelocity)

GAP_TURN_RATE_RADPS = 0.1      # turn rate assumed possible during a gyro gap
STALE_SPEED_ACCEL_MPS2 = 1.0   # acceleration assumed possible while the odometer is silent
VERDICT_EPOCHS = 10           # the inputs' plausibility judged every this many GPS velocities
PLAUSIBILITY_BIAS_STD_RADPS = math.radians(0.2)  # the yaw rate judged once its bias is known
RETURN_PROBATION_S = 30.0      # after an outage, gated fixes that agree re-anchor sooner
RETURN_PROBATION_MIN_GAP_S = 10.0  # ... an outage this long: a shorter one drifts too little
CALIBRATION_PERIOD_S = 10.0    # GPS time between the self-calibration's decisions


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
    pci_gate: tuple[tuple[str, Any], ...] = ()
    imu_mount: str = ''
    imu_mount_source: str = 'assumed'   # core.mount.MountSource value
    gnss_velocity_source: str = 'none'  # 'topic', 'fixes' (no GPS velocity topic) or 'none'
    stop_decisions: Mapping[str, int] = field(default_factory=dict)  # stops.StopCounts
    reversing: bool = False
    direction_decisions: Mapping[str, int] = field(default_factory=dict)  # DirectionCounts
    learned: LearnedValues = LearnedValues()
    thermal: ThermalState | None = None  # None: no temperature read


class NavigationEngine:
    """
    RISS/GPS integration with a 7-state error-state KF, KF-only or KF-PCI.

    :param config: all tunable parameters (defaults documented in ``EngineConfig``).
    :param method: what drives the solution during outages (``Method``).
    :param trainer: trains the PCI models of method kfpci; default ``training.InlineTrainer``
        (at once, on a fixed schedule of GPS time: offline replays are reproducible); the node
        passes a ``training.BackgroundTrainer`` (a worker process).
    :param problems: the problem log to report into (default: one of its own).
    """

    def __init__(self, config: EngineConfig | None = None, method: Method = Method.KF,
                 trainer: training.Trainer | None = None, problems: ProblemLog | None = None):
        self.config = config = config or EngineConfig()
        self.prior_config = config  # the user's; self.config holds what was learned on top
        self.calibration = OnlineCalibration()
        self._next_calibration_ns: int | None = None
        self.method = method
        self.problems = problems if problems is not None else ProblemLog()
        self._model = make_error_model(config)
        self._positions = PositionMeasurements(config)
        self._velocities = VelocityMeasurements(config, self._model)
        self._zero_rates = ZeroRateMeasurements(config)
        self._pci = self._make_pci(method, trainer)
        self._outage = OutageSolver(method, self._pci)
        self._mount = _mount_of(config)
        self._thermal = GyroTemperature(config)
        self.reset()

    def _make_pci(self, method: Method, trainer: training.Trainer | None) -> PciComponent:
        if method is not Method.KFPCI:
            return NoPci()
        return KfPci(self.config, trainer or training.InlineTrainer(
            training.settings_from_config(self.config)))

    # ----------------------------------------------------------------------------------- API

    def reset(self) -> None:
        """
        Forget the navigation; start over from the next samples.

        The counts and the self-calibration's values are kept; the at-rest noise is learned
        again from the user's prior.
        """
        self._gate = InputGate(self.config, self.problems)
        self._filter = RissKalmanFilter(self.config, self._model)
        self._stops = StopDetector(self.prior_config)
        self._direction = TravelDirection(self._mount.up, self.config.detect_reversing,
                                          self.config.estimate_creep_speed, self.config.odo_lag_s)
        self._pci.reset()
        self._thermal.restart_clock()
        self._plausibility = SensorPlausibility()
        self._plausibility_epochs = 0
        self._verdicts: list[Verdict] = []  # reported at every GPS velocity while they hold
        self._implausible_logged: set[Problem] = set()
        self._decimation_logged = False
        self._start_navigation()

    def _start_navigation(self) -> None:
        """Wait for a fix and a heading again (the filter, clock and stops set up already)."""
        self._gated_fixes = GatedFixes(self.config.gnss_reanchor_count)
        self._returning = ReturningFixes(self.config.gnss_return_agreeing_fixes)
        self._fix_rate = GnssDecimator(self.config.gnss_update_interval_s)
        self._velocity_rate = GnssDecimator(self.config.gnss_update_interval_s)
        self._probation_until_ns: int | None = None  # after an outage: quick re-anchoring
        self._return_gap_s = math.inf  # the GPS gap that the returning fixes end
        self._heading_start_until_ns: int | None = None  # after the heading start: the same
        self._probation_fix_std_m = 0.0  # the largest std of the fixes used in probation
        self._outage.end()
        self._track = track.TrackHeading(self.config)
        self._fix_velocity = track.FixVelocity(self.config)
        self._rejected_fixes = track.FixVelocity(self.config)  # a run of fixes the gate rejected
        self._last_velocity_ns: int | None = None  # of the last GPS velocity from its topic
        self._velocity_from_fixes = False
        self._last_gnss_ns: int | None = None
        self._last_fix_ns: int | None = None  # the newest usable fix, applied or not
        self._distance_since_gnss_m = 0.0
        self._compensated_rate = 0.0
        self._unseen_motion_s = 0.0  # the odometer has read zero without a stop this long
        self._turned = track.TurnedHeading()
        self._distance_on_heading_m = 0.0  # driven since the heading was initialized
        self.problems.forget_recent()

    def _restart_navigation(self, sample: GyroSample, problem: Problem) -> None:
        """
        After a jump of the clock: the navigation starts again from the next fixes.

        Position, heading and covariance can no longer be trusted; what was learned of the
        sensors (gyro bias, odometer scale, the PCI model) still holds.
        """
        _LOG.warning('time jumped %s by %.3f s: the navigation restarts from the next fixes '
                     '(sensor errors kept)',
                     'forward' if problem is Problem.TIME_JUMP_FORWARD else 'back',
                     abs(self._gate.jump_s))
        learned = self._filter
        self._filter = RissKalmanFilter(self.config, self._model)
        self._filter.carry_sensor_errors(learned)
        self._stops.restart()
        self._thermal.restart_clock()
        self._pci.break_segment()
        self._plausibility = SensorPlausibility()  # its windows are in the old clock's time
        self._start_navigation()
        self.problems.report(problem, sample.stamp_ns)
        self._gate.restart_clock()
        self._gate.admit_gyro(sample, self._mount.yaw_rate(sample))  # the clock starts again

    def reconfigure(self, config: EngineConfig, method: Method | None = None,
                    make_trainer: Callable[[training.TrainingSettings], training.Trainer]
                    | None = None) -> None:
        """
        Take new parameters at runtime without losing the navigation state.

        Position, heading, covariance (seeded again for a new error model form), the sensor
        errors learned, the clock, a stop and an outage in progress carry over, so the
        solution goes on at the next sample. A new method, or new ``pci_*`` parameters, start
        the PCI training again, with a trainer from ``make_trainer`` (default: inline).
        """
        self.prior_config = config
        if config.learns_online:
            config = self.calibration.effective(config)
        self._configure(config, method, make_trainer)

    def _configure(self, config: EngineConfig, method: Method | None = None,
                   make_trainer: Callable[[training.TrainingSettings], training.Trainer]
                   | None = None) -> None:
        method = method or self.method
        old, self.config = self.config, config
        self._model = make_error_model(config)
        self._positions = PositionMeasurements(config)
        self._velocities = VelocityMeasurements(config, self._model)
        self._zero_rates = ZeroRateMeasurements(config)
        self._filter.reconfigure(config, self._model)
        self._gate.reconfigure(config)
        self._stops.reconfigure(config)
        direction = self._direction
        direction.detect_reversing, direction.lag_s = config.detect_reversing, config.odo_lag_s
        direction.estimate_creep = config.estimate_creep_speed
        self._track.config = self._fix_velocity.config = self._rejected_fixes.config = config
        if config.imu_mount_rpy_rad != old.imu_mount_rpy_rad:
            self._mount = _mount_of(config)
        self._thermal.reconfigure(self.prior_config)  # the user's, not the learned, figures
        if config.gnss_reanchor_count != old.gnss_reanchor_count:
            self._gated_fixes = GatedFixes(config.gnss_reanchor_count)
        self._returning.count = config.gnss_return_agreeing_fixes
        pci_fields = [f for f in config.to_mapping() if f.startswith('pci_')]
        if method is not self.method or any(getattr(config, f) != getattr(old, f)
                                            for f in pci_fields):
            self._pci.close()
            settings = training.settings_from_config(config)
            self._pci = self._make_pci(method, make_trainer(settings) if make_trainer else None)
            secondary = self._outage.secondary if method is self.method else None
            self._outage = OutageSolver(method, self._pci)
            self._outage.secondary = secondary
            self.method = method
            _LOG.info('method %s: the PCI component starts again', method.value)
        else:
            self._pci.reconfigure(config)

    def process(self, sample: Sample) -> NavSolution | None:
        """Consume one sample; return the solution at gyro samples once initialized."""
        if isinstance(sample, GyroSample):
            return self._on_gyro(sample)
        if isinstance(sample, SpeedSample):
            if self._gate.admit_speed(sample):
                self._stops.observe_odometer(sample.stamp_ns, sample.speed_mps)
                self._direction.observe_speed(sample.stamp_ns, self._gate.odometer.last_mps)
                self._gate.odometer.direction = self._direction.sign
                self.calibration.lag.observe_odometer(sample.stamp_ns / NS_PER_S,
                                                      sample.speed_mps)
        elif isinstance(sample, GnssFix):
            self._on_fix(self._fix_at_vehicle(self._measured_at(sample)))
            self._filter.refresh_stds()
        elif isinstance(sample, GnssVelocity):
            self._on_velocity(self._velocity_at_vehicle(self._measured_at(sample)))
            self._filter.refresh_stds()
        elif isinstance(sample, TemperatureSample):
            problem = (Problem.OUT_OF_ORDER_TEMPERATURE
                       if self._gate.far_from_the_clock(sample.stamp_ns)
                       else self._thermal.observe_temperature(sample.stamp_ns,
                                                              sample.temperature_c))
            if problem is not None:
                self.problems.report(problem, sample.stamp_ns)
        else:
            raise TypeError(f'not a sample: {sample!r}')
        return None

    @property
    def mode(self) -> NavMode:
        """INITIALIZING until the heading is known, then GNSS or OUTAGE."""
        if self._filter.nav is None or self._gate.stamp_ns is None:
            return NavMode.INITIALIZING
        if self._time_since_gnss_s() <= self.config.gnss_timeout_s:
            return NavMode.GNSS if self._filter.heading_initialized else NavMode.INITIALIZING
        return NavMode.OUTAGE

    def status(self) -> EngineStatus:
        """Diagnostics snapshot."""
        now_ns = self._gate.stamp_ns
        return EngineStatus(
            mode=self.mode,
            initialized=self._filter.nav is not None,
            heading_initialized=self._filter.heading_initialized,
            stamp_ns=now_ns,
            time_since_gnss_s=self._time_since_gnss_s(),
            distance_since_gnss_m=self._distance_since_gnss_m,
            gyro_bias_radps=self._filter.gyro_bias_radps,
            odometer_scale=1.0 + self._filter.odometer_scale_error,
            stationary=self._stops.stationary,
            counts=self.problems.named_counts(),
            problems=tuple(problem.value for problem in self.problems.recent(now_ns)),
            pci_state=self._pci.state(),
            pci_score=self._pci.score(),
            pci_gate=self._pci.gate(),
            imu_mount=self._mount.describe(),
            imu_mount_source=self._mount.source.value,
            gnss_velocity_source=('fixes' if self._velocity_from_fixes
                                  else 'topic' if self._last_velocity_ns is not None
                                  else 'none'),
            stop_decisions=asdict(self._stops.counts),
            reversing=self._direction.sign < 0.0,
            direction_decisions=asdict(self._direction.counts),
            learned=self.calibration.learned(),
            thermal=self._thermal.state() if self._thermal.active else None,
        )

    def pci_decisions(self) -> list[dict[str, Any]]:
        """The PCI models trained so far with the gate's decision on each (method kfpci)."""
        return self._pci.decisions()

    def set_imu_mount(self, up: UpAxis) -> None:
        """Use a mount found by the shell (a TF lookup): the vehicle's up in the IMU frame."""
        self._mount.set_known(up)
        self._direction.set_up(up)
        _LOG.info('IMU mount: %s', self._mount.describe())

    def save_pci_model(self, path: str | Path) -> None:
        """Save the current PCI model (ValueError if none was trained; OSError on I/O)."""
        self._pci.save_model(path)

    def load_pci_model(self, path: str | Path) -> None:
        """Load a saved PCI model and use it from the next outage on (ValueError, OSError)."""
        self._pci.load_model(path)

    def save_calibration(self, path: str | Path) -> None:
        """Save what the self-calibration learned (JSON; written whole or not at all; OSError)."""
        rest = self._stops.rest_noise
        save_state(path, {**self.calibration.state(), 'rest_noise_radps': rest.density,
                          'rest_noise_blocks': rest.blocks, **self._thermal.pooled().state()})

    def load_calibration(self, path: str | Path) -> None:
        """Take a saved calibration and use it at once (ValueError if not one; OSError)."""
        state = load_state(path)
        self.calibration.restore(state)
        density, blocks = rest_noise_of(state)
        if density is not None:
            self._stops.rest_noise.restore(density, blocks)
        self._thermal.restore(PooledSums(state))
        if self.prior_config.learns_online:
            self._configure(self.calibration.effective(self.prior_config))

    def close(self) -> None:
        """Stop and join the background trainer, if any."""
        self._pci.close()

    # ------------------------------------------------------------------------------- inputs

    def _on_gyro(self, sample: GyroSample) -> NavSolution | None:
        cfg = self.config
        mount = self._mount
        rate_radps = mount.yaw_rate(sample)
        dt_s = self._gate.admit_gyro(sample, rate_radps)
        if type(dt_s) is not float:
            if dt_s is GyroAdmission.JUMPED_BACK:
                self._restart_navigation(sample, Problem.TIME_JUMP_BACK)
            elif dt_s is GyroAdmission.JUMPED_FORWARD:
                self._restart_navigation(sample, Problem.TIME_JUMP_FORWARD)
            elif dt_s is GyroAdmission.FIRST:
                return self._solution()  # a fix may have come first
            return None
        sample = self._gate.checked_specific_force(sample)
        thermal_radps = self._thermal.compensation_at(sample.stamp_ns)
        rate_radps -= thermal_radps
        if cfg.self_calibration:
            self.calibration.courses.observe_gyro(rate_radps, dt_s)
        if mount.detecting and mount.observe(sample, dt_s, self._at_rest(sample.stamp_ns)):
            rate_radps = mount.yaw_rate(sample) - thermal_radps
            self._direction.set_up(mount.up)
            self._plausibility = SensorPlausibility()  # the turns so far were about another axis
            _LOG.info('IMU mount: %s', mount.describe())
        self._plausibility.observe_gyro(sample.stamp_ns / NS_PER_S,
                                        rate_radps - self._filter.gyro_bias_radps, dt_s)
        if self._direction.active:
            self._direction.observe_gyro(sample, rate_radps, dt_s)
        if self._filter.nav is None:
            return None
        if dt_s > cfg.max_gyro_gap_s:
            # Carry on through the gap with this rate and the odometer, and say what a turn
            # unseen by the gyro may have done to the heading.
            self.problems.report(Problem.GYRO_GAP, sample.stamp_ns)
            if self._filter.heading_initialized:
                self._catch_up()
                self._filter.add_variance((IDX.AZIMUTH,), (GAP_TURN_RATE_RADPS * dt_s) ** 2)
        self._propagate(sample.stamp_ns, rate_radps, dt_s)
        return self._solution()

    def _kept(self, rate: GnssDecimator, stamp_ns: int) -> bool:
        """Whether a GPS measurement is used at ``gnss_update_interval_s`` (logged once)."""
        if rate.keep(stamp_ns):
            return True
        if not self._decimation_logged:
            self._decimation_logged = True
            _LOG.info('GPS measurements come faster than one per gnss_update_interval_s '
                      '(%.2f s): one per interval is used', self.config.gnss_update_interval_s)
        return False

    def _measured_at(self, sample: GnssT) -> GnssT:
        """A GPS sample at the instant it measures (``gnss_stamp_delay_s`` before its stamp)."""
        delay_s = self.config.gnss_stamp_delay_s
        if delay_s == 0.0:
            return sample
        return replace(sample, stamp_ns=sample.stamp_ns - round(delay_s * NS_PER_S))

    def _fix_at_vehicle(self, fix: GnssFix) -> GnssFix:
        """
        The fix of the vehicle frame (``gnss_antenna_*_m``), once the heading is known.

        A bad fix stays as bad (a NaN position NaN), for ``_on_fix`` to name.
        """
        cfg, kf = self.config, self._filter
        if ((cfg.gnss_antenna_forward_m == 0.0 and cfg.gnss_antenna_left_m == 0.0)
                or kf.nav is None or not kf.heading_initialized):
            return fix
        return fix_at_vehicle(fix, kf.nav.azimuth_rad, cfg.gnss_antenna_forward_m,
                              cfg.gnss_antenna_left_m)

    def _velocity_at_vehicle(self, velocity: GnssVelocity) -> GnssVelocity:
        """
        The velocity of the vehicle frame: the antenna's less its turning about it.

        The heading is the filter's, or before it is known the velocity's own course. A bad
        velocity stays as bad, for ``_on_velocity`` to name.
        """
        cfg, kf = self.config, self._filter
        if cfg.gnss_antenna_forward_m == 0.0 and cfg.gnss_antenna_left_m == 0.0:
            return velocity
        azimuth = (kf.nav.azimuth_rad if kf.nav is not None and kf.heading_initialized
                   else azimuth_from_velocity(velocity.v_east_mps, velocity.v_north_mps))
        return velocity_at_vehicle(velocity, azimuth, self._compensated_rate,
                                   cfg.gnss_antenna_forward_m, cfg.gnss_antenna_left_m)

    def _on_fix(self, fix: GnssFix) -> None:
        cfg = self.config
        if not self._gate.admit_fix(fix) or not self._kept(self._fix_rate, fix.stamp_ns):
            return
        std_north = std_or_default(fix.std_north_m, cfg.gnss_position_std_default_m,
                                   cfg.gnss_position_std_floor_m)
        std_east = std_or_default(fix.std_east_m, cfg.gnss_position_std_default_m,
                                  cfg.gnss_position_std_floor_m)
        kf = self._filter
        self._plausibility.observe_fix(fix.stamp_ns / NS_PER_S, fix.lat_rad, fix.lon_rad)
        altitude = altitude_problem(fix.alt_m)
        if altitude is not None:
            # 2D navigation: keep the previous altitude (it only scales the Earth radii; a
            # -1e300 m one had frozen the position and overflowed the updates).
            self.problems.report(altitude, fix.stamp_ns)
            fix = replace(fix, alt_m=kf.nav.alt_m if kf.nav is not None else 0.0)
        if kf.nav is None or not kf.heading_initialized:
            kf.initialize_position(fix, std_north, std_east)
            self._last_fix_ns = fix.stamp_ns
            self._mark_gnss(fix.stamp_ns)
            self._heading_from_track(fix, max(std_north, std_east))
            return
        lag_s = self._gate.latency_s(fix.stamp_ns)
        if lag_s is None:
            return
        inflation = math.sqrt(self.calibration.position_scale)
        std_north, std_east = std_north * inflation, std_east * inflation
        std_m = max(std_north, std_east)
        measurement = self._positions.of_fix(kf.state(), fix, std_north, std_east, lag_s)
        gap_s = (math.inf if self._last_fix_ns is None
                 else (fix.stamp_ns - self._last_fix_ns) / NS_PER_S)
        after_gap = gap_s > cfg.gnss_timeout_s
        if after_gap and len(self._returning) == 0:
            self._return_gap_s = gap_s  # the outage the returning fixes end
        returning = after_gap or len(self._returning) > 0
        self._last_fix_ns = fix.stamp_ns
        if returning and not self._fixes_agree(fix, measurement, std_m):
            return
        result = self._update(measurement)
        if result.accepted:
            self.calibration.position_nis.observe(result.nis, 2)
        else:
            self.problems.report(Problem.GPS_FIX_REJECTED_BY_GATE, fix.stamp_ns)
            probation = (self._probation_until_ns is not None
                         and fix.stamp_ns <= self._probation_until_ns)
            starting = (self._heading_start_until_ns is not None
                        and fix.stamp_ns <= self._heading_start_until_ns)
            count = (max(2, cfg.gnss_return_agreeing_fixes) if probation or starting
                     else cfg.gnss_reanchor_count)
            if not self._gated_fixes.agree(result.innovation, std_m, self._stops.stationary,
                                           count):
                self._course_of_rejected_fix(fix, max(std_north, std_east))
                return
            self.problems.report(Problem.GPS_REANCHOR, fix.stamp_ns)
            if probation:  # the fixes that ended the outage were wrong, not the heading
                _LOG.warning('%d consecutive GPS fixes after an outage agree with each other '
                             'but not with the filter: moving the position to them',
                             len(self._gated_fixes))
                kf.move_position(fix, std_north, std_east)
            else:
                _LOG.warning('%d consecutive GPS fixes agree with each other but not with the '
                             'filter: re-anchoring the position', len(self._gated_fixes))
                kf.reanchor(fix, std_north, std_east)
        self._gated_fixes.clear()
        kf.set_altitude(fix.alt_m)
        self._note_fix_std(fix.stamp_ns, std_m)
        self._mark_gnss(fix.stamp_ns)
        self._velocity_from_fix(fix, max(std_north, std_east))

    def _fixes_agree(self, fix: GnssFix, measurement: Measurement, std_m: float) -> bool:
        """After an outage: whether enough returning fixes agree to use this one."""
        ready, dropped = self._returning.add(measurement.z, std_m)
        for _ in range(dropped):
            self.problems.report(Problem.GPS_FIX_INCONSISTENT, fix.stamp_ns)
        if not ready:
            self.problems.report(Problem.GPS_FIX_AWAITING_AGREEMENT, fix.stamp_ns)
            return False
        self._returning.clear()
        if self._return_gap_s >= RETURN_PROBATION_MIN_GAP_S:
            self._probation_until_ns = fix.stamp_ns + round(RETURN_PROBATION_S * NS_PER_S)
        return True

    def _note_fix_std(self, stamp_ns: int, std_m: float) -> None:
        """
        After an outage, floor the published position std by what the fixes say of themselves.

        Back from an outage the covariance is large, and the first fixes bring it down at once;
        while they are on probation the filter must not claim to know the position better
        than those fixes claim to (their errors are correlated over tens of seconds).
        """
        floor = self.config.gnss_position_std_floor_m
        probation_ns = self._probation_until_ns
        if probation_ns is not None and stamp_ns <= probation_ns:
            self._probation_fix_std_m = max(self._probation_fix_std_m, std_m)
            floor = max(floor, self._probation_fix_std_m)
        else:
            self._probation_fix_std_m = 0.0
        self._filter.position_std_floor_m = floor

    def _on_velocity(self, velocity: GnssVelocity, from_fixes: bool = False) -> None:
        cfg = self.config
        if not self._gate.admit_velocity(velocity) or (
                not from_fixes and not self._kept(self._velocity_rate, velocity.stamp_ns)):
            return
        gnss_speed = math.hypot(velocity.v_east_mps, velocity.v_north_mps)
        std = std_or_default(velocity.std_mps, cfg.gnss_velocity_std_default_mps,
                             cfg.gnss_velocity_std_floor_mps)
        if not from_fixes:
            self._last_velocity_ns = velocity.stamp_ns
            self._velocity_from_fixes = False
            self.calibration.lag.observe_gnss_speed(velocity.stamp_ns / NS_PER_S, gnss_speed)
            if cfg.self_calibration and self._direction.sign > 0.0:
                self.calibration.courses.observe_course(
                    velocity.stamp_ns / NS_PER_S, velocity.v_east_mps, velocity.v_north_mps,
                    std, cfg)
        self._stops.observe_gnss_speed(velocity.stamp_ns, gnss_speed)
        kf, odometer = self._filter, self._gate.odometer
        if not from_fixes:
            fresh = odometer.age_s(velocity.stamp_ns) <= cfg.speed_timeout_s
            self._check_plausibility(velocity, odometer.at(velocity.stamp_ns) if fresh
                                     else math.nan)
        if kf.nav is None:
            return
        if not kf.heading_initialized:
            odometer_mps = odometer.at(velocity.stamp_ns)
            if (not from_fixes and gnss_speed >= cfg.heading_init_min_speed_mps
                    and abs(odometer_mps) >= cfg.heading_init_min_speed_mps):
                kf.initialize_heading(velocity, gnss_speed, std, reversing=odometer_mps < 0.0)
                self._heading_initialized(velocity.stamp_ns)
            return
        if self._gate.latency_s(velocity.stamp_ns) is None:
            return
        if not from_fixes and self._direction.active:
            self._direction.observe_gnss(kf.nav.azimuth_rad, velocity.v_east_mps,
                                         velocity.v_north_mps)
            odometer.direction = self._direction.sign
        if self._turned.lost(velocity, kf.state().azimuth_rad, odometer.at(velocity.stamp_ns)):
            self._restart_heading(velocity, gnss_speed, std)
            return
        kf.nav = nav = self._pci.correct_with_gnss(kf.nav, self._outage.active)
        speed = odometer.at(velocity.stamp_ns) * (1.0 + kf.odometer_scale_error)
        point = kf.point(speed, odometer.accel_mps2, self._stops.stationary)
        std *= math.sqrt(self.calibration.velocity_scale)
        result = self._update(self._velocities.of_velocity(nav, velocity, speed, point, std))
        azimuth_estimate = 0.0
        if result.accepted:
            azimuth_estimate = float(result.x[IDX.AZIMUTH])
            self.calibration.velocity_nis.observe(result.nis, 2)
            if from_fixes:  # the mean speed between two fixes: the speed at their middle
                self.calibration.lag.observe_gnss_speed(
                    self._fix_velocity.baseline_mid_ns / NS_PER_S, gnss_speed)
        else:
            self.problems.report(Problem.GPS_VELOCITY_REJECTED_BY_GATE, velocity.stamp_ns)
        if not self._outage.active:
            self._pci.close_gnss_epoch(velocity, gnss_speed, result.accepted, nav.azimuth_rad,
                                       azimuth_estimate, kf.nav.azimuth_rad, kf.gyro_bias_radps)

    def _heading_from_track(self, fix: GnssFix, std_m: float) -> None:
        """Before the heading: the fix to the track; the azimuth once the track gives it."""
        heading_track = self._track
        heading_track.add_fix(fix, std_m)
        offset = heading_track.offset()
        if offset is None:
            return
        speed = self._gate.odometer.at(fix.stamp_ns)
        self._filter.initialize_heading_from_track(
            offset[0], offset[1], speed, self.config.gnss_velocity_std_default_mps)
        self._heading_initialized(fix.stamp_ns)

    def _restart_heading(self, velocity: GnssVelocity, gnss_speed_mps: float,
                         std_mps: float) -> None:
        """The heading again from a GPS velocity, the position free to follow the fixes."""
        _LOG.warning('the GPS course has been more than %.0f deg off the heading for %d '
                     'epochs at speed: the heading starts again from it',
                     math.degrees(track.HEADING_LOST_RAD), track.HEADING_LOST_EPOCHS)
        self.problems.report(Problem.HEADING_REINITIALIZED, velocity.stamp_ns)
        kf = self._filter
        self._catch_up()
        # The track since the wrong heading may have gone the wrong way all along.
        kf.add_variance((IDX.NORTH, IDX.EAST), (2.0 * self._distance_on_heading_m) ** 2)
        kf.initialize_heading(velocity, gnss_speed_mps, std_mps,
                              reversing=self._gate.odometer.at(velocity.stamp_ns) < 0.0)
        self._heading_initialized(velocity.stamp_ns)

    def _check_plausibility(self, velocity: GnssVelocity, odometer_mps: float) -> None:
        """The odometer's unit and the yaw rate's sense against GPS (core.plausibility)."""
        plausibility, time_s = self._plausibility, velocity.stamp_ns / NS_PER_S
        plausibility.observe_velocity(
            time_s, velocity.v_east_mps, velocity.v_north_mps, odometer_mps,
            rate_known=self._filter.gyro_bias_variance <= PLAUSIBILITY_BIAS_STD_RADPS ** 2)
        self._plausibility_epochs += 1
        if self._plausibility_epochs % VERDICT_EPOCHS == 0:  # the medians cost 0.1 ms
            verdicts = plausibility.verdicts()
            cfg = self.config
            delay = plausibility.delay.verdict(cfg.gnss_stamp_delay_s, cfg.imu_stamp_delay_s,
                                               cfg.gnss_antenna_forward_m)
            if delay is not None and not verdicts:  # the courses judged from a good velocity
                verdicts.append(delay)
            self._verdicts = verdicts
        for verdict in self._verdicts:
            self.problems.report(verdict.problem, velocity.stamp_ns)
            if verdict.problem not in self._implausible_logged:
                self._implausible_logged.add(verdict.problem)
                log = _LOG.error if verdict.problem.severity is Severity.ERROR else _LOG.warning
                log('%s', verdict.message)

    def _heading_initialized(self, stamp_ns: int) -> None:
        # The position is the last fix's, which may be a multipath jump (taken as it came while
        # the heading was unknown), and the heading one GPS velocity's: fixes that then agree
        # with each other but not with the filter re-anchor it soon (a simulated 30 m jump at
        # the pull-away held the position off for the 10 fixes of a re-anchoring).
        self._heading_start_until_ns = stamp_ns + round(RETURN_PROBATION_S * NS_PER_S)
        self._distance_on_heading_m = 0.0
        self._track.clear()
        self._fix_velocity.clear()
        self._pci.break_segment()

    def _velocity_from_fix(self, fix: GnssFix, std_m: float) -> None:
        """Without GPS velocity (none, or silent for gnss_timeout_s): one from the fixes."""
        kf = self._filter
        self._rejected_fixes.clear()
        velocity = self._fix_velocity.add(fix, std_m, kf.state().azimuth_rad)
        last_ns = self._last_velocity_ns
        if velocity is None or (last_ns is not None and (fix.stamp_ns - last_ns) / NS_PER_S
                                <= self.config.gnss_timeout_s):
            return
        self._velocity_from_fixes = True
        self._on_velocity(velocity, from_fixes=True)
        kf.refresh_stds()

    def _course_of_rejected_fix(self, fix: GnssFix, std_m: float) -> None:
        """
        The course of a run of fixes the gate rejected: is the heading lost.

        They give no update, but their chords still say it (``track.TurnedHeading``): a heading
        turned round is what makes the gate reject them. Kept apart from the accepted fixes,
        whose velocities a multipath jump must not reach.
        """
        velocity = self._rejected_fixes.add(fix, std_m, self._filter.state().azimuth_rad)
        if velocity is None:
            return
        if self._turned.lost(velocity, self._filter.state().azimuth_rad,
                             self._gate.odometer.at(fix.stamp_ns)):
            self._restart_heading(velocity, math.hypot(velocity.v_east_mps, velocity.v_north_mps),
                                  velocity.std_mps)

    def _at_rest(self, stamp_ns: int) -> bool:
        """Whether the odometer reads still (recently): the IMU then senses gravity alone."""
        return (self._stops.odometer_still
                and self._gate.odometer.age_s(stamp_ns) <= self.config.speed_timeout_s)

    # ---------------------------------------------------------------------------- the filter

    def _update(self, measurement: Measurement) -> kalman.UpdateResult:
        """Catch the covariance up to now, then update (and feed back) with ``measurement``."""
        self._catch_up()
        return self._apply_update(measurement)

    def _apply_update(self, measurement: Measurement) -> kalman.UpdateResult:
        result = self._filter.update(measurement)
        if result.accepted:
            x = result.x
            azimuth = x.item(IDX.AZIMUTH)
            self._outage.on_feedback(x.item(IDX.NORTH), x.item(IDX.EAST), azimuth)
            self._pci.on_feedback(azimuth)
        return result

    def _catch_up(self) -> None:
        """Propagate P over the gyro time not yet propagated; then the zero-rate update."""
        if not self._filter.propagate(self._stops.stationary):
            return
        collected = self._stops.take_collected()
        if collected is not None:
            self._apply_update(self._zero_rates.of_interval(*collected))

    def _propagate(self, stamp_ns: int, rate_radps: float, dt_s: float) -> None:
        kf, odometer, stops, outage = self._filter, self._gate.odometer, self._stops, self._outage
        speed_age_s = odometer.age_s(stamp_ns)
        if speed_age_s > self.config.speed_timeout_s:
            self.problems.report(Problem.SPEED_TIMEOUT, stamp_ns)
        bias = kf.gyro_bias_radps
        compensated = float(rate_radps - bias)
        self._compensated_rate = compensated
        lat_rad = kf.state().lat_rad
        stationary = stops.test(stamp_ns, rate_radps, bias, kf.gyro_bias_variance, lat_rad)
        if stationary != stops.stationary:
            self._catch_up()  # F and Q differ while stopped: one kind per interval
            if not stationary:
                self._end_stop()
        stops.stationary = stationary
        odometer_mps = odometer.at(stamp_ns)
        if stationary:
            self._direction.stopped()
        elif odometer.reads_zero:
            # Under the odometer's cut-off: the accelerometer carries the speed on.
            odometer_mps = self._direction.creep_speed_mps(stamp_ns, odometer.cutoff_mps)
        # Plain floats: the estimates fed back from x are numpy scalars, slow in scalar maths.
        speed = float(odometer_mps * (1.0 + kf.odometer_scale_error))
        self._pci.gyro_step(rate_radps, compensated, dt_s, speed, odometer.accel_mps2, stationary)
        if outage.secondary is not None or (outage.runs_mechanization_ii
                                            and kf.heading_initialized
                                            and self.mode is NavMode.OUTAGE):
            outage.step(kf.state(), rate_radps, odometer_mps, compensated, speed, dt_s,
                        stationary)
        self._distance_since_gnss_m += abs(speed) * dt_s
        self._distance_on_heading_m += abs(speed) * dt_s
        if kf.mechanize(compensated, speed, dt_s, stationary, odometer.accel_mps2,
                        self._distance_since_gnss_m):
            self._catch_up()
        if not kf.heading_initialized:
            self._track.advance(speed, kf.state().azimuth_rad, dt_s)
            return
        if speed_age_s > MAX_EXTRAPOLATION_S:
            # A silent odometer: the speed is held, the car may be speeding up or braking.
            self._catch_up()
            kf.add_variance((IDX.VEL_EAST, IDX.VEL_NORTH), STALE_SPEED_ACCEL_MPS2 ** 2 * dt_s)
        if stationary:
            stops.hold(stamp_ns, rate_radps, kf.gyro_bias_radps, lat_rad, dt_s)
        if odometer.reads_zero and not stationary:
            self._unseen_motion(dt_s)
        else:
            self._unseen_motion_s = 0.0

    def _unseen_motion(self, dt_s: float) -> None:
        """
        The odometer reads zero but the stop test does not see a stop: the car may roll.

        Real odometers (OBD-II) read zero below a cut-off of a few km/h, taken as their smallest
        reading above zero. The distance rolled unseen lies between zero and the cut-off times
        the time: its along-track std grows as half of that (the error is one-sided).
        """
        cutoff_mps = self._gate.odometer.cutoff_mps
        elapsed_s = self._unseen_motion_s
        self._unseen_motion_s = total_s = elapsed_s + dt_s
        if math.isfinite(cutoff_mps) and self._filter.heading_initialized:
            half = 0.5 * cutoff_mps
            self._filter.add_along_track_variance(half * half * (total_s * total_s
                                                                 - elapsed_s * elapsed_s))

    def _end_stop(self) -> None:
        """
        A stop ended: the heading its last window turned goes back to the mechanizations.

        The stop test sees a creep or a turn only once the window's mean shows it; the samples
        of that window were held back from the heading hold and the zero-rate update.
        """
        kf, stops = self._filter, self._stops
        rotation_rad, time_s = stops.take_released(kf.gyro_bias_radps)
        if time_s > 0.0:
            kf.turn(rotation_rad, time_s)
            self._outage.turn(rotation_rad)
            self._pci.turn(rotation_rad, time_s)
        record = stops.take_stop_record()
        if record is not None:
            self.calibration.bias.observe_stop(record.mid_stamp_ns / NS_PER_S,
                                               record.mean_rate_radps, record.duration_s,
                                               stops.rest_noise.density)

    def _mark_gnss(self, stamp_ns: int) -> None:
        # Back from an outage the KF's own mechanization continues: its covariance describes
        # its error, so the returning fixes are gated against the right uncertainty.
        self._outage.end()
        self._last_gnss_ns = stamp_ns
        self._distance_since_gnss_m = 0.0
        if self._filter.heading_initialized:
            self._thermal.observe_bias(stamp_ns, self._filter.gyro_bias_radps,
                                       self._filter.gyro_bias_variance)
        if self.config.learns_online:
            self._calibrate(stamp_ns)

    def _calibrate(self, stamp_ns: int) -> None:
        """Every CALIBRATION_PERIOD_S of GPS time: take what the calibration learned."""
        if self._next_calibration_ns is not None and stamp_ns < self._next_calibration_ns:
            return
        self._next_calibration_ns = stamp_ns + round(CALIBRATION_PERIOD_S * NS_PER_S)
        calibration, rest = self.calibration, self._stops.rest_noise
        calibration.observe_rest_noise(rest.density, rest.blocks)
        learned = calibration.decide(self.config, self.prior_config)
        if learned is not None:
            changed = ', '.join(f'{name} {getattr(self.config, name):.6g} -> '
                                f'{getattr(learned, name):.6g}'
                                for name in ('odo_lag_s', 'odo_offset_mps', 'gyro_noise_radps',
                                             'gyro_bias_std_radps')
                                if getattr(learned, name) != getattr(self.config, name))
            _LOG.info('self-calibration: %s', changed)
            self._catch_up()
            kf = self._filter
            kf.odometer_scale_error = scale_error_after_offset(
                kf.odometer_scale_error, self.calibration.lag.offset.mean_speed_mps,
                self.config.odo_offset_mps, learned.odo_offset_mps)
            self._configure(learned)

    def _time_since_gnss_s(self) -> float:
        if self._last_gnss_ns is None or self._gate.stamp_ns is None:
            return math.inf
        return (self._gate.stamp_ns - self._last_gnss_ns) / NS_PER_S

    # ------------------------------------------------------------------------------- output

    def _solution(self) -> NavSolution | None:
        kf = self._filter
        nav = self._outage.secondary or kf.nav  # mechanization II while it runs
        stamp_ns = self._gate.stamp_ns
        if nav is None or stamp_ns is None:
            return None
        std_east, std_north, std_velocity, std_azimuth = kf.published_stds(
            nav, self._gate.odometer.accel_mps2, self._stops.stationary)
        return NavSolution(stamp_ns, nav.lat_rad, nav.lon_rad, nav.alt_m, nav.v_east_mps,
                           nav.v_north_mps, nav.azimuth_rad, self._compensated_rate, std_east,
                           std_north, std_velocity, std_azimuth, self.mode,
                           self._stops.stationary, self._pci.applied_correction_rad)


def _mount_of(config: EngineConfig) -> ImuMount:
    """The IMU mount of the mount parameters, or one to learn from gravity."""
    rpy = config.imu_mount_rpy_rad
    return ImuMount(up_from_rpy(rpy[0], rpy[1]) if rpy is not None else None)
