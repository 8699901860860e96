"""
Data safety of the offline tools: outputs complete or absent, one line and exit status 2.

Replay, import, simulate and ``evaluate --report`` run as real processes: interrupted by SIGINT
or SIGTERM while they write, on a full file system and on a read-only one (a tmpfs of their
own, ``tmpfs_run``), with a bad seed or a damaged .mat file. Nothing that looks complete may be
left, and a rerun must work.
"""

import math
from pathlib import Path
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import scipy.io

from riss_kfpci.cli import evaluate
from riss_kfpci.core.samples import GyroSample
from riss_kfpci.io import bags, navinst
from riss_kfpci.io.simulator import simulate_drive

REPLAY = 'riss_kfpci.cli.replay'
IMPORT = 'riss_kfpci.cli.import_navinst'
SIMULATE = 'riss_kfpci.cli.simulate'
EVALUATE = 'riss_kfpci.cli.evaluate'
PROJECT_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='module')
def short_bag(tmp_path_factory) -> Path:
    """A 200 s simulated drive."""
    path = tmp_path_factory.mktemp('bags') / 'short'
    drive = simulate_drive(seed=4, duration_s=200.0)
    bags.write_samples_bag(path, drive.samples(), drive.references())
    return path


@pytest.fixture(scope='module')
def long_bag(tmp_path_factory) -> Path:
    """A 1500 s simulated drive: its replay takes seconds, time to interrupt it."""
    path = tmp_path_factory.mktemp('bags') / 'long'
    drive = simulate_drive(seed=4, duration_s=1500.0)
    bags.write_samples_bag(path, drive.samples(), drive.references())
    return path


def make_navinst_dataset(root: Path, duration_s: float = 600.0, imu_hz: float = 10.0) -> Path:
    """The five .mat files of the NavINST layout: a car driving east at 10 m/s."""
    rng = np.random.default_rng(3)
    week_s = 150_000.0

    def seconds(hz: float) -> np.ndarray:
        return week_s + np.arange(0.0, duration_s, 1.0 / hz)

    t_imu, t_1hz = seconds(imu_hz), seconds(1.0)
    lat = np.full(t_1hz.size, 44.23)
    lon = -76.48 + 10.0 * (t_1hz - week_s) / (111_320.0 * math.cos(math.radians(44.23)))
    n = t_imu.size
    axes = {'x': rng.normal(0.0, 1e-3, n), 'y': rng.normal(0.0, 1e-3, n),
            'z': rng.normal(0.0, 1e-3, n)}
    files = {
        'imu': {'IMU_second': t_imu, 'w': axes, 'f': {'x': np.zeros(n), 'y': np.zeros(n),
                                                     'z': np.full(n, 9.8)}},
        'speed': {'CarChip_second_1HZ': t_1hz, 'CarChip_Speed_1HZ': np.full(t_1hz.size, 10.0)},
        'gps_fix': {'BGP_second': t_1hz, 'BGP_Lat': lat, 'BGP_Long': lon,
                    'BGP_Alt': np.full(t_1hz.size, 80.0),
                    'BGP_Lat_std': np.ones(t_1hz.size), 'BGP_Long_std': np.ones(t_1hz.size),
                    'BGP_Alt_std': np.full(t_1hz.size, 2.0)},
        'gps_vel': {'BGV_second': t_1hz, 'BGV_ve': np.full(t_1hz.size, 10.0),
                    'BGV_vn': np.zeros(t_1hz.size)},
        'reference': {'INS_second': t_1hz, 'INS_Lat': lat, 'INS_Long': lon,
                      'INS_Alt': np.full(t_1hz.size, 80.0), 'INS_ve': np.full(t_1hz.size, 10.0),
                      'INS_vn': np.zeros(t_1hz.size), 'INS_Azi': np.full(t_1hz.size, 90.0)},
    }
    for key, variables in files.items():
        path = root / navinst.FILES[key]
        path.parent.mkdir(parents=True, exist_ok=True)
        scipy.io.savemat(path, variables)
    return root


@pytest.fixture(scope='module')
def dataset(tmp_path_factory) -> Path:
    return make_navinst_dataset(tmp_path_factory.mktemp('navinst'))


def tool(module: str, *args) -> list[str]:
    return [sys.executable, '-m', module, *(str(a) for a in args)]


def one_error_line(stderr: str, prog: str) -> str:
    """The only line of stderr, an error of ``prog`` (no traceback, no other output)."""
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith(f'{prog}: error: '), stderr
    return lines[0]


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def _written_bytes(folder: Path) -> int:
    """Bytes written so far under the staging folders in ``folder``."""
    return sum(f.stat().st_size for staging in folder.glob('.*.partial')
               for f in staging.rglob('*') if f.is_file())


