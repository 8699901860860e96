"""
GPS validity: fix status, finite values, covariance floors, chi-square gating, simulated outages.
"""

from dataclasses import dataclass
import math

from scipy.special import chdtri

from riss_kfpci.core.problems import Problem
from riss_kfpci.core.samples import GnssFix, GnssVelocity, Sample

STATUS_FIX = 0  # sensor_msgs/NavSatStatus.STATUS_FIX: a fix is valid when status >= STATUS_FIX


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


def in_any_outage(stamp_ns: int, outages) -> bool:
    """True when ``stamp_ns`` falls inside one of the outage windows."""
    return any(window.contains(stamp_ns) for window in outages)


def drop_gnss_in_outages(samples, outages):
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


def is_gnss(sample: Sample) -> bool:
    """True for GPS position or velocity samples."""
    return isinstance(sample, (GnssFix, GnssVelocity))

