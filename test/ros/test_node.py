"""riss_kfpci_node over DDS: outputs through a GPS outage, services, parameters, shutdown."""

import json
import math
from pathlib import Path
import signal

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from sensor_msgs.msg import NavSatFix
import yaml

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.core.constants import NS_PER_S
from riss_kfpci.core.earth import horizontal_distance_m
from riss_kfpci.core.frames import quaternion_to_yaw, wrap_pi
from riss_kfpci.core.gnss import OutageWindow
from riss_kfpci.core.replay import run_offline
from riss_kfpci.io import bags
from riss_kfpci.io.converters import header_stamp_ns
from ros_helpers import (
    all_floats,
    Collector,
    diagnostic_status,
    diagnostic_values,
    Processes,
    PROJECT_ROOT,
    simulate_drive,
    unique_domain_id,
    write_drive_bag,
)

pytestmark = pytest.mark.ros

OUTPUTS = {'/riss_kfpci/odometry': Odometry, '/riss_kfpci/fix': NavSatFix,
           '/diagnostics': DiagnosticArray}
INPUT_TOPICS = ('/imu/data', '/vehicle/speed', '/gps/fix', '/gps/vel')
# Reliable inputs, a queue for any backlog and a reorder window: the node sees the input sequence
# of the offline replay however far it falls behind the player.
DETERMINISTIC = ('-p', 'input_reliability:=reliable', '-p', 'input_queue_depth:=20000',
                 '-p', 'reorder_window_s:=0.2')


def navigation(array) -> dict[str, str]:
    return diagnostic_values(diagnostic_status(array, 'navigation'))


def wait_until_quiet(collector: Collector, topic: str, quiet_s: float = 2.0,
                     timeout_s: float = 120.0) -> None:
    """Wait until ``topic`` has received messages and then none for ``quiet_s``."""
    import time
    deadline = time.monotonic() + timeout_s
    count, since = -1, time.monotonic()
    while time.monotonic() < deadline:
        now_count = len(collector.get(topic))
        if now_count != count:
            count, since = now_count, time.monotonic()
        elif count > 0 and time.monotonic() - since >= quiet_s:
            return
        time.sleep(0.1)
    raise AssertionError(f'{topic} never went quiet ({count} messages)')


def wait_for_node(collector: Collector) -> None:
    """Wait until the collector's subscriptions have matched the node's publishers."""
    collector.wait_for(collector.matched, 60.0, 'the node to start')


def replay_into_node(ros: Processes, collector: Collector, bag: Path, *play_args: str):
    """Play ``bag``'s inputs into the running node once it is up; wait for the outputs."""
    wait_for_node(collector)
    play = ros.play(bag, '--topics', *INPUT_TOPICS, '--wait-for-subscribers', '1',
                    '--start-delay', '0.5', *play_args)
    assert play.wait(300.0) == 0, play.output()
    wait_until_quiet(collector, '/riss_kfpci/fix')
    return play


# ---------------------------------------------------------------------------------------------
# The embedded bag (bags/sim_urban: 900 s, 10 Hz IMU) with GPS dropped live in two 60 s windows,
# sim time from the player's /clock

EMBEDDED_BAG = PROJECT_ROOT / 'bags' / 'sim_urban'
OUTAGES_S = ((300.0, 60.0), (600.0, 60.0))
GPS_TIMEOUT_S = 1.5  # EngineConfig.gnss_timeout_s: outage mode after this long without GPS


