"""
riss_kfpci_replay: run the engine over a bag, optionally with simulated GPS outages.

::

    riss_kfpci_replay BAG --output OUT_BAG [--outage START_S:DURATION_S]... [--method kf|kfpci|dr]
                      [--params FILE.yaml] [--error-model paper|closed_loop]

Reads the bag's inputs, runs the engine in stamp order with GPS position and velocity withheld in
every outage window (START_S: seconds after the bag's first message), and writes an MCAP bag with
``/riss_kfpci/fix`` and ``/riss_kfpci/odometry`` for every IMU sample once initialized (ENU datum:
the first solution's position). Exit status 0 on success, 2 on any error (one line on stderr).
"""

import argparse
import logging
from pathlib import Path
import sys
from typing import Sequence

from riss_kfpci.cli.common import (
    check_bag_path,
    CliError,
    load_config,
    OnelineParser,
    outage_spec,
    outage_windows,
    parse_method,
    read_inputs,
    run_cli,
    run_method,
)
from riss_kfpci.core.config import ErrorModelKind, Method
from riss_kfpci.core.earth import LocalTangentPlane
from riss_kfpci.io.bags import write_solutions

_LOG = logging.getLogger('riss_kfpci')


def _parser() -> argparse.ArgumentParser:
    parser = OnelineParser(
        prog='riss_kfpci_replay',
        description='Run the RISS/GPS engine over a bag and write the solution as an MCAP bag.')
    parser.add_argument('bag', type=Path, help='input bag (rosbag2 directory/MCAP or ROS 1)')
    parser.add_argument('--output', '-o', type=Path, required=True,
                        help='output bag path (must not exist)')
    parser.add_argument('--outage', type=outage_spec, action='append', default=[],
                        metavar='START_S:DURATION_S',
                        help='withhold GPS in [START_S, START_S + DURATION_S) seconds after '
                             'the first message; repeatable')
    parser.add_argument('--method', choices=[m.value for m in Method], default=None,
                        help="solution during outages (default: the params file's method, else "
                             'kf)')
    parser.add_argument('--params', type=Path, default=None,
                        help="yaml parameters (flat or the ROS 2 form): the engine's, and the "
                             "node's topic names and message types")
    parser.add_argument('--error-model', choices=[k.value for k in ErrorModelKind],
                        default=None, help='override the KF error model')
    parser.add_argument('--quiet', '-q', action='store_true', help='log warnings only')
    return parser


def _replay(args) -> int:
    check_bag_path(args.bag)
    if args.output.exists():
        raise CliError(f'output exists: {args.output} (remove it or choose another path)')
    if not args.output.parent.is_dir():
        raise CliError(f'output folder does not exist: {args.output.parent}')
    config, node = load_config(args.params, args.error_model)
    method = parse_method(args.method or str(node.get('method', Method.KF.value)))
    data = read_inputs(args.bag, node)
    outages = outage_windows(args.outage, data.start_ns)
    _LOG.info('%s: %d samples, method %s, error model %s, %d outage(s)', args.bag,
              len(data.samples), method.value, config.error_model.value, len(outages))
    solutions = run_method(data.samples, config, method, outages, f'replay {method.value}')
    if not solutions:
        raise CliError('the engine produced no solution (no valid GPS fix in the bag?)')
    first = solutions[0]
    datum = LocalTangentPlane(first.lat_rad, first.lon_rad, first.alt_m)
    written = write_solutions(args.output, solutions, datum)
    _LOG.info('wrote %d solutions to %s (%d non-finite or implausible left out)',
              written.solutions_written, args.output, written.skipped_invalid)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point; returns the exit status."""
    return run_cli('riss_kfpci_replay', _parser(), _replay, argv)


if __name__ == '__main__':
    sys.exit(main())
