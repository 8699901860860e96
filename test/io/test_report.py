"""Tests of the evaluation report: tables, results.json and PNG plots."""

import dataclasses
import json
import math

import numpy as np
import pytest

from riss_kfpci.core.earth import meridian_radius_m, normal_radius_m
from riss_kfpci.core.gnss import OutageWindow
from riss_kfpci.io.metrics import evaluate_method, NS_PER_S, Track
from riss_kfpci.io.outages import PlacementRule
from riss_kfpci.io.report import (
    case_to_dict,
    EvaluationCase,
    improvements,
    markdown_case,
    outage_table,
    plot_azimuth,
    summary_table,
    text_report,
    write_report,
)

LAT0 = math.radians(44.23)
LON0 = math.radians(-76.49)
T0_NS = 1_000_000 * NS_PER_S
PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


def track(t_s, north_m, azimuth_rad) -> Track:
    """Track of a car driving east at 10 m/s along LAT0, displaced north by north_m."""
    return Track(stamps_ns=T0_NS + np.round(np.asarray(t_s) * NS_PER_S).astype(np.int64),
                 lat_rad=LAT0 + np.asarray(north_m) / meridian_radius_m(LAT0),
                 lon_rad=LON0 + 10.0 * np.asarray(t_s) / (normal_radius_m(LAT0)
                                                          * math.cos(LAT0)),
                 azimuth_rad=azimuth_rad)


WINDOWS = (OutageWindow(T0_NS + 100 * NS_PER_S, 60 * NS_PER_S),
           OutageWindow(T0_NS + 250 * NS_PER_S, 60 * NS_PER_S))


def drifting(rate_mps: float) -> Track:
    """Solution at 10 Hz drifting north at rate_mps inside each window (and exact elsewhere)."""
    t = np.arange(0.0, 400.0, 0.1)
    drift = np.zeros_like(t)
    for w in WINDOWS:
        start_s = (w.start_ns - T0_NS) / NS_PER_S
        inside = (t >= start_s) & (t < start_s + 60.0)
        drift[inside] = rate_mps * (t[inside] - start_s)
    return track(t, drift, 0.5 * math.pi + 0.01 * drift)


@pytest.fixture(scope='module')
def case() -> EvaluationCase:
    t = np.arange(0.0, 400.0, 1.0)
    reference = track(t, np.zeros_like(t), np.full(t.size, 0.5 * math.pi))
    methods = tuple(evaluate_method(name, drifting(rate), reference, WINDOWS)
                    for name, rate in (('dr', 1.04), ('kf', 0.52), ('kfpci', 0.05)))
    return EvaluationCase(name='outages_60s', windows=WINDOWS, methods=methods,
                          reference=reference, origin_ns=T0_NS,
                          rule=PlacementRule(60.0, 2, seed=4).describe(),
                          moving_fractions=(1.0, 1.0))


def test_improvements_follow_the_method_order(case):
    pairs = {(i.method_a, i.method_b): i for i in improvements(case)}
    assert list(pairs) == [('dr', 'kf'), ('dr', 'kfpci'), ('kf', 'kfpci')]
    # Max errors are rate * 59 s in both outages.
    assert pairs[('dr', 'kf')].max_error == pytest.approx(0.5)
    assert pairs[('kf', 'kfpci')].max_error == pytest.approx(1.0 - 0.05 / 0.52)
    assert pairs[('kf', 'kfpci')].rms_error == pytest.approx(1.0 - 0.05 / 0.52)
    # Time to 5 m: kf at 10 s, kfpci never (60 s): 1 - 10 / 60.
    assert pairs[('kf', 'kfpci')].time_to_threshold == pytest.approx(1.0 - 10.0 / 60.0)


def test_tables_hold_per_outage_rows_and_method_columns(case):
    header, rows = outage_table(case)
    assert header[:5] == ['#', 'start s', 'dur s', 'moving %', 'dist m']
    assert 'KF-PCI max m' in header and 'DR t5 s' in header
    assert [r[0] for r in rows] == ['1', '2']
    assert rows[0][1] == '100.0' and rows[1][1] == '250.0'
    assert rows[0][4] == '590'  # 59 s at 10 m/s along the reference
    kfpci_max = rows[0][header.index('KF-PCI max m')]
    assert kfpci_max == '2.95'
    assert rows[0][header.index('KF-PCI t5 s')] == '60*'  # never reached
    assert rows[0][header.index('DR t5 s')] == '5'
    header, rows = summary_table(case)
    assert 'mean max abs dA deg' in header
    kf = rows[1]
    assert kf[0] == 'KF' and kf[1] == '2/2'
    assert kf[header.index('mean max m')] == '30.68'
    assert kf[header.index('GPS median m')] == '0.00'


