"""
The engine over a bag, for the tools: what went in, what the engine rejected, why nothing came out.

``EngineRun`` streams a bag's samples through ``core.replay.iter_offline`` and counts on the way
what each input topic delivered, the stamps that are 0 and the GPS fixes the outages withheld;
the engine reports into the run's ``ProblemLog``. Afterwards ``summary_line`` names the samples
the engine rejected, by reason, ``wholesale_rejections`` names an input of which every sample
was rejected (the solution then runs without it), and ``no_solution_reason`` says why a run
gave no solution at all (every stamp 0, no gyro sample usable, every GPS fix withheld by the
outages or rejected), instead of a guess.
"""

from collections import Counter
from dataclasses import dataclass, field
import logging
from typing import Any, Iterable, Iterator, Sequence

from riss_kfpci.core.config import EngineConfig, Method
from riss_kfpci.core.gnss import in_any_outage, OutageWindow
from riss_kfpci.core.ordering import ClockStart
from riss_kfpci.core.problems import Problem, ProblemLog
from riss_kfpci.core.replay import iter_offline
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
from riss_kfpci.io.bags import TopicNames

_LOG = logging.getLogger('riss_kfpci')

ROLE_OF: dict[type, str] = {GyroSample: 'imu', SpeedSample: 'speed', GnssFix: 'gps_fix',
                            GnssVelocity: 'gps_vel', TemperatureSample: 'temperature'}
# What the input gate rejects outright, per input role (the gates of the filter, gaps and
# re-anchoring are events of the run, not rejected inputs).
REJECTIONS: dict[str, tuple[Problem, ...]] = {
    'imu': (Problem.NON_FINITE_GYRO, Problem.GYRO_OUT_OF_RANGE, Problem.DUPLICATE_GYRO,
            Problem.OUT_OF_ORDER_GYRO, Problem.GYRO_STAMP_GLITCH),
    'speed': (Problem.NON_FINITE_SPEED, Problem.SPEED_OUT_OF_RANGE, Problem.DUPLICATE_SPEED,
              Problem.OUT_OF_ORDER_SPEED),
    'gps_fix': (Problem.NO_FIX_STATUS, Problem.NON_FINITE_FIX, Problem.FIX_OUT_OF_RANGE,
                Problem.FIX_AT_ZERO_ZERO, Problem.FIX_COVARIANCE_OUT_OF_RANGE),
    'gps_vel': (Problem.NON_FINITE_VELOCITY, Problem.VELOCITY_OUT_OF_RANGE,
                Problem.BAD_VELOCITY_COVARIANCE),
    'temperature': (Problem.NON_FINITE_TEMPERATURE, Problem.TEMPERATURE_OUT_OF_RANGE,
                    Problem.OUT_OF_ORDER_TEMPERATURE),
}
WITHOUT = {'imu': 'no gyro: no solution', 'speed': 'the solution runs without odometer speed',
           'gps_fix': 'no GPS position: no solution',
           'gps_vel': 'no GPS velocity: no heading from GPS',
           'temperature': 'no IMU temperature: no temperature compensation of the gyro'}
_REJECTED = frozenset(p for problems in REJECTIONS.values() for p in problems)


@dataclass
class InputTally:
    """Samples per input role, zero stamps, the clock's start and end, GPS fixes withheld."""

    outages: Sequence[OutageWindow] = ()
    counts: Counter[str] = field(default_factory=Counter)
    zero_stamps: int = 0
    withheld_fixes: int = 0
    clock: ClockStart = field(default_factory=ClockStart)  # the start, glitches left out
    max_ns: int | None = None

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def add(self, sample: Sample) -> None:
        """Count one sample."""
        stamp_ns = sample.stamp_ns
        self.counts[ROLE_OF[type(sample)]] += 1
        if stamp_ns == 0:
            self.zero_stamps += 1
        if self.max_ns is None or stamp_ns > self.max_ns:
            self.max_ns = stamp_ns
        self.clock.add(stamp_ns)
        if isinstance(sample, GnssFix) and self.outages and in_any_outage(stamp_ns,
                                                                          self.outages):
            self.withheld_fixes += 1

    def counted(self, samples: Iterable[Sample]) -> Iterator[Sample]:
        """Yield the samples, counting each."""
        add = self.add
        for sample in samples:
            add(sample)
            yield sample

    def stamp_problem(self) -> str | None:
        """Why the stamps make the run meaningless (every one 0), or None."""
        if self.total and self.zero_stamps == self.total:
            return (f'every input stamp is 0 ({self.total} samples): the messages carry no '
                    f'sensor time (header.stamp unset?); the engine needs it')
        return None


def _reasons(counts: Counter[Problem], problems: Iterable[Problem]) -> str:
    return ', '.join(f'{p.value} {counts[p]}' for p in problems if counts[p])


