"""
Shared set-up of the benchmarks: bags, outage windows, machine line, timing helpers.

The benchmarks run from the repository root with ``PYTHONPATH=.``; this module sits next to
them (the script folder is on ``sys.path``). The Kingston bag is ``out/kingston_none`` of the
repository (``make bench`` builds it; ``kingston_bag`` imports it when missing), or the
``KINGSTON_BAG`` environment variable's path.
"""

import os
from pathlib import Path
import platform
import statistics
import subprocess
import time

import numpy as np

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.io.bags import BagData, read_bag
from riss_kfpci.io.outages import drive_profile, place_outages, PlacementRule
from riss_kfpci.io.params import load_parameters

ROOT = Path(__file__).resolve().parent.parent
SIM_BAG = ROOT / 'bags' / 'sim_urban'
KINGSTON_DATASET = ROOT.parent / 'shared' / 'datasets' / 'navinst-kingston-2008-06-23'
KINGSTON_BAG = Path(os.environ.get('KINGSTON_BAG', ROOT / 'out' / 'kingston_none'))
KINGSTON_PARAMS = ROOT / 'riss_kfpci' / 'params' / 'kingston_hg1700.yaml'


def machine_line() -> str:
    """CPU model, core count, load average and Python version, for every printed table."""
    model = platform.processor() or platform.machine()
    try:
        with open('/proc/cpuinfo', encoding='ascii', errors='replace') as cpuinfo:
            for line in cpuinfo:
                if line.startswith('model name'):
                    model = line.split(':', 1)[1].strip()
                    break
    except OSError:
        pass
    return (f'machine: {model}, {os.cpu_count()} cores, load average '
            f'{os.getloadavg()[0]:.2f}, Python {platform.python_version()}, '
            f'numpy {np.__version__}')


def kingston_bag() -> Path:
    """The 1 h Kingston bag (unmodified gyro), imported into KINGSTON_BAG if missing."""
    if not (KINGSTON_BAG / 'metadata.yaml').exists():
        if not KINGSTON_DATASET.is_dir():
            raise SystemExit(f'no Kingston dataset at {KINGSTON_DATASET}')
        importer = ROOT / '.venv' / 'bin' / 'riss_kfpci_import_navinst'
        subprocess.run([str(importer), str(KINGSTON_DATASET), str(KINGSTON_BAG)], check=True)
    return KINGSTON_BAG


def kingston_config() -> EngineConfig:
    """The engine parameters for the Kingston drive with its own (HG1700-class) gyro."""
    return load_parameters(KINGSTON_PARAMS).engine


def outages(data: BagData, config: EngineConfig, count: int, duration_s: float = 60.0,
            seed: int = 0):
    """``count`` outage windows placed as riss_kfpci_evaluate places them."""
    profile = drive_profile(data.samples, config.heading_init_min_speed_mps)
    start_ns = max(data.start_ns, data.reference[0].stamp_ns)
    end_ns = min(data.end_ns, data.reference[-1].stamp_ns)
    rule = PlacementRule(duration_s=duration_s, count=count, seed=seed)
    return place_outages(profile.speed_ns, profile.speed_mps, start_ns, end_ns, rule,
                         profile.first_heading_ns).windows


def load(path: Path) -> BagData:
    """read_bag, for symmetry with kingston_bag."""
    return read_bag(path)


def timed(function, *args):
    """(result, wall seconds, process CPU seconds) of one call."""
    start, start_cpu = time.perf_counter(), time.process_time()
    result = function(*args)
    return result, time.perf_counter() - start, time.process_time() - start_cpu


def median_min(values) -> str:
    """'median (min)' of a list of seconds, in the unit that reads best."""
    return f'{statistics.median(values):.3f} s (min {min(values):.3f})'