def live_replay(tmp: Path, bag: Path, outages_s, rate: float, node_args=(),
                config: EngineConfig | None = None) -> dict:
    """
    Play ``bag`` into the node with /clock and GPS dropped in ``outages_s``; run it offline too.

    :return: the node's outputs by topic, the bag data, the offline solutions with the same
        outages and config, the node's exit code on SIGINT and its output.
    """
    log_dir = tmp / 'logs'
    log_dir.mkdir()
    ros = Processes(unique_domain_id(), log_dir)
    collector = Collector(ros.domain_id, OUTPUTS)
    drops = [arg for start, duration in outages_s for topic in ('/gps/fix', '/gps/vel')
             for arg in ('--drop', f'{topic}:{start}:{duration}')]
    try:
        node = ros.node('-p', 'use_sim_time:=true', *DETERMINISTIC, *node_args)
        replay_into_node(ros, collector, bag, '--rate', str(rate), '--clock', *drops)
        exit_code = node.stop(signal.SIGINT)
        data = bags.read_bag(bag)
        outages = [OutageWindow(data.start_ns + round(start * 1e9), round(duration * 1e9))
                   for start, duration in outages_s]
        return {'data': data, 'offline': run_offline(data.samples, config, outages=outages),
                'exit_code': exit_code, 'node_output': node.output(),
                **{topic: collector.get(topic) for topic in OUTPUTS}}
    finally:
        collector.close()
        ros.stop_all()


@pytest.fixture(scope='module')
def replay_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp('replay_run')
    run = live_replay(folder, EMBEDDED_BAG, OUTAGES_S, rate=30,
                      node_args=('-p', 'diagnostics_period_s:=2.0',
                                 '-p', f'calibration_path:={folder / "calibration.json"}'))
    run['calibration_path'] = folder / 'calibration.json'
    return run


def _track(run) -> np.ndarray:
    """
    Rows (s after the bag start, error m, position std m, azimuth error rad, speed m/s).

    At the reference stamps; the std is sqrt(var_east + var_north) of the odometry covariance.
    """
    data = run['data']
    reference = {r.stamp_ns: r for r in data.reference}
    rows = []
    for fix, odometry in zip(run['/riss_kfpci/fix'], run['/riss_kfpci/odometry']):
        ref = reference.get(header_stamp_ns(fix))
        if ref is None:
            continue
        q = odometry.pose.pose.orientation
        yaw = quaternion_to_yaw(q.x, q.y, q.z, q.w)
        rows.append(((ref.stamp_ns - data.start_ns) / 1e9, float(horizontal_distance_m(
            math.radians(fix.latitude), math.radians(fix.longitude), ref.lat_rad, ref.lon_rad)),
            math.sqrt(odometry.pose.covariance[0] + odometry.pose.covariance[7]),
            abs(wrap_pi(yaw - (math.pi / 2 - ref.azimuth_rad))), odometry.twist.twist.linear.x))
    return np.array(rows)


def _in_outages(t: np.ndarray, margin_s: float = 0.0) -> np.ndarray:
    inside = np.zeros(len(t), bool)
    for start, duration in OUTAGES_S:
        inside |= (t >= start) & (t < start + duration + margin_s)
    return inside


def test_replay_publishes_only_finite_values(replay_run):
    for topic in ('/riss_kfpci/odometry', '/riss_kfpci/fix', '/diagnostics'):
        assert replay_run[topic], topic
    for topic in ('/riss_kfpci/odometry', '/riss_kfpci/fix'):
        assert all(math.isfinite(v) for msg in replay_run[topic] for v in all_floats(msg))


def test_replay_agrees_with_the_offline_replay(replay_run):
    offline = {s.stamp_ns: s for s in replay_run['offline']}
    fixes = replay_run['/riss_kfpci/fix']
    assert [header_stamp_ns(f) for f in fixes] == sorted(offline)  # one per gyro sample
    ref = [offline[header_stamp_ns(f)] for f in fixes]
    difference_m = horizontal_distance_m(
        np.radians([f.latitude for f in fixes]), np.radians([f.longitude for f in fixes]),
        np.array([s.lat_rad for s in ref]), np.array([s.lon_rad for s in ref]))
    assert float(np.max(difference_m)) < 0.5  # measured: 1e-9 m