class EngineRun:
    """
    One run of the engine over streamed samples, with what is needed to explain its outcome.

    :param topics: the input topics, named in the messages.
    :param pci_decisions: extended at the end with the PCI models and the gate's decisions.
    """

    def __init__(self, config: EngineConfig, method: Method,
                 outages: Sequence[OutageWindow] = (), topics: TopicNames = TopicNames(),
                 pci_decisions: list[dict[str, Any]] | None = None) -> None:
        self.config = config
        self.pci_decisions = pci_decisions
        self.method = method
        self.outages = tuple(outages)
        self.topics = topics
        self.tally = InputTally(self.outages)
        self.problems = ProblemLog()
        self.solution_count = 0
        self.heading_known = False  # whether any solution left the initializing mode

    def solutions(self, samples: Iterable[Sample]) -> Iterator[NavSolution]:
        """The engine's solutions over the samples, streamed."""
        initializing = NavMode.INITIALIZING
        for solution in iter_offline(self.tally.counted(samples), self.config, self.method,
                                     self.outages, self.problems, self.pci_decisions):
            self.solution_count += 1
            if not self.heading_known and solution.mode is not initializing:
                self.heading_known = True
            yield solution

    def _topic(self, role: str) -> str:
        return getattr(self.topics, role)

    def rejected(self, role: str) -> int:
        """How many samples of an input role the input gate rejected."""
        counts = self.problems.counts
        return sum(counts[p] for p in REJECTIONS[role])

    def summary_line(self) -> str | None:
        """One line: samples in, and what the engine rejected or reported, by reason."""
        counts = self.problems.counts
        if not counts and not self.tally.total:
            return None
        inputs = ', '.join(f'{self.tally.counts[r]} {r}' for r in REJECTIONS
                           if self.tally.counts[r])
        line = f'inputs: {inputs or "none"}'
        if self.tally.withheld_fixes:
            line += f' ({self.tally.withheld_fixes} gps_fix withheld by the outages)'
        rejected = [p for p in sorted(counts, key=lambda p: p.value) if p in _REJECTED]
        others = [p for p in sorted(counts, key=lambda p: p.value) if p not in _REJECTED]
        if rejected:
            line += f'; rejected by the engine: {_reasons(counts, rejected)}'
        if others:
            line += f'; reported: {_reasons(counts, others)}'
        return line

    def has_rejections(self) -> bool:
        return any(self.problems.counts[p] for p in _REJECTED)

    def wholesale_rejections(self) -> list[str]:
        """A sentence for each input role of which every sample was rejected."""
        found = []
        counts = self.problems.counts
        for role, problems in REJECTIONS.items():
            delivered = self.tally.counts[role]
            if role == 'gps_fix':
                delivered -= self.tally.withheld_fixes
            if delivered > 0 and self.rejected(role) >= delivered:
                found.append(f'every {self._topic(role)} sample was rejected '
                             f'({_reasons(counts, problems)} of {delivered}): {WITHOUT[role]}')
        return found

    def no_solution_reason(self) -> str:
        """Why the run gave no solution, as precisely as the counts tell."""
        tally, counts = self.tally, self.problems.counts
        imu, fix = self._topic('imu'), self._topic('gps_fix')
        stamps = tally.stamp_problem()
        if stamps:
            return stamps
        if not tally.counts['imu']:
            return f'no gyro sample on {imu}'
        if self.rejected('imu') >= tally.counts['imu']:
            return (f'every {imu} sample was rejected '
                    f'({_reasons(counts, REJECTIONS["imu"])} of {tally.counts["imu"]})')
        fixes = tally.counts['gps_fix']
        if not fixes:
            return f'no GPS fix on {fix}'
        if tally.withheld_fixes >= fixes:
            return (f'the outage window(s) withhold every GPS fix ({fixes} of {fixes}): '
                    f'nothing to initialize the position from')
        delivered = fixes - tally.withheld_fixes
        if self.rejected('gps_fix') >= delivered:
            return (f'every {fix} sample was rejected '
                    f'({_reasons(counts, REJECTIONS["gps_fix"])} of {delivered})')
        reported = _reasons(counts, sorted(counts, key=lambda p: p.value))
        return (f'no GPS fix initialized the filter ({delivered} fixes delivered'
                + (f'; reported: {reported})' if reported else ')'))

    def log_outcome(self, label: str) -> None:
        """Log the summary line (WARNING when samples were rejected) and wholesale rejections."""
        line = self.summary_line()
        if line:
            _LOG.log(logging.WARNING if self.has_rejections() else logging.INFO, '%s: %s',
                     label, line)
        for sentence in self.wholesale_rejections():
            _LOG.warning('%s: WARNING: %s', label, sentence)
        if self.solution_count and not self.heading_known:
            _LOG.warning('%s: the heading was never initialized (the vehicle never drove %g m '
                         'with GPS, nor at %g m/s with GPS velocity): the solution holds the '
                         'fixes', label, self.config.heading_init_min_distance_m,
                         self.config.heading_init_min_speed_mps)
