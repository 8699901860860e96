"""
Peak memory of riss_kfpci_replay and riss_kfpci_evaluate against the bag's length: must be flat.

Run from the repository root:
``PYTHONPATH=. .venv/bin/python benchmarks/bench_tool_memory.py [--minutes 10 30 60]
[--imu-hz 1000] [--tree PATH]``.

Bags: the simulated drive (``io.simulator``, seed 7) of each length, its IMU written at
``--imu-hz`` (the 10 Hz simulated gyro interpolated: the drive's motion, odometer, GPS and
reference are unchanged), cached in ``out/bench_tool_memory/``. Each tool runs in a child
process with ``--tree`` first on PYTHONPATH (default: this checkout; another checkout measures
the code before a change); its peak RSS is the child's ``ru_maxrss`` (``os.wait4``). replay:
``--outage 300:60``, method kf; evaluate: ``--methods kf --durations 60 --count 3``, report
without plots.
"""

import argparse
import heapq
import os
from pathlib import Path
import shutil
import struct
import subprocess
import sys
import tempfile
import time

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import get_typestore, Stores

from common import machine_line, ROOT
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.samples import GyroSample
from riss_kfpci.io import bags
from riss_kfpci.io.messages import build_message, gyro_spec, rosbags_factory
from riss_kfpci.io.msgtypes import IMU
from riss_kfpci.io.simulator import simulate_drive

CACHE = ROOT / 'out' / 'bench_tool_memory'
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
MB = 1024.0


def imu_template() -> tuple[bytes, int]:
    """The CDR of an Imu message and the offset of its angular_velocity.z (a float64)."""
    factory = rosbags_factory(TYPESTORE)

    def cdr(rate: float) -> bytes:
        message = build_message(gyro_spec(GyroSample(0, rate)), factory)
        return bytes(TYPESTORE.serialize_cdr(message, IMU))

    zero, one = cdr(0.0), cdr(1.0)
    (offset,) = {4 + (i - 4) // 8 * 8 for i in range(len(zero)) if zero[i] != one[i]}
    return zero, offset


def write_bag(path: Path, minutes: float, imu_hz: float) -> int:
    """Write the drive with a fast IMU; the number of IMU messages."""
    drive = simulate_drive(seed=7, duration_s=60.0 * minutes)
    template, rate_offset = imu_template()
    stamps_s = np.arange(drive.gyro_t_s[0], drive.gyro_t_s[-1], 1.0 / imu_hz)
    rates = np.interp(stamps_s, drive.gyro_t_s, drive.gyro_radps)

    def imu() -> object:
        for t_s, rate in zip(stamps_s, rates):
            stamp_ns = drive.start_ns + int(round(t_s * NS_PER_S))
            data = bytearray(template)
            struct.pack_into('<iI', data, 4, *divmod(stamp_ns, NS_PER_S))
            struct.pack_into('<d', data, rate_offset, rate)
            yield stamp_ns, bags.TopicNames().imu, IMU, bytes(data)

    def others() -> object:
        factory = rosbags_factory(TYPESTORE)
        records = [r for r in bags.sample_records(drive.samples())
                   if r.spec.msgtype != IMU]
        records += bags.reference_records(drive.references(), bags.TopicNames(),
                                          drive.reference_velocity_enu_mps())
        for record in sorted(records, key=lambda r: r.log_time_ns):
            message = build_message(record.spec, factory)
            yield (record.log_time_ns, record.topic, record.spec.msgtype,
                   bytes(TYPESTORE.serialize_cdr(message, record.spec.msgtype)))

    staging = Path(tempfile.mkdtemp(dir=path.parent)) / path.name
    writer = Writer(staging, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    connections = {}
    with writer:
        for stamp_ns, topic, msgtype, data in heapq.merge(imu(), others(),
                                                          key=lambda item: item[0]):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=TYPESTORE)
            writer.write(connections[topic], stamp_ns, data)
    staging.rename(path)
    staging.parent.rmdir()
    return stamps_s.size


# Started by a small launcher: a child's ru_maxrss counts the memory of the process it was
# forked from (the kernel carries the old image's high-water mark over exec), and this process
# holds a whole bag after writing one.
LAUNCHER = ('import os, subprocess, sys\n'
            'child = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL)\n'
            '_, status, usage = os.wait4(child.pid, 0)\n'
            'print(usage.ru_maxrss, os.waitstatus_to_exitcode(status))\n')


def peak_rss_mb(command: list[str], tree: Path) -> tuple[float, float, int]:
    """(peak RSS MB, wall s, exit status) of a child process."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tree), str(ROOT)]))
    start = time.monotonic()
    done = subprocess.run([sys.executable, '-c', LAUNCHER, *command], cwd=tree, env=env,
                          capture_output=True, text=True)
    maxrss_kb, returncode = (int(v) for v in done.stdout.split())
    if returncode:
        sys.stderr.write(done.stderr)
    return maxrss_kb / MB, time.monotonic() - start, returncode


def main() -> None:
    """Print peak RSS of replay and evaluate for each bag length."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--minutes', type=float, nargs='+', default=[10.0, 30.0, 60.0])
    parser.add_argument('--imu-hz', type=float, default=1000.0)
    parser.add_argument('--tree', type=Path, default=ROOT,
                        help='checkout whose riss_kfpci is measured (default: this one)')
    args = parser.parse_args()
    CACHE.mkdir(parents=True, exist_ok=True)
    print(machine_line())
    commit = subprocess.run(['git', '-C', str(args.tree), 'log', '-1', '--format=%h'],
                            capture_output=True, text=True).stdout.strip()
    print(f'tree: {args.tree.resolve()} at {commit or "?"}; IMU at {args.imu_hz:g} Hz')
    print('| bag | IMU messages | bag MB | replay peak RSS MB | replay s | evaluate peak RSS MB '
          '| evaluate s |')
    print('| --- | ---: | ---: | ---: | ---: | ---: | ---: |')
    for minutes in args.minutes:
        bag = CACHE / f'sim_{minutes:g}min_{args.imu_hz:g}hz'
        if not (bag / 'metadata.yaml').exists():
            shutil.rmtree(bag, ignore_errors=True)
            write_bag(bag, minutes, args.imu_hz)
        with bags.open_reader(bag, verify=False) as reader:
            imu_count = reader.topics[bags.TopicNames().imu].msgcount
        size_mb = sum(f.stat().st_size for f in bag.iterdir()) / MB / MB
        with tempfile.TemporaryDirectory(dir=CACHE) as scratch:
            python = sys.executable
            replay = peak_rss_mb([python, '-m', 'riss_kfpci.cli.replay', str(bag), '--output',
                                  f'{scratch}/out', '--outage', '300:60', '-q'], args.tree)
            evaluate = peak_rss_mb([python, '-m', 'riss_kfpci.cli.evaluate', str(bag),
                                    '--methods', 'kf', '--durations', '60', '--count', '3',
                                    '--report', f'{scratch}/report', '--no-plots', '-q'],
                                   args.tree)
        status = '' if replay[2] == evaluate[2] == 0 else \
            f' (exit {replay[2]} / {evaluate[2]})'
        print(f'| {minutes:g} min | {imu_count} | {size_mb:.0f} | {replay[0]:.0f} | '
              f'{replay[1]:.0f} | {evaluate[0]:.0f} | {evaluate[1]:.0f} |{status}', flush=True)


if __name__ == '__main__':
    main()
