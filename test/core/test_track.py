"""Tests of the heading from the track of the fixes and of velocities from pairs of fixes."""

import math

import numpy as np
import pytest

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.earth import LocalTangentPlane
from riss_kfpci.core.frames import wrap_pi
from riss_kfpci.core.samples import GnssFix, GnssVelocity
from riss_kfpci.core.track import FixVelocity, TrackHeading, TurnedHeading

NS = 1_000_000_000
PLANE = LocalTangentPlane(math.radians(44.2), math.radians(-76.5))


def fix_at(stamp_ns: int, east_m: float, north_m: float) -> GnssFix:
    lat, lon, _ = PLANE.to_geodetic(east_m, north_m)
    return GnssFix(stamp_ns, float(lat), float(lon), 0.0, 0, 1.0, 1.0)


def drive(track: TrackHeading, azimuth0: float, speed_mps: float, rate_radps: float,
          duration_s: float, frame_offset: float, rng, noise_m: float = 1.0,
          fix_period_s: float = 0.4):
    """Drive an arc; the track sees the mechanization's azimuth (true - frame_offset)."""
    dt_s, east, north, azimuth, t_s, next_fix_s = 0.01, 0.0, 0.0, azimuth0, 0.0, 0.0
    result = None
    while t_s < duration_s and result is None:
        if t_s >= next_fix_s:
            track.add_fix(fix_at(int(t_s * NS), east + rng.normal(0, noise_m),
                                 north + rng.normal(0, noise_m)), noise_m)
            result = track.offset()
            next_fix_s += fix_period_s
        track.advance(speed_mps, azimuth - frame_offset, dt_s)
        east += speed_mps * math.sin(azimuth) * dt_s
        north += speed_mps * math.cos(azimuth) * dt_s
        azimuth -= rate_radps * dt_s  # a counter-clockwise turn lowers the azimuth
        t_s += dt_s
    return result, t_s


@pytest.mark.parametrize('speed_mps, rate_radps', [(1.0, 0.0), (1.0, 0.05), (8.0, 0.2),
                                                   (-1.0, 0.0), (-0.8, -0.03)])
def test_the_track_gives_the_heading_of_a_slow_robot_and_of_a_reversing_car(speed_mps,
                                                                             rate_radps):
    """Straight, curved (even a whole circle) or backwards: the offset of the frames."""
    rng = np.random.default_rng(11)
    for frame_offset in (0.7, -2.5):
        track = TrackHeading(EngineConfig())
        result, t_s = drive(track, 1.0, speed_mps, rate_radps, 120.0, frame_offset, rng)
        assert result is not None, 'no heading within 120 s'
        delta, std = result
        assert std <= EngineConfig().heading_init_max_std_rad
        assert abs(wrap_pi(delta - frame_offset)) <= 3.0 * std
        assert abs(speed_mps) * t_s >= EngineConfig().heading_init_min_distance_m


def test_standing_still_gives_no_heading():
    rng = np.random.default_rng(2)
    track = TrackHeading(EngineConfig())
    result, _ = drive(track, 0.0, 0.0, 0.0, 60.0, 0.3, rng)
    assert result is None


def test_a_velocity_from_two_fixes_on_an_arc_is_the_velocity_at_the_newer_one():
    """Chord, turned by half the turn, lengthened to the arc: exact on a noise-free arc."""
    config = EngineConfig(fix_velocity_min_distance_m=5.0, fix_velocity_max_baseline_s=5.0)
    fixes = FixVelocity(config)
    speed, rate, azimuth0 = 10.0, 0.2, 0.3   # 10 m/s, turning left at 0.2 rad/s
    radius = speed / rate
    velocity = None
    for i in range(3):
        t_s = float(i)
        azimuth = azimuth0 - rate * t_s
        # Centre of the left turn: 90 deg left of the heading at t = 0.
        centre = (radius * math.sin(azimuth0 - math.pi / 2),
                  radius * math.cos(azimuth0 - math.pi / 2))
        east = centre[0] + radius * math.sin(azimuth + math.pi / 2)
        north = centre[1] + radius * math.cos(azimuth + math.pi / 2)
        velocity = fixes.add(fix_at(int(t_s * NS), east, north), 1.0, azimuth)
        if i == 0:
            assert velocity is None
    assert velocity is not None
    azimuth = azimuth0 - rate * 2.0
    assert velocity.v_east_mps == pytest.approx(speed * math.sin(azimuth), abs=2e-3)
    assert velocity.v_north_mps == pytest.approx(speed * math.cos(azimuth), abs=2e-3)
    assert velocity.std_mps == pytest.approx(math.sqrt(2.0) / 1.0)  # the newest 1 s pair


def test_no_velocity_from_fixes_too_close_or_too_old():
    fixes = FixVelocity(EngineConfig(fix_velocity_min_distance_m=5.0,
                                     fix_velocity_max_baseline_s=2.0))
    assert fixes.add(fix_at(0, 0.0, 0.0), 1.0, 0.0) is None
    assert fixes.add(fix_at(NS, 0.0, 2.0), 1.0, 0.0) is None       # 2 m: too close
    assert fixes.add(fix_at(5 * NS, 0.0, 20.0), 1.0, 0.0) is None  # 4 s: too old
    velocity = fixes.add(fix_at(6 * NS, 0.0, 26.0), 1.0, 0.0)
    assert velocity is not None and velocity.v_north_mps == pytest.approx(6.0, abs=1e-6)


def test_a_heading_turned_round_is_lost_at_the_third_course_at_speed():
    turned = TurnedHeading()
    south = GnssVelocity(0, 0.0, -8.0, 0.1)  # the car drives south ...
    north_rad = 0.0                          # ... on a heading of north
    assert [turned.lost(south, north_rad, 8.0) for _ in range(4)] == [False, False, True, False]
    assert not turned.lost(south, north_rad, -8.0)  # reversing at 8 m/s: the course fits
    for _ in range(2):
        turned.lost(south, north_rad, 8.0)
    assert not turned.lost(GnssVelocity(0, 8.0, 0.0, 0.1), north_rad, 8.0)  # 90 deg: it fits
    assert not turned.lost(south, north_rad, 8.0)  # the count started again
    slow = GnssVelocity(0, 0.0, -3.0, 0.1)  # a car may reverse this fast: says nothing
    assert not any(turned.lost(slow, north_rad, 3.0) for _ in range(5))
