"""
Helpers of the DDS tests: a synthetic drive, input bags with faults, processes, a collector.

Every node test runs the real node and player in their own processes over DDS, on a ROS domain
of its own (``ROS_DOMAIN_ID`` picked per test) restricted to localhost.
"""

from dataclasses import dataclass, field, replace
import itertools
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time
from typing import Callable, Iterable, Sequence

import numpy as np

from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.earth import EARTH_RATE_RADPS, LocalTangentPlane
from riss_kfpci.core.samples import (
    GnssFix,
    GnssVelocity,
    GyroSample,
    ReferencePose,
    Sample,
    SpeedSample,
)
from riss_kfpci.io import bags
from riss_kfpci.io.messages import fix_spec, MessageSpec

PROJECT_ROOT = Path(__file__).resolve().parents[2]
PYTHON = sys.executable
START_NS = 1_700_000_000 * NS_PER_S
DATUM = LocalTangentPlane(math.radians(44.2312), math.radians(-76.4860), 90.0)
_domain_counter = itertools.count()


def unique_domain_id() -> int:
    """
    The ROS domain of one test: ``ROS_DOMAIN_ID`` when it is set, else one of its own.

    A set ``ROS_DOMAIN_ID`` is the machine's choice (e.g. to keep CI runs apart); one picked per
    test is distinct within a run and spread across parallel runs.
    """
    chosen = os.environ.get('ROS_DOMAIN_ID', '').strip()
    if chosen:
        return int(chosen)
    return 1 + (os.getpid() * 7 + next(_domain_counter)) % 100


def ros_environment(domain_id: int) -> dict[str, str]:
    """Environment of the processes of one test: its domain, localhost only, the package."""
    env = dict(os.environ)
    env.pop('ROS_LOCALHOST_ONLY', None)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONPATH=os.pathsep.join(filter(None, [str(PROJECT_ROOT),
                                                        env.get('PYTHONPATH')])),
               PYTHONUNBUFFERED='1', RCUTILS_COLORIZED_OUTPUT='0')
    return env


# ---------------------------------------------------------------------------------------------
# A synthetic drive


@dataclass(frozen=True)
class Drive:
    """Samples of a drive with their arrival (log) times, and the true track at the fixes."""

    records: list[tuple[int, Sample]]      # (arrival_ns, sample), arrival-ordered
    truth: list[ReferencePose]

    def samples(self, kind: type) -> list:
        return [s for _, s in self.records if isinstance(s, kind)]


def simulate_drive(duration_s: float = 60.0, seed: int = 1, imu_hz: float = 100.0,
                   speed_hz: float = 10.0, gps_hz: float = 1.0,
                   burst: tuple[float, float] | None = None) -> Drive:
    """
    Simulate a car accelerating to 10 m/s, driving straights and turns, with noisy sensors.

    Gyro: yaw rate + Earth rate + 0.01 deg/s bias + noise; speed 10 Hz with a 1 % scale error;
    GPS 1 Hz, 0.5 m noise (reported std 1 m), velocity noise 0.05 m/s (reported 0.1 m/s).

    :param burst: (start_s, duration_s) in which the IMU runs at 1 kHz instead of ``imu_hz``.
    """
    rng = np.random.default_rng(seed)
    base_hz = 1000.0
    n = int(duration_s * base_hz)
    t = np.arange(n) / base_hz
    speed = np.minimum(t / 5.0, 1.0) * 10.0
    yaw_rate = np.zeros(n)
    for start, length, rate in ((12.0, 8.0, 0.12), (30.0, 10.0, -0.1), (48.0, 6.0, 0.15)):
        yaw_rate[(t >= start) & (t < start + length)] = rate
    azimuth = math.radians(30.0) - np.cumsum(yaw_rate) / base_hz  # clockwise from north
    east = np.cumsum(speed * np.sin(azimuth)) / base_hz
    north = np.cumsum(speed * np.cos(azimuth)) / base_hz
    lat, lon, alt = DATUM.to_geodetic(east, north, np.zeros(n))
    stamps = START_NS + np.round(t * NS_PER_S).astype(np.int64)
    earth_rate = EARTH_RATE_RADPS * math.sin(DATUM.lat0_rad)
    bias = math.radians(0.01)

    records: list[tuple[int, Sample]] = []

    def every(hz: float) -> np.ndarray:
        return np.arange(0, n, int(round(base_hz / hz)))

    imu_index = every(imu_hz)
    if burst is not None:
        start, length = burst
        inside = (t >= start) & (t < start + length)
        imu_index = np.union1d(imu_index[~inside[imu_index]], np.flatnonzero(inside))
    for i in imu_index:
        rate = yaw_rate[i] + earth_rate + bias + rng.normal(0.0, math.radians(0.02))
        records.append((int(stamps[i]), GyroSample(int(stamps[i]), float(rate))))
    for i in every(speed_hz):
        records.append((int(stamps[i]), SpeedSample(int(stamps[i]), float(speed[i] * 0.99))))
    truth = []
    for i in every(gps_hz)[1:]:
        de, dn = rng.normal(0.0, 0.5, 2)
        flat, flon, _ = DATUM.to_geodetic(east[i] + de, north[i] + dn, 0.0)
        records.append((int(stamps[i]), GnssFix(int(stamps[i]), float(flat), float(flon),
                                                float(alt[i]), 0, 1.0, 1.0)))
        ve = speed[i] * math.sin(azimuth[i]) + rng.normal(0.0, 0.05)
        vn = speed[i] * math.cos(azimuth[i]) + rng.normal(0.0, 0.05)
        records.append((int(stamps[i]), GnssVelocity(int(stamps[i]), float(ve), float(vn), 0.1)))
        truth.append(ReferencePose(int(stamps[i]), float(lat[i]), float(lon[i]), float(alt[i]),
                                   float(azimuth[i])))
    order = {GyroSample: 0, SpeedSample: 1, GnssFix: 2, GnssVelocity: 3}
    records.sort(key=lambda r: (r[0], order[type(r[1])]))
    return Drive(records, truth)


