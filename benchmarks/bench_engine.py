"""
Benchmark of the engine step: CPU time per IMU sample over a whole drive, against floors.

Run from the repository root:
``PYTHONPATH=. .venv/bin/python benchmarks/bench_engine.py [--drive kingston|sim|sim100]
[--repeats N]``.

The samples are read once; then ``run_offline`` runs over them (KF and KF-PCI, the drive's
outages withheld), and its process CPU time (and wall time) is divided by the number of IMU
samples: mechanization, stop detection, the solution, the covariance propagation (once per
``covariance_interval_s`` and before each update) and the zero-rate and GPS fix/velocity
updates (one of each per ten IMU samples on these drives) all fall in it.
Floors measured in the same run: the loop over the samples with the type dispatch and one
NavSolution built per IMU sample (what any engine returns), and that plus one RISS
mechanization step per IMU sample. Per-phase figures time each part over the same inputs.

``--idle-ms`` adds the cost of one sample when the process sleeps between samples, as a node fed
in real time does: over the first ``IDLE_SAMPLES`` samples, each ``process`` call timed alone
after a sleep of that many milliseconds (cold caches, a woken CPU), against the same calls
back to back. On this shared VM a call costs about three times as much after a sleep.
"""

import argparse
import logging
import math
import time
from types import SimpleNamespace

import numpy as np

from common import kingston_bag, kingston_config, load, machine_line, outages, SIM_BAG
from riss_kfpci.core import kalman, riss
from riss_kfpci.core.config import EngineConfig, Method
from riss_kfpci.core.engine import NavigationEngine
from riss_kfpci.core.error_model import LinearizationPoint, make_error_model
from riss_kfpci.core.gnss import drop_gnss_in_outages
from riss_kfpci.core.measurements import PositionMeasurements, ZeroRateMeasurements
from riss_kfpci.core.replay import run_offline
from riss_kfpci.core.riss_filter import RissKalmanFilter
from riss_kfpci.core.samples import GnssFix, GnssVelocity, GyroSample, NavMode, NavSolution
from riss_kfpci.io.simulator import simulate_drive, SimulationConfig

IDLE_SAMPLES = 5000


def cpu_and_wall(function, repeats: int) -> tuple[float, float]:
    """Smallest process CPU time and smallest wall time (s) of ``repeats`` calls."""
    cpu, wall = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        function()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return min(cpu), min(wall)


def loop_floor(samples) -> None:
    """Dispatch every sample on its type and build one solution per gyro sample."""
    out = []
    for sample in samples:
        if isinstance(sample, GyroSample):
            out.append(NavSolution(sample.stamp_ns, 0.77, -1.33, 75.0, 1.0, 2.0, 0.5,
                                   sample.rate_z_radps, 1.0, 1.0, 0.1, 0.01, NavMode.GNSS))


def mechanization_floor(samples) -> None:
    """loop_floor plus one RISS step per gyro sample."""
    state = riss.RissState(0.77, -1.33, 75.0, 0.5)
    out = []
    for sample in samples:
        if isinstance(sample, GyroSample):
            state = riss.step(state, sample.rate_z_radps, 10.0, 0.1)
            out.append(NavSolution(sample.stamp_ns, state.lat_rad, state.lon_rad, 75.0,
                                   state.v_east_mps, state.v_north_mps, state.azimuth_rad,
                                   sample.rate_z_radps, 1.0, 1.0, 0.1, 0.01, NavMode.GNSS))


def cost_by_sample_type(samples, config: EngineConfig, repeats: int) -> dict[str, tuple]:
    """
    Per sample type: (calls, wall us per call, us per IMU sample) of engine.process, KF.

    Each call timed alone (perf_counter, about 0.1 us of its own); the least total of
    ``repeats`` passes.
    """
    best: dict[str, list] | None = None
    for _ in range(repeats):
        totals: dict[str, list] = {}
        engine = NavigationEngine(config, Method.KF)
        clock = time.perf_counter
        for sample in samples:
            start = clock()
            engine.process(sample)
            elapsed = clock() - start
            entry = totals.setdefault(type(sample).__name__, [0, 0.0])
            entry[0] += 1
            entry[1] += elapsed
        if best is None or (sum(t for _, t in totals.values())
                            < sum(t for _, t in best.values())):
            best = totals
    n_imu = best['GyroSample'][0]
    return {name: (calls, 1e6 * total / calls, 1e6 * total / n_imu)
            for name, (calls, total) in best.items()}


def per_call_us(samples, config: EngineConfig, idle_s: float) -> float:
    """Mean wall microseconds of one engine.process call, each after ``idle_s`` of sleep."""
    engine = NavigationEngine(config, Method.KF)
    total_s = 0.0
    for sample in samples:
        if idle_s > 0.0:
            time.sleep(idle_s)
        start = time.perf_counter()
        engine.process(sample)
        total_s += time.perf_counter() - start
    return 1e6 * total_s / len(samples)


