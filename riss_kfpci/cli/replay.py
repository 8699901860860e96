"""
riss_kfpci_replay: run the engine over a bag, optionally with simulated GPS outages.

::

    riss_kfpci_replay BAG --output OUT_BAG [--outage START_S:DURATION_S]... [--method kf|kfpci|dr]
                      [--params FILE.yaml] [--error-model paper|closed_loop]

Reads the bag's inputs, runs the engine in stamp order with GPS position and velocity withheld in
every outage window (START_S: seconds after the bag's first message), and writes an MCAP bag with
``/riss_kfpci/fix`` and ``/riss_kfpci/odometry`` for every IMU sample once initialized (ENU datum:
the first solution's position). The bag is streamed: memory does not grow with its length. The
output is written under a temporary name and renamed at the end, so a failed or interrupted run
leaves none. Prints what the engine rejected, by reason. Exit status 0 on success, 2 on any error
(one line on stderr), 130 / 143 on SIGINT / SIGTERM.
"""

import argparse
import itertools
import logging
from pathlib import Path
import sys
from typing import Iterator, Sequence

from riss_kfpci.cli.common import (
    BAG_HELP,
    check_bag_path,
    check_output_path,
    CliError,
    load_config,
    OnelineParser,
    open_inputs,
    outage_spec,
    outage_windows,
    parse_method,
    run_cli,
    with_progress,
)
from riss_kfpci.cli.runs import EngineRun
from riss_kfpci.core.config import ErrorModelKind, Method
from riss_kfpci.core.earth import LocalTangentPlane
from riss_kfpci.core.samples import NavSolution
from riss_kfpci.io.bags import write_solutions

_LOG = logging.getLogger('riss_kfpci')


def _parser() -> argparse.ArgumentParser:
    parser = OnelineParser(
        prog='riss_kfpci_replay', dash_values=('--outage',),
        description='Run the RISS/GPS engine over a bag and write the solution as an MCAP bag.')
    parser.add_argument('bag', type=Path, help=BAG_HELP)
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


def _checked(run: EngineRun, solutions: Iterator[NavSolution]) -> Iterator[NavSolution]:
    """The solutions; at their end, CliError if the inputs make them meaningless."""
    yield from solutions
    problem = run.tally.stamp_problem()
    if problem:
        raise CliError(problem)


def _replay(args) -> int:
    check_bag_path(args.bag)
    check_output_path(args.output)
    config, node = load_config(args.params, args.error_model)
    method = parse_method(args.method or str(node.get('method', Method.KF.value)))
    bag = open_inputs(args.bag, node)
    outages = []
    if args.outage:  # relative to the first stamp: one quick pass over the stamps
        outages = outage_windows(args.outage, bag.first_stamp_ns() or 0)
    expected = bag.input_message_count
    _LOG.info('%s: %d input messages, method %s, error model %s, %d outage(s)', args.bag,
              expected, method.value, config.error_model.value, len(outages))
    run = EngineRun(config, method, outages, bag.topics)
    solutions = run.solutions(with_progress(bag.samples(), expected, f'replay {method.value}'))
    first = next(solutions, None)
    if first is None:
        run.log_outcome('replay')
        raise CliError(f'the engine produced no solution: {run.no_solution_reason()}')
    datum = LocalTangentPlane(first.lat_rad, first.lon_rad, first.alt_m)
    written = write_solutions(args.output, _checked(run, itertools.chain([first], solutions)),
                              datum)
    run.log_outcome('replay')
    _LOG.info('wrote %d solutions to %s (%d non-finite or implausible left out)',
              written.solutions_written, args.output, written.skipped_invalid)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point; returns the exit status."""
    return run_cli('riss_kfpci_replay', _parser(), _replay, argv)


if __name__ == '__main__':
    sys.exit(main())
