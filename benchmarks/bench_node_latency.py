"""
Benchmark (not a test): latency of riss_kfpci_node at 100 Hz IMU while PCI trains.

This process publishes a synthetic drive in real time (IMU 100 Hz, speed 10 Hz, GPS fix and
velocity 10 Hz), every message stamped with the wall clock just before it is published, and
receives ``/riss_kfpci/odometry``: the latency of a solution is its arrival time minus the stamp
of the IMU message it answers (the same clock, one machine). It covers two DDS hops, the node's
callback (conversion, engine, two messages built and published) and this process's receiving
callback. Cases, each in a fresh node process:

- floor: a bare rclpy relay (subscribes to the IMU, publishes an Odometry with its stamp),
  spun by the node's own loop: the two hops and the executors without any navigation work;
- ``riss_kfpci_node`` with method kf;
- ``riss_kfpci_node`` with method kfpci (``pci_input`` physical, the default: four inputs,
  the smoother, three folds, the heaviest training) and its background trainer fitting a new
  model every second of drive time (GPS at 10 Hz gives 10 training epochs a second, so the
  trainer works on windows of hundreds to thousands of epochs as in a long drive);
- the same with ``pci_input`` rate.

Latencies are counted after the first ``--warm-up`` seconds (initialization and the first
training window). Prints p50 / p99 / p99.9 / max per case and how many PCI models were trained,
and beside them the callback time: the wall time from entering the IMU callback to having
published, measured in the process (the node reports it per diagnostics period in
/diagnostics, ``callback_time_*_ms``, here every ``DIAGNOSTICS_PERIOD_S``; the relay times its
own callback the same way). Callback p50 is the median of the periods' p50, p99 the median
(and worst) of the periods' p99.

``--gil`` measures the mechanism alone, in this process and without DDS: PCI is fitted back to
back while the main thread wakes every 10 ms; the lateness of each wake-up is how long a
callback would wait for the interpreter. Rows: a thread fitting PCI (600 samples, R = 20,
D = 5, as benchmarks/bench_pci.py) at Python's default switch interval (5 ms) and at shorter
ones, and the node's ``BackgroundTrainer`` given a new training job whenever it is free.

Run from the repository root:
``PYTHONPATH=. .venv/bin/python benchmarks/bench_node_latency.py [--duration 90] [--gil]``.
"""

import argparse
import itertools
import json
import os
from pathlib import Path
import signal
import sys
import tempfile
import threading
import time
from typing import Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test' / 'ros'))

from bench_node_cpu import start_script  # noqa: E402

from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.io import bags  # noqa: E402
from riss_kfpci.io.converters import header_stamp_ns  # noqa: E402
from riss_kfpci.io.messages import build_message  # noqa: E402
from ros_helpers import (  # noqa: E402
    Collector,
    diagnostic_status,
    diagnostic_values,
    Processes,
    simulate_drive,
    START_NS,
    unique_domain_id,
)

ODOMETRY_TOPIC = '/riss_kfpci/odometry'
DIAGNOSTICS_PERIOD_S = 5.0

# The floor: IMU in, an Odometry with the IMU stamp out, spun by riss_kfpci.ros.runtime; prints
# (wall clock at entry ns, callback time s) of every callback at the end.
BARE_RELAY = """
import json
import sys
import time
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu
from riss_kfpci.ros.runtime import reliable_qos, ros_session, spin_until_stopped
times = []
with ros_session(sys.argv) as stop:
    node = Node('bare_relay')
    publisher = node.create_publisher(Odometry, '/riss_kfpci/odometry', reliable_qos(1000))
    out = Odometry()
    def callback(msg):
        start_s = time.perf_counter()
        out.header.stamp = msg.header.stamp
        out.twist.twist.angular.z = msg.angular_velocity.z
        publisher.publish(out)
        times.append((time.time_ns(), time.perf_counter() - start_s))
    node.create_subscription(Imu, '/imu/data', callback, qos_profile_sensor_data)
    spin_until_stopped(node, stop)
    node.destroy_node()
print('callback_times', json.dumps(times), flush=True)
"""

