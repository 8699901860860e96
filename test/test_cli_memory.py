"""
riss_kfpci_replay and riss_kfpci_evaluate stream: their peak memory does not grow with the bag.

Two simulated drives with a 200 Hz gyro, 3 and 12 minutes long (36,000 and 144,000 IMU
messages); each tool runs as a child process and its peak RSS (ru_maxrss) is compared. Holding
the samples (about 0.6 kB each in the replay) would add more than 60 MB for the longer bag.
"""

import os
from pathlib import Path
import subprocess
import sys

import pytest

from riss_kfpci.io.simulator import simulate_drive, SimulationConfig, write_drive_bag

pytestmark = pytest.mark.slow

PROJECT_ROOT = Path(__file__).resolve().parents[1]
FAST_GYRO = SimulationConfig(truth_dt_s=0.005, gyro_dt_s=0.005)
GROWTH_LIMIT_MB = 30.0


@pytest.fixture(scope='module')
def drives(tmp_path_factory) -> dict[float, Path]:
    folder = tmp_path_factory.mktemp('memory')
    paths = {}
    for minutes in (3.0, 12.0):
        paths[minutes] = folder / f'drive_{minutes:g}min'
        write_drive_bag(paths[minutes], simulate_drive(seed=7, duration_s=60.0 * minutes,
                                                       config=FAST_GYRO))
    return paths


def peak_rss_mb(command: list[str], child_env: dict[str, str]) -> float:
    process = subprocess.Popen(command, cwd=PROJECT_ROOT, env=child_env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(process.pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0, process.stderr.read().decode()
    process.stderr.close()
    return usage.ru_maxrss / 1024.0


@pytest.mark.parametrize('tool', ['replay', 'evaluate'])
def test_peak_memory_does_not_grow_with_the_bag(drives, tmp_path, child_env, tool):
    peaks = {}
    for minutes, bag in drives.items():
        out = tmp_path / f'out_{minutes:g}'
        args = (['--output', str(out), '--outage', '200:60'] if tool == 'replay'
                else ['--methods', 'kf', '--durations', '60', '--count', '2', '--report',
                      str(out), '--no-plots'])
        peaks[minutes] = peak_rss_mb([sys.executable, '-m', f'riss_kfpci.cli.{tool}', str(bag),
                                      *args, '-q'], child_env)
    assert peaks[12.0] - peaks[3.0] < GROWTH_LIMIT_MB, peaks
