"""
riss_kfpci_node over DDS on the real Kingston drive, GPS dropped live in three 60 s windows.

The bag is imported from ../shared into tmp_path at test time (never into the project).
"""

import os

import numpy as np
import pytest

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.earth import horizontal_distance_m
from riss_kfpci.io.converters import header_stamp_ns
from riss_kfpci.io.navinst import import_navinst
from riss_kfpci.io.params import load_parameters
from ros_helpers import PROJECT_ROOT
from test_node import live_replay, navigation

DATASET = PROJECT_ROOT.parent / 'shared' / 'datasets' / 'navinst-kingston-2008-06-23'
PARAMS = PROJECT_ROOT / 'riss_kfpci' / 'params' / 'kingston_hg1700.yaml'
OUTAGES_S = ((900.0, 60.0), (1800.0, 60.0), (2700.0, 60.0))

pytestmark = [
    pytest.mark.ros,
    pytest.mark.slow,
    pytest.mark.skipif(not DATASET.is_dir() and not os.environ.get('CI'),
                       reason=f'dataset not found at {DATASET}'),
]


def _ros_parameters(config: EngineConfig) -> list[str]:
    args = []
    for name, value in config.to_mapping().items():
        if value != EngineConfig().to_mapping()[name]:
            args += ['-p', f'{name}:={value}']
    return args


@pytest.fixture(scope='module')
def kingston_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('kingston_node')
    bag = tmp / 'kingston'
    import_navinst(DATASET, bag)
    config = load_parameters(PARAMS).engine
    return live_replay(tmp, bag, OUTAGES_S, rate=40, config=config,
                       node_args=('-p', 'diagnostics_period_s:=5.0', *_ros_parameters(config)))


def _errors(run) -> tuple[np.ndarray, np.ndarray]:
    """(seconds after the bag start, horizontal error m) at the reference stamps."""
    data = run['data']
    fixes = run['/riss_kfpci/fix']
    stamps = np.array([header_stamp_ns(f) for f in fixes], dtype=float)
    lat = np.radians([f.latitude for f in fixes])
    lon = np.radians([f.longitude for f in fixes])
    ref = [r for r in data.reference if stamps[0] <= r.stamp_ns <= stamps[-1]]
    ref_ns = np.array([r.stamp_ns for r in ref], dtype=float)
    error = horizontal_distance_m(np.array([r.lat_rad for r in ref]),
                                  np.array([r.lon_rad for r in ref]),
                                  np.interp(ref_ns, stamps, lat), np.interp(ref_ns, stamps, lon))
    return (ref_ns - data.start_ns) / 1e9, error


def test_kingston_node_agrees_with_the_offline_replay(kingston_run):
    assert kingston_run['exit_code'] == 0
    offline = {s.stamp_ns: s for s in kingston_run['offline']}
    fixes = kingston_run['/riss_kfpci/fix']
    assert len(fixes) == len(offline)
    ref = [offline[header_stamp_ns(f)] for f in fixes]
    difference_m = horizontal_distance_m(
        np.radians([f.latitude for f in fixes]), np.radians([f.longitude for f in fixes]),
        np.array([s.lat_rad for s in ref]), np.array([s.lon_rad for s in ref]))
    assert float(np.max(difference_m)) < 0.5


def test_kingston_node_accuracy_in_and_out_of_outages(kingston_run):
    t, error = _errors(kingston_run)
    inside_any = np.zeros(len(t), bool)
    for start, duration in OUTAGES_S:
        inside = (t >= start) & (t < start + duration)
        inside_any |= (t >= start) & (t < start + duration + 10.0)
        assert error[inside].max() < 15.0
    assert np.median(error[(t > 700.0) & ~inside_any]) < 1.2


def test_kingston_node_diagnostics_switch_to_outage_and_back(kingston_run):
    modes = [navigation(a)['mode'] for a in kingston_run['/diagnostics']]
    collapsed = [m for i, m in enumerate(modes) if i == 0 or m != modes[i - 1]]
    start = collapsed.index('gnss')
    assert collapsed[start:][:7] == ['gnss', 'outage'] * 3 + ['gnss']
