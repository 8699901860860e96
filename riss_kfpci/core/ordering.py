"""
Stamp order of the inputs restored before the engine, within a window of stamp time.

DDS delivers each topic in order, but the executor serves the subscriptions in its own order,
so a GPS fix can be taken before gyro samples stamped earlier (more so when the node is behind
and the gyro queue holds a backlog), and under scheduling jitter a speed sample can arrive after
a gyro sample stamped later. Samples are released in the order of the offline replay
(``io.bags.read_bag``: by stamp, ties in ``samples.TIE_RANK`` order) once the gyro stream has
passed their stamp by ``delay_ns``. With no delay a gyro sample is processed at once and only
samples stamped ahead of the gyro stream wait; a delay makes the order immune to arrival jitter
up to that size, at the price of that much output latency. Gyro samples are first moved to
the instant they measure (``imu_stamp_delay_s`` before their stamps: a filtered yaw rate, a
driver that stamps on receipt), so the order is that of the measurements and the engine's time
is the vehicle's.
"""

from dataclasses import replace
import heapq
import itertools

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.samples import GyroSample, Sample, TIE_RANK

HOLD_LIMIT_S = 10.0  # inputs stamped further ahead of the gyro are not held back
CLOCK_START_SAMPLES = 10    # the clock starts at the first stamp with this many (itself too)
CLOCK_START_SPAN_S = 10.0   # within this span from it; earlier ones are glitches (a stamp of 0)
CLOCK_START_KEPT = 64       # the smallest stamps kept (more glitches than this: the smallest)


class ClockStart:
    """
    The earliest stamp of a stream that is not a glitch, in bounded memory.

    The minimum takes one message stamped 0 (a driver before its time sync) or a stale one for
    the start, and outages placed relative to it (``riss_kfpci_replay --outage``) miss the
    drive. The start is the first of the ``CLOCK_START_KEPT`` smallest stamps with
    ``CLOCK_START_SAMPLES`` stamps within ``CLOCK_START_SPAN_S`` from it; the smallest when none
    has (a short stream).
    """

    def __init__(self) -> None:
        self._negated: list[int] = []  # the smallest stamps, negated: a heap of the largest

    def add(self, stamp_ns: int) -> None:
        """Take one stamp."""
        heap = self._negated
        if len(heap) < CLOCK_START_KEPT:
            heapq.heappush(heap, -stamp_ns)
        elif stamp_ns < -heap[0]:
            heapq.heapreplace(heap, -stamp_ns)

    def start_ns(self) -> int | None:
        """The start of the clock (None: no stamp)."""
        smallest = sorted(-stamp for stamp in self._negated)
        span_ns = round(CLOCK_START_SPAN_S * NS_PER_S)
        last = CLOCK_START_SAMPLES - 1
        for k in range(len(smallest) - last):
            if smallest[k + last] - smallest[k] <= span_ns:
                return smallest[k]
        return smallest[0] if smallest else None


class StampOrderBuffer:
    """
    Holds samples until the gyro stream is ``delay_ns`` past them; releases them in order.

    :param delay_ns: how far behind the newest gyro stamp samples are released.
    :param hold_limit_ns: a non-gyro sample stamped further ahead of the newest gyro sample is
        not held (clock offsets between sensors, or the gyro silent): it is released at once.
    :param jump_back_ns: a gyro stamp this far behind the newest one is a jump back in time (a
        bag loop): everything held is released before it.
    :param max_held: bound on the held samples (the gyro silent for long).
    :param imu_delay_ns: gyro samples are taken as measured this long before their stamps.
    """

    def __init__(self, delay_ns: int, hold_limit_ns: int, jump_back_ns: int,
                 max_held: int = 10000, imu_delay_ns: int = 0) -> None:
        self.delay_ns = delay_ns
        self.imu_delay_ns = imu_delay_ns
        self.hold_limit_ns = hold_limit_ns
        self.jump_back_ns = jump_back_ns
        self.max_held = max_held
        self.last_gyro_ns: int | None = None
        self._held: list[tuple[int, int, int, Sample]] = []
        self._sequence = itertools.count()

    @classmethod
    def for_inputs(cls, config: EngineConfig, delay_s: float = 0.0) -> 'StampOrderBuffer':
        """The buffer in front of an engine (node and replay): ``delay_s`` behind the gyro."""
        return cls(round(delay_s * NS_PER_S), round(HOLD_LIMIT_S * NS_PER_S),
                   round(config.time_jump_back_s * NS_PER_S),
                   imu_delay_ns=round(config.imu_stamp_delay_s * NS_PER_S))

    def __len__(self) -> int:
        return len(self._held)

    def push(self, sample: Sample) -> list[Sample]:
        """Add a sample; return the samples to process now, in order."""
        if self.imu_delay_ns and type(sample) is GyroSample:
            sample = replace(sample, stamp_ns=sample.stamp_ns - self.imu_delay_ns)
        if not self._held and self.delay_ns == 0:
            # Nothing held and no delay (the replay, the node's default): a sample that need
            # not wait is released at once, without the heap.
            stamp_ns, last = sample.stamp_ns, self.last_gyro_ns
            if type(sample) is GyroSample:
                if last is None or stamp_ns > last or stamp_ns < last - self.jump_back_ns:
                    self.last_gyro_ns = stamp_ns
                return [sample]
            if last is None or stamp_ns <= last or stamp_ns - last > self.hold_limit_ns:
                return [sample]
        out = []
        if isinstance(sample, GyroSample):
            last = self.last_gyro_ns
            if last is not None and sample.stamp_ns < last - self.jump_back_ns:
                out = self.flush()
                last = None
            self.last_gyro_ns = sample.stamp_ns if last is None else max(last, sample.stamp_ns)
        elif self.last_gyro_ns is None:
            return [sample]  # nothing to order against yet
        elif sample.stamp_ns - self.last_gyro_ns > self.hold_limit_ns:
            return self.flush() + [sample]  # everything held is stamped before it
        heapq.heappush(self._held, (sample.stamp_ns, TIE_RANK[type(sample)], next(self._sequence),
                                    sample))
        if len(self._held) > self.max_held:
            return out + self.flush()
        until_ns = self.last_gyro_ns - self.delay_ns
        while self._held and self._held[0][0] <= until_ns:
            out.append(heapq.heappop(self._held)[3])
        return out

    def flush(self) -> list[Sample]:
        """Release everything held, in order."""
        out = [entry[3] for entry in sorted(self._held)]
        self._held.clear()
        return out

    def clear(self) -> None:
        """Forget the held samples and the gyro time (engine reset)."""
        self._held.clear()
        self.last_gyro_ns = None
