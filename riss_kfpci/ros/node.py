"""
riss_kfpci_node: the real-time RISS/GPS navigation node.

A thin shell around ``core.engine.NavigationEngine``: subscriptions convert messages to samples
(``io.converters``), the engine does the navigation on the executor thread, and every solution
is published as ``nav_msgs/Odometry`` and ``sensor_msgs/NavSatFix`` (serialized by
``io.serializer.SolutionSerializer``, published as bytes). Time comes from the message stamps
only; the node clock (wall or ``/clock`` with ``use_sim_time``) only paces ``/diagnostics``
(built by ``ros.diagnostics``). Every EngineConfig field is a parameter (``ros.parameters``),
validated on set; a change re-creates the engine. Nothing non-finite is ever published.
"""

from dataclasses import fields
import logging
import math
from pathlib import Path
import sys
import time
from typing import Any, Callable, Sequence, TYPE_CHECKING

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterException,
)
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu, NavSatFix, Temperature
from std_srvs.srv import Trigger
import yaml

from riss_kfpci.core.config import ConfigError, EngineConfig, Method
from riss_kfpci.core.constants import INPUT_ROLES, NODE_NAME, NS_PER_S
from riss_kfpci.core.earth import LocalTangentPlane
from riss_kfpci.core.frames import azimuth_to_yaw
from riss_kfpci.core.mount import up_from_quaternion, UpAxis
from riss_kfpci.core.ordering import StampOrderBuffer
from riss_kfpci.core.problems import Problem, ProblemLog
from riss_kfpci.core.samples import GyroSample, NavSolution
from riss_kfpci.io.converters import (
    ConversionError,
    imu_cdr_frame_id,
    imu_cdr_to_gyro,
    input_converter,
)
from riss_kfpci.io.msgtypes import IMU, NAV_SAT_FIX, STATUS_FIX, TEMPERATURE
from riss_kfpci.io.params import unknown_key_warning
from riss_kfpci.io.serializer import (
    InvalidSolutionError,
    NonFiniteSolutionError,
    SolutionSerializer,
)
from riss_kfpci.ros.diagnostics import fix_message_problems, initializing_message, NodeDiagnostics
from riss_kfpci.ros.parameters import (
    all_parameters,
    build_parser,
    check_frames,
    default_params_file,
    GPS_VEL_MSG_TYPES,
    load_defaults,
    PACKAGE,
    render_params_yaml,
    SPEED_MSG_TYPES,
)
from riss_kfpci.ros.runtime import (
    reliable_qos,
    ros_session,
    RosArgumentsError,
    sensor_qos,
    spin_until_stopped,
    split_ros_args,
)
from riss_kfpci.ros.tf import tf2_ros_available, TfBridge

if TYPE_CHECKING:
    from riss_kfpci.core.engine import EngineStatus, NavigationEngine

OUTPUT_QUEUE_DEPTH = 1000
IDLE_FLUSH_PERIOD_S = 0.5      # held inputs are released after this long without gyro data
MOUNT_LOOKUP_PERIOD_S = 1.0    # the IMU mount is looked up in TF this often ...
MOUNT_LOOKUP_TRIES = 30        # ... this many times (static transforms may come late)
MOUNT_CHECK_IMU_MESSAGES = 200  # the IMU messages after which an unknown mount is warned of
HEADING_LOG_PERIOD_S = 10.0    # the 'heading unknown' line is repeated this often


class _RosLogHandler(logging.Handler):
    """Forwards the core's Python logging (engine warnings) to the node's ROS logger."""

    def __init__(self, node: Node) -> None:
        super().__init__(logging.INFO)
        self._logger = node.get_logger()

    def emit(self, record: logging.LogRecord) -> None:
        text = f'{record.name}: {record.getMessage()}'
        if record.levelno >= logging.ERROR:
            self._logger.error(text)
        elif record.levelno >= logging.WARNING:
            self._logger.warning(text)
        else:
            self._logger.info(text)