def test_text_and_markdown_state_rule_table_and_improvement(case):
    text = text_report(case)
    assert 'seed 4' in text
    assert 'KF-PCI over KF: max error 90.4 %' in text
    markdown = markdown_case(case, ['outages_60s_error.png'])
    assert 'Outage rule: 2 windows of 60 s' in markdown
    assert markdown.count('\n| 1 |') == 2  # per-outage table and azimuth table
    assert '![outages_60s_error](outages_60s_error.png)' in markdown


def test_write_report_writes_markdown_json_and_non_empty_pngs(case, tmp_path):
    files = write_report(tmp_path / 'report', [case], 'test report', ['- bag: `x`'],
                         {'seed': 4, 'nan_value': math.nan})
    names = sorted(p.name for p in files.images)
    assert names == ['outages_60s_azimuth.png', 'outages_60s_error.png',
                     'outages_60s_outage_errors.png', 'outages_60s_time_to_5m.png',
                     'outages_60s_trajectory.png']
    for image in files.images:
        data = image.read_bytes()
        assert data.startswith(PNG_SIGNATURE) and len(data) > 5000
    markdown = files.markdown.read_text()
    assert markdown.startswith('# test report')
    for name in names:
        assert f']({name})' in markdown
    results = json.loads(files.results_json.read_text())
    assert results['seed'] == 4 and results['nan_value'] is None
    (entry,) = results['cases']
    assert [w['start_s'] for w in entry['windows']] == [100.0, 250.0]
    kf = entry['methods']['kf']
    assert kf['summary']['mean_max_m'] == pytest.approx(30.68, abs=1e-6)
    assert kf['outages'][0]['time_to_threshold_s'] == 10.0
    assert kf['outages'][0]['max_abs_azimuth_error_deg'] == pytest.approx(
        math.degrees(0.01 * 30.68), abs=1e-6)
    assert entry['improvements'][2] == pytest.approx(
        {'a': 'kf', 'b': 'kfpci', 'max_error': 1.0 - 0.05 / 0.52, 'rms_error': 1.0 - 0.05 / 0.52,
         'time_to_threshold': 1.0 - 10.0 / 60.0,
         'time_to_threshold_rms': entry['improvements'][2]['time_to_threshold_rms']})


def test_no_azimuth_plot_without_reference_heading(case, tmp_path):
    reference = Track(case.reference.stamps_ns, case.reference.lat_rad, case.reference.lon_rad,
                      np.full(len(case.reference), math.nan))
    methods = tuple(evaluate_method(m.method, m.track, reference, WINDOWS)
                    for m in case.methods)
    plain = EvaluationCase('plain', WINDOWS, methods, reference, T0_NS, 'given')
    assert not plain.has_azimuth
    assert plot_azimuth(plain, tmp_path / 'azimuth.png') is None
    assert 'abs dA' not in ' '.join(summary_table(plain)[0])


def test_pci_models_and_gate_decisions_in_the_report(case, tmp_path):
    decision = {'version': 1, 'stamp_ns': T0_NS + 120 * NS_PER_S, 'input': 'physical',
                'epochs': 900, 'cascades': 3, 'usable': True, 'score': 0.61, 'gain': 0.8,
                'reason': '3 of 10 cascades', 'shadows': 40,
                'shadow_mean_max_without_m': 6.0, 'shadow_mean_max_with_m': 4.0,
                'shadow_ratio_p90': 1.2, 'shadow_worst_ratio': math.nan}
    refused = {**decision, 'version': 2, 'stamp_ns': None, 'usable': False,
               'reason': 'held-out shadow score 0.100 < 0.3'}
    with_models = dataclasses.replace(case, pci_models=(decision, refused))
    assert ('KF-PCI: 2 model(s) trained, 1 passed the gate; the last: not used, held-out '
            'shadow score 0.100 < 0.3') in text_report(with_models)
    markdown = markdown_case(with_models)
    assert '| 1 | 120 | physical | 900 | 3 | yes | 0.80 | 0.610 | 40 | 6.00 -> 4.00 |' in markdown
    assert '| 2 | - |' in markdown
    files = write_report(tmp_path / 'pci', [with_models], 'pci', plots=False)
    (entry,) = json.loads(files.results_json.read_text())['cases']
    assert [m['trained_at_s'] for m in entry['pci_models']] == [120.0, None]
    assert entry['pci_models'][0]['shadow_worst_ratio'] is None  # NaN is not JSON
    assert 'KF-PCI models' not in markdown_case(case) and 'pci_models' in case_to_dict(case)
    assert 'KF-PCI: no model trained' in text_report(case)  # it ran, as in a short drive
    without_pci = dataclasses.replace(case, methods=case.methods[:2])
    assert 'KF-PCI:' not in text_report(without_pci)
