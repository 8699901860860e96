"""GPS validity: fix status, finite values, covariance, chi-square gate, simulated outages."""

from collections import deque
from dataclasses import dataclass
import math
from typing import Iterable, Iterator, Sequence

import numpy as np
from scipy.special import chdtri

from riss_kfpci.core.problems import Problem
from riss_kfpci.core.samples import GnssFix, GnssVelocity, Sample

STATUS_FIX = 0  # sensor_msgs/NavSatStatus.STATUS_FIX: a fix is valid when status >= STATUS_FIX
REANCHOR_AGREEMENT_M = 3.0  # how closely gated fixes' innovations agree (plus 2 sigma)


@dataclass(frozen=True)
class OutageWindow:
    """A simulated GPS outage [start_ns, start_ns + duration_ns) in bag time."""

    start_ns: int
    duration_ns: int

    @property
    def end_ns(self) -> int:
        return self.start_ns + self.duration_ns

    def contains(self, stamp_ns: int) -> bool:
        return self.start_ns <= stamp_ns < self.end_ns


def in_any_outage(stamp_ns: int, outages: Iterable[OutageWindow]) -> bool:
    """True when ``stamp_ns`` falls inside one of the outage windows."""
    return any(window.contains(stamp_ns) for window in outages)


def drop_gnss_in_outages(samples: Iterable[Sample],
                         outages: Sequence[OutageWindow]) -> Iterator[Sample]:
    """Yield the samples, leaving out GPS position and velocity inside the outage windows."""
    for sample in samples:
        if isinstance(sample, (GnssFix, GnssVelocity)) and in_any_outage(sample.stamp_ns, outages):
            continue
        yield sample


def chi_square_gate(dof: int, probability: float) -> float:
    """The NIS threshold that a consistent innovation exceeds with 1 - probability."""
    return float(chdtri(dof, 1.0 - probability))  # the chi-square quantile


def fix_problem(fix: GnssFix) -> Problem | None:
    """Why a fix cannot be used, or None when it is usable."""
    if fix.status < STATUS_FIX:
        return Problem.NO_FIX_STATUS
    if not (math.isfinite(fix.lat_rad) and math.isfinite(fix.lon_rad)):
        return Problem.NON_FINITE_FIX
    if abs(fix.lat_rad) > 0.5 * math.pi or abs(fix.lon_rad) > 2.0 * math.pi:
        return Problem.FIX_OUT_OF_RANGE
    for std in (fix.std_east_m, fix.std_north_m):
        if not math.isnan(std) and not (0.0 < std < 1.0e4):
            return Problem.FIX_COVARIANCE_OUT_OF_RANGE
    return None


def velocity_problem(velocity: GnssVelocity) -> Problem | None:
    """Why a GPS velocity cannot be used, or None when it is usable."""
    if not (math.isfinite(velocity.v_east_mps) and math.isfinite(velocity.v_north_mps)):
        return Problem.NON_FINITE_VELOCITY
    if math.hypot(velocity.v_east_mps, velocity.v_north_mps) > 100.0:
        return Problem.VELOCITY_OUT_OF_RANGE
    if not math.isnan(velocity.std_mps) and not (0.0 < velocity.std_mps < 1.0e3):
        return Problem.BAD_VELOCITY_COVARIANCE
    return None


class GatedFixes:
    """
    Consecutive fixes rejected by the gate: whether they say the filter, not the GPS, is wrong.

    They do after ``count`` consecutive gated fixes that form a smooth track against the
    filter (their innovations change little from fix to fix: the filter drifted away, or the
    fixes share one offset), while moving: a stationary receiver repeats a frozen, possibly
    wrong, fix, and a jumping receiver gives scattered innovations.
    """

    def __init__(self, count: int):
        self._recent: deque[np.ndarray] = deque(maxlen=count)
        self._consecutive = 0

    def __len__(self) -> int:
        """The number of consecutive gated fixes."""
        return self._consecutive

    def agree(self, innovation: np.ndarray, std_m: float, stationary: bool) -> bool:
        """Add a gated fix's innovation (N, E); True when the last ``count`` agree."""
        self._recent.append(innovation)
        self._consecutive += 1
        if len(self._recent) < (self._recent.maxlen or 0) or stationary:
            return False
        recent = np.array(self._recent)
        step_m = float(np.max(np.linalg.norm(np.diff(recent, axis=0), axis=1)))
        return step_m <= REANCHOR_AGREEMENT_M + 2.0 * std_m

    def clear(self) -> None:
        """A fix passed the gate (or the filter was re-anchored)."""
        self._recent.clear()
        self._consecutive = 0
