"""
What the track of the GPS fixes says without GPS velocity: the heading, and velocities.

- ``TrackHeading``: the azimuth before it is known, from the fixes over the stretch driven
  (at least ``heading_init_min_distance_m``, at most 5 times that), at any speed and also
  while reversing. The mechanization
  before the heading runs in an arbitrary azimuth frame; the dead-reckoned track d_i (odometer
  speed and gyro) and the fixes p_i over the same stretch differ by a rotation delta (and noise).
  With positions as complex numbers n + i e (azimuth clockwise from north), the least-squares
  rotation of the centred tracks is delta = arg(sum conj(d_i) p_i) (2D Procrustes), so turns
  inside the stretch help instead of hurting. Its std: the two-point form
  sqrt(2) sigma / L of a straight stretch of the same spread (L^2 = 12 mean |d_i|^2), with sigma
  the larger of the fixes' std and the fit's residual (GPS errors are correlated over the
  stretch: the n fixes are not n independent looks).
- ``TurnedHeading``: whether the GPS course says the heading in use is turned round (say, it
  was initialized while backing out of a parking space on an odometer that reads no sign):
  ``HEADING_LOST_EPOCHS`` courses in a row more than ``HEADING_LOST_RAD`` off it, counted only at
  speeds no car reverses at (``direction.FORWARD_SPEED_MPS``, GPS and odometer alike), where the
  heading must follow the course. The velocity updates cannot turn a heading off by more than
  their gate allows; the engine starts it again from the GPS velocity.
- ``FixVelocity``: an ENU velocity at a fix from it and the newest earlier fix at least
  ``fix_velocity_min_distance_m`` away (causal). The chord between them points along the
  heading at the middle of the stretch; the filter's own azimuth change dA over it (the gyro's)
  turns it to the heading at the newer fix, and the chord length over an arc of that turn
  gives the speed: v = |p2 - p1| / (dt sinc(dA / 2)) along A_chord + dA / 2. Std per axis
  sqrt(s1^2 + s2^2) / dt.
"""

from collections import deque
import math

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.direction import FORWARD_SPEED_MPS
from riss_kfpci.core.earth import LocalTangentPlane
from riss_kfpci.core.frames import azimuth_from_velocity, wrap_pi
from riss_kfpci.core.samples import GnssFix, GnssVelocity

MAX_TRACK_FIXES = 600           # the most fixes one heading fit uses
MAX_TRACK_LENGTHS = 5           # ... over at most this many heading_init_min_distance_m
MAX_FIX_VELOCITY_TURN_RAD = math.radians(90.0)  # a longer arc says little about the heading
HEADING_LOST_RAD = math.radians(90.0)  # a GPS course this far off the heading, at speed, ...
HEADING_LOST_EPOCHS = 3                # ... this many times running: the heading is lost


class TrackHeading:
    """The azimuth from the fixes and the dead-reckoned track over the last stretch driven."""

    def __init__(self, config: EngineConfig):
        self.config = config
        self._plane: LocalTangentPlane | None = None
        self._north_m = 0.0   # the dead-reckoned position in the mechanization's azimuth frame
        self._east_m = 0.0
        self._path_m = 0.0    # distance driven (forward or back)
        # (fix north, fix east, dead-reckoned north, east, path, fix std) of recent fixes
        self._fixes: deque[tuple[float, float, float, float, float, float]] = deque(
            maxlen=MAX_TRACK_FIXES)

    def advance(self, speed_mps: float, azimuth_rad: float, dt_s: float) -> None:
        """Dead-reckon one gyro sample (speed < 0 reversing) in the mechanization's frame."""
        if speed_mps != 0.0:
            self._north_m += speed_mps * math.cos(azimuth_rad) * dt_s
            self._east_m += speed_mps * math.sin(azimuth_rad) * dt_s
            self._path_m += abs(speed_mps) * dt_s

    def add_fix(self, fix: GnssFix, std_m: float) -> None:
        """A usable fix (its std: the larger of north and east)."""
        if self._plane is None:
            self._plane = LocalTangentPlane(fix.lat_rad, fix.lon_rad)
        east, north, _ = self._plane.point_to_enu(fix.lat_rad, fix.lon_rad, 0.0)
        fixes = self._fixes
        fixes.append((north, east, self._north_m, self._east_m, self._path_m, std_m))
        longest_m = MAX_TRACK_LENGTHS * self.config.heading_init_min_distance_m
        while len(fixes) > 2 and self._path_m - fixes[1][4] >= longest_m:
            fixes.popleft()

    def offset(self) -> tuple[float, float] | None:
        """
        (delta, std) (rad): true azimuth = the mechanization's + delta; None until known.

        Known once the stretch is ``heading_init_min_distance_m`` long and the std is below
        ``heading_init_max_std_rad``.
        """
        fixes = self._fixes
        config = self.config
        if len(fixes) < 2 or fixes[-1][4] - fixes[0][4] < config.heading_init_min_distance_m:
            return None
        count = len(fixes)
        fix_n = sum(f[0] for f in fixes) / count
        fix_e = sum(f[1] for f in fixes) / count
        dr_n = sum(f[2] for f in fixes) / count
        dr_e = sum(f[3] for f in fixes) / count
        cross = dot = spread = 0.0
        for f in fixes:
            pn, pe, dn, de = f[0] - fix_n, f[1] - fix_e, f[2] - dr_n, f[3] - dr_e
            dot += dn * pn + de * pe        # real part of conj(d) p, with z = n + i e
            cross += dn * pe - de * pn      # imaginary part
            spread += dn * dn + de * de
        if spread <= 0.0:
            return None
        delta = math.atan2(cross, dot)
        cos_d, sin_d = math.cos(delta), math.sin(delta)
        residual = 0.0
        for f in fixes:
            dn, de = f[2] - dr_n, f[3] - dr_e
            residual += ((f[0] - fix_n) - (dn * cos_d - de * sin_d)) ** 2 + (
                (f[1] - fix_e) - (dn * sin_d + de * cos_d)) ** 2
        sigma = max(max(f[5] for f in fixes), math.sqrt(residual / (2.0 * count)))
        length = math.sqrt(12.0 * spread / count)
        std = math.sqrt(2.0) * sigma / length
        if std > config.heading_init_max_std_rad:
            return None
        return delta, std

    def clear(self) -> None:
        """Forget the fixes (the heading is known; or start over)."""
        self._fixes.clear()


