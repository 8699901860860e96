"""
Regression on the real Kingston 2008-06-23 drive (../shared), through the real command lines.

The bags are imported into tmp_path at test time (the dataset is never copied into the project).
Bounds are a little looser than the figures measured with seed 0 (README, issue 2 note):
unmodified gyro 60 s 3.2 / 5.1 m, 120 s 5.2 / 10.8 m; ADI gyro 60 s 6.0 / 15.7 m, 120 s
10.2 / 25.5 m (mean / worst of the per-outage max horizontal error); GPS-available median 0.8 m.
KF-PCI must stay within the issue's safety bound of the KF alone: mean of the per-outage max error
at most 5 % above, no single outage worse than 1.5 times.
"""

import json
import os
from pathlib import Path

import pytest

from riss_kfpci.cli import evaluate, import_navinst

ROOT = Path(__file__).resolve().parents[1]
DATASET = ROOT.parent / 'shared' / 'datasets' / 'navinst-kingston-2008-06-23'
PARAMS = ROOT / 'riss_kfpci' / 'params'

pytestmark = [
    pytest.mark.slow,
    # Outside CI a checkout without ../shared skips; in CI a missing dataset fails.
    pytest.mark.skipif(not DATASET.is_dir() and not os.environ.get('CI'),
                       reason=f'dataset not found at {DATASET}'),
]

# gyro profile -> (params file, {duration: (mean bound, worst bound)})
CASES = {
    'none': ('kingston_hg1700.yaml', {60: (3.8, 7.0), 120: (5.5, 12.5)}),
    'adi': ('kingston_adi.yaml', {60: (7.0, 18.0), 120: (10.5, 30.0)}),
}


@pytest.fixture(scope='module')
def kingston_results(tmp_path_factory):
    """Import both gyro profiles and evaluate the closed-loop KF and KF-PCI at 60 s and 120 s."""
    work = tmp_path_factory.mktemp('kingston')
    results = {}
    for gyro, (params, _) in CASES.items():
        bag = work / f'kingston_{gyro}'
        assert import_navinst.main([str(DATASET), str(bag), '--gyro-errors', gyro,
                                    '--seed', '0']) == 0
        report = work / f'report_{gyro}'
        assert evaluate.main([str(bag), '--params', str(PARAMS / params), '--methods', 'kf',
                              'kfpci', '--report', str(report), '--no-plots', '-q']) == 0
        results[gyro] = json.loads((report / 'results.json').read_text())
    return results


def _case(results: dict, duration_s: int) -> dict:
    case = next(c for c in results['cases'] if c['name'] == f'outages_{duration_s}s')
    assert len(case['windows']) == 10
    return case


def _summary(results: dict, duration_s: int, method: str = 'kf') -> dict:
    return _case(results, duration_s)['methods'][method]['summary']


@pytest.mark.parametrize('gyro', sorted(CASES))
@pytest.mark.parametrize('duration_s', [60, 120])
def test_outage_error_within_bounds(kingston_results, gyro, duration_s):
    mean_bound, worst_bound = CASES[gyro][1][duration_s]
    summary = _summary(kingston_results[gyro], duration_s)
    assert summary['evaluated'] == 10
    assert summary['mean_max_m'] <= mean_bound
    assert summary['worst_max_m'] <= worst_bound


@pytest.mark.parametrize('gyro', sorted(CASES))
def test_gnss_available_error(kingston_results, gyro):
    summary = _summary(kingston_results[gyro], 60)
    assert summary['gnss_median_m'] <= 1.0
    assert summary['gnss_p95_m'] <= 4.0


@pytest.mark.parametrize('gyro', sorted(CASES))
@pytest.mark.parametrize('duration_s', [60, 120])
def test_kfpci_never_much_worse_than_kf(kingston_results, gyro, duration_s):
    case = _case(kingston_results[gyro], duration_s)
    kf = case['methods']['kf']
    kfpci = case['methods']['kfpci']
    assert kfpci['summary']['mean_max_m'] <= 1.05 * kf['summary']['mean_max_m']
    for with_pci, alone in zip(kfpci['outages'], kf['outages']):
        assert with_pci['number'] == alone['number']
        assert with_pci['max_m'] <= 1.5 * alone['max_m']
