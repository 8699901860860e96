"""GPS validity: fix status, finite values, covariance, chi-square gate, simulated outages."""

from collections import deque
from dataclasses import dataclass, replace
import math
from typing import Iterable, Iterator, Sequence

import numpy as np
from scipy.special import chdtri

from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.earth import LocalTangentPlane
from riss_kfpci.core.frames import body_to_enu
from riss_kfpci.core.problems import Problem
from riss_kfpci.core.samples import GnssFix, GnssVelocity, Sample

STATUS_FIX = 0  # sensor_msgs/NavSatStatus.STATUS_FIX: a fix is valid when status >= STATUS_FIX
# Heights a car's fix can have (ellipsoidal: the shore of the Dead Sea is at -430 m, the geoid
# within 110 m of the ellipsoid; the highest roads near 5800 m). Beyond them the receiver is wrong.
MIN_ALTITUDE_M = -1000.0
MAX_ALTITUDE_M = 9000.0
DECIMATION_TOLERANCE = 0.25  # of gnss_update_interval_s: a shorter gap is a faster receiver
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
    if abs(fix.lat_rad) > 0.5 * math.pi or abs(fix.lon_rad) > math.pi:
        return Problem.FIX_OUT_OF_RANGE
    if fix.lat_rad == 0.0 and fix.lon_rad == 0.0:
        # What some drivers publish, with a fix status, before the receiver has one; as a
        # first fix it would set the datum 10 000 km away until re-anchoring.
        return Problem.FIX_AT_ZERO_ZERO
    for std in (fix.std_east_m, fix.std_north_m):
        if not math.isnan(std) and not (0.0 < std < 1.0e4):
            return Problem.FIX_COVARIANCE_OUT_OF_RANGE
    return None


def altitude_problem(alt_m: float) -> Problem | None:
    """Why a fix's altitude cannot be used (its position still can), or None."""
    if not math.isfinite(alt_m):
        return Problem.NON_FINITE_ALTITUDE
    if not MIN_ALTITUDE_M <= alt_m <= MAX_ALTITUDE_M:
        return Problem.ALTITUDE_OUT_OF_RANGE
    return None


def fix_at_vehicle(fix: GnssFix, azimuth_rad: float, forward_m: float,
                   left_m: float) -> GnssFix:
    """
    The antenna's fix moved to the vehicle frame, the antenna (forward, left) of it.

    At the fix's altitude, or at the ellipsoid when that is one the engine mends (NaN, out of
    range: ``altitude_problem``), which changes metres of offset by micrometres.
    """
    east_m, north_m = body_to_enu(forward_m, left_m, azimuth_rad)
    alt_m = fix.alt_m if altitude_problem(fix.alt_m) is None else 0.0
    lat, lon, _ = LocalTangentPlane(fix.lat_rad, fix.lon_rad, alt_m).to_geodetic(
        -east_m, -north_m)
    return replace(fix, lat_rad=float(lat), lon_rad=float(lon))


def velocity_at_vehicle(velocity: GnssVelocity, azimuth_rad: float, yaw_rate_radps: float,
                        forward_m: float, left_m: float) -> GnssVelocity:
    """
    The antenna's velocity less its turning about the vehicle frame: v - w x r.

    w is the yaw rate (counter-clockwise about up), r = (forward, left) the antenna's offset:
    w x r = w (-left, forward) in the vehicle frame.
    """
    east, north = body_to_enu(-yaw_rate_radps * left_m, yaw_rate_radps * forward_m, azimuth_rad)
    return replace(velocity, v_east_mps=velocity.v_east_mps - east,
                   v_north_mps=velocity.v_north_mps - north)


def std_or_default(std: float, default: float, floor: float) -> float:
    """A reported std (floored), or the default (floored) when the receiver reported none."""
    if math.isnan(std):
        return max(default, floor)
    return max(std, floor)


def velocity_problem(velocity: GnssVelocity) -> Problem | None:
    """Why a GPS velocity cannot be used, or None when it is usable."""
    if not (math.isfinite(velocity.v_east_mps) and math.isfinite(velocity.v_north_mps)):
        return Problem.NON_FINITE_VELOCITY
    if math.hypot(velocity.v_east_mps, velocity.v_north_mps) > 100.0:
        return Problem.VELOCITY_OUT_OF_RANGE
    if not math.isnan(velocity.std_mps) and not (0.0 < velocity.std_mps < 1.0e3):
        return Problem.BAD_VELOCITY_COVARIANCE
    return None


