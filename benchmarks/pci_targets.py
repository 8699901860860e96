"""
Issue 14's table: the KF against KF-PCI per formulation and against the oracle, per gyro grade.

Run from the repository root:
``PYTHONPATH=. .venv/bin/python benchmarks/pci_targets.py [--drives mems_21 ...] [--inputs rate
physical] [--set pci_max_gain=1.0 ...] [--kingston] [--kingston-gyros adi_0 mems_3 ...]``.

Each simulated drive ``PROFILE_SEED`` is ``riss_kfpci_simulate OUT --seed SEED --duration 3600
--gyro-errors PROFILE`` (with the simulator's default extra rate nonlinearity, the structure a
PCI can learn) and three oracles, the same realization with only the unpredictable terms of the
gyro error (``--gyro-error-terms bias_instability white_noise``), without the terms that go
with the motion (``constant_bias bias_instability white_noise thermal_drift``: no scale factor,
nonlinearity or g-sensitivity, what a PCI of the rate and the acceleration can remove) and
without the thermal drift alone (every other term: what the drift costs the KF, which the PCI
leaves to it). Every figure comes from ``riss_kfpci_evaluate BAG --durations 60 120 --count 10``
(outage placement seed 0), the KF with the shipped defaults, KF-PCI with ``pci_input`` set per
formulation plus the ``--set`` values; ``--kingston`` adds the Kingston bags of ``out/`` (``make
kingston``'s imports; no oracle); ``--kingston-gyros PROFILE_SEED`` imports the real Kingston
drive with that gyro profile and seed (``riss_kfpci_import_navinst --gyro-errors PROFILE --seed
SEED``: the real trajectory, OBD and GPS, a simulated gyro error on the real gyro) and its
oracles (``--gyro-error-terms``), rows ``kingston_PROFILE_SEED``.

Printed per drive and duration: the KF's mean of the per-outage max error; each formulation's, its
improvement 1 - KF-PCI / KF, the largest per-outage KF-PCI / KF ratio and the models used of
those trained; the oracles'; the headroom taken, (KF - KF-PCI) / (KF - oracle), of the motion
oracle.
"""

import argparse
from concurrent.futures import ProcessPoolExecutor
import contextlib
import io
import json
from pathlib import Path
import sys
import tempfile

from common import KINGSTON_DATASET, machine_line, ROOT
from riss_kfpci.cli import evaluate, import_navinst, simulate

DEFAULT_DRIVES = ('mems_21', 'mems_22', 'automotive_21', 'automotive_22', 'adi_21',
                  'tactical_21')
KINGSTON = {'kingston_none': ROOT / 'out' / 'kingston_none',
            'kingston_adi': ROOT / 'out' / 'kingston_adi'}
ORACLES = {'oracle': ('bias_instability', 'white_noise'),
           'motion_oracle': ('constant_bias', 'bias_instability', 'white_noise',
                             'thermal_drift'),
           'thermal_oracle': ('constant_bias', 'scale_factor', 'nonlinearity',
                              'bias_instability', 'white_noise', 'g_sensitivity')}
DURATIONS_S = ('60', '120')


def simulated_bag(work: Path, drive: str, oracle: str | None) -> Path:
    """Write the drive's bag (or an oracle's, ``ORACLES``) into ``work``."""
    profile, seed = drive.rsplit('_', 1)
    bag = work / (drive + ('_' + oracle if oracle else ''))
    argv = [str(bag), '--seed', seed, '--duration', '3600', '--gyro-errors', profile, '-q']
    if oracle:
        argv += ['--gyro-error-terms', *ORACLES[oracle]]
    if simulate.main(argv) != 0:
        raise RuntimeError(f'riss_kfpci_simulate failed for {bag}')
    return bag


