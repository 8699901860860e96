"""
riss_kfpci_simulate: write a seeded synthetic urban drive (sensors and truth) to a bag.

Example: ``riss_kfpci_simulate bags/sim_urban --seed 7 --duration 900``. The bag is written
under a temporary name and renamed at the end. Exit status 0, or 2 with one line on stderr.
"""

import argparse
import logging
import math
from pathlib import Path
import sys
from typing import Sequence

from riss_kfpci.cli.common import (
    add_storage_argument,
    check_output_path,
    CliError,
    non_negative_int,
    OnelineParser,
    positive_float,
    run_cli,
)
from riss_kfpci.io.bags import BagFormat
from riss_kfpci.io.gyro_errors import ERROR_TERMS, PROFILES
from riss_kfpci.io.simulator import simulate_drive, SimulationConfig, write_drive_bag


def build_parser() -> argparse.ArgumentParser:
    """Build the command-line interface."""
    parser = OnelineParser(
        prog='riss_kfpci_simulate',
        description='Simulate a car drive in Kingston, ON (stops, turns, speed changes) with a '
                    '10 Hz MEMS gyro, 1 Hz OBD speed, 1 Hz GPS position/velocity and the truth '
                    'as /reference/fix and /reference/odometry; write it as a bag.',
        epilog='Sensor and error figures: riss_kfpci/io/simulator.py.')
    parser.add_argument('out_bag', metavar='OUT_BAG', type=Path,
                        help='output bag (must not exist)')
    parser.add_argument('--seed', type=non_negative_int, default=7,
                        help='random seed, an integer >= 0 (default: %(default)s)')
    parser.add_argument('--duration', type=positive_float, default=600.0, metavar='S',
                        help='drive duration in seconds (default: %(default)s)')
    parser.add_argument('--gyro-errors', choices=PROFILES, default='adi',
                        help='gyro error profile (default: %(default)s)')
    parser.add_argument('--gyro-error-terms', nargs='+', choices=ERROR_TERMS,
                        default=list(ERROR_TERMS), metavar='TERM',
                        help='keep only these terms of the gyro errors, the others dropped from '
                             'the same realization (--gyro-quadratic/--gyro-cubic count as '
                             'nonlinearity): an oracle or ablation; one or more of '
                             f'{", ".join(ERROR_TERMS)} (default: all)')
    defaults = SimulationConfig()
    parser.add_argument('--gyro-quadratic', type=float, metavar='DEG_S',
                        default=math.degrees(defaults.gyro_quadratic_at_30dps_radps),
                        help='even rate nonlinearity on top of the profile: its error at 30 deg/s '
                             'in deg/s (default: %(default).2f)')
    parser.add_argument('--gyro-cubic', type=float, metavar='DEG_S',
                        default=math.degrees(defaults.gyro_cubic_at_30dps_radps),
                        help='odd (cubic) rate nonlinearity: its error at 30 deg/s in deg/s '
                             '(default: %(default).2f)')
    parser.add_argument('--obd-cutoff-kmh', type=float, default=0.0, metavar='KMH',
                        help='the odometer reads 0 below this speed, as OBD-II does below a few '
                             'km/h (default: %(default)g: no cut-off)')
    parser.add_argument('--obd-truncate', action='store_true',
                        help='the odometer truncates to whole km/h instead of rounding: it reads '
                             '0.5 km/h low at every speed, as some OBD-II loggers do')
    parser.add_argument('--obd-clock-drift-ppm', type=float, default=0.0, metavar='PPM',
                        help="the odometer's lag grows by this many microseconds per second, a "
                             "logger's clock drifting against the GPS (default: %(default)g)")
    parser.add_argument('--creep-probability', type=float, default=0.0, metavar='P',
                        help='probability that the car creeps and turns slowly under the cut-off '
                             'before a stop (default: %(default)g)')
    parser.add_argument('--accelerometer', action='store_true',
                        help='publish linear_acceleration (forward dv/dt, centripetal v r, '
                             'gravity; bias and noise) in the IMU messages')
    parser.add_argument('--reverse-probability', type=float, default=0.0, metavar='P',
                        help='probability that the car backs up 5-25 m after a stop; the '
                             'odometer reports the magnitude, as OBD-II does '
                             '(default: %(default)g)')
    parser.add_argument('--temperature', action='store_true',
                        help="publish the IMU's temperature (sensor_msgs/Temperature at 1 Hz on "
                             "/imu/temperature): the one that drives the profile's thermal "
                             'drift, 0.01 deg/s per K, with 0.05 K noise and 1/16 K steps')
    parser.add_argument('--gps-rate-hz', type=positive_float, default=1.0, metavar='HZ',
                        help='GPS fixes and velocities per second (a ublox at 5 or 10 Hz); the '
                             'same error processes sampled finer (default: %(default)g)')
    add_storage_argument(parser)
    parser.add_argument('--quiet', '-q', action='store_true', help='log warnings only')
    return parser


def _simulate(args: argparse.Namespace) -> int:
    check_output_path(args.out_bag)
    try:
        drive = simulate_drive(args.seed, args.duration, SimulationConfig(
            gyro_profile=args.gyro_errors,
            gyro_error_terms=tuple(args.gyro_error_terms),
            gyro_quadratic_at_30dps_radps=math.radians(args.gyro_quadratic),
            gyro_cubic_at_30dps_radps=math.radians(args.gyro_cubic),
            odo_zero_below_mps=args.obd_cutoff_kmh / 3.6,
            odo_truncate=args.obd_truncate,
            odo_clock_drift_ppm=args.obd_clock_drift_ppm,
            creep_probability=args.creep_probability,
            accelerometer=args.accelerometer,
            reverse_probability=args.reverse_probability, temperature=args.temperature,
            gps_dt_s=1.0 / args.gps_rate_hz))
    except ValueError as err:
        raise CliError(str(err)) from None
    counts = write_drive_bag(args.out_bag, drive, BagFormat(args.storage))
    logging.getLogger('riss_kfpci').info('%s: %s', args.out_bag, counts)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the simulator; exit status 2 with one line on bad input or a failed write."""
    return run_cli('riss_kfpci_simulate', build_parser(), _simulate, argv)


if __name__ == '__main__':
    sys.exit(main())