def test_replay_odometry_follows_rep_103_and_105(replay_run):
    odometry = replay_run['/riss_kfpci/odometry']
    assert {(m.header.frame_id, m.child_frame_id) for m in odometry} == {('map', 'base_link')}
    first = odometry[0].pose.pose.position
    assert math.hypot(first.x, first.y) < 5.0  # the datum is the first valid fix
    for msg in odometry:
        q = msg.pose.pose.orientation
        assert abs(math.hypot(q.x, q.y, q.z, q.w) - 1.0) < 1e-9
        assert abs(msg.twist.twist.linear.y) < 0.5  # body frame: forward speed only
    t, _, _, azimuth_error, speed = _track(replay_run).T
    moving_with_gps = (speed > 3.0) & (t > 60.0) & ~_in_outages(t)
    assert np.max(azimuth_error[moving_with_gps]) < math.radians(3.0)  # offline: 1.1 deg


def test_replay_covariance_grows_in_outages_honestly(replay_run):
    t, error, std, _, _ = _track(replay_run).T
    for start, duration in OUTAGES_S:
        before = std[(t > start - 10.0) & (t < start)]
        inside = (t >= start + GPS_TIMEOUT_S + 0.1) & (t < start + duration)
        after = std[(t > start + duration + 5.0) & (t < start + duration + 30.0)]
        assert np.all(np.diff(std[inside]) >= -1e-9)
        assert std[inside][-1] > 2.0 * before.max()
        assert after.max() < 0.6 * std[inside][-1]
        assert np.all(error[inside] < 3.0 * std[inside])  # offline: at most 1.9 sigma


def test_replay_accuracy_in_and_out_of_the_outages(replay_run):
    t, error, _, _, _ = _track(replay_run).T
    for start, duration in OUTAGES_S:
        inside = (t >= start) & (t < start + duration)
        assert error[inside].max() < 6.0  # offline: 3.1 and 2.9 m
    assert np.median(error[(t > 60.0) & ~_in_outages(t, 5.0)]) < 2.0  # offline: 1.1 m