class TurnedHeading:
    """Counts the GPS courses at speed that say the heading is turned round."""

    def __init__(self) -> None:
        self._against = 0  # courses in a row off the heading

    def lost(self, velocity: GnssVelocity, heading_rad: float, odometer_mps: float) -> bool:
        """
        One GPS velocity against the heading in use and the signed odometer speed.

        :return: True at the ``HEADING_LOST_EPOCHS``-th course in a row off it (the count then
            starts again).
        """
        gnss_speed = math.hypot(velocity.v_east_mps, velocity.v_north_mps)
        if min(gnss_speed, abs(odometer_mps)) < FORWARD_SPEED_MPS:
            return False
        expected = heading_rad + (math.pi if odometer_mps < 0.0 else 0.0)
        course = azimuth_from_velocity(velocity.v_east_mps, velocity.v_north_mps)
        if abs(wrap_pi(course - expected)) <= HEADING_LOST_RAD:
            self._against = 0
            return False
        self._against += 1
        if self._against < HEADING_LOST_EPOCHS:
            return False
        self._against = 0
        return True


class FixVelocity:
    """Velocities from pairs of fixes far enough apart, for when there is no GPS velocity."""

    def __init__(self, config: EngineConfig):
        self.config = config
        self._plane: LocalTangentPlane | None = None
        # (stamp, north, east, std, the filter's azimuth at the fix) of recent fixes
        self._fixes: deque[tuple[int, float, float, float, float]] = deque()
        self.baseline_mid_ns = 0  # of the last velocity: the middle of its two fixes' stamps

    def add(self, fix: GnssFix, std_m: float, azimuth_rad: float) -> GnssVelocity | None:
        """Take a fix the filter accepted; the velocity at it, when a baseline is long enough."""
        if self._plane is None:
            self._plane = LocalTangentPlane(fix.lat_rad, fix.lon_rad)
        east, north, _ = self._plane.point_to_enu(fix.lat_rad, fix.lon_rad, 0.0)
        config, fixes = self.config, self._fixes
        oldest_ns = fix.stamp_ns - int(config.fix_velocity_max_baseline_s * NS_PER_S)
        while fixes and fixes[0][0] < oldest_ns:
            fixes.popleft()
        velocity = None
        for stamp_ns, n1, e1, std1, azimuth1 in reversed(fixes):
            chord_n, chord_e = north - n1, east - e1
            chord_m = math.hypot(chord_n, chord_e)
            if chord_m < config.fix_velocity_min_distance_m:
                continue
            dt_s = (fix.stamp_ns - stamp_ns) / NS_PER_S
            turn = wrap_pi(azimuth_rad - azimuth1)
            if dt_s > 0.0 and abs(turn) <= MAX_FIX_VELOCITY_TURN_RAD:
                half = 0.5 * turn
                speed = chord_m / dt_s * (half / math.sin(half) if half != 0.0 else 1.0)
                course = azimuth_from_velocity(chord_e, chord_n) + half
                velocity = GnssVelocity(fix.stamp_ns, speed * math.sin(course),
                                        speed * math.cos(course),
                                        math.sqrt(std1 ** 2 + std_m ** 2) / dt_s)
                self.baseline_mid_ns = (stamp_ns + fix.stamp_ns) // 2
            break
        fixes.append((fix.stamp_ns, north, east, std_m, azimuth_rad))
        return velocity

    def clear(self) -> None:
        """Forget the fixes (after an outage, a reset)."""
        self._fixes.clear()
