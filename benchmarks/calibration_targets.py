"""
Issue 12's checks: the shipped defaults against the true noise figures, per gyro grade.

Run from the repository root:
``PYTHONPATH=. .venv/bin/python benchmarks/calibration_targets.py [--grades ...] [--seeds ...]``.

For each gyro grade (its own nonlinearity only, not the simulator's extra one that gives the PCI
structure to learn) a seeded simulated drive with real OBD behaviour (zero below a cut-off,
1 km/h steps, 1 Hz, a lag, creeping turns at reported zero) is run with the KF under three
parameter sets: the shipped defaults (no params file), the simulator's true noise figures
(``GyroSpec.engine_parameters`` and the true odometer lag; no online self-calibration), the
defaults without online self-calibration (``prior``), and the params that
``riss_kfpci_calibrate`` writes for that drive. Outages are placed as riss_kfpci_evaluate places
them (60 s and 120 s, seed 0). Printed per grade and parameter set: the mean and worst of the
per-outage max horizontal error and the fraction of outage epochs whose error lies inside the
published 3-sigma (both axes).
"""

import argparse
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
import math
from pathlib import Path
import sys
import tempfile

import numpy as np

from common import KINGSTON_PARAMS, machine_line, ROOT
from riss_kfpci.core.config import EngineConfig, Method
from riss_kfpci.core.replay import run_offline
from riss_kfpci.io.bags import read_bag
from riss_kfpci.io.gyro_errors import GYRO_SPECS
from riss_kfpci.io.metrics import evaluate_method, track_from_poses
from riss_kfpci.io.outages import drive_profile, place_outages, PlacementRule
from riss_kfpci.io.params import load_parameters
from riss_kfpci.io.simulator import KMH, simulate_drive, SimulationConfig

GRADES = ('tactical', 'adi', 'mems', 'automotive')
DURATION_S = 2400.0
OBD_CUTOFF_MPS = 5.0 * KMH
CREEP_PROBABILITY = 0.5
OUTAGE_COUNT = 8
EARTH_RADIUS_M = 6.371e6  # enough for errors of metres
NEAREST_NS = 60_000_000  # a solution this close to a reference time stands for it
KINGSTON = {'kingston_none': ROOT / 'out' / 'kingston_none',
            'kingston_adi': ROOT / 'out' / 'kingston_adi'}
PROFILES = {'kingston_none': KINGSTON_PARAMS,
            'kingston_adi': ROOT / 'riss_kfpci' / 'params' / 'kingston_adi.yaml'}


def drive(grade: str, seed: int):
    """The seeded drive of one grade with OBD behaviour."""
    config = SimulationConfig(gyro_profile=grade, gyro_quadratic_at_30dps_radps=0.0,
                              gyro_cubic_at_30dps_radps=0.0, odo_zero_below_mps=OBD_CUTOFF_MPS,
                              creep_probability=CREEP_PROBABILITY)
    return simulate_drive(seed, DURATION_S, config), config


def true_config(grade: str, sim: SimulationConfig) -> EngineConfig:
    """The KF given the simulator's true gyro noise figures and odometer lag."""
    return replace(EngineConfig(), odo_lag_s=sim.odo_lag_s,
                   **GYRO_SPECS[grade].engine_parameters())


def inside_3_sigma(solutions, reference, windows) -> float:
    """Fraction of the outage epochs with both axis errors inside 3 published sigma."""
    stamps = np.array([s.stamp_ns for s in solutions])
    inside = total = 0
    for pose in reference:
        if not any(w.start_ns <= pose.stamp_ns < w.end_ns for w in windows):
            continue
        k = int(np.searchsorted(stamps, pose.stamp_ns))
        k = min(range(max(k - 1, 0), min(k + 1, len(stamps) - 1) + 1),
                key=lambda i: abs(int(stamps[i]) - pose.stamp_ns))
        if abs(int(stamps[k]) - pose.stamp_ns) > NEAREST_NS:
            continue
        s = solutions[k]
        north = (s.lat_rad - pose.lat_rad) * EARTH_RADIUS_M
        east = (s.lon_rad - pose.lon_rad) * EARTH_RADIUS_M * math.cos(pose.lat_rad)
        total += 1
        inside += abs(north) <= 3.0 * s.std_north_m and abs(east) <= 3.0 * s.std_east_m
    return inside / total if total else math.nan


