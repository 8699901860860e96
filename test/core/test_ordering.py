"""Tests of the stamp-order buffer between the gyro stream and the other inputs (no DDS)."""

import random

from riss_kfpci.core.ordering import ClockStart, StampOrderBuffer
from riss_kfpci.core.samples import GnssFix, GnssVelocity, GyroSample, SpeedSample, TIE_RANK

MS = 1_000_000


def gyro(ms: int) -> GyroSample:
    return GyroSample(ms * MS, 0.0)


def speed(ms: int) -> SpeedSample:
    return SpeedSample(ms * MS, 1.0)


def fix(ms: int) -> GnssFix:
    return GnssFix(ms * MS, 0.7, -1.3, 90.0)


def velocity(ms: int) -> GnssVelocity:
    return GnssVelocity(ms * MS, 1.0, 0.0)


def buffer(delay_ms: int = 0) -> StampOrderBuffer:
    return StampOrderBuffer(delay_ns=delay_ms * MS, hold_limit_ns=2000 * MS,
                            jump_back_ns=1000 * MS)


def offline_key(sample):
    return sample.stamp_ns, TIE_RANK[type(sample)]


def test_a_gyro_backlog_is_undone():
    # The gyro queue lags by 0-0.8 s (jittered, never reordered); the other topics arrive on
    # time, so they are taken before the gyro samples stamped earlier.
    rng = random.Random(4)
    gyros = [gyro(t) for t in range(0, 5000, 10)]
    lag_ms = 0
    arrivals = []
    for sample in gyros:
        lag_ms = min(max(lag_ms + rng.choice((-10, 0, 10)), 0), 800)
        arrivals.append((sample.stamp_ns + lag_ms * MS, 0, sample))
    others = ([speed(t) for t in range(1000, 5000, 100)]
              + [fix(t) for t in range(1000, 5000, 1000)]
              + [velocity(t) for t in range(1000, 5000, 1000)])
    arrivals += [(sample.stamp_ns, 1, sample) for sample in others]
    arrivals.sort(key=lambda a: a[:2])
    order = buffer()
    released = [s for *_, sample in arrivals for s in order.push(sample)] + order.flush()
    assert released == sorted(gyros + others, key=offline_key)


def test_gyro_samples_are_ordered_at_the_instant_they_measure():
    # imu_stamp_delay_s 0.15 s: the gyro stamped 150 ms late is moved back, and a fix stamped
    # between its instant and its stamp comes after it
    order = StampOrderBuffer(delay_ns=0, hold_limit_ns=2000 * MS, jump_back_ns=1000 * MS,
                             imu_delay_ns=150 * MS)
    assert order.push(gyro(1000)) == [gyro(850)]
    assert order.push(fix(900)) == []
    assert order.push(gyro(1100)) == [fix(900), gyro(950)]


def test_ties_go_gyro_first_then_speed_fix_velocity():
    order = buffer()
    assert order.push(gyro(0)) == [gyro(0)]
    assert order.push(velocity(10)) == []
    assert order.push(fix(10)) == []
    assert order.push(speed(10)) == []
    assert order.push(gyro(10)) == [gyro(10), speed(10), fix(10), velocity(10)]
    assert len(order) == 0


def test_samples_behind_the_gyro_pass_at_once():
    order = buffer()
    order.push(gyro(100))
    assert order.push(fix(50)) == [fix(50)]
    assert order.push(speed(100)) == [speed(100)]


def test_nothing_is_held_before_the_first_gyro_sample():
    order = buffer()
    assert order.push(fix(500)) == [fix(500)]
    assert order.push(gyro(0)) == [gyro(0)]


def test_a_sample_far_ahead_is_released_with_everything_held():
    order = buffer()
    order.push(gyro(0))
    assert order.push(speed(1500)) == []
    assert order.push(fix(2500)) == [speed(1500), fix(2500)]


def test_a_jump_back_releases_the_held_samples_first():
    order = buffer()
    order.push(gyro(5000))
    order.push(fix(5500))
    assert order.push(gyro(0)) == [fix(5500), gyro(0)]
    assert order.last_gyro_ns == 0
    assert order.push(speed(5)) == []


def test_the_held_samples_are_bounded():
    order = StampOrderBuffer(delay_ns=0, hold_limit_ns=2000 * MS, jump_back_ns=1000 * MS,
                             max_held=3)
    order.push(gyro(0))
    assert [order.push(speed(t)) for t in (1, 2, 3)] == [[], [], []]
    assert order.push(speed(4)) == [speed(1), speed(2), speed(3), speed(4)]


def test_clear_forgets_the_gyro_time():
    order = buffer()
    order.push(gyro(10))
    order.push(fix(20))
    order.clear()
    assert len(order) == 0
    assert order.push(fix(30)) == [fix(30)]


def test_a_delay_absorbs_arrival_jitter_across_topics():
    # Every sample arrives up to 40 ms late, independently; a 50 ms window restores the order
    # (after the first gyro sample: nothing is held before it).
    rng = random.Random(7)
    samples = ([gyro(t) for t in range(0, 3000, 10)] + [speed(t) for t in range(103, 3000, 100)]
               + [fix(t) for t in range(1000, 3000, 1000)]
               + [velocity(t) for t in range(1000, 3000, 1000)])
    arrivals = sorted(samples, key=lambda s: s.stamp_ns + rng.randrange(0, 40) * MS)
    order = buffer(delay_ms=50)
    released = [s for sample in arrivals for s in order.push(sample)]
    assert len(order) > 0  # the last 50 ms wait for later gyro samples
    released += order.flush()
    assert released == sorted(samples, key=offline_key)


def test_a_delay_holds_gyro_samples_too():
    order = buffer(delay_ms=50)
    assert order.push(gyro(0)) == []
    assert order.push(gyro(10)) == []
    assert order.push(speed(5)) == []
    assert order.push(gyro(60)) == [gyro(0), speed(5), gyro(10)]
    assert order.push(speed(8)) == [speed(8)]  # later than the window: released at once


def test_the_clock_starts_at_the_first_stamp_that_is_no_glitch():
    """Stamps of 0 and a stale one before a 10 Hz stream: the stream's first stamp."""
    t0 = 1_700_000_000 * 1_000_000_000
    clock = ClockStart()
    assert clock.start_ns() is None
    for stamp in [t0 + k * 100 * MS for k in range(500)] + [0, 0, t0 - 30_000 * MS]:
        clock.add(stamp)
    assert clock.start_ns() == t0
    short = ClockStart()
    for stamp in (5, 3, 9):
        short.add(stamp)
    assert short.start_ns() == 3  # too few to tell: the smallest