class NavigationNode(Node):
    """Subscriptions -> NavigationEngine -> odometry, fix and diagnostics publishers."""

    def __init__(self, defaults: dict[str, Any] | None = None) -> None:
        """
        Declare the parameters (``defaults`` override the built-in ones), then start.

        :raises ConfigError: when the parameter values are not acceptable.
        """
        super().__init__(NODE_NAME)
        values = self._declare_parameters(defaults or {})
        self._config = self._engine_config(values)
        self._method = Method(values['method'])
        self._problems = ProblemLog()  # shared by every engine of the node and its diagnostics
        self._engine = self._make_engine(self._config, self._method)
        self._pending_change: tuple[EngineConfig, Method] | None = None  # validated, to apply
        self._log_handler = _RosLogHandler(self)
        logging.getLogger(PACKAGE).addHandler(self._log_handler)
        logging.getLogger(PACKAGE).setLevel(logging.INFO)
        self._frames = {'frame_id': values['frame_id'],
                        'child_frame_id': values['child_frame_id'],
                        'odom_frame_id': values['odom_frame_id']}
        self._serializer = SolutionSerializer(values['frame_id'], values['child_frame_id'])
        self._imu_frame: str | None = None  # of the first IMU message
        self._imu_up: UpAxis | None = None  # the IMU mount from TF, given to every engine
        self._mount_lookups = 0
        self._mount_timer = None  # looks the IMU mount up in TF until found
        self._mount_warned = False
        self._tf = self._make_tf(values)
        self._publish_tf = values['publish_tf'] and self._tf is not None
        self._max_imu_rate_hz = values['max_imu_rate_hz']
        self._pci_model_path = values['pci_model_path']
        self._calibration_path = values['calibration_path']
        self._datum: LocalTangentPlane | None = None
        self._datum_setting = (values['datum_lat_deg'], values['datum_lon_deg'],
                               values['datum_alt_m'])
        self._reorder_window_s = values['reorder_window_s']
        self._order = self._make_order_buffer()
        self._diagnostics = NodeDiagnostics(INPUT_ROLES, self.get_clock().now().nanoseconds,
                                            self._problems, self.get_fully_qualified_name())
        self._imu_received_at_flush = 0
        self._published = 0
        self._load_pci_model_at_start()
        self._load_calibration_at_start()
        self._create_interfaces(values)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    def _declare_parameters(self, defaults: dict[str, Any]) -> dict[str, Any]:
        """Declare every parameter with its descriptor; the values in effect, checked."""
        self._specs = {spec.name: spec for spec in all_parameters()}
        for spec in self._specs.values():
            try:
                self.declare_parameter(spec.name, defaults.get(spec.name, spec.default),
                                       spec.descriptor())
            except (InvalidParameterTypeException, InvalidParameterValueException) as err:
                raise ConfigError(f'parameter {spec.name}: {err}') from None
        values = {name: self.get_parameter(name).value for name in self._specs}
        problems = [p for p in (self._specs[n].check(v) for n, v in values.items()) if p]
        problems += [p for p in (check_frames(values),) if p]
        if problems:
            raise ConfigError('; '.join(problems))
        # rclpy keeps what --params-file and -p gave for this node, declared or not.
        given = set(getattr(self, '_parameter_overrides', {}))
        for name in sorted(given - set(self._specs) - {'use_sim_time'}):
            if not name.startswith('qos_overrides.'):
                self.get_logger().warning(unknown_key_warning(name, self._specs, 'parameters'))
        return values

    def _make_tf(self, values: dict[str, Any]) -> TfBridge | None:
        """The TF bridge where tf2_ros exists (for publish_tf and the IMU mount)."""
        if not tf2_ros_available():
            if values['publish_tf']:
                self.get_logger().warning(
                    'publish_tf is set but tf2_ros is not importable (the PyPI wheels have '
                    'none): no TF is published; the solution is on the odometry topic')
            return None
        return TfBridge(self)

    def _create_interfaces(self, values: dict[str, Any]) -> None:
        """Subscriptions, publishers, the diagnostics timer and the services."""
        qos = (reliable_qos if values['input_reliability'] == 'reliable' else sensor_qos)(
            values['input_queue_depth'])
        speed_class, speed_type = SPEED_MSG_TYPES[values['speed_msg_type']]
        vel_class, vel_type = GPS_VEL_MSG_TYPES[values['gps_vel_msg_type']]
        inputs = (('imu', Imu, IMU, values['imu_topic']),
                  ('speed', speed_class, speed_type, values['speed_topic']),
                  ('gps_fix', NavSatFix, NAV_SAT_FIX, values['gps_fix_topic']),
                  ('gps_vel', vel_class, vel_type, values['gps_vel_topic']),
                  ('temperature', Temperature, TEMPERATURE, values['temperature_topic']))
        self._inputs = []
        for role, msg_class, msgtype, topic in inputs:
            convert = input_converter(role, msgtype)
            callback = (self._fix_callback(convert) if role == 'gps_fix'
                        else self._imu_callback(convert) if role == 'imu'
                        else self._sample_callback(role, convert))
            # The IMU arrives serialized: reading two fields costs a twentieth of rclpy's
            # deserialization (see _imu_callback).
            self._inputs.append(self.create_subscription(msg_class, topic, callback, qos,
                                                         raw=role == 'imu'))
        self._odometry_pub = self.create_publisher(Odometry, values['odometry_topic'],
                                                   reliable_qos(OUTPUT_QUEUE_DEPTH))
        self._fix_pub = self.create_publisher(NavSatFix, values['fix_topic'],
                                              reliable_qos(OUTPUT_QUEUE_DEPTH))
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                                      reliable_qos(10))
        self._diagnostics_timer = self.create_timer(values['diagnostics_period_s'],
                                                    self._publish_diagnostics)
        # Wall time, not the (maybe stopped) sim clock: release what waits for gyro samples.
        self._flush_timer = self.create_timer(IDLE_FLUSH_PERIOD_S, self._flush_when_idle,
                                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._trigger_services = [
            self.create_service(Trigger, '~/reset', self._on_reset),
            self.create_service(Trigger, '~/save_pci_model', self._on_save),
            self.create_service(Trigger, '~/load_pci_model', self._on_load),
        ]
        resolved = ', '.join(f'{role} {sub.topic_name}'
                             for (role, *_), sub in zip(inputs, self._inputs))
        self.get_logger().info(
            f'method {self._method.value}, error model {self._config.error_model.value}; '
            f'inputs: {resolved}; outputs: {self._odometry_pub.topic_name}, '
            f'{self._fix_pub.topic_name}, /diagnostics'
            + (', /tf' if self._tf is not None and values['publish_tf'] else ''))

    # ---------------------------------------------------------------------------- engine

    @staticmethod
    def _engine_config(values: dict[str, Any]) -> EngineConfig:
        names = {f.name for f in fields(EngineConfig)}
        return EngineConfig.from_mapping({k: v for k, v in values.items() if k in names})

    def _make_engine(self, config: EngineConfig, method: Method) -> 'NavigationEngine':
        # Imported here: scipy takes seconds to load, and --help should not wait for it.
        from riss_kfpci.core import training
        from riss_kfpci.core.engine import NavigationEngine
        try:
            if method is Method.KFPCI:
                trainer = training.BackgroundTrainer(training.settings_from_config(config))
                engine = NavigationEngine(config, method, trainer, self._problems)
            else:
                engine = NavigationEngine(config, method, problems=self._problems)
        except (NotImplementedError, ValueError) as err:
            raise ConfigError(f'method {method.value}: {err}') from None
        imu_up = getattr(self, '_imu_up', None)
        if imu_up is not None and config.imu_mount_rpy_rad is None:
            engine.set_imu_mount(imu_up)
        return engine

    def _make_order_buffer(self) -> StampOrderBuffer:
        return StampOrderBuffer.for_inputs(self._config, self._reorder_window_s)

    def _load_pci_model_at_start(self) -> None:
        if self._method is Method.KFPCI and self._pci_model_path and Path(
                self._pci_model_path).is_file():
            ok, message = self._pci_model_io('load_pci_model')
            (self.get_logger().info if ok else self.get_logger().warning)(message)

    def _load_calibration_at_start(self) -> None:
        path = self._calibration_path
        if not path or not Path(path).is_file():
            return
        try:
            self._engine.load_calibration(path)
        except (OSError, ValueError) as err:
            self.get_logger().warning(f'self-calibration not loaded: {err}')
            return
        learned = self._engine.status().learned
        self.get_logger().info(f'self-calibration loaded from {path}: odometer lag '
                               f'{learned.odo_lag_s}, offset {learned.odo_offset_mps}, gyro '
                               f'noise {learned.gyro_noise_radps}')

    def _save_calibration(self) -> None:
        path = self._calibration_path
        if not path:
            return
        try:
            self._engine.save_calibration(path)
        except OSError as err:
            self.get_logger().warning(f'self-calibration not saved to {path}: {err}')
            return
        self.get_logger().info(f'self-calibration saved to {path}')

    # ----------------------------------------------------------------------- parameters

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """Reject bad values with a reason; keep engine changes for _apply_parameters."""
        changes = {p.name: p.value for p in parameters if p.name in self._specs}
        for name, value in changes.items():
            reason = self._specs[name].check(value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        reason = check_frames({**self._frames, **changes})
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        engine_changes = {k: v for k, v in changes.items() if self._specs[k].engine}
        if not engine_changes and 'method' not in changes:
            return SetParametersResult(successful=True)
        try:
            config = self._config.replace(**engine_changes)
            method = Method(changes.get('method', self._method.value))
        except (ConfigError, ValueError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        self._pending_change = (config, method)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        for parameter in parameters:
            if parameter.name in self._frames:
                self._frames[parameter.name] = parameter.value
                self._serializer = SolutionSerializer(self._frames['frame_id'],
                                                      self._frames['child_frame_id'])
            elif parameter.name == 'publish_tf':
                self._publish_tf = parameter.value and self._tf is not None
            elif parameter.name == 'max_imu_rate_hz':
                self._max_imu_rate_hz = parameter.value
            elif parameter.name == 'pci_model_path':
                self._pci_model_path = parameter.value
            elif parameter.name == 'calibration_path':
                self._calibration_path = parameter.value
            elif parameter.name == 'diagnostics_period_s':
                self.destroy_timer(self._diagnostics_timer)
                self._diagnostics_timer = self.create_timer(parameter.value,
                                                            self._publish_diagnostics)
        if self._pending_change is not None:
            config, method = self._pending_change
            self._pending_change = None
            from riss_kfpci.core import training  # scipy: loaded with the engine, not --help
            self._engine.reconfigure(config, method, training.BackgroundTrainer)
            self._config, self._method = config, method
            self._order.jump_back_ns = round(config.time_jump_back_s * NS_PER_S)
            self._order.imu_delay_ns = round(config.imu_stamp_delay_s * NS_PER_S)
            self.get_logger().info(
                f'parameters changed: the running filter takes them (method {method.value})')

    # -------------------------------------------------------------------------- inputs

    def _sample_callback(self, role: str, convert: Callable) -> Callable:
        monitor = self._diagnostics.monitors[role]

        def callback(msg) -> None:
            sample = convert(msg)
            monitor.add(sample.stamp_ns)
            if role == 'imu' and monitor.rate_hz() > self._max_imu_rate_hz:
                self._diagnostics.problem(Problem.IMU_RATE_HIGH, sample.stamp_ns)
            self._process(self._order.push(sample))
        return callback

    def _imu_callback(self, convert: Callable) -> Callable:
        """
        The IMU's sample callback on the serialized message, timed to the solution published.

        Plain CDR is read in place (``imu_cdr_to_gyro``); another encoding is deserialized by
        rclpy and converted by ``convert``.
        """
        def to_sample(data: bytes) -> GyroSample:
            if self._imu_frame is None:
                self._on_imu_frame(data)
            try:
                return imu_cdr_to_gyro(data)
            except ConversionError:
                return convert(deserialize_message(data, Imu))

        process = self._sample_callback('imu', to_sample)
        times = self._diagnostics.callback_times

        def callback(data: bytes) -> None:
            start_s = time.perf_counter()
            process(data)
            times.add(time.perf_counter() - start_s)
        return callback

    def _on_imu_frame(self, data: bytes) -> None:
        """The first IMU message: its frame, and the mount from TF where there is one."""
        try:
            self._imu_frame = imu_cdr_frame_id(data)
        except ConversionError:
            self._imu_frame = deserialize_message(data, Imu).header.frame_id
        if self._config.imu_mount_rpy_rad is not None:
            return  # the mount parameters say it
        if self._tf is not None and self._imu_frame not in ('', self._frames['child_frame_id']):
            self._mount_timer = self.create_timer(MOUNT_LOOKUP_PERIOD_S, self._look_up_mount)

    def _look_up_mount(self) -> None:
        """Try TF for child_frame_id <- the IMU frame; give up after MOUNT_LOOKUP_TRIES."""
        assert self._tf is not None and self._imu_frame is not None
        self._mount_lookups += 1
        found = self._tf.lookup(self._frames['child_frame_id'], self._imu_frame)
        if found is None and self._mount_lookups < MOUNT_LOOKUP_TRIES:
            return
        self.destroy_timer(self._mount_timer)
        if found is None:
            self.get_logger().warning(
                f'no TF {self._frames["child_frame_id"]} <- {self._imu_frame} after '
                f'{MOUNT_LOOKUP_TRIES} tries: the IMU mount comes from gravity, if at all')
            return
        self._imu_up = up_from_quaternion(*found[1])
        self._engine.set_imu_mount(self._imu_up)
        self.get_logger().info(f'IMU mount from TF: up = {self._imu_up.describe()} in '
                               f'{self._imu_frame}')

    def _check_mount(self, status: 'EngineStatus') -> None:
        """Warn once when the IMU frame is not the vehicle's and nothing tells the mount."""
        frame = self._imu_frame
        if (self._mount_warned or frame is None or frame in ('', self._frames['child_frame_id'])
                or status.imu_mount_source != 'assumed'
                or self._diagnostics.monitors['imu'].received < MOUNT_CHECK_IMU_MESSAGES):
            return
        self._mount_warned = True
        self.get_logger().warning(
            f"the IMU's frame is {frame!r}, not {self._frames['child_frame_id']!r}, and its "
            'mount is not known (no imu_mount_*_deg parameters, no TF'
            + ('' if self._tf is not None else ': tf2_ros not importable')
            + ', no linear_acceleration): assuming it is mounted z up')

    def _process(self, samples: list) -> None:
        for sample in samples:
            solution = self._engine.process(sample)
            if solution is not None:
                self._publish(solution)

    def _fix_callback(self, convert: Callable) -> Callable:
        monitor = self._diagnostics.monitors['gps_fix']

        def callback(msg: NavSatFix) -> None:
            sample = convert(msg)
            monitor.add(sample.stamp_ns)
            if sample.status >= STATUS_FIX:
                for problem in fix_message_problems(msg):
                    self._diagnostics.problem(problem, sample.stamp_ns)
            self._process(self._order.push(sample))
        return callback

    def _flush_when_idle(self) -> None:
        """Process the held samples when no gyro sample came since the last call."""
        received = self._diagnostics.monitors['imu'].received
        if received == self._imu_received_at_flush and len(self._order):
            self._process(self._order.flush())
        self._imu_received_at_flush = received

    # ------------------------------------------------------------------------- outputs

    def _datum_for(self, solution: NavSolution) -> LocalTangentPlane:
        if self._datum is None:
            lat_deg, lon_deg, alt_m = self._datum_setting
            use_setting = math.isfinite(lat_deg) and math.isfinite(lon_deg)
            self._datum = LocalTangentPlane(
                math.radians(lat_deg) if use_setting else solution.lat_rad,
                math.radians(lon_deg) if use_setting else solution.lon_rad,
                alt_m if math.isfinite(alt_m) else solution.alt_m)
            self.get_logger().info(
                f'ENU datum: lat {math.degrees(self._datum.lat0_rad):.7f} deg, '
                f'lon {math.degrees(self._datum.lon0_rad):.7f} deg, '
                f'alt {self._datum.alt0_m:.1f} m'
                + ('' if use_setting else ' (first solution)'))
        return self._datum

    def _publish(self, solution: NavSolution) -> None:
        datum = self._datum_for(solution)
        try:
            odometry, fix = self._serializer.serialize(solution, datum)
        except InvalidSolutionError as err:
            self._diagnostics.problem(Problem.NON_FINITE_SOLUTION
                                      if isinstance(err, NonFiniteSolutionError)
                                      else Problem.IMPLAUSIBLE_SOLUTION, solution.stamp_ns)
            self.get_logger().error(f'not published: {err}', throttle_duration_sec=5.0)
            return
        self._odometry_pub.publish(odometry)
        self._fix_pub.publish(fix)
        self._published += 1
        if self._publish_tf:
            self._publish_tf_pose(solution, datum)

    def _publish_tf_pose(self, solution: NavSolution, datum: LocalTangentPlane) -> None:
        assert self._tf is not None
        east, north, up = datum.point_to_enu(solution.lat_rad, solution.lon_rad, solution.alt_m)
        if not self._tf.send_pose(solution.stamp_ns, self._frames, east, north, up,
                                  azimuth_to_yaw(solution.azimuth_rad)):
            self.get_logger().warning(
                f'publish_tf: no TF {self._frames["odom_frame_id"]} <- '
                f'{self._frames["child_frame_id"]} yet: map -> odom waits for it',
                throttle_duration_sec=10.0)

    # --------------------------------------------------------------------- diagnostics

    def _publish_diagnostics(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        status = self._engine.status()
        array = self._diagnostics.report(status, now_ns, self._method, self._engine.config,
                                         self._published)
        self._check_mount(status)
        if status.initialized and not status.heading_initialized:
            self.get_logger().warning(initializing_message(status, self._config),
                                      throttle_duration_sec=HEADING_LOG_PERIOD_S)
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)

    # ------------------------------------------------------------------------ services

    def _on_reset(self, _request, response):
        self._engine.reset()
        self._order.clear()
        response.success = True
        response.message = 'engine reset: waiting for the next valid fix'
        self.get_logger().info(response.message)
        return response

    def _pci_model_io(self, operation: str) -> tuple[bool, str]:
        path = self._pci_model_path
        if not path:
            return False, 'parameter pci_model_path is not set'
        handler = getattr(self._engine, operation, None)
        if handler is None:
            return False, f'the engine has no {operation} (method {self._method.value})'
        try:
            handler(path)
        except (OSError, ValueError, RuntimeError) as err:
            return False, f'{operation} {path}: {err}'
        return True, f'{operation}: {path}'

    def _on_save(self, _request, response):
        response.success, response.message = self._pci_model_io('save_pci_model')
        return response

    def _on_load(self, _request, response):
        response.success, response.message = self._pci_model_io('load_pci_model')
        return response

    # ------------------------------------------------------------------------ shutdown

    def destroy_node(self) -> None:
        """Save the self-calibration, stop the engine (and its PCI trainer), release ROS."""
        self._save_calibration()
        self._engine.close()
        logging.getLogger(PACKAGE).removeHandler(self._log_handler)
        super().destroy_node()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``riss_kfpci_node``."""
    try:
        own_args, ros_argv = split_ros_args(argv)
    except RosArgumentsError as err:
        sys.stderr.write(f'riss_kfpci_node: error: {err}\n')
        return 2
    args = build_parser().parse_args(own_args)
    if args.dump_params:
        sys.stdout.write(render_params_yaml())
        return 0
    try:
        defaults = load_defaults(default_params_file())
    except (ConfigError, yaml.YAMLError) as err:
        sys.stderr.write(f'riss_kfpci_node: error: default parameters: {err}\n')
        return 2
    with ros_session(ros_argv) as stop:
        try:
            node = NavigationNode(defaults)
        except (ConfigError, ParameterException) as err:
            sys.stderr.write(f'riss_kfpci_node: error: {err}\n')
            return 2
        try:
            spin_until_stopped(node, stop, executor_kind=args.executor)
            if stop.requested:
                node.get_logger().info(f'{stop.signal_name}: shutting down')
        finally:
            node.destroy_node()
    return 0


if __name__ == '__main__':
    sys.exit(main())
