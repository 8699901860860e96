"""
Benchmark of memory over a 1 h replay: the engine's own memory must stay flat.

Run from the repository root:
``PYTHONPATH=. .venv/bin/python benchmarks/bench_memory.py [--drive kingston|sim] [--laps N]``.

The samples of the drive are read once; then a NavigationEngine (KF, and KF-PCI with its
training buffer and inline training) consumes them with the 10 outages withheld, ``laps``
times in a row (each lap is shifted by the drive's length, so the stamps keep increasing) and
drops every solution, as the node does after publishing it. Every tenth of a lap the Python
heap traced by tracemalloc (the engine's allocations only: tracing starts after the samples
are loaded) and the process RSS are printed; the growth from the end of the first lap to the
end is what the goal says must stay near zero (bounded buffers).
"""

import argparse
import dataclasses
import gc
import logging
import os
import tracemalloc

from common import kingston_bag, kingston_config, load, machine_line, outages, SIM_BAG
from riss_kfpci.core.config import EngineConfig, Method
from riss_kfpci.core.engine import NavigationEngine
from riss_kfpci.core.gnss import drop_gnss_in_outages
from riss_kfpci.core.samples import GyroSample

PAGE_BYTES = os.sysconf('SC_PAGE_SIZE')
MB = 1024.0 * 1024.0


def rss_mb() -> float:
    """Resident set size of this process (MB)."""
    with open('/proc/self/statm', encoding='ascii') as statm:
        return int(statm.read().split()[1]) * PAGE_BYTES / MB


def shifted(samples, offset_ns: int):
    """The samples with every stamp moved by ``offset_ns``."""
    return [dataclasses.replace(s, stamp_ns=s.stamp_ns + offset_ns) for s in samples]


def run(samples, config: EngineConfig, method: Method, laps: int, span_ns: int) -> None:
    """Feed ``laps`` laps of the samples to one engine, printing its memory as it goes."""
    n_imu = sum(isinstance(s, GyroSample) for s in samples)
    checkpoints = {n_imu * k // 10 for k in range(1, 11)}
    lap_samples = [samples] + [shifted(samples, lap * span_ns) for lap in range(1, laps)]
    gc.collect()
    tracemalloc.start()  # after the inputs exist: the engine's allocations only
    engine = NavigationEngine(config, method)
    print(f'\n{method.value}: traced heap at the start '
          f'{tracemalloc.get_traced_memory()[0] / MB:.2f} MB, RSS {rss_mb():.1f} MB')
    print('| lap | share of the lap | traced heap MB | RSS MB |')
    print('| ---: | ---: | ---: | ---: |')
    first_lap_mb = 0.0
    for lap, lap_input in enumerate(lap_samples, start=1):
        count = 0
        for sample in lap_input:
            engine.process(sample)
            if isinstance(sample, GyroSample):
                count += 1
                if count in checkpoints:
                    print(f'| {lap} | {100 * count // n_imu} % | '
                          f'{tracemalloc.get_traced_memory()[0] / MB:.2f} | {rss_mb():.1f} |')
        if lap == 1:
            first_lap_mb = tracemalloc.get_traced_memory()[0] / MB
    last_mb, peak_mb = (v / MB for v in tracemalloc.get_traced_memory())
    tracemalloc.stop()
    engine.close()
    print(f'{method.value}: traced heap after lap 1 {first_lap_mb:.2f} MB, at the end '
          f'{last_mb:.2f} MB (growth {last_mb - first_lap_mb:+.3f} MB over {laps - 1} more '
          f'lap(s)), peak {peak_mb:.2f} MB')


def main():
    """Print the memory figures of KF and KF-PCI."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--drive', choices=('kingston', 'sim'), default='kingston')
    parser.add_argument('--laps', type=int, default=2)
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    if args.drive == 'kingston':
        data, config, count = load(kingston_bag()), kingston_config(), 10
    else:
        data, config, count = load(SIM_BAG), EngineConfig(), 4
    samples = list(drop_gnss_in_outages(data.samples, outages(data, config, count)))
    span_ns = samples[-1].stamp_ns - samples[0].stamp_ns + 1_000_000_000
    print(machine_line())
    print(f'drive: {data.path}, {span_ns / 3.6e12:.2f} h per lap, {args.laps} lap(s), '
          f'{len(samples)} samples per lap; solutions dropped as they come')
    del data
    for method in (Method.KF, Method.KFPCI):
        run(samples, config, method, args.laps, span_ns)


if __name__ == '__main__':
    main()
