"""
Record engine solutions on fixed cases, or compare a run with a recording (for optimizations).

Run from the repository root:
``PYTHONPATH=. .venv/bin/python benchmarks/check_solutions.py record /tmp/ref.npz`` before a
change, ``... compare /tmp/ref.npz`` after it. Cases: the embedded simulated drive (4 outages of
60 s; DR, KF and KF-PCI, closed_loop and paper error models) and the 1 h Kingston drive (10
outages of 60 s; KF and KF-PCI, closed_loop, and KF with the paper model). Prints, per case, the
largest horizontal position difference (m) and the largest difference of every other field.
"""

import argparse
import dataclasses
import logging
import math
from pathlib import Path

import numpy as np

from common import kingston_bag, kingston_config, load, outages, SIM_BAG
from riss_kfpci.core.config import EngineConfig, Method
from riss_kfpci.core.earth import meridian_radius_m, normal_radius_m
from riss_kfpci.core.replay import run_offline
from riss_kfpci.core.samples import GyroSample

FIELDS = ('stamp_ns', 'lat_rad', 'lon_rad', 'alt_m', 'v_east_mps', 'v_north_mps',
          'azimuth_rad', 'yaw_rate_radps', 'std_east_m', 'std_north_m', 'std_velocity_mps',
          'std_azimuth_rad', 'stationary', 'pci_correction_rad')


def cases():
    """(name, samples, config, method, outages) of every case."""
    sim = load(SIM_BAG)
    sim_config = EngineConfig()
    sim_outages = outages(sim, sim_config, 4)
    for model in ('closed_loop', 'paper'):
        config = sim_config.replace(error_model=model)
        for method in (Method.DR, Method.KF, Method.KFPCI):
            yield f'sim_{model}_{method.value}', sim.samples, config, method, sim_outages
    kingston = load(kingston_bag())
    config = kingston_config()
    windows = outages(kingston, config, 10)
    for method in (Method.KF, Method.KFPCI):
        yield f'kingston_closed_loop_{method.value}', kingston.samples, config, method, windows
    yield ('kingston_paper_kf', kingston.samples, config.replace(error_model='paper'),
           Method.KF, windows)


def nudged(samples):
    """The samples with every gyro rate moved by one ulp: the round-off sensitivity of a case."""
    return [dataclasses.replace(s, rate_z_radps=math.nextafter(s.rate_z_radps, math.inf))
            if isinstance(s, GyroSample) else s for s in samples]


def run_all(nudge: bool = False) -> dict[str, np.ndarray]:
    """Run every case; its solution fields as arrays keyed 'case/field'."""
    arrays = {}
    for name, samples, config, method, windows in cases():
        if nudge:
            samples = nudged(samples)
        solutions = run_offline(samples, config, method, windows)
        for field in FIELDS:
            arrays[f'{name}/{field}'] = np.array([getattr(s, field) for s in solutions])
        arrays[f'{name}/mode'] = np.array([s.mode.value for s in solutions])
        print(f'{name}: {len(solutions)} solutions', flush=True)
    return arrays


def compare(reference: dict, current: dict) -> bool:
    """Print the differences per case; True when every case is equal within 1e-6 m."""
    names = sorted({key.split('/')[0] for key in reference})
    same = True
    for name in names:
        ref = {k.split('/')[1]: v for k, v in reference.items() if k.startswith(name + '/')}
        cur = {k.split('/')[1]: v for k, v in current.items() if k.startswith(name + '/')}
        if ref['stamp_ns'].shape != cur['stamp_ns'].shape or \
                not np.array_equal(ref['stamp_ns'], cur['stamp_ns']):
            print(f'{name}: DIFFERENT solution stamps ({ref["stamp_ns"].size} vs '
                  f'{cur["stamp_ns"].size})')
            same = False
            continue
        lat = float(ref['lat_rad'][0])  # a city drive: one radius of curvature serves
        north = (cur['lat_rad'] - ref['lat_rad']) * meridian_radius_m(lat)
        east = (cur['lon_rad'] - ref['lon_rad']) * normal_radius_m(lat) * math.cos(lat)
        position_m = float(np.max(np.hypot(north, east)))
        others = {field: float(np.max(np.abs(cur[field].astype(float)
                                             - ref[field].astype(float))))
                  for field in FIELDS[3:]}
        modes_equal = np.array_equal(ref['mode'], cur['mode'])
        worst = ', '.join(f'{f} {d:.1e}' for f, d in others.items() if d > 0.0) or 'all equal'
        print(f'{name}: max position difference {position_m:.2e} m; modes '
              f'{"equal" if modes_equal else "DIFFERENT"}; {worst}')
        same &= position_m < 1e-6 and modes_equal
    return same


def main():
    """Record, compare or diff."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('action', choices=('record', 'compare', 'diff'),
                        help='diff: compare two recordings without running')
    parser.add_argument('file', type=Path)
    parser.add_argument('other', type=Path, nargs='?', help='second recording (diff)')
    parser.add_argument('--nudge', action='store_true',
                        help='move every gyro rate by one ulp (round-off sensitivity)')
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    if args.action == 'diff':
        with np.load(args.file) as first, np.load(args.other) as second:
            print('equal within 1e-6 m' if compare(dict(first), dict(second)) else 'NOT EQUAL')
        return
    current = run_all(args.nudge)
    if args.action == 'record':
        np.savez_compressed(args.file, **current)
        print(f'recorded {args.file}')
        return
    with np.load(args.file) as recorded:
        reference = dict(recorded)
    print('equal within 1e-6 m' if compare(reference, current) else 'NOT EQUAL')


if __name__ == '__main__':
    main()
