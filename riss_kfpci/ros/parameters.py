"""
The node's parameters: their specs, the default parameter file and the ``--help`` text.

Every EngineConfig field is a parameter (``engine_parameters``: description, range and choices
from the field's metadata), beside the node's own (``NODE_PARAMETERS``). ``render_params_yaml``
writes the package's ``params.yaml`` (``riss_kfpci_node --dump-params``), ``load_defaults`` reads
it back, and ``build_parser`` gives the help text. All of it runs before rclpy starts: nothing
here imports the engine (scipy takes seconds to load, and ``--help`` should not wait for it).
"""

import argparse
from dataclasses import dataclass, fields
import enum
import importlib.resources
import logging
import math
from pathlib import Path
import sys
import textwrap
from typing import Any, Sequence

from geometry_msgs.msg import TwistStamped, TwistWithCovarianceStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

from riss_kfpci.core.config import EngineConfig, Method
from riss_kfpci.core.constants import NODE_NAME
from riss_kfpci.io.msgtypes import (
    BASE_FRAME,
    MAP_FRAME,
    ODOMETRY,
    TWIST_STAMPED,
    TWIST_WITH_COVARIANCE_STAMPED,
)
from riss_kfpci.io.msgtypes import GPS_VEL_MSG_TYPES as GPS_VEL_TYPE_NAMES
from riss_kfpci.io.msgtypes import SPEED_MSG_TYPES as SPEED_TYPE_NAMES
from riss_kfpci.io.params import read_parameter_mapping, unknown_key_warning
from riss_kfpci.ros.runtime import EXECUTORS

_LOG = logging.getLogger(__name__)
PACKAGE = 'riss_kfpci'
UNSET = ''

# The speed_msg_type and gps_vel_msg_type choices (io.msgtypes): (rclpy class, type name).
_CLASSES = {TWIST_STAMPED: TwistStamped,
            TWIST_WITH_COVARIANCE_STAMPED: TwistWithCovarianceStamped,
            ODOMETRY: Odometry}
SPEED_MSG_TYPES = {name: (_CLASSES[msgtype], msgtype)
                   for name, msgtype in SPEED_TYPE_NAMES.items()}
GPS_VEL_MSG_TYPES = {name: (_CLASSES[msgtype], msgtype)
                     for name, msgtype in GPS_VEL_TYPE_NAMES.items()}


