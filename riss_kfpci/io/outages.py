"""
Outage placement for the evaluation: where the simulated GPS outage windows go in a drive.

:func:`place_outages` follows a stated, seeded rule (:class:`PlacementRule`, to be stated with
every result table, as the paper's section 5 asks): windows only after the first motion and
heading, on a drive that moves for most of each window, spaced apart and spread over the drive.
"""

from dataclasses import dataclass
import math
from typing import Iterable

import numpy as np
from numpy.typing import ArrayLike

from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.gnss import OutageWindow
from riss_kfpci.core.samples import GnssFix, GnssVelocity, Sample, SpeedSample


@dataclass(frozen=True, eq=False)
class DriveProfile:
    """What placement needs of a drive: its odometer speed, and when a heading can be had."""

    speed_ns: np.ndarray            # the finite odometer readings, in stamp order
    speed_mps: np.ndarray
    first_heading_ns: int | None    # the first GPS velocity faster than the heading speed


def drive_profile(samples: Iterable[Sample], heading_min_speed_mps: float,
                  heading_track_m: float | None = None) -> DriveProfile:
    """
    The speed profile and first heading of input samples in any order.

    The first heading: the first GPS velocity faster than ``heading_min_speed_mps``; without
    GPS velocity, once the odometer has driven ``heading_track_m`` after the first fix (the
    track of the fixes gives it; None: unknown).
    """
    speeds, heading_ns, first_fix_ns = [], None, None
    for sample in samples:
        if isinstance(sample, SpeedSample) and math.isfinite(sample.speed_mps):
            speeds.append((sample.stamp_ns, sample.speed_mps))
        elif (isinstance(sample, GnssVelocity)
              and math.hypot(sample.v_east_mps, sample.v_north_mps) > heading_min_speed_mps
              and (heading_ns is None or sample.stamp_ns < heading_ns)):
            heading_ns = sample.stamp_ns
        elif isinstance(sample, GnssFix) and (first_fix_ns is None
                                              or sample.stamp_ns < first_fix_ns):
            first_fix_ns = sample.stamp_ns
    speeds.sort()
    speed_ns = np.array([ns for ns, _ in speeds], dtype=np.int64)
    speed_mps = np.array([mps for _, mps in speeds], dtype=float)
    if heading_ns is None and heading_track_m is not None and first_fix_ns is not None \
            and len(speeds) > 1:
        driven_m = np.concatenate(([0.0], np.cumsum(
            np.abs(speed_mps[:-1]) * np.diff(speed_ns) / NS_PER_S)))
        after = (speed_ns >= first_fix_ns) & (driven_m - np.interp(
            first_fix_ns, speed_ns, driven_m) >= heading_track_m)
        if after.any():
            heading_ns = int(speed_ns[np.argmax(after)])
    return DriveProfile(speed_ns, speed_mps, heading_ns)


@dataclass(frozen=True)
class PlacementRule:
    """
    How outage windows are placed (state it with every result table).

    - First motion: the first odometer speed above ``motion_speed_mps``; the filter gets its
      heading from GPS velocity once moving. The first window starts no earlier than
      ``warmup_s`` of GPS time after the later of first motion and the first heading (if known).
    - Each window [t0, t0 + d) lies inside the drive, and the car moves (odometer speed above
      ``moving_speed_mps``) for at least ``min_moving_fraction`` of it.
    - Consecutive windows are separated by at least ``min_spacing_s`` of GPS time.
    - Spread: the span of admissible starts is cut into ``count`` equal slots, one window per
      slot, drawn uniformly among the admissible starts of the slot (numpy default_rng(seed));
      with ``seed`` None the admissible start nearest the slot centre. A slot without one takes
      the nearest admissible start outside it. Starts lie on a ``step_s`` grid. The choice never
      prevents the remaining windows from fitting, so fewer than ``count`` windows are placed
      only when the drive cannot hold them.
    """

    duration_s: float
    count: int
    seed: int | None = 0
    motion_speed_mps: float = 3.0
    warmup_s: float = 120.0
    moving_speed_mps: float = 1.0
    min_moving_fraction: float = 0.5
    min_spacing_s: float = 60.0
    step_s: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ValueError(f'outage duration must be positive, got {self.duration_s}')
        if self.count < 1:
            raise ValueError(f'outage count must be at least 1, got {self.count}')
        if not 0.0 <= self.min_moving_fraction <= 1.0:
            raise ValueError('min_moving_fraction must be in [0, 1]')
        if self.step_s <= 0.0 or self.warmup_s < 0.0 or self.min_spacing_s < 0.0:
            raise ValueError('step_s must be positive; warmup_s and min_spacing_s non-negative')

    def describe(self) -> str:
        """One-paragraph statement of the rule for reports."""
        seed = ('nearest the slot centres (no seed)' if self.seed is None
                else f'drawn with seed {self.seed}')
        return (f'{self.count} windows of {self.duration_s:g} s, starting at least '
                f'{self.warmup_s:g} s of GPS time after the first motion '
                f'(odometer > {self.motion_speed_mps:g} m/s) and heading; moving '
                f'(> {self.moving_speed_mps:g} m/s) for at least '
                f'{100.0 * self.min_moving_fraction:g} % of each window; at least '
                f'{self.min_spacing_s:g} s of GPS between windows; one window per equal slot of '
                f'the admissible span, {seed}, on a {self.step_s:g} s grid.')


