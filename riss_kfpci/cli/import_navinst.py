"""
riss_kfpci_import_navinst: convert the NavINST Kingston .mat files to an input bag.

Example: ``riss_kfpci_import_navinst ../shared/datasets/navinst-kingston-2008-06-23
data/kingston_adi --gyro-errors adi --seed 1``. The bag is written under a temporary name and
renamed at the end: an interrupted or failed import leaves none. Exit status 0, or 2 with one
line on stderr.
"""

import argparse
import logging
from pathlib import Path
import sys
from typing import Sequence

from riss_kfpci.cli.common import (
    add_storage_argument,
    check_output_path,
    CliError,
    non_negative_int,
    OnelineParser,
    run_cli,
)
from riss_kfpci.io.bags import BagFormat
from riss_kfpci.io.gyro_errors import ERROR_TERMS, PROFILES
from riss_kfpci.io.navinst import FILES, import_navinst, NavinstError


def build_parser() -> argparse.ArgumentParser:
    """Build the command-line interface."""
    parser = OnelineParser(
        prog='riss_kfpci_import_navinst',
        description='Convert the NavINST Kingston 2008-06-23 road test (.mat files) into a '
                    'rosbag2 (MCAP) with /imu/data, /vehicle/speed, /gps/fix, /gps/vel and the '
                    'reference track /reference/fix, /reference/odometry.',
        epilog='DIR must hold: ' + ', '.join(FILES.values()) + '. A gyro error profile adds '
               "seeded errors of a gyro grade to the vertical gyro (adi: the paper's Table 2 "
               'MEMS gyro; tactical, mems, automotive), with the g-sensitivity on the '
               "dataset's specific force; see riss_kfpci/io/gyro_errors.py.")
    parser.add_argument('directory', metavar='DIR', help='dataset directory')
    parser.add_argument('out_bag', metavar='OUT_BAG', type=Path,
                        help='output bag directory (must not exist)')
    parser.add_argument('--gyro-errors', choices=PROFILES, default='none',
                        help='gyro error profile added to w.z (default: %(default)s)')
    parser.add_argument('--seed', type=non_negative_int, default=0,
                        help='seed of the gyro errors, an integer >= 0 (default: %(default)s)')
    parser.add_argument('--gyro-error-terms', nargs='+', choices=ERROR_TERMS,
                        default=list(ERROR_TERMS), metavar='TERM',
                        help='add only these terms of the profile, the others dropped from the '
                             'same realization (an ablation); one or more of '
                             f'{", ".join(ERROR_TERMS)} (default: all)')
    parser.add_argument('--temperature', action='store_true',
                        help="also the IMU temperature (sensor_msgs/Temperature at 1 Hz on "
                             "/imu/temperature) that drives the profile's thermal drift, 0.01 "
                             'deg/s per K (the dataset logs none)')
    add_storage_argument(parser)
    parser.add_argument('--quiet', '-q', action='store_true', help='log warnings only')
    return parser


def _import(args: argparse.Namespace) -> int:
    check_output_path(args.out_bag)
    try:
        summary = import_navinst(args.directory, args.out_bag, args.gyro_errors, args.seed,
                                 storage=BagFormat(args.storage),
                                 gyro_error_terms=tuple(args.gyro_error_terms),
                                 temperature=args.temperature)
    except NavinstError as err:
        raise CliError(str(err)) from None
    total = sum(summary.messages.values())
    logging.getLogger('riss_kfpci').info('%s: %d messages, %.1f s', summary.out_path, total,
                                         (summary.end_ns - summary.start_ns) * 1e-9)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the importer; exit status 2 with one line on bad input or a failed write."""
    return run_cli('riss_kfpci_import_navinst', build_parser(), _import, argv)


if __name__ == '__main__':
    sys.exit(main())
