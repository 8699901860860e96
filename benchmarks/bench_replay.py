"""
Benchmark of the offline replay of the 1 h Kingston bag against its I/O floor.

Run from the repository root:
``PYTHONPATH=. .venv/bin/python benchmarks/bench_replay.py [--repeats N] [--bag PATH]``.

The replay is ``riss_kfpci_replay BAG --output OUT --outage ...`` (10 outages of 60 s placed as
``riss_kfpci_evaluate`` places them, the Kingston HG1700 parameters), run in this process for KF
and KF-PCI: read the bag, run the engine, write one NavSatFix and one Odometry per IMU sample.
The I/O floor is measured in the same run, with rosbags alone and no filtering: read and
deserialize every message of the input bag, then serialize and write as many NavSatFix and
Odometry messages (same topics, MCAP with zstd chunks, as the replay writes) built straight
from the typestore classes. Prints wall and CPU seconds (best of N) and the ratio to the floor.
Interpreter start-up (about a second with the ROS wheels' re-exec) is left out of both.
"""

import argparse
import logging
from pathlib import Path
import shutil
import tempfile
import time

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import get_typestore, Stores

from common import kingston_bag, kingston_config, KINGSTON_PARAMS, load, machine_line, outages
from riss_kfpci.cli import replay
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.io.bags import OUTPUT_FIX_TOPIC, OUTPUT_ODOMETRY_TOPIC


def io_floor(bag: Path, out: Path) -> int:
    """Read and deserialize every message, then write two messages per IMU message."""
    store = get_typestore(Stores.ROS2_JAZZY)
    n_imu = 0
    with AnyReader([bag], default_typestore=store) as reader:
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            n_imu += connection.topic == '/imu/data'
    types = store.types
    stamp = types['builtin_interfaces/msg/Time']
    header = types['std_msgs/msg/Header']
    vector = types['geometry_msgs/msg/Vector3']
    writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        fix_connection = writer.add_connection(OUTPUT_FIX_TOPIC, 'sensor_msgs/msg/NavSatFix',
                                               typestore=store)
        odom_connection = writer.add_connection(OUTPUT_ODOMETRY_TOPIC, 'nav_msgs/msg/Odometry',
                                                typestore=store)
        covariance3 = np.zeros(9)
        covariance6 = np.zeros(36)
        for i in range(n_imu):
            t_ns = 1_214_222_400 * NS_PER_S + i * 100_000_000
            h = header(stamp=stamp(sec=t_ns // NS_PER_S, nanosec=t_ns % NS_PER_S),
                       frame_id='base_link')
            fix = types['sensor_msgs/msg/NavSatFix'](
                header=h, status=types['sensor_msgs/msg/NavSatStatus'](status=0, service=1),
                latitude=44.2 + 1e-7 * i, longitude=-76.5, altitude=75.0,
                position_covariance=covariance3, position_covariance_type=1)
            writer.write(fix_connection, t_ns,
                         store.serialize_cdr(fix, 'sensor_msgs/msg/NavSatFix'))
            odom_header = header(stamp=h.stamp, frame_id='map')
            pose = types['geometry_msgs/msg/PoseWithCovariance'](
                pose=types['geometry_msgs/msg/Pose'](
                    position=types['geometry_msgs/msg/Point'](x=0.1 * i, y=0.2, z=0.0),
                    orientation=types['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.38,
                                                                   w=0.92)),
                covariance=covariance6)
            twist = types['geometry_msgs/msg/TwistWithCovariance'](
                twist=types['geometry_msgs/msg/Twist'](linear=vector(x=10.0, y=0.0, z=0.0),
                                                   angular=vector(x=0.0, y=0.0, z=0.01)),
                covariance=covariance6)
            odom = types['nav_msgs/msg/Odometry'](header=odom_header, child_frame_id='base_link',
                                              pose=pose, twist=twist)
            writer.write(odom_connection, t_ns, store.serialize_cdr(odom, 'nav_msgs/msg/Odometry'))
    return n_imu


def best_of(function, repeats: int) -> tuple[float, float]:
    """Smallest wall and CPU seconds of ``repeats`` calls (each in a fresh temporary folder)."""
    walls, cpus = [], []
    for _ in range(repeats):
        folder = Path(tempfile.mkdtemp(prefix='bench_replay_'))
        try:
            start, start_cpu = time.perf_counter(), time.process_time()
            function(folder / 'out')
            walls.append(time.perf_counter() - start)
            cpus.append(time.process_time() - start_cpu)
        finally:
            shutil.rmtree(folder)
    return min(walls), min(cpus)


def main():
    """Print the replay and floor figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--bag', type=Path, default=None,
                        help='input bag (default: the Kingston bag, imported if missing)')
    args = parser.parse_args()
    bag = args.bag or kingston_bag()
    data = load(bag)
    windows = outages(data, kingston_config(), 10)
    outage_args = [f'--outage={(w.start_ns - data.start_ns) / NS_PER_S:.3f}:'
                   f'{w.duration_ns / NS_PER_S:g}' for w in windows]
    del data
    logging.disable(logging.WARNING)  # the replay's own progress lines
    print(machine_line())
    print(f'bag: {bag}; {len(windows)} outages of 60 s; best of {args.repeats}')
    print()
    floor_wall, floor_cpu = best_of(lambda out: io_floor(bag, out), args.repeats)
    rows = [('I/O floor (rosbags read + deserialize, serialize + write)', floor_wall, floor_cpu)]
    for method in ('kf', 'kfpci'):
        def run(out, method=method):
            status = replay.main([str(bag), '--output', str(out), '--method', method,
                                  '--params', str(KINGSTON_PARAMS), '-q', *outage_args])
            if status != 0:
                raise SystemExit(f'riss_kfpci_replay failed with status {status}')
        rows.append((f'riss_kfpci_replay --method {method}', *best_of(run, args.repeats)))
    print('| run | wall s | CPU s | wall / floor |')
    print('| --- | ---: | ---: | ---: |')
    for name, wall_s, cpu_s in rows:
        print(f'| {name} | {wall_s:.2f} | {cpu_s:.2f} | {wall_s / floor_wall:.2f} |')


if __name__ == '__main__':
    main()
