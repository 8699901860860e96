"""Tests of the outage placement: the rule's guarantees, seeds, spread, what cannot fit."""

import numpy as np
import pytest

from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.gnss import OutageWindow
from riss_kfpci.core.samples import GnssVelocity, SpeedSample
from riss_kfpci.io import outages
from riss_kfpci.io.outages import moving_fraction, place_outages, PlacementRule

T0_NS = 1_000_000 * NS_PER_S  # a large epoch, as in real bags
SPEED_MPS = 10.0


def window(start_s: float, duration_s: float) -> OutageWindow:
    return OutageWindow(T0_NS + int(start_s * NS_PER_S), int(duration_s * NS_PER_S))


def speed_profile(total_s=4000, still_until_s=100, cycle_s=300, stop_s=60):
    """1 Hz odometer: standing still, then 10 m/s with a stop of stop_s every cycle_s."""
    t = np.arange(total_s, dtype=float)
    moving = (t >= still_until_s) & (((t - still_until_s) % cycle_s) < cycle_s - stop_s)
    return T0_NS + (t * NS_PER_S).astype(np.int64), np.where(moving, SPEED_MPS, 0.0)


def exact_moving_fraction(stamps_ns, speeds, w: OutageWindow) -> float:
    inside = (stamps_ns >= w.start_ns) & (stamps_ns < w.end_ns)
    return float(np.mean(speeds[inside] > 1.0))


@pytest.mark.parametrize('seed', [0, 1, None])
def test_placement_obeys_the_rule(seed):
    stamps, speeds = speed_profile()
    rule = PlacementRule(duration_s=120.0, count=10, seed=seed)
    placement = place_outages(stamps, speeds, int(stamps[0]), int(stamps[-1]), rule)
    assert placement.warning is None
    assert len(placement.windows) == 10
    assert placement.first_motion_ns == T0_NS + 100 * NS_PER_S
    assert placement.windows[0].start_ns >= placement.first_motion_ns + 120 * NS_PER_S
    assert placement.earliest_start_ns == placement.first_motion_ns + 120 * NS_PER_S
    for a, b in zip(placement.windows, placement.windows[1:]):
        assert b.start_ns - a.end_ns >= 60 * NS_PER_S
    for w, fraction in zip(placement.windows, placement.moving_fractions):
        assert w.duration_ns == 120 * NS_PER_S
        assert w.end_ns <= stamps[-1]
        assert fraction >= 0.5
        assert exact_moving_fraction(stamps, speeds, w) == pytest.approx(fraction, abs=0.02)
    again = place_outages(stamps, speeds, int(stamps[0]), int(stamps[-1]), rule)
    assert again.windows == placement.windows
    assert placement.describe(T0_NS).endswith('First motion 100 s after the bag start; '
                                              'earliest admissible start 220 s.')


def test_placement_differs_between_seeds_and_spreads_over_the_drive():
    stamps, speeds = speed_profile()
    starts = {}
    for seed in (0, 1):
        rule = PlacementRule(duration_s=60.0, count=10, seed=seed)
        placement = place_outages(stamps, speeds, int(stamps[0]), int(stamps[-1]), rule)
        starts[seed] = [w.start_ns for w in placement.windows]
        span = placement.windows[-1].end_ns - placement.windows[0].start_ns
        assert span > 0.8 * (stamps[-1] - placement.earliest_start_ns)
    assert starts[0] != starts[1]


def test_centred_placement_on_a_uniform_drive_puts_one_window_per_slot_centre():
    stamps = T0_NS + np.arange(0, 2121) * NS_PER_S
    speeds = np.full(stamps.size, SPEED_MPS)  # moving from t = 0
    rule = PlacementRule(duration_s=100.0, count=4, seed=None)
    placement = place_outages(stamps, speeds, int(stamps[0]), int(stamps[-1]), rule)
    # Admissible starts 120 ... 2020 s (1901 grid points): slots of 475 points, centres 357 s...
    starts_s = [(w.start_ns - T0_NS) / NS_PER_S for w in placement.windows]
    assert starts_s == [357.0, 832.0, 1307.0, 1782.0]


def test_placement_returns_the_maximum_that_fits_with_a_warning():
    stamps = T0_NS + np.arange(0, 1001) * NS_PER_S
    speeds = np.full(stamps.size, SPEED_MPS)
    rule = PlacementRule(duration_s=60.0, count=10, seed=3)
    placement = place_outages(stamps, speeds, int(stamps[0]), int(stamps[-1]), rule)
    # Starts in [120, 940] s, each window plus spacing takes 120 s: at most 7 windows.
    assert len(placement.windows) == 7
    assert '7 of the 10' in placement.warning
    for a, b in zip(placement.windows, placement.windows[1:]):
        assert b.start_ns - a.end_ns >= 60 * NS_PER_S


def test_placement_waits_for_the_first_heading_and_skips_standstill():
    stamps, speeds = speed_profile(total_s=3000)
    heading_ns = T0_NS + 500 * NS_PER_S
    rule = PlacementRule(duration_s=60.0, count=5, seed=0, min_moving_fraction=1.0)
    placement = place_outages(stamps, speeds, int(stamps[0]), int(stamps[-1]), rule, heading_ns)
    assert placement.earliest_start_ns == heading_ns + 120 * NS_PER_S
    assert len(placement.windows) == 5
    for w in placement.windows:
        assert exact_moving_fraction(stamps, speeds, w) == 1.0


def test_placement_without_motion_or_room_places_nothing():
    stamps = T0_NS + np.arange(0, 1000) * NS_PER_S
    still = place_outages(stamps, np.zeros(stamps.size), int(stamps[0]), int(stamps[-1]),
                          PlacementRule(60.0, 3))
    assert still.windows == () and 'never exceeds' in still.warning
    short = place_outages(stamps, np.full(stamps.size, SPEED_MPS), int(stamps[0]),
                          T0_NS + 150 * NS_PER_S, PlacementRule(60.0, 3))
    assert short.windows == () and 'no 60 s window fits' in short.warning


def test_moving_fraction_and_rule_validation():
    stamps, speeds = speed_profile()
    # Speed is interpolated linearly between the 1 Hz readings, sampled mid-second.
    assert moving_fraction(stamps, speeds, window(0.0, 99.0)) == 0.0
    assert moving_fraction(stamps, speeds, window(100.0, 100.0)) == 1.0
    assert moving_fraction(stamps, speeds, window(300.0, 100.0)) == pytest.approx(0.4, abs=0.02)
    with pytest.raises(ValueError):
        PlacementRule(duration_s=0.0, count=1)
    with pytest.raises(ValueError):
        PlacementRule(duration_s=60.0, count=0)
    text = PlacementRule(duration_s=60.0, count=10, seed=7).describe()
    assert 'seed 7' in text and '120 s' in text and '50 %' in text and '60 s of GPS' in text


def test_drive_profile_sorts_the_speeds_and_finds_the_first_heading():
    samples = [SpeedSample(3, 4.0), GnssVelocity(5, 3.0, 4.0), SpeedSample(1, 2.0),
               SpeedSample(2, float('nan')), GnssVelocity(4, 0.5, 0.5), GnssVelocity(9, 9.0, 0.0)]
    profile = outages.drive_profile(samples, heading_min_speed_mps=3.0)
    assert profile.speed_ns.tolist() == [1, 3] and profile.speed_mps.tolist() == [2.0, 4.0]
    assert profile.first_heading_ns == 5
