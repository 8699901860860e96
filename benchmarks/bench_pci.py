"""
Benchmark of parallel cascade identification: fit time, cascades, accuracy.

Run from the repository root:
``PYTHONPATH=. .venv/bin/python benchmarks/bench_pci.py [--repeats N]``.
Prints the median wall time (and process CPU time) of repeated fits (each with its own seed) of
600 samples with the default PciConfig (R = 20, D = 5), the cascade and candidate counts, and
the variance explained on a held-out segment; then the same for longer records, for four inputs
(multiple-input cascades, the shape of the ``physical`` formulation: two inputs with memory, two
static ones) and the prediction time.
"""

import argparse
import dataclasses
import os
import time

import numpy as np
from scipy.signal import lfilter

from riss_kfpci.core.pci import fit, PciConfig

H1 = np.exp(-np.arange(8) / 2.0) * np.cos(np.arange(8))
H2 = np.array([0.5, 1.0, 0.6, 0.3, 0.1])


def coloured_input(rng, n):
    return lfilter([1.0], [1.0, -0.5], rng.uniform(-1.0, 1.0, n))


def wiener(x, rng):
    v = np.convolve(x, H1)[:x.size]
    return v + 0.5 * v ** 2 - 0.3 * v ** 3


def lnl(x, rng):
    return np.convolve(wiener(x, rng), H2)[:x.size]


def lnl_noisy(x, rng):
    y = lnl(x, rng)
    return y + rng.normal(0.0, np.sqrt(0.2 * np.var(y)), y.size)


def pure_noise(x, rng):
    return rng.normal(size=x.size)


SYSTEMS = (('wiener', wiener), ('lnl', lnl), ('lnl + 20% noise', lnl_noisy),
           ('pure noise', pure_noise))


def four_inputs(rng, n):
    """A rate-like, an acceleration-like, a speed-like and a slow (time-like) input."""
    return np.column_stack((coloured_input(rng, n), coloured_input(rng, n),
                            5.0 + coloured_input(rng, n), np.linspace(0.0, 1.0, n)))


def four_input_system(x, rng):
    """A rate error with memory, a static one of the second input, a product, a drift."""
    rate = np.convolve(x[:, 0], H2)[:x.shape[0]]
    y = 0.8 * rate + 0.3 * rate ** 2 + 0.4 * x[:, 1] + 0.5 * rate * (x[:, 2] - 5.0)
    return y + 0.2 * x[:, 3] + rng.normal(0.0, np.sqrt(0.2 * np.var(y)), y.size)


def run_case(name, system, n_train, config, repeats, inputs=coloured_input,
             memory_lengths=None):
    times_ms, cpu_ms, cascades, tested, explained = [], [], [], [], []
    for seed in range(repeats):
        rng = np.random.default_rng(seed)
        x = inputs(rng, n_train + 2000)
        y = system(x, rng)
        start, start_cpu = time.perf_counter(), time.process_time()
        model = fit(x[:n_train], y[:n_train], config, np.random.default_rng(1000 + seed),
                    memory_lengths)
        times_ms.append(1e3 * (time.perf_counter() - start))
        cpu_ms.append(1e3 * (time.process_time() - start_cpu))
        cascades.append(model.n_cascades)
        tested.append(model.report.n_tested)
        memory = model.memory_length
        y_test, y_model = y[n_train + memory:], model.predict(x[n_train:])
        explained.append(1.0 - np.mean((y_test - y_model[memory:]) ** 2) / np.var(y_test))
    print(f'{name:16s} N={n_train:5d}  fit median {np.median(times_ms):7.1f} ms '
          f'(min {np.min(times_ms):6.1f}, cpu median {np.median(cpu_ms):6.1f})  '
          f'cascades median {np.median(cascades):4.0f} [{min(cascades)}-{max(cascades)}]  '
          f'tested median {np.median(tested):5.0f}  '
          f'held-out VE median {np.median(explained):6.3f}')


def time_predict(config, n_predict, repeats):
    rng = np.random.default_rng(0)
    x = coloured_input(rng, 600)
    model = fit(x, wiener(x, rng), config, np.random.default_rng(0))
    x_new = coloured_input(rng, n_predict)
    times_ms = []
    for _ in range(repeats):
        start = time.perf_counter()
        model.predict(x_new)
        times_ms.append(1e3 * (time.perf_counter() - start))
    print(f'predict {n_predict} samples with {model.n_cascades} cascades: '
          f'median {np.median(times_ms):.2f} ms')


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--repeats', type=int, default=21)
    args = parser.parse_args()
    config = PciConfig()
    print(f'config: {config}')
    print(f'OPENBLAS_NUM_THREADS={os.environ.get("OPENBLAS_NUM_THREADS", "unset")}, '
          f'cpus={os.cpu_count()}, load average {os.getloadavg()[0]:.2f}')
    print('-- default config, 600 samples (R = 20, D = 5)')
    for name, system in SYSTEMS:
        run_case(name, system, 600, config, args.repeats)
    print('-- sequential candidates (candidates_per_cascade = 1), 600 samples')
    sequential = dataclasses.replace(config, candidates_per_cascade=1)
    for name, system in SYSTEMS[:2]:
        run_case(name, system, 600, sequential, args.repeats)
    print('-- longer records, R = 12, up to 60 cascades / 1200 candidates')
    long_config = dataclasses.replace(config, memory_length=12, max_cascades=60,
                                      max_candidates=1200)
    for name, system in SYSTEMS:
        run_case(name, system, 3000, long_config, max(3, args.repeats // 4))
    print('-- four inputs, 600 samples, memory (20, 20, 0, 0) and (8, 8, 0, 0), D = 5')
    for memory in ((20, 20, 0, 0), (8, 8, 0, 0)):
        run_case(f'4 inputs R={memory[0]}', four_input_system, 600, config, args.repeats,
                 four_inputs, memory)
    time_predict(config, 100000, args.repeats)


if __name__ == '__main__':
    main()