def kingston_import(work: Path, drive: str, oracle: str | None) -> Path:
    """Import Kingston with the gyro errors of ``drive`` (PROFILE_SEED), or an oracle's."""
    profile, seed = drive.rsplit('_', 1)
    bag = work / ('kingston_' + drive + ('_' + oracle if oracle else ''))
    argv = [str(KINGSTON_DATASET), str(bag), '--gyro-errors', profile, '--seed', seed, '-q']
    if oracle:
        argv += ['--gyro-error-terms', *ORACLES[oracle]]
    if import_navinst.main(argv) != 0:
        raise RuntimeError(f'riss_kfpci_import_navinst failed for {bag}')
    return bag


def evaluated(job: tuple[str, str, str, str]) -> tuple[str, str, dict]:
    """One evaluate run: (drive, label, {duration: (per-outage maxima, models used, trained)})."""
    drive, label, bag, params = job
    method = 'kf' if label == 'kf' or label in ORACLES else 'kfpci'
    with tempfile.TemporaryDirectory(prefix='pci_targets_') as scratch:
        report = Path(scratch) / 'report'
        argv = [bag, '--durations', *DURATIONS_S, '--count', '10', '--methods', method,
                '--report', str(report), '--no-plots', '-q']
        if params:
            argv += ['--params', params]
        with contextlib.redirect_stdout(io.StringIO()):  # its tables: the report has them
            status = evaluate.main(argv)
        if status != 0:
            raise RuntimeError(f'riss_kfpci_evaluate failed: {" ".join(argv)}')
        results = json.loads((report / 'results.json').read_text(encoding='utf-8'))
    out = {}
    for case in results['cases']:
        maxima = [outage['max_m'] for outage in case['methods'][method]['outages']]
        models = case.get('pci_models', [])
        out[case['name']] = (maxima, sum(m['usable'] for m in models), len(models))
    return drive, label, out


def cell(kf: list[float], other: list[float], models: tuple[int, int] | None) -> str:
    mean_kf, mean = sum(kf) / len(kf), sum(other) / len(other)
    ratio = max(b / a for a, b in zip(kf, other))
    text = f'{mean:.2f} ({100.0 * (1.0 - mean / mean_kf):+.1f} %, {ratio:.2f}x)'
    if models is not None:
        text += f', {models[0]}/{models[1]}'
    return text


def main(argv: list[str] | None = None) -> int:
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--drives', nargs='*', default=list(DEFAULT_DRIVES),
                        help='simulated drives PROFILE_SEED, none if given no value '
                             '(default: %(default)s)')
    parser.add_argument('--inputs', nargs='+', default=['rate', 'physical'],
                        choices=['rate', 'physical', 'paper', 'paper_feed_forward'])
    parser.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                        help='an engine parameter for every KF-PCI run (repeatable)')
    parser.add_argument('--kingston', action='store_true',
                        help='also the Kingston bags of out/ (make kingston)')
    parser.add_argument('--kingston-gyros', nargs='+', default=[], metavar='PROFILE_SEED',
                        help='also the Kingston drive imported with these gyro errors, with '
                             'oracles (e.g. adi_0 mems_3)')
    args = parser.parse_args(argv)
    if args.kingston_gyros and not KINGSTON_DATASET.is_dir():
        parser.error(f'{KINGSTON_DATASET} is missing: --kingston-gyros imports from it')
    print(machine_line())
    with tempfile.TemporaryDirectory(prefix='pci_targets_') as scratch:  # the bags
        print_table(args, parser, Path(scratch))
    return 0


