"""
Pieces shared by the command-line tools: one-line errors, argument types, logging, progress.

``run_cli`` turns every expected failure into one line on stderr and exit status 2: bad
arguments, unreadable or damaged bags, file-system errors (a folder not writable, a full disk),
and SIGINT / SIGTERM into 130 / 143 after the outputs in progress were removed (they are
written under temporary names, ``io.atomic``).
"""

import argparse
import dataclasses
import errno
import logging
import math
from pathlib import Path
import signal
import sys
import threading
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

from riss_kfpci.core.config import ConfigError, EngineConfig, Method
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.gnss import OutageWindow
from riss_kfpci.core.samples import Sample
from riss_kfpci.io.bags import BagError, BagFormat, InputBag
from riss_kfpci.io.params import input_msgtypes, input_topics, load_parameters

_LOG = logging.getLogger('riss_kfpci')
EXIT_ERROR = 2
EXIT_SIGINT = 130
EXIT_SIGTERM = 143
BAG_HELP = ('input bag: a rosbag2 directory, one of its storage files (.mcap, .db3; also '
            'without its metadata.yaml) or a ROS 1 .bag')


class CliError(Exception):
    """An error reported as one line on stderr with exit status 2."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that outputs in progress are cleaned up."""


class OnelineParser(argparse.ArgumentParser):
    """
    An ArgumentParser whose errors are one line on stderr (exit status 2).

    :param dash_values: options whose value may start with '-' (``--outage -5:60`` is then a
        bad outage, not a missing value): the value is attached to the option before parsing.
    """

    def __init__(self, *args: Any, dash_values: Sequence[str] = (), **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.dash_values = frozenset(dash_values)

    def parse_args(self, args: Sequence[str] | None = None,  # type: ignore[override]
                   namespace: argparse.Namespace | None = None) -> argparse.Namespace:
        argv = list(sys.argv[1:] if args is None else args)
        joined: list[str] = []
        for token in argv:
            if joined and joined[-1] in self.dash_values and token.startswith('-') \
                    and token not in self._option_string_actions:
                joined[-1] = f'{joined[-1]}={token}'
            else:
                joined.append(token)
        return super().parse_args(joined, namespace)

    def error(self, message: str):
        self.exit(EXIT_ERROR, f'{self.prog}: error: {message} (see --help)\n')


def non_negative_int(text: str) -> int:
    """Parse an integer >= 0 (argparse type; seeds)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f'expected an integer >= 0, got {text!r}')
    return value


def positive_float(text: str) -> float:
    """Parse a finite number > 0 (argparse type)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f'expected a positive number, got {text!r}')
    return value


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


def open_inputs(bag: Path, node: Mapping[str, Any], reference_fix: str | None = None
                ) -> InputBag:
    """
    The bag's inputs under the topic names and message types of the node parameters (--params).

    :param reference_fix: the reference track's topic, if not /reference/fix.
    """
    try:
        topics, msgtypes = input_topics(node), input_msgtypes(node)
    except ConfigError as error:
        raise CliError(str(error)) from None
    if reference_fix is not None:
        topics = dataclasses.replace(topics, reference_fix=reference_fix)
    data = InputBag(bag, topics, msgtypes)
    if topics.gps_vel not in data.topic_types:
        _LOG.info('%s: no GPS velocity topic %s: heading and velocity from the fixes', bag,
                  topics.gps_vel)
    return data


def parse_method(value: str) -> Method:
    """Return the Method of a string value; CliError listing the choices otherwise."""
    try:
        return Method(value)
    except ValueError:
        choices = ', '.join(m.value for m in Method)
        raise CliError(f'unknown method {value!r}; choose one of {choices}') from None


def with_progress(samples: Iterable[Sample], total: int, label: str) -> Iterator[Sample]:
    """Yield the samples, logging the share consumed every 10 % of ``total`` (expected)."""
    step = max(1, total // 10)
    for count, sample in enumerate(samples, start=1):
        yield sample
        if count % step == 0 and count < total:
            _LOG.info('%s: %d %% of %d samples', label, 100 * count // total, total)


def check_bag_path(path: Path) -> None:
    """Raise CliError unless the input bag exists."""
    if not path.exists():
        raise CliError(f'bag not found: {path}')


def check_output_path(path: Path, what: str = 'output') -> None:
    """Raise CliError if ``path`` exists or its folder does not."""
    if path.exists() or path.is_symlink():
        raise CliError(f'{what} exists: {path} (remove it or choose another path)')
    if not path.parent.is_dir():
        raise CliError(f'{what} folder does not exist: {path.parent}')


def check_report_path(path: Path | None) -> None:
    """Raise CliError unless ``path`` (a report folder, or None) is new or an empty folder."""
    if path is None:
        return
    if path.is_symlink() or (path.exists() and not path.is_dir()):
        raise CliError(f'report path exists and is not a folder: {path}')
    if path.is_dir() and any(path.iterdir()):
        raise CliError(f'report folder exists and is not empty: {path} (remove it or choose '
                       f'another; a report is never overwritten)')
    if not path.parent.is_dir():
        raise CliError(f'the folder of the report does not exist: {path.parent}')


def describe_os_error(error: OSError) -> str:
    """One line for a file-system error: what failed, on which path, and what to do."""
    where = f': {error.filename}' if error.filename else ''
    reason = error.strerror or str(error)
    advice = {errno.ENOSPC: ' (free some space and run again; nothing was kept)',
              errno.EDQUOT: ' (free some space and run again; nothing was kept)',
              errno.EROFS: ' (choose a writable folder)',
              errno.EACCES: ' (choose a writable folder)',
              errno.EPERM: ' (choose a writable folder)'}.get(error.errno or 0, '')
    return f'{reason}{where}{advice}'


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated()


def run_cli(prog: str, parser: argparse.ArgumentParser,
            action: Callable[[argparse.Namespace], int], argv: Sequence[str] | None) -> int:
    """
    Parse, configure logging, run ``action``; errors become one line and exit status 2.

    SIGTERM is raised as ``Terminated`` while ``action`` runs, so that it unwinds as SIGINT
    does. The parser needs a ``--quiet`` flag.
    """
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # --help, or a usage error already reported in one line
        return int(exit_.code or 0)
    configure_logging(args.quiet)
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_terminated) if in_main_thread else None
    try:
        return action(args)
    except (CliError, BagError, ConfigError) as error:
        print(f'{prog}: error: {error}', file=sys.stderr)
        return EXIT_ERROR
    except OSError as error:
        print(f'{prog}: error: {describe_os_error(error)}', file=sys.stderr)
        return EXIT_ERROR
    except Terminated:
        print(f'{prog}: terminated; nothing was kept', file=sys.stderr)
        return EXIT_SIGTERM
    except KeyboardInterrupt:
        print(f'{prog}: interrupted; nothing was kept', file=sys.stderr)
        return EXIT_SIGINT
    finally:
        if in_main_thread:
            signal.signal(signal.SIGTERM, previous)


def add_storage_argument(parser: argparse.ArgumentParser) -> None:
    """The --storage option of the tools that write input bags."""
    parser.add_argument('--storage', choices=[f.value for f in BagFormat], default='mcap',
                        help='bag storage: mcap, sqlite3 (rosbag2) or ros1 (default: '
                             '%(default)s)')
