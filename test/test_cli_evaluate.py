"""Tests of the riss_kfpci_evaluate and riss_kfpci_replay command lines on a simulated bag."""

import json
import math
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

from riss_kfpci.cli import evaluate, replay
from riss_kfpci.core.gnss import OutageWindow
from riss_kfpci.core.samples import GnssFix, GyroSample
from riss_kfpci.io.bags import iter_messages, read_bag, write_samples_bag
from riss_kfpci.io.converters import header_stamp_ns, odometry_azimuth_rad
from riss_kfpci.io.metrics import evaluate_method, NS_PER_S, Track, track_from_poses
from riss_kfpci.io.simulator import simulate_drive, write_drive_bag

PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


@pytest.fixture(scope='module')
def bag(tmp_path_factory) -> Path:
    """Write a seeded 400 s simulated drive (30 s initial stop, MEMS gyro, OBD speed, GPS)."""
    path = tmp_path_factory.mktemp('bags') / 'sim400'
    write_drive_bag(path, simulate_drive(seed=3, duration_s=400.0))
    return path


def solution_track(path: Path) -> Track:
    """The fused track of an output bag: positions from the fixes, azimuths from the odometry."""
    fixes = [m for _, _, _, m in iter_messages(path, ['/riss_kfpci/fix'])]
    odometry = [m for _, _, _, m in iter_messages(path, ['/riss_kfpci/odometry'])]
    stamps_ns = [header_stamp_ns(m) for m in fixes]
    assert [header_stamp_ns(m) for m in odometry] == stamps_ns
    return Track(np.array(stamps_ns), np.radians([m.latitude for m in fixes]),
                 np.radians([m.longitude for m in fixes]),
                 np.array([odometry_azimuth_rad(m) for m in odometry]))


def run(module, argv, capsys) -> tuple[int, str, str]:
    code = module.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_evaluate_places_outages_runs_methods_and_writes_the_report(bag, tmp_path, capsys):
    out = tmp_path / 'report'
    code, stdout, _ = run(evaluate, [bag, '--durations', 30, '--count', 2, '--methods', 'dr',
                                     'kf', '--report', out, '-q'], capsys)
    assert code == 0
    assert 'KF over DR: max error' in stdout and 'seed 0' in stdout
    results = json.loads((out / 'results.json').read_text())
    assert results['methods'] == ['dr', 'kf'] and results['seed'] == 0
    (case,) = results['cases']
    windows = case['windows']
    assert len(windows) == 2 and case['warning'] is None
    # The drive starts with a 30 s stop: no window before first motion + 120 s of GPS.
    assert windows[0]['start_s'] >= 150.0
    assert windows[1]['start_s'] - (windows[0]['start_s'] + 30.0) >= 60.0
    assert all(w['moving_fraction'] >= 0.5 and w['duration_s'] == 30.0 for w in windows)
    dr, kf = case['methods']['dr'], case['methods']['kf']
    assert all(o['points'] == 30 for o in kf['outages'])  # 1 Hz reference in [t0, t0 + 30)
    # Measured on this drive: KF max 4.3 / 9.6 m; DR (raw MEMS gyro) 22 / 28 m.
    assert kf['summary']['worst_max_m'] < 20.0
    assert kf['summary']['mean_max_m'] < dr['summary']['mean_max_m']
    assert kf['summary']['gnss_median_m'] < 3.0
    (pair,) = case['improvements']
    assert pair['max_error'] == pytest.approx(
        1.0 - kf['summary']['mean_max_m'] / dr['summary']['mean_max_m'])
    report = (out / 'report.md').read_text()
    assert 'Outage rule: 2 windows of 30 s' in report
    for name in ('trajectory', 'error', 'outage_errors', 'azimuth', 'time_to_5m'):
        image = out / f'outages_30s_{name}.png'
        assert image.read_bytes().startswith(PNG_SIGNATURE)
        assert f']({image.name})' in report


def test_replay_writes_a_solution_per_gyro_sample_matching_the_evaluation(bag, tmp_path,
                                                                          capsys):
    output = tmp_path / 'out_bag'
    code, _, _ = run(replay, [bag, '--output', output, '--outage', '200:30', '--method', 'kf',
                              '-q'], capsys)
    assert code == 0
    solution = solution_track(output)
    data = read_bag(bag)
    gyro_ns = np.array([s.stamp_ns for s in data.samples if isinstance(s, GyroSample)])
    first = int(solution.stamps_ns[0])
    assert np.array_equal(solution.stamps_ns, gyro_ns[gyro_ns >= first])
    assert np.all(np.isfinite(solution.azimuth_rad))

    report = tmp_path / 'report'
    code, _, _ = run(evaluate, [bag, '--outage', '200:30', '--methods', 'kf', '--report',
                                report, '--no-plots', '-q'], capsys)
    assert code == 0
    assert sorted(p.name for p in report.iterdir()) == ['report.md', 'results.json']
    (case,) = json.loads((report / 'results.json').read_text())['cases']
    assert case['windows'][0]['start_s'] == 200.0
    assert 0.0 <= case['windows'][0]['moving_fraction'] <= 1.0
    from_bag = evaluate_method(
        'kf', solution, track_from_poses(data.reference),
        [OutageWindow(data.start_ns + 200 * NS_PER_S, 30 * NS_PER_S)]).outages[0]
    expected = case['methods']['kf']['outages'][0]
    assert from_bag.max_m == pytest.approx(expected['max_m'], abs=1e-3)
    assert from_bag.rms_m == pytest.approx(expected['rms_m'], abs=1e-3)
    assert math.isfinite(from_bag.max_m)