def offset_ns(seconds: float) -> int:
    """Return the stamp ``seconds`` after the drive's start."""
    return START_NS + round(seconds * NS_PER_S)


def modify(drive: Drive, kind: type, window_s: tuple[float, float],
           change: Callable[[Sample], Sample | None]) -> Drive:
    """Apply ``change`` to the samples of ``kind`` stamped in [start, end) s (None drops)."""
    start, end = offset_ns(window_s[0]), offset_ns(window_s[1])
    records = []
    for arrival, sample in drive.records:
        if isinstance(sample, kind) and start <= sample.stamp_ns < end:
            sample = change(sample)
            if sample is None:
                continue
        records.append((arrival, sample))
    return Drive(records, drive.truth)


def write_drive_bag(path: Path, drive: Drive,
                    extra: Iterable[bags.BagRecord] = ()) -> Path:
    """Write the drive (log time = arrival) plus extra records, in arrival order."""
    records = []
    for arrival, sample in drive.records:
        (record,) = bags.sample_records([sample])
        records.append(replace(record, log_time_ns=arrival))
    records.extend(extra)
    records.sort(key=lambda r: r.log_time_ns)
    bags.write_records(path, records)
    return path


def fix_record(fix: GnssFix, arrival_ns: int, **overrides) -> bags.BagRecord:
    """Make a /gps/fix record with NavSatFix fields overridden (e.g. a negative covariance)."""
    spec = fix_spec(fix)
    fields = dict(spec.fields)
    fields.update(overrides)
    return bags.BagRecord(bags.TopicNames().gps_fix, MessageSpec(spec.msgtype, fields),
                          arrival_ns)


# ---------------------------------------------------------------------------------------------
# Processes


@dataclass
class RosProcess:
    """A child process (node, player, recorder) with its output captured to a file."""

    name: str
    popen: subprocess.Popen
    log_path: Path

    def output(self) -> str:
        return self.log_path.read_text(errors='replace')

    def running(self) -> bool:
        return self.popen.poll() is None

    def wait(self, timeout_s: float) -> int:
        try:
            return self.popen.wait(timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f'{self.name} still running after {timeout_s} s; output:\n'
                                 f'{self.output()}') from None

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 15.0) -> int:
        """Signal the process and wait for it (kill after the timeout)."""
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
            try:
                return self.popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
                raise AssertionError(f'{self.name} ignored {signal.Signals(sig).name}; '
                                     f'output:\n{self.output()}') from None
        return self.popen.returncode