def print_table(args: argparse.Namespace, parser: argparse.ArgumentParser, work: Path) -> None:
    """Write the bags into ``work``, evaluate every formulation and oracle, print the table."""
    extra = ''.join(f'{item.split("=", 1)[0]}: {item.split("=", 1)[1]}\n' for item in args.set)
    params = {}
    for kind in args.inputs:
        path = work / f'{kind}.yaml'
        path.write_text(f'pci_input: {kind}\n{extra}', encoding='utf-8')
        params[kind] = str(path)
    bags: dict[str, dict[str, str]] = {}  # drive: {'kf' or an oracle: bag}
    with ProcessPoolExecutor(2) as pool:
        futures = {(drive, oracle): pool.submit(simulated_bag, work, drive, oracle)
                   for drive in args.drives for oracle in (None, *ORACLES)}
        futures |= {('kingston_' + drive, oracle):
                    pool.submit(kingston_import, work, drive, oracle)
                    for drive in args.kingston_gyros for oracle in (None, *ORACLES)}
        for drive in [*args.drives, *('kingston_' + d for d in args.kingston_gyros)]:
            bags[drive] = {oracle or 'kf': str(futures[drive, oracle].result())
                           for oracle in (None, *ORACLES)}
    if args.kingston:
        for name, kingston_bag in KINGSTON.items():
            if not (kingston_bag / 'metadata.yaml').exists():
                parser.error(f'{kingston_bag} is missing: run make kingston first')
            bags[name] = {'kf': str(kingston_bag)}
    jobs = []
    for drive, drive_bags in bags.items():
        jobs.append((drive, 'kf', drive_bags['kf'], ''))
        jobs += [(drive, kind, drive_bags['kf'], params[kind]) for kind in args.inputs]
        jobs += [(drive, oracle, drive_bags[oracle], '') for oracle in ORACLES
                 if oracle in drive_bags]
    with ProcessPoolExecutor(2) as pool:
        results = {(drive, label): out for drive, label, out in pool.map(evaluated, jobs)}
    print(f'KF-PCI with: pci_input per column{", " + ", ".join(args.set) if args.set else ""}')
    print('| drive | outages | KF (m) | ' + ' | '.join(f'KF-PCI `{k}`' for k in args.inputs)
          + ' | ' + ' | '.join(oracle.replace('_', ' ') for oracle in ORACLES)
          + ' | headroom taken (' + ', '.join(args.inputs) + ') |')
    print('| --- | --- | --- | ' + ' | '.join('---' for _ in (*args.inputs, *ORACLES))
          + ' | --- |')
    for drive in bags:
        for case in (f'outages_{d}s' for d in DURATIONS_S):
            kf = results[drive, 'kf'][case][0]
            mean_kf = sum(kf) / len(kf)
            cells = [cell(kf, results[drive, k][case][0], results[drive, k][case][1:])
                     for k in args.inputs]
            oracle_cells, headroom = ['-'] * len(ORACLES), '-'
            if (drive, 'oracle') in results:
                oracle_cells = [cell(kf, results[drive, oracle][case][0], None)
                                for oracle in ORACLES]
                motion = results[drive, 'motion_oracle'][case][0]
                gap = mean_kf - sum(motion) / len(motion)
                taken = [mean_kf - sum(results[drive, k][case][0]) / len(kf)
                         for k in args.inputs]
                headroom = (', '.join(f'{100.0 * t / gap:.0f} %' for t in taken) if gap > 0.0
                            else 'none (the motion oracle is not better)')
            print(f'| {drive} | {case[8:]} | {mean_kf:.2f} | ' + ' | '.join(cells)
                  + f' | {" | ".join(oracle_cells)} | {headroom} |')
    print_means(results, list(bags), [*args.inputs, *ORACLES])


def print_means(results: dict, drives: list[str], labels: list[str]) -> None:
    """Per duration and column: the mean over the drives of 1 - mean / KF's mean, worst ratio."""
    for case in (f'outages_{d}s' for d in DURATIONS_S):
        parts = []
        for label in labels:
            pairs = [(results[d, 'kf'][case][0], results[d, label][case][0]) for d in drives
                     if (d, label) in results]
            if not pairs:
                continue
            gains = [1.0 - sum(other) / sum(kf) for kf, other in pairs]
            ratio = max(b / a for kf, other in pairs for a, b in zip(kf, other))
            parts.append(f'{label} {100.0 * sum(gains) / len(gains):+.1f} % ({ratio:.2f}x, '
                         f'{len(pairs)} drives)')
        print(f'Mean over the drives, {case[8:]}: ' + '; '.join(parts))


if __name__ == '__main__':
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
