"""
Benchmark (not a test): CPU time per input message, riss_kfpci_node against bare rclpy.

Compared with a bare rclpy subscriber on the same stream.

Plays a synthetic drive (IMU, speed, GPS) with riss_kfpci_play into each process in turn and
reads the process's user + system CPU time from /proc before and after the playback. The
processes are started as the DDS tests start them (``test/ros/ros_helpers.py``).

Run from the repository root:
``PYTHONPATH=. .venv/bin/python benchmarks/bench_node_cpu.py [--rate 2] [--imu-hz 100]
[--executors events single] [--rounds 3]``.
"""

import argparse
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test' / 'ros'))

from riss_kfpci.ros.runtime import EXECUTORS  # noqa: E402
from ros_helpers import (  # noqa: E402
    Processes,
    PYTHON,
    ros_environment,
    RosProcess,
    simulate_drive,
    unique_domain_id,
    write_drive_bag,
)

INPUT_TOPICS = ('/imu/data', '/vehicle/speed', '/gps/fix', '/gps/vel')

# A subscriber that only counts, spun by the node's own loop (riss_kfpci.ros.runtime).
BARE_SUBSCRIBER = """
import sys
from geometry_msgs.msg import TwistStamped, TwistWithCovarianceStamped
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu, NavSatFix
from riss_kfpci.ros.runtime import ros_session, spin_until_stopped
count = [0]
def callback(msg):
    count[0] += 1
with ros_session(sys.argv) as stop:
    node = Node('bare_subscriber')
    for msg_class, topic in ((Imu, '/imu/data'), (TwistStamped, '/vehicle/speed'),
                             (NavSatFix, '/gps/fix'), (TwistWithCovarianceStamped, '/gps/vel')):
        node.create_subscription(msg_class, topic, callback, qos_profile_sensor_data)
    spin_until_stopped(node, stop, executor_kind=sys.argv[1])
    node.destroy_node()
print(f'received {count[0]}', flush=True)
"""


def start_script(ros: Processes, source: str, name: str, *args: str) -> RosProcess:
    """Run Python source (with arguments) as a process of the benchmark's ROS domain."""
    log_path = ros.log_dir / f'{name}.log'
    with open(log_path, 'wb') as log:
        popen = subprocess.Popen([PYTHON, '-c', source, *args], stdout=log,
                                 stderr=subprocess.STDOUT, env=ros_environment(ros.domain_id))
    process = RosProcess(name, popen, log_path)
    ros.started.append(process)
    return process


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def measure(ros: Processes, bag: Path, rate: float, start) -> tuple[float, int]:
    """CPU seconds used by the process ``start()`` returns while the bag plays into it."""
    process = start()
    time.sleep(3.0)  # start-up (imports, discovery) is not counted
    before = cpu_s(process.popen.pid)
    play = ros.play(bag, '--topics', *INPUT_TOPICS, '--rate', str(rate),
                    '--wait-for-subscribers', '1', '--start-delay', '0.5')
    play.wait(600.0)
    time.sleep(1.0)
    used = cpu_s(process.popen.pid) - before
    process.stop(signal.SIGINT)
    messages = sum(int(line.split(': published ')[1].split(',')[0])
                   for line in play.output().splitlines() if ': published ' in line)
    return used, messages


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--rate', type=float, default=2.0)
    parser.add_argument('--imu-hz', type=float, default=100.0)
    parser.add_argument('--duration', type=float, default=60.0)
    parser.add_argument('--executors', nargs='+', choices=EXECUTORS, default=['events'],
                        help='executors to measure (events: the node default)')
    parser.add_argument('--rounds', type=int, default=3,
                        help='bare and node measured alternately this often; the least CPU counts')
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bag = write_drive_bag(Path(tmp) / 'drive', simulate_drive(args.duration, seed=1,
                                                                  imu_hz=args.imu_hz))
        ros = Processes(unique_domain_id(), Path(tmp))
        results: dict[tuple[str, str], list[float]] = {}
        try:
            for _ in range(args.rounds):
                for executor in args.executors:
                    for name, start in (
                            ('bare rclpy subscriber',
                             lambda: start_script(ros, BARE_SUBSCRIBER, 'bare', executor)),
                            ('riss_kfpci_node',
                             lambda: ros.start('riss_kfpci.ros.node',
                                               ['--executor', executor]))):
                        cpu, messages = measure(ros, bag, args.rate, start)
                        results.setdefault((name, executor), []).append(1e6 * cpu / messages)
        finally:
            ros.stop_all()
    print(f'{messages} messages ({args.imu_hz:g} Hz IMU, rate {args.rate:g}, load '
          f'{os.getloadavg()[0]:.1f}), least of {args.rounds} alternating rounds')
    for executor in args.executors:
        bare = min(results[('bare rclpy subscriber', executor)])
        node = min(results[('riss_kfpci_node', executor)])
        print(f'{executor} executor: bare rclpy subscriber {bare:.0f} us, riss_kfpci_node '
              f'{node:.0f} us CPU per message: {node / bare:.2f}x')
    return 0


if __name__ == '__main__':
    sys.exit(main())