@dataclass(frozen=True)
class ParameterSpec:
    """One ROS parameter: default, description, allowed values, and whether it can change."""

    name: str
    default: Any
    description: str
    choices: tuple[str, ...] = ()
    value_range: tuple[float | None, float | None] = (None, None)
    read_only: bool = False
    engine: bool = False

    def descriptor(self) -> ParameterDescriptor:
        """Build the ROS descriptor, with the range or the choices as constraints."""
        descriptor = ParameterDescriptor(name=self.name, type=_parameter_type(self.default),
                                         description=self.description,
                                         read_only=self.read_only)
        if self.choices:
            descriptor.additional_constraints = f'one of: {", ".join(self.choices)}'
        low, high = self.value_range
        nan_default = isinstance(self.default, float) and math.isnan(self.default)
        if (low, high) != (None, None) and not nan_default:  # ROS ranges reject NaN
            low = -sys.float_info.max if low is None else low
            high = sys.float_info.max if high is None else high
            if isinstance(self.default, float):
                descriptor.floating_point_range = [
                    FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
            else:
                descriptor.integer_range = [
                    IntegerRange(from_value=int(max(low, -2 ** 63)),
                                 to_value=int(min(high, 2 ** 63 - 1)), step=0)]
        return descriptor

    def check(self, value: Any) -> str | None:
        """Why ``value`` is not acceptable (node parameters; engine ones go to EngineConfig)."""
        if self.choices and value not in self.choices:
            return f'{self.name}: {value!r} is not one of {", ".join(self.choices)}'
        if isinstance(self.default, str) and self.name.endswith('_topic') and not value:
            return f'{self.name}: a topic name must not be empty'
        if self.name in ('frame_id', 'child_frame_id') and not value:
            return f'{self.name}: a frame name must not be empty'
        low, high = self.value_range
        if isinstance(value, float) and not math.isnan(value) and (
                (low is not None and value < low) or (high is not None and value > high)):
            return f'{self.name}: {value} outside [{low}, {high}]'
        return None


def _parameter_type(default: Any) -> int:
    if isinstance(default, bool):
        return ParameterType.PARAMETER_BOOL
    if isinstance(default, int):
        return ParameterType.PARAMETER_INTEGER
    if isinstance(default, float):
        return ParameterType.PARAMETER_DOUBLE
    return ParameterType.PARAMETER_STRING


NODE_PARAMETERS = (
    ParameterSpec('method', Method.KF.value,
                  'what drives the solution in GPS outages: kf (KF prediction), kfpci (PCI '
                  'azimuth correction, paper Fig. 4) or dr (raw dead reckoning)',
                  choices=tuple(m.value for m in Method)),
    ParameterSpec('imu_topic', 'imu/data',
                  'sensor_msgs/Imu input (angular_velocity about the vehicle up, see '
                  'imu_mount_roll_deg; linear_acceleration tells the mount); relative names '
                  'follow the namespace', read_only=True),
    ParameterSpec('speed_topic', 'vehicle/speed',
                  'forward speed input (linear.x, m/s; negative reversing)', read_only=True),
    ParameterSpec('speed_msg_type', 'TwistStamped', 'message type of speed_topic',
                  choices=tuple(SPEED_MSG_TYPES), read_only=True),
    ParameterSpec('gps_fix_topic', 'gps/fix', 'sensor_msgs/NavSatFix GPS position input',
                  read_only=True),
    ParameterSpec('gps_vel_topic', 'gps/vel',
                  'GPS velocity input (linear.x east, .y north); optional: without it (or while '
                  'it is silent) heading and velocity come from the fixes', read_only=True),
    ParameterSpec('gps_vel_msg_type', 'TwistWithCovarianceStamped',
                  'message type of gps_vel_topic', choices=tuple(GPS_VEL_MSG_TYPES),
                  read_only=True),
    ParameterSpec('temperature_topic', 'imu/temperature',
                  "sensor_msgs/Temperature of the IMU (deg C); optional: while it comes in the "
                  "gyro's bias is compensated for it (gyro_temperature_coefficient_radps_per_k)",
                  read_only=True),
    ParameterSpec('odometry_topic', 'riss_kfpci/odometry',
                  'nav_msgs/Odometry output (local ENU around the datum)', read_only=True),
    ParameterSpec('fix_topic', 'riss_kfpci/fix', 'sensor_msgs/NavSatFix output',
                  read_only=True),
    ParameterSpec('frame_id', MAP_FRAME, 'frame of the odometry pose (REP-105 map)'),
    ParameterSpec('child_frame_id', BASE_FRAME,
                  'vehicle frame: odometry child frame and NavSatFix frame; the IMU mount is '
                  'looked up in TF as child_frame_id <- the IMU frame'),
    ParameterSpec('publish_tf', False,
                  'broadcast the solution on /tf: frame_id -> child_frame_id, or frame_id -> '
                  'odom_frame_id when that is set (needs tf2_ros: a ROS install)'),
    ParameterSpec('odom_frame_id', UNSET,
                  'odometry frame of a stack whose wheel odometry publishes odom -> '
                  'child_frame_id: publish_tf then gives map -> odom; empty: map -> base_link'),
    ParameterSpec('datum_lat_deg', math.nan,
                  'latitude of the ENU datum (deg); NaN: the first solution (first valid fix)',
                  value_range=(-90.0, 90.0), read_only=True),
    ParameterSpec('datum_lon_deg', math.nan,
                  'longitude of the ENU datum (deg); NaN: the first solution (first valid fix)',
                  value_range=(-180.0, 180.0), read_only=True),
    ParameterSpec('datum_alt_m', math.nan,
                  'altitude of the ENU datum (m); NaN: the altitude of the first solution',
                  read_only=True),
    ParameterSpec('diagnostics_period_s', 1.0, 'period of /diagnostics on the node clock (s)',
                  value_range=(0.05, 60.0)),
    ParameterSpec('max_imu_rate_hz', 500.0,
                  'IMU stamp rate above which /diagnostics warns imu_rate_high (Hz)',
                  value_range=(1.0, 100000.0)),
    ParameterSpec('input_queue_depth', 1000, 'queue depth of the input subscriptions',
                  value_range=(1, 100000), read_only=True),
    ParameterSpec('reorder_window_s', 0.0,
                  'inputs are processed in stamp order this far behind the newest gyro stamp '
                  '(s): 0 processes each gyro sample at once; a window makes the order immune '
                  'to arrival jitter of that size at the price of that much output latency',
                  value_range=(0.0, 5.0), read_only=True),
    ParameterSpec('input_reliability', 'best_effort',
                  'QoS of the input subscriptions: best_effort (sensor data, matches any '
                  'publisher) or reliable (lossless, needs reliable publishers, e.g. a bag '
                  'player)',
                  choices=('best_effort', 'reliable'), read_only=True),
    ParameterSpec('pci_model_path', UNSET,
                  'file for ~/save_pci_model and ~/load_pci_model (loaded at start-up when it '
                  'exists and method is kfpci)'),
    ParameterSpec('calibration_path', UNSET,
                  "file of the engine's self-calibration (JSON: odometer lag, gyro noise, GPS "
                  'noise scales): loaded at start-up when it exists, saved at shutdown, so a '
                  'restart does not learn from zero'),
)


def engine_parameters() -> tuple[ParameterSpec, ...]:
    """Describe the EngineConfig fields as parameter specs (description, range, choices)."""
    specs = []
    for f in fields(EngineConfig):
        choices = ()
        default = f.default
        if isinstance(default, enum.Enum):
            choices = tuple(m.value for m in type(default))
            default = default.value
        elif f.type in (float, 'float'):
            default = float(default)  # the ROS type follows the annotation, not the literal
        specs.append(ParameterSpec(f.name, default, f.metadata['description'], choices,
                                   f.metadata['range'], engine=True))
    return tuple(specs)


def all_parameters() -> tuple[ParameterSpec, ...]:
    """Engine parameters first, then the node's own."""
    return engine_parameters() + NODE_PARAMETERS


def default_params_file() -> Path | None:
    """Find the installed params.yaml: ament share directory, else the Python package data."""
    try:
        from ament_index_python.packages import get_package_share_directory
        candidate = Path(get_package_share_directory(PACKAGE)) / 'params.yaml'
        if candidate.is_file():
            return candidate
    except (ImportError, LookupError, OSError, ValueError):
        pass  # a pip install: no ament index (AMENT_PREFIX_PATH unset)
    candidate = Path(str(importlib.resources.files(PACKAGE) / 'params.yaml'))
    return candidate if candidate.is_file() else None


def _yaml_scalar(value: Any) -> str:
    if isinstance(value, float):
        if math.isnan(value):
            return '.nan'
        return repr(value)
    if isinstance(value, str):
        return f"'{value}'"
    return str(value).lower() if isinstance(value, bool) else str(value)


def render_params_yaml(specs: Sequence[ParameterSpec] | None = None) -> str:
    """Render the default parameter file in ROS form, each parameter with its comment."""
    specs = all_parameters() if specs is None else specs
    lines = ['# Default parameters of riss_kfpci_node (ROS 2 parameter-file form).',
             '# Use: ros2 run riss_kfpci riss_kfpci_node --ros-args --params-file FILE',
             '# Regenerate: riss_kfpci_node --dump-params > riss_kfpci/params.yaml',
             f'{NODE_NAME}:', '  ros__parameters:']
    section = None
    for spec in specs:
        heading = 'engine (core/config.py EngineConfig)' if spec.engine else 'node'
        if heading != section:
            lines.append(f'    # --- {heading}')
            section = heading
        notes = [spec.description]
        if spec.choices:
            notes.append(f'one of: {", ".join(spec.choices)}')
        if spec.value_range != (None, None):
            notes.append(f'range [{spec.value_range[0]}, {spec.value_range[1]}]')
        if spec.read_only:
            notes.append('read-only after start')
        lines += [f'    # {line}' for line in textwrap.wrap('; '.join(notes), 93)]
        lines.append(f'    {spec.name}: {_yaml_scalar(spec.default)}')
    return '\n'.join(lines) + '\n'


def build_parser() -> argparse.ArgumentParser:
    """Help text (handled before rclpy starts) and the node's own options."""
    parameter_lines = []
    for spec in all_parameters():
        default = _yaml_scalar(spec.default if not isinstance(spec.default, float)
                               else float(f'{spec.default:.6g}'))
        parameter_lines.append(f'  {spec.name} = {default}')
        notes = spec.description + (f' [{"|".join(spec.choices)}]' if spec.choices else '')
        parameter_lines += [f'      {line}' for line in textwrap.wrap(notes, 72)]
    parameter_lines = '\n'.join(parameter_lines)
    default_file = default_params_file()
    epilog = f"""\
topics (defaults, relative to the node's namespace; set by the *_topic parameters):
  in   imu/data               sensor_msgs/Imu (angular velocity about the vehicle's up: the
                              mount from imu_mount_*_deg, TF or gravity; else z up)
  in   vehicle/speed          geometry_msgs/TwistStamped (or speed_msg_type), < 0 reversing
  in   gps/fix                sensor_msgs/NavSatFix (valid when status >= STATUS_FIX)
  in   gps/vel                geometry_msgs/TwistWithCovarianceStamped (or gps_vel_msg_type);
                              optional (heading and velocity from the fixes without it)
  in   imu/temperature        sensor_msgs/Temperature of the IMU; optional (the gyro bias's
                              temperature compensation, without it none)
  out  riss_kfpci/odometry    nav_msgs/Odometry (frame_id map, child base_link, ENU)
  out  riss_kfpci/fix         sensor_msgs/NavSatFix of the fused solution
  out  /diagnostics           diagnostic_msgs/DiagnosticArray every diagnostics_period_s
  out  /tf                    with publish_tf (tf2_ros): map -> base_link (or map -> odom)
services:
  ~/reset                     std_srvs/Trigger: restart the filter
  ~/save_pci_model            std_srvs/Trigger: save the PCI model to pci_model_path
  ~/load_pci_model            std_srvs/Trigger: load the PCI model from pci_model_path
parameters (name, default, description):
{parameter_lines}
default parameter file: {default_file or '(not found)'}
examples:
  riss_kfpci_node --ros-args --params-file my_params.yaml -p method:=kfpci
  riss_kfpci_node --ros-args -p use_sim_time:=true -r imu/data:=/vehicle/imu
  riss_kfpci_node --ros-args -r __ns:=/car1     (topics under /car1)
"""
    parser = argparse.ArgumentParser(
        prog='riss_kfpci_node', formatter_class=argparse.RawDescriptionHelpFormatter,
        description=textwrap.fill(
            'Real-time 2D RISS/GPS Kalman filter with PCI azimuth-error modelling (Iqbal et al. '
            '2010). Parameters and remappings are ROS arguments: --ros-args --params-file FILE, '
            '-p NAME:=VALUE, -r FROM:=TO.', 79),
        epilog=epilog)
    parser.add_argument('--dump-params', action='store_true',
                        help='print the default parameter file (ROS form) and exit')
    parser.add_argument('--executor', choices=EXECUTORS, default='events',
                        help='rclpy executor: events (EventsExecutor, default, less CPU per '
                             'message) or single (SingleThreadedExecutor)')
    return parser


def load_defaults(path: Path | None) -> dict[str, Any]:
    """Read the values of the default parameter file (empty when there is none)."""
    if path is None:
        return {}
    known = {spec.name for spec in all_parameters()} | {'use_sim_time'}
    values = read_parameter_mapping(path, NODE_NAME)
    for key in sorted(set(values) - known):
        _LOG.warning(unknown_key_warning(key, known, str(path)))
        del values[key]
    values.pop('use_sim_time', None)
    return values


def check_frames(values: dict[str, Any]) -> str | None:
    """Why the frame parameters do not go together (the pose's frame is its child's)."""
    frames = [values[name] for name in ('frame_id', 'child_frame_id', 'odom_frame_id')
              if values.get(name)]
    if len(set(frames)) != len(frames):
        return (f'frame_id ({values["frame_id"]!r}), child_frame_id '
                f'({values["child_frame_id"]!r}) and odom_frame_id '
                f'({values.get("odom_frame_id", "")!r}) must differ')
    return None