@dataclass(frozen=True)
class OutagePlacement:
    """The placed windows (in time order), their moving fractions, and the rule used."""

    windows: tuple[OutageWindow, ...]
    moving_fractions: tuple[float, ...]
    rule: PlacementRule
    first_motion_ns: int | None
    earliest_start_ns: int | None
    warning: str | None

    def describe(self, origin_ns: int) -> str:
        """State the rule and seed, with first motion and earliest start (s after origin_ns)."""
        text = self.rule.describe()
        if self.first_motion_ns is not None and self.earliest_start_ns is not None:
            text += (f' First motion {(self.first_motion_ns - origin_ns) / NS_PER_S:.0f} s '
                     f'after the bag start; earliest admissible start '
                     f'{(self.earliest_start_ns - origin_ns) / NS_PER_S:.0f} s.')
        return text


def moving_fraction(speed_stamps_ns: ArrayLike, speed_mps: ArrayLike, window: OutageWindow,
                    moving_speed_mps: float = 1.0, step_s: float = 1.0) -> float:
    """Fraction of the window in which the (linearly interpolated) speed exceeds the threshold."""
    stamps = np.asarray(speed_stamps_ns, dtype=np.int64)
    speeds = np.asarray(speed_mps, dtype=float)
    if stamps.size == 0:
        return 0.0
    samples = max(1, int(round(window.duration_ns / (step_s * NS_PER_S))))
    offsets = (np.arange(samples) + 0.5) * (window.duration_ns / samples)
    t = (window.start_ns - stamps[0]) + offsets
    speed = np.interp(t, (stamps - stamps[0]).astype(float), speeds)
    return float(np.mean(speed > moving_speed_mps))


def _choose(candidates: np.ndarray, low: int, high: int,
            rng: np.random.Generator | None) -> int:
    in_slot = candidates[(candidates >= low) & (candidates < high)]
    if in_slot.size:
        if rng is None:
            centre = 0.5 * (low + high - 1)
            return int(in_slot[np.argmin(np.abs(in_slot - centre))])
        return int(rng.choice(in_slot))
    distance = np.where(candidates < low, low - candidates, candidates - (high - 1))
    return int(candidates[np.argmin(distance)])


def place_outages(speed_stamps_ns: ArrayLike, speed_mps: ArrayLike, start_ns: int, end_ns: int,
                  rule: PlacementRule, first_heading_ns: int | None = None) -> OutagePlacement:
    """
    Place outage windows in [start_ns, end_ns] by ``rule`` from the odometer speed.

    Deterministic for a given rule (seed included). When the drive cannot hold ``rule.count``
    windows, returns as many as fit and a warning; windows never overlap.
    """
    stamps = np.asarray(speed_stamps_ns, dtype=np.int64)
    speeds = np.asarray(speed_mps, dtype=float)
    keep = np.isfinite(speeds)
    stamps, speeds = stamps[keep], speeds[keep]
    order = np.argsort(stamps, kind='stable')
    stamps, speeds = stamps[order], speeds[order]

    def empty(warning: str, first_motion: int | None = None,
              earliest: int | None = None) -> OutagePlacement:
        return OutagePlacement((), (), rule, first_motion, earliest, warning)

    moving = np.flatnonzero(speeds > rule.motion_speed_mps)
    if moving.size == 0:
        return empty(f'no outage placed: the odometer never exceeds {rule.motion_speed_mps:g} m/s')
    first_motion_ns = int(stamps[moving[0]])
    anchor_ns = max(first_motion_ns, start_ns,
                    first_heading_ns if first_heading_ns is not None else start_ns)
    earliest_ns = anchor_ns + int(round(rule.warmup_s * NS_PER_S))
    duration_ns = int(round(rule.duration_s * NS_PER_S))
    latest_ns = end_ns - duration_ns
    if latest_ns < earliest_ns:
        return empty(f'no outage placed: no {rule.duration_s:g} s window fits between the '
                     f'warm-up end and the end of the drive', first_motion_ns, earliest_ns)

    step_ns = int(round(rule.step_s * NS_PER_S))
    starts_ns = earliest_ns + step_ns * np.arange((latest_ns - earliest_ns) // step_ns + 1)
    fractions = np.array([moving_fraction(stamps, speeds, OutageWindow(int(s), duration_ns),
                                          rule.moving_speed_mps, rule.step_s)
                          for s in starts_ns])
    admissible = fractions >= rule.min_moving_fraction
    jump = -(-(duration_ns + int(round(rule.min_spacing_s * NS_PER_S))) // step_ns)
    slots = starts_ns.size
    # fit[k]: most windows that can still be placed with all starts at grid index >= k.
    fit = np.zeros(slots + 1 + jump, dtype=int)
    for k in range(slots - 1, -1, -1):
        fit[k] = max(fit[k + 1], 1 + fit[k + jump] if admissible[k] else 0)
    count = min(rule.count, int(fit[0]))
    rng = None if rule.seed is None else np.random.default_rng(rule.seed)
    chosen: list[int] = []
    minimum = 0
    for i in range(count):
        need = count - i
        candidates = np.flatnonzero(admissible & (np.arange(slots) >= minimum)
                                    & (1 + fit[np.arange(slots) + jump] >= need))
        k = _choose(candidates, (i * slots) // count, ((i + 1) * slots) // count, rng)
        chosen.append(k)
        minimum = k + jump
    warning = None
    if count < rule.count:
        warning = (f'the drive holds only {count} of the {rule.count} requested '
                   f'{rule.duration_s:g} s windows under the placement rule')
    return OutagePlacement(
        windows=tuple(OutageWindow(int(starts_ns[k]), duration_ns) for k in chosen),
        moving_fractions=tuple(float(fractions[k]) for k in chosen),
        rule=rule, first_motion_ns=first_motion_ns, earliest_start_ns=earliest_ns,
        warning=warning)