def evaluate_drive(samples, reference, config: EngineConfig, count: int) -> dict:
    """{duration: (mean max, worst max, inside 3 sigma)} of the KF over placed outages."""
    track = track_from_poses(reference)
    profile = drive_profile(samples, config.heading_init_min_speed_mps)
    start_ns = max(min(s.stamp_ns for s in samples), reference[0].stamp_ns)
    end_ns = min(max(s.stamp_ns for s in samples), reference[-1].stamp_ns)
    out = {}
    for duration_s in (60.0, 120.0):
        rule = PlacementRule(duration_s=duration_s, count=count, seed=0)
        windows = place_outages(profile.speed_ns, profile.speed_mps, start_ns, end_ns, rule,
                                profile.first_heading_ns).windows
        solutions = run_offline(samples, config, Method.KF, windows)
        evaluation = evaluate_method('kf', track_from_poses(solutions), track, windows)
        maxima = [r.max_m for r in evaluation.outages]
        out[duration_s] = (float(np.mean(maxima)), float(np.max(maxima)),
                           inside_3_sigma(solutions, reference, windows))
    return out


def run_case(job):
    """One drive and parameter set: (drive, label, results)."""
    name, label, params_path = job
    if name in KINGSTON:
        data = read_bag(KINGSTON[name])
        samples, reference = data.samples, data.reference
        sim = None
    else:
        grade, seed = name.rsplit('_', 1)
        sim_drive, sim = drive(grade, int(seed))
        samples, reference = sim_drive.samples(), sim_drive.references()
    if label == 'defaults':
        config = EngineConfig()
    elif label == 'prior':
        config = EngineConfig(self_calibration=False)
    elif label == 'true':
        config = (true_config(name.rsplit('_', 1)[0], sim) if sim is not None
                  else load_parameters(PROFILES[name]).engine).replace(self_calibration=False)
    else:
        config = load_parameters(Path(params_path)).engine
    count = 10 if sim is None else OUTAGE_COUNT
    return name, label, evaluate_drive(samples, reference, config, count)


def main(argv=None) -> int:
    """Print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--grades', nargs='+', default=list(GRADES), choices=GRADES)
    parser.add_argument('--seeds', nargs='+', type=int, default=[31, 32])
    parser.add_argument('--kingston', nargs='*', default=[], choices=list(KINGSTON),
                        help='also the Kingston bags of out/ (true: the hand-made profile)')
    parser.add_argument('--sets', nargs='+', default=['defaults', 'true'],
                        choices=['defaults', 'prior', 'true', 'calibrated'],
                        help='defaults: no params file; prior: the defaults without online '
                             'self-calibration; true: the true figures (Kingston: the hand-made '
                             'profile), no self-calibration; calibrated: riss_kfpci_calibrate')
    args = parser.parse_args(argv)
    print(machine_line())
    with tempfile.TemporaryDirectory(prefix='calibration_') as scratch:  # bags and params
        print_tables(args, Path(scratch))
    return 0


def print_tables(args: argparse.Namespace, work: Path) -> None:
    """Calibrate where asked (in ``work``), run every drive and set, print both tables."""
    jobs = []
    names = [f'{grade}_{seed}' for grade in args.grades for seed in args.seeds]
    names += args.kingston
    for name in names:
        for label in args.sets:
            params = None
            if label == 'calibrated':
                params = str(work / f'{name}.yaml')
                calibrate_drive(name, Path(params), work)
            jobs.append((name, label, params))
    with ProcessPoolExecutor(2) as pool:
        results = list(pool.map(run_case, jobs))
    print('| drive | params | 60 s mean / worst (m) | inside 3 sigma | '
          '120 s mean / worst (m) | inside 3 sigma |')
    print('| --- | --- | --- | --- | --- | --- |')
    for name, label, out in results:
        a, b = out[60.0], out[120.0]
        print(f'| {name} | {label} | {a[0]:.2f} / {a[1]:.2f} | {100 * a[2]:.1f} % | '
              f'{b[0]:.2f} / {b[1]:.2f} | {100 * b[2]:.1f} % |')
    print()
    print("Per grade over the seeds: mean of the drives' means / worst of their worsts (m)")
    print('| grade | params | 60 s | 120 s |')
    print('| --- | --- | --- | --- |')
    for grade in args.grades:
        for label in args.sets:
            outs = [out for name, set_label, out in results
                    if set_label == label and name.rsplit('_', 1)[0] == grade]
            cells = [f'{sum(o[d][0] for o in outs) / len(outs):.2f} / '
                     f'{max(o[d][1] for o in outs):.2f}' for d in (60.0, 120.0)]
            print(f'| {grade} (x{len(outs)}) | {label} | {cells[0]} | {cells[1]} |')


def calibrate_drive(name: str, params: Path, work: Path) -> None:
    """Run riss_kfpci_calibrate on the drive's bag (a simulated one written first)."""
    from riss_kfpci.cli import calibrate
    from riss_kfpci.io.simulator import write_drive_bag
    if name in KINGSTON:
        bag = KINGSTON[name]
    else:
        bag = work / name
        grade, seed = name.rsplit('_', 1)
        write_drive_bag(bag, drive(grade, int(seed))[0])
    if calibrate.main([str(bag), '--output', str(params), '-q']) != 0:
        raise RuntimeError(f'riss_kfpci_calibrate failed on {bag}')


if __name__ == '__main__':
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
