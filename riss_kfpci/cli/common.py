"""Pieces shared by the command-line tools: one-line errors, outage specs, logging, progress."""

import argparse
import logging
import math
from pathlib import Path
import sys
from typing import Any, Callable, Iterable, Iterator, Sequence

from riss_kfpci.core.config import ConfigError, EngineConfig, Method
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.gnss import OutageWindow
from riss_kfpci.core.replay import run_offline
from riss_kfpci.core.samples import NavSolution, Sample
from riss_kfpci.io.bags import BagError, BagFormat
from riss_kfpci.io.params import load_parameters

_LOG = logging.getLogger('riss_kfpci')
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
               outages: Sequence[OutageWindow], label: str,
               pci_decisions: list[dict[str, Any]] | None = None) -> list[NavSolution]:
    """run_offline with progress logging (and the PCI models' gate decisions, if asked)."""
    return run_offline(with_progress(samples, label), config, method, outages, pci_decisions)


def check_bag_path(path: Path) -> None:
    """Raise CliError unless the input bag exists."""
    if not path.exists():
        raise CliError(f'bag not found: {path}')



def run_cli(prog: str, parser: argparse.ArgumentParser,
            action: Callable[[argparse.Namespace], int], argv: Sequence[str] | None) -> int:
    """
    Parse, configure logging, run ``action``; errors become one line and exit status 2.

    The parser needs a ``--quiet`` flag.
    """
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # --help, or a usage error already reported in one line
        return int(exit_.code or 0)
    configure_logging(args.quiet)
    try:
        return action(args)
    except (CliError, BagError) as error:
        print(f'{prog}: error: {error}', file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print(f'{prog}: interrupted', file=sys.stderr)
        return 130


def add_storage_argument(parser: argparse.ArgumentParser) -> None:
    """The --storage option of the tools that write input bags."""
    parser.add_argument('--storage', choices=[f.value for f in BagFormat], default='mcap',
                        help='bag storage: mcap, sqlite3 (rosbag2) or ros1 (default: '
                             '%(default)s)')
