"""
Issue 13's targets: the same drive as other vehicles bring it, measured with riss_kfpci_evaluate.

Run from the repository root:
``PYTHONPATH=. .venv/bin/python benchmarks/foreign_targets.py [--drive sim|kingston|all]``.

For each drive (the embedded simulated one; the Kingston drive, imported into ``out/`` when
missing) the bag is written again into ``out/foreign/`` (git-ignored) as another vehicle would
bring it: the IMU mounted z down, y up and tilted 10 deg (with its specific force), without GPS
velocity, and with driver-style topic names (``/imu/data_raw``, ``/odom`` as nav_msgs/Odometry,
``/fix``, ``/fix_velocity``) named in a params file. Each is evaluated by riss_kfpci_evaluate
(KF) on the outage windows placed on the upright drive (60 s, the evaluation's rule, seed 0);
printed: the mean of the per-outage max error and its ratio to the upright drive's.
"""

import argparse
import json
import math
from pathlib import Path
import shutil
import tempfile

import yaml

from common import kingston_bag, KINGSTON_PARAMS, outages, ROOT, SIM_BAG
from riss_kfpci.cli import evaluate
from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.io.bags import read_bag, write_samples_bag
from riss_kfpci.io.foreign import DRIVER_TOPICS, remount_imu, without_gnss_velocity
from riss_kfpci.io.msgtypes import ODOMETRY
from riss_kfpci.io.params import load_parameters, read_parameter_mapping

OUT = ROOT / 'out' / 'foreign'
VARIANTS = ('upright', 'z_down', 'y_up', 'tilted_10deg', 'no_gps_velocity', 'driver_names')
TARGETS = {'z_down': 0.05, 'no_gps_velocity': 0.30, 'driver_names': 0.30}


def variant_bag(name: str, drive: str, data, params: Path | None) -> tuple[Path, Path | None]:
    """Write (once) the drive as ``name`` brings it; (bag, params file)."""
    bag = OUT / f'{drive}_{name}'
    samples, topics, speed_type = data.samples, None, None
    if name == 'upright':
        return data.path, params
    if name == 'z_down':
        samples = remount_imu(samples, math.pi, 0.0)
    elif name == 'y_up':
        samples = remount_imu(samples, math.pi / 2, 0.0)
    elif name == 'tilted_10deg':
        samples = remount_imu(samples, math.radians(10.0), 0.0)
    elif name == 'no_gps_velocity':
        samples = list(without_gnss_velocity(samples))
    elif name == 'driver_names':
        topics, speed_type = DRIVER_TOPICS, ODOMETRY
        driver_params = OUT / f'{drive}_driver_names.yaml'
        values = read_parameter_mapping(params) if params is not None else {}
        values.update(imu_topic=topics.imu, speed_topic=topics.speed, speed_msg_type='Odometry',
                      gps_fix_topic=topics.gps_fix, gps_vel_topic=topics.gps_vel)
        driver_params.write_text(yaml.safe_dump(
            {'riss_kfpci_node': {'ros__parameters': values}}))
        params = driver_params
    if not bag.exists():
        kwargs = {'topics': topics} if topics else {}
        if speed_type:
            kwargs['speed_msgtype'] = speed_type
        write_samples_bag(bag, sorted(samples, key=lambda s: s.stamp_ns), data.reference,
                          **kwargs)
    return bag, params


def mean_max_m(bag: Path, params: Path | None, windows: list[str]) -> tuple[float, dict]:
    """riss_kfpci_evaluate's KF mean of the per-outage max error on the given windows."""
    report = Path(tempfile.mkdtemp(prefix='foreign_'))
    argv = [str(bag), '--methods', 'kf', '--report', str(report / 'r'), '-q']
    argv += [a for w in windows for a in ('--outage', w)]
    if params is not None:
        argv += ['--params', str(params)]
    try:
        if evaluate.main(argv) != 0:
            raise RuntimeError(f'riss_kfpci_evaluate failed on {bag}')
        results = json.loads((report / 'r' / 'results.json').read_text())
    finally:
        shutil.rmtree(report)
    summary = results['cases'][0]['methods']['kf']['summary']
    return summary['mean_max_m'], summary


def measure(drive: str, bag: Path, params: Path | None, count: int) -> None:
    data = read_bag(bag)
    config = load_parameters(params).engine if params is not None else EngineConfig()
    windows = [f'{(w.start_ns - data.start_ns) / NS_PER_S:.3f}:{w.duration_ns / NS_PER_S:g}'
               for w in outages(data, config, count)]
    print(f'{drive}: {len(windows)} outages of 60 s (placed on the upright drive, seed 0)')
    upright = None
    for name in VARIANTS:
        variant, variant_params = variant_bag(name, drive, data, params)
        value, summary = mean_max_m(variant, variant_params, windows)
        upright = value if name == 'upright' else upright
        ratio = value / upright - 1.0
        target = TARGETS.get(name)
        verdict = '' if target is None else (' met' if abs(ratio) <= target else ' NOT met')
        print(f'  {name:16s} mean max {value:7.2f} m  {ratio:+7.1%} of upright'
              f'{f" (target {target:.0%}){verdict}" if target else ""}; GPS median '
              f'{summary["gnss_median_m"]:.2f} m')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--drive', choices=('sim', 'kingston', 'all'), default='all')
    args = parser.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    if args.drive in ('sim', 'all'):
        measure('sim', SIM_BAG, None, 4)
    if args.drive in ('kingston', 'all'):
        measure('kingston', kingston_bag(), KINGSTON_PARAMS, 10)


if __name__ == '__main__':
    main()
