"""
The navigation engine: the one stateful orchestrator shared by the node and the offline replay.

Feed it samples in (roughly) stamp order through ``process``; it returns a ``NavSolution`` for
every gyro sample once the position is initialized. It only orchestrates its parts:

- the input gate (``inputs``): validation, time order, the odometer speed between readings;
- the RISS Kalman filter (``riss_filter``): mechanization I, deferred covariance propagation,
  feedback, with the measurements of ``measurements`` through its one update path;
- the stop detector (``stops``): zero-angular-rate update and heading hold;
- the outage solver (``outage``): the KF, dead reckoning, or mechanization II corrected by the
  PCI component (``kfpci``: ``NoPci`` for kf and dr), whose trainer is injected.

Problems go to one ``ProblemLog``, shared with the node when it passes its own.
"""

from dataclasses import dataclass, field, replace
import logging
import math
from pathlib import Path
from typing import Any, Mapping

from riss_kfpci.core import kalman, training
from riss_kfpci.core.config import EngineConfig, Method
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.error_model import IDX, make_error_model
from riss_kfpci.core.gnss import GatedFixes
from riss_kfpci.core.inputs import GyroAdmission, InputGate, MAX_EXTRAPOLATION_S
from riss_kfpci.core.kfpci import KfPci, NoPci, PciComponent
from riss_kfpci.core.measurements import (
    Measurement,
    PositionMeasurements,
    VelocityMeasurements,
    ZeroRateMeasurements,
)
from riss_kfpci.core.outage import OutageSolver
from riss_kfpci.core.problems import Problem, ProblemLog
from riss_kfpci.core.riss_filter import RissKalmanFilter
from riss_kfpci.core.samples import (
    GnssFix,
    GnssVelocity,
    GyroSample,
    NavMode,
    NavSolution,
    Sample,
    SpeedSample,
)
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
    pci_gate: tuple[tuple[str, Any], ...] = ()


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
        self.method = method
        self.problems = problems if problems is not None else ProblemLog()
        self._model = make_error_model(config)
        self._positions = PositionMeasurements(config)
        self._velocities = VelocityMeasurements(config, self._model)
        self._zero_rates = ZeroRateMeasurements(config)
        self._pci: PciComponent = NoPci()
        if method is Method.KFPCI:
            self._pci = KfPci(config, trainer or training.InlineTrainer(
                training.settings_from_config(config)))
        self._outage = OutageSolver(method, self._pci)
        self.reset()

    # ----------------------------------------------------------------------------------- API

    def reset(self) -> None:
        """Forget the navigation state; start over from the next samples (counts are kept)."""
        self._gate = InputGate(self.config, self.problems)
        self._filter = RissKalmanFilter(self.config, self._model)
        self._stops = StopDetector(self.config)
        self._gated_fixes = GatedFixes(self.config.gnss_reanchor_count)
        self._outage.end()
        self._pci.reset()
        self._last_gnss_ns: int | None = None
        self._distance_since_gnss_m = 0.0
        self._compensated_rate = 0.0
        self.problems.forget_recent()

    def process(self, sample: Sample) -> NavSolution | None:
        """Consume one sample; return the solution at gyro samples once initialized."""
        if isinstance(sample, GyroSample):
            return self._on_gyro(sample)
        if isinstance(sample, SpeedSample):
            if self._gate.admit_speed(sample):
                self._stops.observe_odometer(sample.stamp_ns, self._gate.odometer.last_mps)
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
        )

    def pci_decisions(self) -> list[dict[str, Any]]:
        """The PCI models trained so far with the gate's decision on each (method kfpci)."""
        return self._pci.decisions()

    def save_pci_model(self, path: str | Path) -> None:
        """Save the current PCI model (ValueError if none was trained; OSError on I/O)."""
        self._pci.save_model(path)

    def load_pci_model(self, path: str | Path) -> None:
        """Load a saved PCI model and use it from the next outage on (ValueError, OSError)."""
        self._pci.load_model(path)

    def close(self) -> None:
        """Stop and join the background trainer, if any."""
        self._pci.close()

    # ------------------------------------------------------------------------------- inputs

    def _on_gyro(self, sample: GyroSample) -> NavSolution | None:
        cfg = self.config
        dt_s = self._gate.admit_gyro(sample)
        if type(dt_s) is not float:
            if dt_s is GyroAdmission.JUMPED_BACK:
                _LOG.warning('time jumped back by %.3f s: resetting the engine',
                             self._gate.jumped_back_s)
                self.reset()
                self.problems.report(Problem.TIME_JUMP_BACK, sample.stamp_ns)
                self._gate.admit_gyro(sample)  # the clock starts again here
            elif dt_s is GyroAdmission.FIRST:
                return self._solution()  # a fix may have come first
            return None
        if self._filter.nav is None:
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
                self._pci.break_segment()
            return
        if self._gate.latency_s(velocity.stamp_ns) is None:
            return
        kf.nav = nav = self._pci.correct_with_gnss(kf.nav, self._outage.active)
        speed = odometer.at(velocity.stamp_ns) * (1.0 + kf.odometer_scale_error)
        point = kf.point(speed, odometer.accel_mps2, self._stops.stationary)
        result = self._update(self._velocities.of_velocity(nav, velocity, speed, point, std))
        azimuth_estimate = 0.0
        if result.accepted:
            azimuth_estimate = float(result.x[IDX.AZIMUTH])
        else:
            self.problems.report(Problem.GPS_VELOCITY_REJECTED_BY_GATE, velocity.stamp_ns)
        if not self._outage.active:
            self._pci.close_gnss_epoch(velocity, gnss_speed, result.accepted, nav.azimuth_rad,
                                       azimuth_estimate, kf.nav.azimuth_rad, kf.gyro_bias_radps)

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
        odometer_mps = odometer.at(stamp_ns)
        speed_age_s = odometer.age_s(stamp_ns)
        if speed_age_s > self.config.speed_timeout_s:
            self.problems.report(Problem.SPEED_TIMEOUT, stamp_ns)
        # Plain floats: the estimates fed back from x are numpy scalars, slow in scalar maths.
        speed = float(odometer_mps * (1.0 + kf.odometer_scale_error))
        compensated = float(rate_radps - kf.gyro_bias_radps)
        self._compensated_rate = compensated
        stationary = stops.test(stamp_ns, compensated, kf.state().lat_rad)
        if stationary != stops.stationary:
            self._catch_up()  # F and Q differ while stopped: one kind per interval
        stops.stationary = stationary
        self._pci.gyro_step(rate_radps, compensated, dt_s, speed, odometer.accel_mps2, stationary)
        if outage.secondary is not None or (outage.runs_mechanization_ii
                                            and kf.heading_initialized
                                            and self.mode is NavMode.OUTAGE):
            outage.step(kf.state(), rate_radps, odometer_mps, compensated, speed, dt_s,
                        stationary)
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
            stops.collect(compensated, kf.state().lat_rad, dt_s)

    def _mark_gnss(self, stamp_ns: int) -> None:
        # Back from an outage the KF's own mechanization continues: its covariance describes
        # its error, so the returning fixes are gated against the right uncertainty.
        self._outage.end()
        self._last_gnss_ns = stamp_ns
        self._distance_since_gnss_m = 0.0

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


def _std_or_default(std: float, default: float, floor: float) -> float:
    """The reported std (floored), or the default when none was reported."""
    if math.isnan(std):
        return max(default, floor)
    return max(std, floor)