def tiny_bag_without_speed(path: Path) -> Path:
    t0 = 1_000_000 * NS_PER_S
    samples = [GyroSample(t0 + k * NS_PER_S // 10, 0.0) for k in range(20)]
    samples.append(GnssFix(t0 + NS_PER_S, math.radians(44.0), math.radians(-76.0), 80.0))
    write_samples_bag(path, sorted(samples, key=lambda s: s.stamp_ns))
    return path


@pytest.mark.parametrize('argv, message', [
    (['{missing}'], 'bag not found'),
    (['{bag}', '--outage', '10-5'], 'bad outage'),
    (['{bag}', '--outage', '10:-5'], 'duration > 0'),
    (['{bag}', '--outage', '-5:60'], "bad outage '-5:60': start must be >= 0"),
    (['{bag}', '--outage', '100:60', '--outage', '130:60'], 'outages overlap'),
    (['{bag}', '--durations', '0'], 'positive number'),
    (['{bag}', '--methods', 'ekf'], 'invalid choice'),
    (['{bag}', '--params', '{params}'], 'gyro_noise_radps: -1.0 outside'),
    (['{bag}', '--seed', 'x'], 'bad seed'),
    (['{nospeed}'], 'no speed topic'),
])
def test_evaluate_errors_are_one_line_with_status_2(bag, tmp_path, capsys, argv, message):
    params = tmp_path / 'p.yaml'
    params.write_text('not_a_parameter: 1\ngyro_noise_radps: -1.0\n')  # a warning, an error
    names = {'bag': bag, 'missing': tmp_path / 'missing', 'params': params,
             'nospeed': tiny_bag_without_speed(tmp_path / 'nospeed')}
    code, _, stderr = run(evaluate, [a.format(**names) for a in argv], capsys)
    assert code == 2
    assert message in stderr and len(stderr.strip().splitlines()) == 1


@pytest.mark.parametrize('argv, message', [
    (['{missing}', '--output', '{out}'], 'bag not found'),
    (['{bag}', '--output', '{bag}'], 'output exists'),
    (['{bag}', '--output', '{out}', '--outage', 'a:b'], 'bad outage'),
    (['{bag}', '--output', '{out}', '--outage', '-5:60'], "bad outage '-5:60': start must be"),
    (['{bag}', '--output', '{out}', '--error-model', 'linear'], 'invalid choice'),
    (['{bag}'], 'required: --output'),
    (['{nospeed}', '--output', '{out}'], 'no speed topic'),
])
def test_replay_errors_are_one_line_with_status_2(bag, tmp_path, capsys, argv, message):
    names = {'bag': bag, 'missing': tmp_path / 'missing', 'out': tmp_path / 'out',
             'nospeed': tiny_bag_without_speed(tmp_path / 'nospeed')}
    code, _, stderr = run(replay, [a.format(**names) for a in argv], capsys)
    assert code == 2
    assert message in stderr and len(stderr.strip().splitlines()) == 1
    assert not (tmp_path / 'out').exists()


def test_console_error_has_no_traceback(tmp_path):
    result = subprocess.run(
        [sys.executable, '-m', 'riss_kfpci.cli.replay', str(tmp_path / 'missing'), '--output',
         str(tmp_path / 'out')], capture_output=True, text=True, timeout=120,
        cwd=Path(__file__).resolve().parents[1])
    assert result.returncode == 2
    assert result.stderr.strip() == f'riss_kfpci_replay: error: bag not found: {tmp_path}/missing'


def test_replay_accepts_an_exponent_without_a_dot_in_a_params_file(bag, tmp_path, capsys):
    """1e-3 is a float for the node (rcl): the offline tools take it too (was a string)."""
    params = tmp_path / 'p.yaml'
    params.write_text('gyro_noise_radps: 1e-3\nspeed_noise_mps: 2e-1\n')
    code, _, stderr = run(replay, [bag, '--output', tmp_path / 'out', '--params', params, '-q'],
                          capsys)
    assert code == 0, stderr
    assert len(solution_track(tmp_path / 'out')) > 3000
