"""
riss_kfpci_import_navinst: convert the NavINST Kingston .mat files to an input bag.

Example: ``riss_kfpci_import_navinst ../shared/datasets/navinst-kingston-2008-06-23
data/kingston_adi --gyro-errors adi --seed 1``.
"""

import argparse
import logging
import sys

from riss_kfpci.cli.common import add_storage_argument
from riss_kfpci.io.bags import BagError, BagFormat
from riss_kfpci.io.gyro_errors import ERROR_TERMS, PROFILES
from riss_kfpci.io.navinst import FILES, import_navinst, NavinstError


def build_parser() -> argparse.ArgumentParser:
    """Build the command-line interface."""
    parser = argparse.ArgumentParser(
        prog='riss_kfpci_import_navinst',
        description='Convert the NavINST Kingston 2008-06-23 road test (.mat files) into a '
                    'rosbag2 (MCAP) with /imu/data, /vehicle/speed, /gps/fix, /gps/vel and the '
                    'reference track /reference/fix, /reference/odometry.',
        epilog='DIR must hold: ' + ', '.join(FILES.values()) + '. A gyro error profile adds '
               "seeded errors of a gyro grade to the vertical gyro (adi: the paper's Table 2 "
               'MEMS gyro; tactical, mems, automotive), with the g-sensitivity on the '
               "dataset's specific force; see riss_kfpci/io/gyro_errors.py.")
    parser.add_argument('directory', metavar='DIR', help='dataset directory')
    parser.add_argument('out_bag', metavar='OUT_BAG',
                        help='output bag directory (must not exist)')
    parser.add_argument('--gyro-errors', choices=PROFILES, default='none',
                        help='gyro error profile added to w.z (default: %(default)s)')
    parser.add_argument('--seed', type=int, default=0,
                        help='seed of the gyro errors (default: %(default)s)')
    parser.add_argument('--gyro-error-terms', nargs='+', choices=ERROR_TERMS,
                        default=list(ERROR_TERMS), metavar='TERM',
                        help='add only these terms of the profile, the others dropped from the '
                             'same realization (an ablation); one or more of '
                             f'{", ".join(ERROR_TERMS)} (default: all)')
    add_storage_argument(parser)
    return parser


def main(argv=None) -> int:
    """Run the importer; exit code 2 with a message on bad input."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format='%(levelname)s %(name)s: %(message)s')
    try:
        summary = import_navinst(args.directory, args.out_bag, args.gyro_errors, args.seed,
                                 storage=BagFormat(args.storage),
                                 gyro_error_terms=tuple(args.gyro_error_terms))
    except (NavinstError, BagError) as err:
        parser.exit(2, f'{parser.prog}: error: {err}\n')
    total = sum(summary.messages.values())
    logging.getLogger(parser.prog).info('%s: %d messages, %.1f s', summary.out_path, total,
                                        (summary.end_ns - summary.start_ns) * 1e-9)
    return 0


if __name__ == '__main__':
    sys.exit(main())