NODE_DIAGNOSTICS = ('-p', f'diagnostics_period_s:={DIAGNOSTICS_PERIOD_S}')
KFPCI_TRAINING = ('-p', 'method:=kfpci', '-p', 'pci_min_train_s:=20.0',
                  '-p', 'pci_train_interval_s:=1.0')


class Source(Collector):
    """Publishes the drive's messages in real time and times the odometry coming back."""

    def __init__(self, domain_id: int, drive) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry

        from riss_kfpci.ros.runtime import message_type, reliable_qos

        self.received_ns: dict[int, int] = {}
        self.reports: list[tuple[int, dict[str, str]]] = []  # (arrival ns, 'inputs' values)
        super().__init__(domain_id, {ODOMETRY_TOPIC: Odometry, '/diagnostics': DiagnosticArray})
        topics = bags.TopicNames()
        self._messages = []  # (offset_ns, publisher, message, is_imu)
        publishers = {}
        for arrival_ns, sample in drive.records:
            (record,) = bags.sample_records([sample], topics)
            msg = build_message(record.spec,
                                lambda msgtype, values: message_type(msgtype)(**values))
            publisher = publishers.get(record.topic)
            if publisher is None:
                publisher = publishers[record.topic] = self.node.create_publisher(
                    type(msg), record.topic, reliable_qos(1000))
            self._messages.append((arrival_ns - START_NS, publisher, msg,
                                   record.topic == topics.imu))
        self._imu_publisher = publishers[topics.imu]
        self.sent_ns: dict[int, int] = {}

    def _store(self, topic: str):
        def odometry(msg) -> None:
            self.received_ns[header_stamp_ns(msg)] = time.time_ns()

        def diagnostics(msg) -> None:
            values = diagnostic_values(diagnostic_status(msg, 'inputs'))
            self.reports.append((time.time_ns(), values))
        return odometry if topic == ODOMETRY_TOPIC else diagnostics

    def wait_for_node(self, process, timeout_s: float = 60.0) -> None:
        """
        Wait for the process's IMU subscription and odometry publisher, then a second more.

        (The relay publishes no /diagnostics.)
        """
        deadline = time.monotonic() + timeout_s
        while (self._imu_publisher.get_subscription_count() == 0
               or self._subscriptions[ODOMETRY_TOPIC].get_publisher_count() == 0):
            if time.monotonic() > deadline or not process.running():
                raise SystemExit(f'{process.name} did not connect:\n{process.output()}')
            time.sleep(0.05)
        time.sleep(1.0)

    def play(self) -> None:
        """Publish every message at its offset from now, stamped with the wall clock."""
        self.start_wall_ns = time.time_ns()
        start = time.monotonic_ns()
        for offset_ns, publisher, msg, is_imu in self._messages:
            delay_s = (start + offset_ns - time.monotonic_ns()) / NS_PER_S
            if delay_s > 0.0:
                time.sleep(delay_s)
            stamp_ns = time.time_ns()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, NS_PER_S)
            publisher.publish(msg)
            if is_imu:
                self.sent_ns[stamp_ns] = offset_ns
        time.sleep(1.0)

    def latencies_ms(self, warm_up_s: float) -> tuple[np.ndarray, int]:
        """Latencies (ms) of the IMU messages after the warm-up, and how many got no answer."""
        values, missing = [], 0
        for stamp_ns, offset_ns in self.sent_ns.items():
            if offset_ns < warm_up_s * NS_PER_S:
                continue
            received = self.received_ns.get(stamp_ns)
            if received is None:
                missing += 1
            else:
                values.append((received - stamp_ns) / 1e6)
        return np.array(values), missing

    def node_callback_times(self, warm_up_s: float) -> list[tuple[float, float, float]]:
        """(p50, p99, max) ms of the node's diagnostics periods that began after the warm-up."""
        begin_ns = self.start_wall_ns + round((warm_up_s + DIAGNOSTICS_PERIOD_S) * NS_PER_S)
        return [tuple(float(values[f'callback_time_{q}_ms']) for q in ('p50', 'p99', 'max'))
                for arrival_ns, values in self.reports
                if arrival_ns >= begin_ns and int(values.get('callbacks_timed', 0)) > 0]


