"""
Bad input in riss_kfpci_replay and riss_kfpci_evaluate: what the engine rejected is named.

Each bag is a seeded simulated drive built in tmp_path with one input spoiled; the tools must
name the rejected samples by reason, warn when a whole input is rejected, and say why no
solution came (exit status 2, one error line) instead of guessing.
"""

import dataclasses
import math
from pathlib import Path

import pytest

from riss_kfpci.cli import evaluate, replay
from riss_kfpci.core.samples import GnssFix, GyroSample, SpeedSample
from riss_kfpci.io import bags
from riss_kfpci.io.simulator import simulate_drive

DURATION_S = 200.0


@pytest.fixture(scope='module')
def drive():
    return simulate_drive(seed=5, duration_s=DURATION_S)


def spoiled_bag(path: Path, drive, kind: type, change) -> Path:
    """The drive with ``change`` applied to every sample of ``kind`` (and the reference)."""
    samples = [change(s) if isinstance(s, kind) else s for s in drive.samples()]
    bags.write_samples_bag(path, samples, drive.references())
    return path


def run(module, argv, capsys, caplog) -> tuple[int, str]:
    """Exit status and what went to stderr: printed errors and log lines."""
    code = module.main([str(a) for a in argv])
    return code, caplog.text + capsys.readouterr().err


def error_line(stderr: str, prog: str) -> str:
    """The one error line of stderr (log lines before it are allowed, a traceback is not)."""
    assert 'Traceback' not in stderr
    errors = [line for line in stderr.splitlines() if ': error: ' in line]
    assert len(errors) == 1, stderr
    assert errors[0].startswith(f'{prog}: error: ')
    return errors[0]


@pytest.mark.parametrize('speed_mps', [-50.0, 1e9])
def test_every_speed_sample_out_of_range_is_a_loud_warning(drive, tmp_path, capsys, caplog,
                                                           speed_mps):
    bag = spoiled_bag(tmp_path / 'bag', drive, SpeedSample,
                      lambda s: dataclasses.replace(s, speed_mps=speed_mps))
    count = sum(isinstance(s, SpeedSample) for s in drive.samples())
    code, err = run(replay, [bag, '--output', tmp_path / 'out', '-q'], capsys, caplog)
    assert code == 0  # a solution without odometer speed, said so
    assert (f'WARNING: every /vehicle/speed sample was rejected (speed_out_of_range {count} '
            f'of {count}): the solution runs without odometer speed') in err
    assert f'rejected by the engine: speed_out_of_range {count}' in err


def test_duplicates_and_backward_stamps_are_named_by_reason(drive, tmp_path, capsys, caplog):
    records = []
    duplicates = backward = 0
    for i, sample in enumerate(drive.samples()):
        (record,) = bags.sample_records([sample])
        records.append(record)
        if isinstance(sample, GyroSample) and i % 50 == 7:  # the same sample twice
            records.append(record)
            duplicates += 1
        elif isinstance(sample, GyroSample) and i % 70 == 3:  # a late sample 50 ms back
            (late,) = bags.sample_records(
                [dataclasses.replace(sample, stamp_ns=sample.stamp_ns - 50_000_000)])
            records.append(dataclasses.replace(late, log_time_ns=sample.stamp_ns))
            backward += 1
    records += bags.reference_records(drive.references())
    records.sort(key=lambda r: r.log_time_ns)
    bags.write_records(tmp_path / 'bag', records)
    code, err = run(replay, [tmp_path / 'bag', '--output', tmp_path / 'out', '-q'], capsys,
                    caplog)
    assert code == 0
    assert (f'rejected by the engine: duplicate_gyro {duplicates}, out_of_order_gyro '
            f'{backward}') in err


@pytest.mark.parametrize('module, prog', [(replay, 'riss_kfpci_replay'),
                                          (evaluate, 'riss_kfpci_evaluate')])
def test_all_zero_stamps_say_so(drive, tmp_path, capsys, caplog, module, prog):
    samples = [dataclasses.replace(s, stamp_ns=0) for s in drive.samples()]
    references = [dataclasses.replace(r, stamp_ns=0) for r in drive.references()]
    bags.write_samples_bag(tmp_path / 'bag', samples, references)
    argv = ([tmp_path / 'bag', '--output', tmp_path / 'out'] if module is replay
            else [tmp_path / 'bag', '--outage', '100:30'])
    code, err = run(module, [*argv, '-q'], capsys, caplog)
    assert code == 2
    assert 'every input stamp is 0' in error_line(err, prog)
    assert not (tmp_path / 'out').exists()


@pytest.mark.parametrize('module, prog', [(replay, 'riss_kfpci_replay'),
                                          (evaluate, 'riss_kfpci_evaluate')])
def test_an_all_nan_gyro_says_so(drive, tmp_path, capsys, caplog, module, prog):
    bag = spoiled_bag(tmp_path / 'bag', drive, GyroSample,
                      lambda s: dataclasses.replace(s, rate_z_radps=math.nan))
    count = sum(isinstance(s, GyroSample) for s in drive.samples())
    argv = ([bag, '--output', tmp_path / 'out'] if module is replay
            else [bag, '--outage', '100:30'])
    code, err = run(module, [*argv, '-q'], capsys, caplog)
    assert code == 2
    assert (f'every /imu/data sample was rejected (non_finite_gyro {count} of {count})'
            in error_line(err, prog))


@pytest.mark.parametrize('module, prog', [(replay, 'riss_kfpci_replay'),
                                          (evaluate, 'riss_kfpci_evaluate')])
def test_an_outage_over_the_whole_bag_says_so(drive, tmp_path, capsys, caplog, module,
                                              prog):
    bags.write_samples_bag(tmp_path / 'bag', drive.samples(), drive.references())
    fixes = sum(isinstance(s, GnssFix) for s in drive.samples())
    argv = [tmp_path / 'bag', '--outage', f'0:{DURATION_S + 10:g}', '-q']
    if module is replay:
        argv += ['--output', tmp_path / 'out']
    code, err = run(module, argv, capsys, caplog)
    assert code == 2
    assert (f'the outage window(s) withhold every GPS fix ({fixes} of {fixes})'
            in error_line(err, prog))
    assert not (tmp_path / 'out').exists()


def test_fixes_without_a_fix_status_say_so(drive, tmp_path, capsys, caplog):
    bag = spoiled_bag(tmp_path / 'bag', drive, GnssFix,
                      lambda s: dataclasses.replace(s, status=-1))
    delivered = sum(isinstance(s, GnssFix) for s in drive.samples()) - 30  # 30 s withheld
    code, err = run(evaluate, [bag, '--outage', '100:30', '-q'], capsys, caplog)
    assert code == 2
    assert (f'every /gps/fix sample was rejected (no_fix_status {delivered} of {delivered})'
            in error_line(err, 'riss_kfpci_evaluate'))