@dataclass
class Processes:
    """Starts the package's executables in a test's ROS domain; stops them all at the end."""

    domain_id: int
    log_dir: Path
    started: list[RosProcess] = field(default_factory=list)

    def start(self, module: str, args: Sequence[str], name: str | None = None) -> RosProcess:
        name = name or module.rsplit('.', 1)[-1]
        log_path = self.log_dir / f'{name}-{len(self.started)}.log'
        with open(log_path, 'wb') as log:
            popen = subprocess.Popen([PYTHON, '-m', module, *args], stdout=log,
                                     stderr=subprocess.STDOUT, cwd=PROJECT_ROOT,
                                     env=ros_environment(self.domain_id))
        process = RosProcess(name, popen, log_path)
        self.started.append(process)
        return process

    def node(self, *ros_args: str, name: str = 'node') -> RosProcess:
        """riss_kfpci_node with ``--ros-args`` and the given ROS arguments."""
        return self.start('riss_kfpci.ros.node', ['--ros-args', *ros_args], name)

    def play(self, bag: Path, *args: str, name: str = 'player') -> RosProcess:
        return self.start('riss_kfpci.ros.player', [str(bag), *args], name)

    def record(self, out_bag: Path, *args: str, name: str = 'recorder') -> RosProcess:
        return self.start('riss_kfpci.ros.recorder', [str(out_bag), *args], name)

    def stop_all(self) -> None:
        for process in reversed(self.started):
            if process.running():
                process.popen.send_signal(signal.SIGINT)
        for process in self.started:
            try:
                process.popen.wait(15.0)
            except subprocess.TimeoutExpired:
                process.popen.kill()
                process.popen.wait()


# ---------------------------------------------------------------------------------------------
# Collecting the node's outputs in the test process


class Collector:
    """
    Subscribes (reliable) in the test process and stores what arrives, spun in a thread.

    :param topics: topic -> message class.
    """

    def __init__(self, domain_id: int, topics: dict[str, type]) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        from riss_kfpci.ros.runtime import reliable_qos

        self._context = Context()
        rclpy.init(context=self._context, domain_id=domain_id)
        self.node = Node('test_collector', context=self._context)
        self.messages: dict[str, list] = {topic: [] for topic in topics}
        self._lock = threading.Lock()
        self._subscriptions = {
            topic: self.node.create_subscription(msg_class, topic, self._store(topic),
                                                 reliable_qos(10000))
            for topic, msg_class in topics.items()}
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._running = True
        self._thread.start()

    def _store(self, topic: str):
        def callback(msg) -> None:
            with self._lock:
                self.messages[topic].append(msg)
        return callback

    def _spin(self) -> None:
        while self._running and self._context.ok():
            self._executor.spin_once(timeout_sec=0.05)

    def matched(self) -> bool:
        """Check that every subscription has matched a publisher."""
        return all(s.get_publisher_count() > 0 for s in self._subscriptions.values())

    def get(self, topic: str) -> list:
        with self._lock:
            return list(self.messages[topic])

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float,
                 what: str = 'condition') -> None:
        """Poll ``predicate`` until it holds; fail with ``what`` after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f'timed out after {timeout_s} s waiting for {what}')
            time.sleep(0.05)

    def call_trigger(self, service: str, timeout_s: float = 10.0):
        """Call a std_srvs/Trigger service and return its response."""
        from std_srvs.srv import Trigger
        client = self.node.create_client(Trigger, service)
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                raise AssertionError(f'service {service} not available')
            future = client.call_async(Trigger.Request())
            deadline = time.monotonic() + timeout_s
            while not future.done():
                if time.monotonic() > deadline:
                    raise AssertionError(f'no response from {service}')
                time.sleep(0.02)
            return future.result()
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        self._running = False
        self._thread.join(5.0)
        self._executor.shutdown()
        self.node.destroy_node()
        self._context.try_shutdown()


def diagnostic_status(array, suffix: str):
    """Return the status of a DiagnosticArray whose name ends with ``suffix``."""
    for status in array.status:
        if status.name.endswith(suffix):
            return status
    raise AssertionError(f'no diagnostic status {suffix!r} in {[s.name for s in array.status]}')


def diagnostic_values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def all_floats(msg) -> list[float]:
    """Every float in a message tree (arrays flattened), for finiteness checks."""
    out = []
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if isinstance(value, float):
            out.append(value)
        elif isinstance(value, np.ndarray):
            out.extend(float(v) for v in value.ravel())
        elif hasattr(value, 'get_fields_and_field_types'):
            out.extend(all_floats(value))
        elif isinstance(value, list):
            for item in value:
                if hasattr(item, 'get_fields_and_field_types'):
                    out.extend(all_floats(item))
    return out