def test_replay_diagnostics_show_both_outages(replay_run):
    arrays = replay_run['/diagnostics']
    modes = [navigation(a)['mode'] for a in arrays]
    collapsed = [m for i, m in enumerate(modes) if i == 0 or m != modes[i - 1]]
    assert collapsed[collapsed.index('gnss'):][:5] == ['gnss', 'outage', 'gnss', 'outage', 'gnss']
    outage = [a for a in arrays if navigation(a)['mode'] == 'outage']
    for array in outage:
        status = diagnostic_status(array, 'navigation')
        assert status.level == status.WARN and status.message.startswith('outage')
    values = navigation(max(outage, key=lambda a: float(navigation(a)['time_since_gnss_s'])))
    assert float(values['time_since_gnss_s']) > 50.0
    assert float(values['distance_since_gnss_m']) > 100.0
    for key in ('gyro_bias_deg_per_h', 'odometer_scale', 'pci_state', 'pci_score', 'stationary'):
        assert key in values
    inputs = diagnostic_values(diagnostic_status(arrays[len(arrays) // 2], 'inputs'))
    assert float(inputs['rate_imu_hz']) == pytest.approx(10.0, rel=0.02)
    assert float(inputs['rate_speed_hz']) == pytest.approx(1.0, rel=0.05)


def test_replay_diagnostics_time_every_imu_callback_once(replay_run):
    """Each report covers the IMU callbacks since the previous one: p50 <= p99 <= max."""
    reports = [diagnostic_values(diagnostic_status(a, 'inputs'))
               for a in replay_run['/diagnostics']]
    for previous, report in zip(reports, reports[1:]):
        timed = int(report['callbacks_timed'])
        assert timed == int(report['received_imu']) - int(previous['received_imu'])
        if timed:
            p50, p99, top = (float(report[f'callback_time_{q}_ms']) for q in ('p50', 'p99', 'max'))
            assert 0.0 < p50 <= p99 <= top
        else:
            assert report['callback_time_p99_ms'] == 'n/a'
    assert sum(int(r['callbacks_timed']) for r in reports) > 0


def test_replay_learns_the_odometer_lag_and_saves_it_at_shutdown(replay_run):
    last = diagnostic_values(diagnostic_status(replay_run['/diagnostics'][-1], 'calibration'))
    assert float(last['odometer_lag_s']) == pytest.approx(0.2, abs=0.05)  # bags/README.md
    assert int(last['stop_stopped']) > 0
    # The GPS courses' bias std (the embedded gyro's bound, 140 deg/h, is above the prior's
    # 108 deg/h: nothing tightened).
    assert int(last['course_epochs']) > 300 and float(last['course_bias_deg_per_h']) > 30.0
    assert float(last['gyro_bias_std_deg_per_h_in_use']) == pytest.approx(108.0)
    # The embedded drive's odometer rounds whole km/h: an offset estimated, not used.
    assert last['odometer_offset_mps'].endswith(' cells)')
    assert float(last['odo_offset_mps_in_use']) == 0.0
    saved = json.loads(replay_run['calibration_path'].read_text())
    assert saved['odo_lag_s'] == pytest.approx(0.2, abs=0.05)
    assert saved['odo_offset_mps'] is None
    assert 'self-calibration saved to' in replay_run['node_output']


def test_replay_ends_with_a_clean_sigint(replay_run):
    assert replay_run['exit_code'] == 0
    assert 'SIGINT: shutting down' in replay_run['node_output']


# ---------------------------------------------------------------------------------------------
# Services, parameters, shutdown (no data)


def test_services_parameters_and_sigterm(ros, collect):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    node = ros.node()
    collector = collect({'/diagnostics': DiagnosticArray})
    collector.wait_for(lambda: collector.get('/diagnostics'), 60.0, 'the node to start')
    first = diagnostic_status(collector.get('/diagnostics')[0], 'navigation')
    assert first.level == first.WARN and 'no_imu_data_yet' in first.message

    response = collector.call_trigger('/riss_kfpci_node/reset')
    assert response.success
    response = collector.call_trigger('/riss_kfpci_node/save_pci_model')
    assert not response.success and 'pci_model_path' in response.message

    client = collector.node.create_client(SetParameters, '/riss_kfpci_node/set_parameters')
    assert client.wait_for_service(timeout_sec=10.0)

    def set_parameter(name, value):
        request = SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()])
        future = client.call_async(request)
        collector.wait_for(future.done, 10.0, f'set {name}')
        return future.result().results[0]

    rejected = {
        ('error_model', 'bogus'): "error_model: 'bogus' is not one of paper, closed_loop",
        ('gnss_timeout_s', 100.0): 'gnss_timeout_s',
        ('method', 'bogus'): "method: 'bogus' is not one of",
        ('imu_topic', '/other'): 'read-only',
        ('gnss_timeout_s', 'fast'): 'Wrong parameter type',
    }
    for (name, value), reason in rejected.items():
        result = set_parameter(name, value)
        assert not result.successful, (name, value)
        assert reason in result.reason, result.reason
    assert set_parameter('gnss_timeout_s', 2.5).successful
    assert set_parameter('diagnostics_period_s', 0.2).successful
    assert set_parameter('method', 'dr').successful
    collector.node.destroy_client(client)
    seen = len(collector.get('/diagnostics'))
    collector.wait_for(lambda: any(navigation(a)['method'] == 'dr'
                                   for a in collector.get('/diagnostics')[seen:]), 10.0,
                       'diagnostics after the change')
    assert 'the running filter takes them' in node.output()
    assert node.stop(signal.SIGTERM) == 0
    assert 'SIGTERM: shutting down' in node.output()


def test_a_parameter_change_in_an_outage_keeps_the_outputs_going(ros, collect, tmp_path):
    """
    Engine parameters changed while GPS is out: the running filter takes them.

    Before, the engine was re-created: 20 s without output in the middle of the outage while
    the diagnostics said OK. Now the outputs go on at every IMU sample, still in outage mode;
    imu_stamp_delay_s changed with them moves the gyro samples (and the solutions) back by it.
    """
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    drive = simulate_drive(60.0, seed=3, imu_hz=50.0)
    bag = write_drive_bag(tmp_path / 'drive', drive)
    node = ros.node(*DETERMINISTIC)
    collector = collect(OUTPUTS)
    wait_for_node(collector)
    play = ros.play(bag, '--topics', *INPUT_TOPICS, '--wait-for-subscribers', '1', '--rate', '2',
                    '--drop', '/gps/fix:20:30', '--drop', '/gps/vel:20:30')
    collector.wait_for(lambda: any(navigation(a)['mode'] == 'outage'
                                   for a in collector.get('/diagnostics')), 120.0, 'the outage')
    client = collector.node.create_client(SetParameters, '/riss_kfpci_node/set_parameters')
    assert client.wait_for_service(timeout_sec=10.0)
    future = client.call_async(SetParameters.Request(parameters=[
        Parameter('gyro_noise_radps', value=0.002).to_parameter_msg(),
        Parameter('gnss_gate_probability', value=0.999).to_parameter_msg(),
        Parameter('imu_stamp_delay_s', value=0.03).to_parameter_msg()]))
    collector.wait_for(future.done, 10.0, 'set_parameters')
    assert all(result.successful for result in future.result().results)
    changed_ns = header_stamp_ns(collector.get('/riss_kfpci/fix')[-1])
    assert play.wait(300.0) == 0, play.output()
    wait_until_quiet(collector, '/riss_kfpci/fix')
    stamps = np.array([header_stamp_ns(m) for m in collector.get('/riss_kfpci/fix')])
    assert np.max(np.diff(stamps[stamps > changed_ns - 5 * NS_PER_S])) <= 0.05 * NS_PER_S
    assert stamps.max() > changed_ns + 20 * NS_PER_S
    # the 50 Hz IMU's stamps, 30 ms earlier after the change: 10 ms off its 20 ms grid
    off_grid_ms = (stamps - stamps[0]) % 20_000_000 / 1e6
    assert np.all(off_grid_ms[stamps < changed_ns] == 0)
    assert np.all(off_grid_ms[stamps > changed_ns + NS_PER_S] == 10)
    assert 'the running filter takes them' in node.output()
    assert node.stop(signal.SIGINT) == 0


def test_params_file_sets_topics_and_values(ros, collect, tmp_path):
    from rclpy.qos import ReliabilityPolicy

    params = tmp_path / 'params.yaml'
    params.write_text(yaml.safe_dump({'riss_kfpci_node': {'ros__parameters': {
        'imu_topic': '/vehicle/imu', 'method': 'kfpci', 'diagnostics_period_s': 0.3,
        'gnss_timeout_s': 4.0}}}))
    node = ros.node('--params-file', str(params))
    collector = collect({'/diagnostics': DiagnosticArray})
    collector.wait_for(lambda: collector.get('/diagnostics'), 60.0, 'the node to start')
    values = navigation(collector.get('/diagnostics')[0])
    assert values['method'] == 'kfpci' and values['pci_state'] != 'disabled'
    subscribers = collector.node.get_subscriptions_info_by_topic('/vehicle/imu')
    assert [s.node_name for s in subscribers] == ['riss_kfpci_node']
    assert subscribers[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    assert not collector.node.get_subscriptions_info_by_topic('/imu/data')
    assert node.stop(signal.SIGTERM) == 0  # joins the PCI trainer thread


def test_bad_parameter_values_exit_with_the_reason(ros, tmp_path):
    cases = {'range': (100.0, 'gnss_timeout_s'),
             'type': (2, "'INTEGER', expecting type 'DOUBLE'")}
    nodes = {}
    for name, (value, _) in cases.items():
        params = tmp_path / f'{name}.yaml'
        params.write_text(yaml.safe_dump({'riss_kfpci_node': {'ros__parameters': {
            'gnss_timeout_s': value}}}))
        nodes[name] = ros.node('--params-file', str(params), name=name)
    for name, (_, reason) in cases.items():
        assert nodes[name].wait(60.0) == 2
        assert reason in nodes[name].output()