def steps_agree(innovations: np.ndarray, std_m: float) -> bool:
    """
    Whether fix innovations (N, E rows, mechanization minus fix) form a smooth track.

    Consecutive ones may differ by REANCHOR_AGREEMENT_M plus 2 sigma: the mechanization moves
    with the car, so a steady offset (a drifted filter, or a receiver that jumped and stays)
    gives small steps, a multipath jump or a scattering receiver a large one.
    """
    step_m = float(np.max(np.linalg.norm(np.diff(innovations, axis=0), axis=1)))
    return step_m <= REANCHOR_AGREEMENT_M + 2.0 * std_m


class GatedFixes:
    """
    Consecutive fixes rejected by the gate: whether they say the filter, not the GPS, is wrong.

    They do after ``count`` consecutive gated fixes that form a smooth track against the
    filter (``steps_agree``: the filter drifted away, or the fixes share one offset), while
    moving: a stationary receiver repeats a frozen, possibly wrong, fix.
    """

    def __init__(self, max_count: int):
        self._recent: deque[np.ndarray] = deque(maxlen=max_count)
        self._consecutive = 0

    def __len__(self) -> int:
        """The number of consecutive gated fixes."""
        return self._consecutive

    def agree(self, innovation: np.ndarray, std_m: float, stationary: bool,
              count: int) -> bool:
        """Add a gated fix's innovation (N, E); True when the last ``count`` agree."""
        self._recent.append(innovation)
        self._consecutive += 1
        if len(self._recent) < count or stationary:
            return False
        return steps_agree(np.array(self._recent)[-count:], std_m)

    def clear(self) -> None:
        """A fix passed the gate (or the filter was re-anchored)."""
        self._recent.clear()
        self._consecutive = 0


class GnssDecimator:
    """
    One GPS measurement per ``gnss_update_interval_s`` of a faster receiver.

    A measurement closer than ``DECIMATION_TOLERANCE`` of the interval to the last one kept is
    skipped (a 10 Hz receiver: every eighth kept; a 1 Hz one's stamp jitter keeps every one).
    One older than the last kept is kept (the later checks judge it: a loop, a stale one).
    """

    def __init__(self, interval_s: float) -> None:
        self.interval_ns = round(interval_s * (1.0 - DECIMATION_TOLERANCE) * NS_PER_S)
        self._last_ns: int | None = None
        self.skipped = 0

    def keep(self, stamp_ns: int) -> bool:
        """Whether to use a measurement at ``stamp_ns``."""
        last = self._last_ns
        if last is not None and 0 <= stamp_ns - last < self.interval_ns:
            self.skipped += 1
            return False
        self._last_ns = stamp_ns
        return True


class ReturningFixes:
    """
    After an outage, the returning fixes wait until ``count`` in a row agree with each other.

    A multipath burst can be what GPS comes back with, and the large covariance of an outage
    lets any fix in: one bad fix would move the filter far and shrink its covariance, and the
    good fixes after it would be gated (a 17.7 m error with a 2.4 m std on the embedded drive).
    So the first fixes are not used until ``count`` consecutive ones agree (``steps_agree`` of
    their innovations against the mechanization, which moves with the car); a fix that breaks
    the run drops the fixes before it, and the run starts again from it.
    """

    def __init__(self, count: int):
        self.count = count
        self._run: list[tuple[np.ndarray, float]] = []  # (innovation, std) of each fix

    def __len__(self) -> int:
        """The fixes waiting in the current run."""
        return len(self._run)

    def add(self, innovation: np.ndarray, std_m: float) -> tuple[bool, int]:
        """Add a returning fix; (whether the run is complete, how many fixes it dropped)."""
        dropped = 0
        if self._run:
            last, last_std_m = self._run[-1]
            if not steps_agree(np.array([last, innovation]), max(std_m, last_std_m)):
                dropped = len(self._run)
                self._run.clear()
        self._run.append((innovation, std_m))
        return len(self._run) >= self.count, dropped

    def clear(self) -> None:
        """The run was used, or GPS is not returning any more."""
        self._run.clear()