def relay_callback_times(output: str, start_wall_ns: int,
                         warm_up_s: float) -> list[tuple[float, float, float]]:
    """(p50, p99, max) ms per diagnostics-long period of the relay's callbacks after warm-up."""
    line = next(text for text in output.splitlines() if text.startswith('callback_times '))
    periods: dict[int, list[float]] = {}
    for entry_ns, duration_s in json.loads(line.split(' ', 1)[1]):
        since_s = (entry_ns - start_wall_ns) / NS_PER_S - warm_up_s
        if since_s >= 0.0:
            periods.setdefault(int(since_s // DIAGNOSTICS_PERIOD_S), []).append(duration_s)
    return [tuple(np.percentile(times, (50, 99, 100)) * 1e3) for times in periods.values()]


def wake_up_lateness_ms(on_wake: Callable[[], None], duration_s: float) -> np.ndarray:
    """Lateness (ms) of this thread's 100 Hz wake-ups (``on_wake`` runs after each)."""
    lateness = []
    period_ns = NS_PER_S // 100
    due = time.monotonic_ns() + period_ns
    for _ in range(int(duration_s * 100)):
        time.sleep(max(due - time.monotonic_ns(), 0) / NS_PER_S)
        lateness.append((time.monotonic_ns() - due) / 1e6)
        on_wake()
        due += period_ns
    return np.array(lateness)


def thread_fit_lateness_ms(switch_interval_s: float, duration_s: float = 10.0) -> np.ndarray:
    """Wake-up lateness (ms) while another thread fits PCI models back to back."""
    from riss_kfpci.core.pci import fit, PciConfig

    rng = np.random.default_rng(0)
    x = rng.uniform(-1.0, 1.0, 600)
    y = np.convolve(x, np.exp(-np.arange(8) / 2.0))[:x.size]
    y = y + 0.5 * y ** 2 + rng.normal(0.0, 0.1, x.size)
    stop = threading.Event()

    def train() -> None:
        seed = 0
        while not stop.is_set():
            fit(x, y, PciConfig(), np.random.default_rng(seed))
            seed += 1

    previous = sys.getswitchinterval()
    sys.setswitchinterval(switch_interval_s)
    trainer = threading.Thread(target=train, daemon=True)
    trainer.start()
    try:
        return wake_up_lateness_ms(lambda: None, duration_s)
    finally:
        stop.set()
        trainer.join()
        sys.setswitchinterval(previous)


def trainer_lateness_ms(duration_s: float = 10.0) -> tuple[np.ndarray, int]:
    """
    Wake-up lateness (ms) while the node's BackgroundTrainer trains whenever it is free.

    It trains on a full window (1800 epochs of turn-like rates); also the number of models it
    delivered.
    """
    from riss_kfpci.core import training
    from riss_kfpci.core.config import EngineConfig

    rng = np.random.default_rng(0)
    n = 1800
    bursts = rng.standard_normal(n) * (rng.random(n) < 0.2)
    rates = np.convolve(bursts, np.ones(4) / 2.0, mode='same') * np.radians(10.0)
    targets = 0.001 * rates ** 2 + rng.normal(0.0, 1e-5, n)
    data = training.TrainingData(rates, targets, targets, np.full(n, 10.0), np.zeros(n))
    trainer = training.BackgroundTrainer(
        training.settings_from_config(EngineConfig(pci_min_train_s=200.0)))
    versions = itertools.count(1)
    try:
        trainer.submit(data, next(versions))
        while trainer.take_newer(0) is None:  # the worker has started and trained once
            time.sleep(0.01)

        def submit_when_free() -> None:
            if not trainer.busy:
                trainer.submit(data, next(versions))
        lateness = wake_up_lateness_ms(submit_when_free, duration_s)
        return lateness, trainer.take_newer(0).version - 1
    finally:
        trainer.close()


def measure(ros: Processes, drive, start, warm_up_s: float, relay: bool):
    """
    Latencies (ms) of one case, the unanswered count, the callback times and the output.

    The callback times are p50, p99 and max ms per period.
    """
    process = start()
    source = Source(ros.domain_id, drive)
    try:
        source.wait_for_node(process)
        source.play()
        latencies, missing = source.latencies_ms(warm_up_s)
        callbacks = source.node_callback_times(warm_up_s)
    finally:
        source.close()
        process.stop(signal.SIGINT)
    output = process.output()
    if relay:
        callbacks = relay_callback_times(output, source.start_wall_ns, warm_up_s)
    return latencies, missing, np.array(callbacks).reshape(-1, 3), output


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--duration', type=float, default=90.0, help='drive length (s)')
    parser.add_argument('--warm-up', type=float, default=25.0,
                        help='seconds left out at the start (initialization, first window)')
    keys = ('floor', 'kf', 'kfpci', 'kfpci_rate')
    parser.add_argument('--cases', nargs='+', default=keys, choices=keys)
    parser.add_argument('--gil', action='store_true',
                        help='only the in-process wake-up lateness while PCI fits')
    args = parser.parse_args()
    if args.gil:
        print(f'10 s per row; {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}')
        print('| while | p50 ms | p99 ms | p99.9 ms | max ms |')
        print('| --- | ---: | ---: | ---: | ---: |')
        for interval_s in (0.005, 0.001, 0.0005, None):
            if interval_s is None:
                lateness, models = trainer_lateness_ms()
                name = f'BackgroundTrainer trains whenever free ({models} models)'
            else:
                lateness = thread_fit_lateness_ms(interval_s)
                name = f'a thread fits PCI, switch interval {1e3 * interval_s:g} ms'
            p50, p99, p999, top = np.percentile(lateness, (50, 99, 99.9, 100))
            print(f'| {name} | {p50:.2f} | {p99:.2f} | {p999:.2f} | {top:.2f} |', flush=True)
        return 0
    drive = simulate_drive(args.duration, seed=1, imu_hz=100.0, gps_hz=10.0)
    cases = {
        'floor: bare rclpy relay': lambda ros: start_script(ros, BARE_RELAY, 'relay'),
        'riss_kfpci_node, kf': lambda ros: ros.node(*NODE_DIAGNOSTICS, name='node_kf'),
        'riss_kfpci_node, kfpci (physical), training every 1 s':
            lambda ros: ros.node(*NODE_DIAGNOSTICS, *KFPCI_TRAINING, name='node_kfpci'),
        'riss_kfpci_node, kfpci rate, training every 1 s':
            lambda ros: ros.node(*NODE_DIAGNOSTICS, *KFPCI_TRAINING, '-p',
                                 'pci_input:=rate', name='node_kfpci_rate'),
    }
    chosen = dict(zip(keys, cases.items()))
    print(f'{args.duration:g} s drive, IMU 100 Hz, GPS 10 Hz, first {args.warm_up:g} s left '
          f'out; {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}')
    print()
    print('| case | end-to-end p50 / p99 / p99.9 / max ms | unanswered | callback p50 ms | '
          'callback p99 ms (median / worst period) | callback max ms | PCI models trained |')
    print('| --- | ---: | ---: | ---: | ---: | ---: | ---: |')
    with tempfile.TemporaryDirectory() as tmp:
        ros = Processes(unique_domain_id(), Path(tmp))
        try:
            for key in args.cases:
                name, start = chosen[key]
                latencies, missing, callbacks, output = measure(
                    ros, drive, lambda: start(ros), args.warm_up, relay=key == 'floor')
                trained = output.count('PCI model ')
                p50, p99, p999 = np.percentile(latencies, (50, 99, 99.9))
                print(f'| {name} | {p50:.2f} / {p99:.2f} / {p999:.2f} / '
                      f'{latencies.max():.2f} | {missing} | {np.median(callbacks[:, 0]):.3f} | '
                      f'{np.median(callbacks[:, 1]):.3f} / {callbacks[:, 1].max():.3f} | '
                      f'{callbacks[:, 2].max():.2f} | {trained} |', flush=True)
        finally:
            ros.stop_all()
    return 0


if __name__ == '__main__':
    sys.exit(main())
