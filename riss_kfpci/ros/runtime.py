"""
Plumbing shared by the ROS 2 executables: ROS arguments, message types by name, QoS, signals.

The executables install their own SIGINT/SIGTERM handlers (not rclpy's): a signal sets an event
that the spin loops poll, so every process shuts down through its normal path and exits 0.
Unparsable ROS arguments (an unknown one, a missing ``--params-file``) raise
``RosArgumentsError`` with one line to print (exit status 2), not rcl's traceback.
"""

from contextlib import contextmanager
import importlib
import os
import re
import signal
import sys
import threading
from typing import Iterator, Sequence

import rclpy
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

SPIN_PERIOD_S = 0.1
EXIT_ERROR = 2
_RCL_ARGUMENT_ERRORS = (rclpy_implementation.UnknownROSArgsError,
                        rclpy_implementation.RCLInvalidROSArgsError)
_RCL_SOURCE_LOCATION = re.compile(r',? at [^,]*\.c:\d+')


class MessageTypeError(LookupError):
    """A message type name cannot be resolved to an installed rclpy message class."""


class RosArgumentsError(ValueError):
    """The ROS arguments of a command line cannot be used (one line to print)."""


def _ros_sections(full: Sequence[str]) -> list[list[str]]:
    """The arguments of each ``--ros-args`` section (up to ``--`` or the next section)."""
    sections: list[list[str]] = []
    inside = False
    for token in full[1:]:
        if token == '--ros-args':
            sections.append([])
            inside = True
        elif token == '--':
            inside = False
        elif inside:
            sections[-1].append(token)
    return sections


def _check_params_files(full: Sequence[str]) -> None:
    for section in _ros_sections(full):
        for option, value in zip(section, section[1:] + ['']):
            if option == '--params-file':
                if not value:
                    raise RosArgumentsError('--params-file needs a file name')
                if not os.path.isfile(value):
                    raise RosArgumentsError(f'params file not found: {value}')
                if not os.access(value, os.R_OK):
                    raise RosArgumentsError(f'params file not readable: {value}')


def split_ros_args(argv: Sequence[str] | None = None) -> tuple[list[str], list[str]]:
    """
    Split a command line into the program's own arguments and the full list for rclpy.

    :param argv: the command line without the program name; ``sys.argv[1:]`` when None.
    :returns: (arguments for argparse, the whole command line for ``rclpy.init``).
    :raises RosArgumentsError: an unknown ROS argument, a missing or unparsable params file.
    """
    full = [sys.argv[0], *(sys.argv[1:] if argv is None else argv)]
    _check_params_files(full)
    try:
        own = remove_ros_args(full)[1:]
    except rclpy_implementation.UnknownROSArgsError as err:  # its text: "['--a', '--b']"
        unknown = ' '.join(re.findall(r"'([^']*)'", str(err))) or str(err)
        raise RosArgumentsError(f'unknown ROS argument(s) after --ros-args: {unknown}') from None
    except _RCL_ARGUMENT_ERRORS as err:
        message = _RCL_SOURCE_LOCATION.sub('', str(err)).strip().replace('\n', ' ')
        raise RosArgumentsError(f'bad ROS arguments: {message}') from None
    return own, full


def message_type(type_name: str) -> type:
    """
    Resolve ``pkg/msg/Type`` (or ``pkg/Type``) to the rclpy message class.

    :raises MessageTypeError: when the package or the type is not installed.
    """
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise MessageTypeError(f'not a message type name: {type_name!r}')
    package, kind, name = parts
    try:
        module = importlib.import_module(f'{package}.{kind}')
        return getattr(module, name)
    except (ImportError, AttributeError):
        raise MessageTypeError(f'message type {type_name!r} is not installed') from None


def sensor_qos(depth: int) -> QoSProfile:
    """Sensor-data QoS (best effort, volatile) with a given queue depth."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def reliable_qos(depth: int) -> QoSProfile:
    """Reliable, volatile QoS with a given queue depth."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


class StopRequest:
    """SIGINT and SIGTERM set an event that the spin loops poll; the process exits cleanly."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal_name: str | None = None

    def install(self) -> None:
        """Install the handlers (main thread only)."""
        signal.signal(signal.SIGINT, self._handle)
        signal.signal(signal.SIGTERM, self._handle)

    def _handle(self, signum: int, _frame) -> None:
        self.signal_name = signal.Signals(signum).name
        self.event.set()

    @property
    def requested(self) -> bool:
        return self.event.is_set()

    def wait(self, timeout_s: float) -> bool:
        """Sleep up to ``timeout_s``; True when a stop was requested."""
        return self.event.wait(timeout_s)


@contextmanager
def ros_session(argv: Sequence[str]) -> Iterator[StopRequest]:
    """
    Initialize rclpy with our own signal handling and shut it down on exit.

    :param argv: the full command line (``--ros-args`` included), as given to ``rclpy.init``.
    """
    stop = StopRequest()
    rclpy.init(args=list(argv), signal_handler_options=SignalHandlerOptions.NO)
    stop.install()
    try:
        yield stop
    finally:
        if rclpy.ok():
            rclpy.shutdown()


EXECUTORS = ('events', 'single')


def make_executor(kind: str = 'events') -> Executor:
    """
    Make the executor of a node process.

    ``events``: rclpy's EventsExecutor (C++ event queue; about 40 % less CPU per message than
    the SingleThreadedExecutor here), or the SingleThreadedExecutor where this rclpy lacks it.
    """
    if kind == 'events':
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            return SingleThreadedExecutor()
        return EventsExecutor()
    return SingleThreadedExecutor()


def spin_until_stopped(node: Node, stop: StopRequest, until=None,
                       executor_kind: str = 'events') -> None:
    """
    Spin ``node`` until a stop is requested or ``until()`` returns True.

    :param until: optional predicate polled every spin period.
    :param executor_kind: one of EXECUTORS (see make_executor).
    """
    executor = make_executor(executor_kind)
    executor.add_node(node)
    try:
        while not stop.requested and rclpy.ok() and not (until is not None and until()):
            executor.spin_once(timeout_sec=SPIN_PERIOD_S)
    finally:
        executor.remove_node(node)
        executor.shutdown()