def interrupt_while_writing(command: list[str], folder: Path, sig: int,
                            env: dict[str, str]) -> subprocess.Popen:
    """Start a tool; once it has written 64 KiB under its staging name, send ``sig``."""
    process = subprocess.Popen(command, cwd=PROJECT_ROOT, env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120.0
    while _written_bytes(folder) < 65536:
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, 'the tool never started writing'
        time.sleep(0.01)
    process.send_signal(sig)
    return process


@pytest.mark.parametrize('sig, status', [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_replay_interrupted_while_writing_leaves_nothing_and_a_rerun_works(long_bag, tmp_path,
                                                                            child_env, sig,
                                                                            status):
    out = tmp_path / 'out'
    process = interrupt_while_writing(tool(REPLAY, long_bag, '--output', out, '-q'), tmp_path,
                                      sig, child_env)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == status, stderr
    assert 'nothing was kept' in stderr
    assert leftovers(tmp_path) == []
    rerun = subprocess.run(tool(REPLAY, long_bag, '--output', out, '-q'), cwd=PROJECT_ROOT,
                           env=child_env, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    gyro = sum(isinstance(s, GyroSample) for s in bags.read_bag(long_bag).samples)
    with bags.open_reader(out) as reader:
        assert reader.message_count >= 2 * (gyro - 100)  # fix + odometry per gyro sample


def test_import_interrupted_while_writing_leaves_nothing(tmp_path, child_env):
    data = make_navinst_dataset(tmp_path / 'data', duration_s=3000.0, imu_hz=50.0)
    out_folder = tmp_path / 'bags'
    out_folder.mkdir()
    process = interrupt_while_writing(tool(IMPORT, data, out_folder / 'kingston', '-q'),
                                      out_folder, signal.SIGINT, child_env)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr
    assert leftovers(out_folder) == []


def test_import_bad_seed_is_one_line_and_leaves_nothing(dataset, tmp_path, child_env):
    out = tmp_path / 'kingston'
    result = subprocess.run(tool(IMPORT, dataset, out, '--gyro-errors', 'adi', '--seed', '-1'),
                            cwd=PROJECT_ROOT, env=child_env, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 2
    assert 'expected an integer >= 0' in one_error_line(result.stderr,
                                                        'riss_kfpci_import_navinst')
    assert leftovers(tmp_path) == []
    rerun = subprocess.run(tool(IMPORT, dataset, out, '--gyro-errors', 'adi', '--seed', '1',
                                '-q'), cwd=PROJECT_ROOT, env=child_env,
                           capture_output=True, text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    assert len(bags.read_bag(out).samples) > 6000


@pytest.mark.parametrize('damage', ['tag', 'truncated'])
def test_import_of_a_damaged_mat_file_is_one_line(tmp_path, child_env, damage):
    damaged = make_navinst_dataset(tmp_path / 'data', duration_s=100.0)
    path = damaged / navinst.FILES['gps_fix']
    content = bytearray(path.read_bytes())
    if damage == 'tag':
        content[128:136] = b'\xff' * 8  # the first data element's tag (scipy: a TypeError)
    else:
        del content[len(content) // 2:]
    path.write_bytes(content)
    result = subprocess.run(tool(IMPORT, damaged, tmp_path / 'out'), cwd=PROJECT_ROOT,
                            env=child_env, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 2
    line = one_error_line(_errors_only(result.stderr), 'riss_kfpci_import_navinst')
    assert 'BESTGPSPOS.mat' in line and 'damaged' in line
    assert not (tmp_path / 'out').exists()


def _errors_only(stderr: str) -> str:
    """Stderr without the progress lines (INFO logs: 'riss_kfpci[.module]: ...')."""
    return '\n'.join(line for line in stderr.splitlines()
                     if not re.match(r'riss_kfpci(\.[\w.]+)?: ', line))


def test_evaluate_never_overwrites_a_report(short_bag, tmp_path, capsys):
    report = tmp_path / 'report'
    report.mkdir()
    (report / 'report.md').write_text('an earlier report\n')
    argv = [str(short_bag), '--outage', '100:30', '--methods', 'kf', '--report', str(report),
            '--no-plots', '-q']
    assert evaluate.main(argv) == 2
    assert 'report folder exists and is not empty' in capsys.readouterr().err
    assert leftovers(report) == ['report.md']
    assert (report / 'report.md').read_text() == 'an earlier report\n'
    (report / 'report.md').unlink()  # an empty folder made beforehand is fine
    assert evaluate.main(argv) == 0
    assert leftovers(report) == ['report.md', 'results.json']
    assert leftovers(tmp_path) == ['report']


def full_disk_commands(short_bag: Path, dataset: Path, folder: Path) -> dict[str, list[str]]:
    return {
        'riss_kfpci_replay': tool(REPLAY, short_bag, '--output', folder / 'out', '-q'),
        'riss_kfpci_import_navinst': tool(IMPORT, dataset, folder / 'out', '-q'),
        'riss_kfpci_simulate': tool(SIMULATE, folder / 'out', '--duration', '200', '-q'),
        'riss_kfpci_evaluate': tool(EVALUATE, short_bag, '--outage', '100:30', '--methods',
                                    'kf', '--report', folder / 'out', '-q'),
    }


@pytest.mark.parametrize('prog', ['riss_kfpci_replay', 'riss_kfpci_import_navinst',
                                  'riss_kfpci_simulate', 'riss_kfpci_evaluate'])
def test_a_full_disk_is_one_line_and_leaves_nothing(short_bag, dataset, tmp_path, tmpfs_run,
                                                    prog):
    disk = tmp_path / 'disk'
    command = full_disk_commands(short_bag, dataset, disk)[prog]
    result = tmpfs_run(command, disk, 'size=48k')
    assert result.returncode == 2, result.stderr
    stdout_free = _errors_only(result.stderr)
    assert 'No space left on device' in one_error_line(stdout_free, prog)
    assert result.left == []


@pytest.mark.parametrize('prog', ['riss_kfpci_replay', 'riss_kfpci_import_navinst',
                                  'riss_kfpci_simulate', 'riss_kfpci_evaluate'])
def test_an_output_folder_not_writable_is_one_line(short_bag, dataset, tmp_path, tmpfs_run,
                                                   prog):
    disk = tmp_path / 'readonly'
    command = full_disk_commands(short_bag, dataset, disk)[prog]
    result = tmpfs_run(command, disk, 'ro')
    assert result.returncode == 2, result.stderr
    assert 'Read-only file system' in one_error_line(_errors_only(result.stderr), prog)
    assert result.left == []
