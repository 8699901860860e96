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
import math
from pathlib import Path
import sys
from typing import Iterable, Iterator, Sequence

from riss_kfpci.core.config import ConfigError, EngineConfig, ErrorModelKind, Method
from riss_kfpci.core.earth import LocalTangentPlane
from riss_kfpci.core.gnss import OutageWindow
from riss_kfpci.core.replay import run_offline
from riss_kfpci.core.samples import NavSolution, Sample
from riss_kfpci.io.bags import BagError, read_bag, write_solutions
from riss_kfpci.io.params import load_parameters

_LOG = logging.getLogger('riss_kfpci')
NS_PER_S = 1_000_000_000
EXIT_ERROR = 2


class CliError(Exception):
    """An error reported as one line on stderr with exit status 2."""


class OnelineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (exit status 2)."""

    def error(self, message: str):
        self.exit(EXIT_ERROR, f'{self.prog}: error: {message} (see --help)\n')


def outage_spec(text: str) -> tuple[float, float]:
    """Parse START_S:DURATION_S (argparse type); start >= 0, duration > 0, both finite."""
    parts = text.split(':')
    try:
        if len(parts) != 2:
            raise ValueError
        start_s, duration_s = float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'bad outage {text!r}: expected START_S:DURATION_S, e.g. 300:60') from None
    if not (math.isfinite(start_s) and math.isfinite(duration_s)) or start_s < 0.0 \
            or duration_s <= 0.0:
        raise argparse.ArgumentTypeError(
            f'bad outage {text!r}: start must be >= 0 and duration > 0 seconds')
    return start_s, duration_s


def outage_windows(specs: Iterable[tuple[float, float]], origin_ns: int) -> list[OutageWindow]:
    """Windows from (start_s, duration_s) pairs relative to ``origin_ns``, in time order."""
    windows = [OutageWindow(origin_ns + int(round(start_s * NS_PER_S)),
                            int(round(duration_s * NS_PER_S))) for start_s, duration_s in specs]
    return sorted(windows, key=lambda w: w.start_ns)


def configure_logging(quiet: bool) -> None:
    """Log to stderr: progress at INFO, or warnings only when quiet."""
    logging.basicConfig(level=logging.WARNING if quiet else logging.INFO, stream=sys.stderr,
                        format='%(name)s: %(message)s')


def load_config(params: Path | None, error_model: str | None) -> tuple[EngineConfig, dict]:
    """Load EngineConfig (and node parameters) from --params; apply --error-model on top."""
    try:
        if params is None:
            config, node = EngineConfig(), {}
        else:
            loaded = load_parameters(params)
            config, node = loaded.engine, dict(loaded.node)
        if error_model is not None:
            config = config.replace(error_model=error_model)
    except ConfigError as error:
        raise CliError(str(error)) from None
    return config, node


def parse_method(value: str) -> Method:
    """Return the Method of a string value; CliError listing the choices otherwise."""
    try:
        return Method(value)
    except ValueError:
        choices = ', '.join(m.value for m in Method)
        raise CliError(f'unknown method {value!r}; choose one of {choices}') from None


def with_progress(samples: Sequence[Sample], label: str) -> Iterator[Sample]:
    """Yield the samples, logging the share consumed every 10 %."""
    total = len(samples)
    step = max(1, total // 10)
    for count, sample in enumerate(samples, start=1):
        yield sample
        if count % step == 0 and count < total:
            _LOG.info('%s: %d %% of %d samples', label, 100 * count // total, total)


def run_method(samples: Sequence[Sample], config: EngineConfig, method: Method,
               outages: Sequence[OutageWindow], label: str) -> list[NavSolution]:
    """Run run_offline with progress logging; CliError when the method is not available."""
    try:
        return run_offline(with_progress(samples, label), config, method, outages)
    except NotImplementedError as error:
        raise CliError(f'method {method.value} is not available in this engine: {error}') \
            from None


def check_bag_path(path: Path) -> None:
    """Raise CliError unless the input bag exists."""
    if not path.exists():
        raise CliError(f'bag not found: {path}')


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
                        help='yaml parameters (flat EngineConfig keys or the ROS 2 form)')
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
    data = read_bag(args.bag)
    outages = outage_windows(args.outage, data.start_ns)
    _LOG.info('%s: %d samples, method %s, error model %s, %d outage(s)', args.bag,
              len(data.samples), method.value, config.error_model.value, len(outages))
    solutions = run_method(data.samples, config, method, outages, f'replay {method.value}')
    if not solutions:
        raise CliError('the engine produced no solution (no valid GPS fix in the bag?)')
    first = solutions[0]
    datum = LocalTangentPlane(first.lat_rad, first.lon_rad, first.alt_m)
    written = write_solutions(args.output, solutions, datum)
    _LOG.info('wrote %d solutions to %s (%d non-finite left out)', written.solutions_written,
              args.output, written.skipped_non_finite)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point; returns the exit status."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exit_:  # --help, or a usage error already reported in one line
        return int(exit_.code or 0)
    configure_logging(args.quiet)
    try:
        return _replay(args)
    except (CliError, BagError) as error:
        print(f'riss_kfpci_replay: error: {error}', file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print('riss_kfpci_replay: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