def phase_costs(config: EngineConfig, n: int = 20000) -> dict[str, float]:
    """Microseconds per call of the filter's parts, on a moving closed-loop filter."""
    rng = np.random.default_rng(0)
    model = make_error_model(config)
    kf = RissKalmanFilter(config, model)
    kf.initialize_position(GnssFix(0, 0.77, -1.33, 75.0), 2.0, 2.0)
    kf.initialize_heading(GnssVelocity(0, 5.0, 8.0), math.hypot(5.0, 8.0), 0.1)
    a = rng.normal(size=(7, 7))
    P0 = 1e-4 * (a @ a.T + 7.0 * np.eye(7))
    point = LinearizationPoint(0.77, 75.0, 0.5, 10.0, 0.2)
    position = PositionMeasurements(config).of_fix(kf.nav, GnssFix(0, 0.77, -1.33, 75.0),
                                                   2.0, 2.0, 0.0)
    zero_rate = ZeroRateMeasurements(config).of_interval(1e-4, 1.0, 0.1)

    def propagate_one_interval() -> None:
        kf.mechanize(0.01, 10.0, config.covariance_interval_s, False, 0.2, 0.0)
        kf.propagate(False)

    calls = {
        'covariance propagation, one interval (mechanize + propagate)': propagate_one_interval,
        '  mechanize one gyro sample, counted into it':
            lambda: kf.mechanize(0.01, 10.0, 0.0, False, 0.2, 0.0),
        '  F (system_matrix)': lambda: model.system_matrix(point),
        'mechanization (riss.step)': lambda: riss.step(kf.nav, 0.01, 10.0, 0.1),
        'published stds (kept between changes of P)':
            lambda: kf.published_stds(kf.nav, 0.2, False),
        'position update (kalman.update, 2 rows)':
            lambda: kalman.update(kf.x, P0, position.z, position.H, position.R),
        'zero-rate update (kalman.update, 1 row)':
            lambda: kalman.update(kf.x, P0, zero_rate.z, zero_rate.H, zero_rate.R),
    }
    costs = {}
    for name, call in calls.items():
        kf.P = P0.copy()
        best = math.inf
        for _ in range(3):
            start = time.process_time()
            for _ in range(n // 10):
                call()
            best = min(best, time.process_time() - start)
        costs[name] = 1e6 * best / (n // 10)
    return costs


def main():
    """Print the engine figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--drive', choices=('kingston', 'sim', 'sim100'), default='kingston',
                        help='the 1 h Kingston bag (10 Hz gyro, 1 Hz GPS), the embedded '
                        'simulated bag, or a simulated 1 h drive with a 100 Hz gyro')
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--no-parts', action='store_true', help='skip the per-part figures')
    parser.add_argument('--idle-ms', type=float, default=2.0,
                        help='sleep between samples for the idle figure (0: skip it)')
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    if args.drive == 'kingston':
        data, config = load(kingston_bag()), kingston_config()
        windows = outages(data, config, 10)
    elif args.drive == 'sim':
        data, config = load(SIM_BAG), EngineConfig()
        windows = outages(data, config, 4)
    else:  # the rate of a typical ROS IMU: GPS epochs are spread over ten times the samples
        drive = simulate_drive(seed=0, duration_s=3600.0,
                               config=SimulationConfig(gyro_dt_s=0.01))
        data = SimpleNamespace(samples=drive.samples(), path='simulated, 100 Hz gyro')
        config = EngineConfig()
        windows = []
    samples = list(drop_gnss_in_outages(data.samples, windows))
    n_imu = sum(isinstance(s, GyroSample) for s in samples)
    print(machine_line())
    print(f'drive: {data.path} ({args.drive}), {len(samples)} samples after the '
          f'{len(windows)} outages of 60 s, {n_imu} IMU samples; best of {args.repeats}')
    print()
    print('| case | CPU us / IMU sample | wall us / IMU sample | x loop floor |')
    print('| --- | ---: | ---: | ---: |')
    floor_cpu, floor_wall = cpu_and_wall(lambda: loop_floor(samples), args.repeats)
    rows = [('floor: dispatch + NavSolution', floor_cpu, floor_wall)]
    rows.append(('floor + riss.step',
                 *cpu_and_wall(lambda: mechanization_floor(samples), args.repeats)))
    for method in (Method.KF, Method.KFPCI):
        rows.append((f'engine {method.value} ({config.error_model.value})',
                     *cpu_and_wall(lambda: run_offline(samples, config, method), args.repeats)))
    paper = config.replace(error_model='paper')
    rows.append(('engine kf (paper)',
                 *cpu_and_wall(lambda: run_offline(samples, paper, Method.KF), args.repeats)))
    for name, cpu_s, wall_s in rows:
        print(f'| {name} | {1e6 * cpu_s / n_imu:.1f} | {1e6 * wall_s / n_imu:.1f} | '
              f'{cpu_s / floor_cpu:.2f} |')
    print()
    print('| engine kf, by sample type | calls | wall us / call | us / IMU sample |')
    print('| --- | ---: | ---: | ---: |')
    for name, (calls, per_call, per_imu) in cost_by_sample_type(samples, config,
                                                                args.repeats).items():
        print(f'| {name} | {calls} | {per_call:.1f} | {per_imu:.1f} |')
    if args.idle_ms > 0.0:
        first = samples[:IDLE_SAMPLES]
        hot = per_call_us(first, config, 0.0)
        cold = per_call_us(first, config, 1e-3 * args.idle_ms)
        print()
        print(f'engine kf, first {len(first)} samples, wall us per process() call: {hot:.1f} back '
              f'to back, {cold:.1f} after {args.idle_ms:g} ms of sleep each ({cold / hot:.1f}x)')
    if args.no_parts:
        return
    print()
    print('| part (closed_loop) | CPU us / call |')
    print('| --- | ---: |')
    for name, cost in phase_costs(config).items():
        print(f'| {name} | {cost:.1f} |')


if __name__ == '__main__':
    main()
