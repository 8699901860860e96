"""The node takes the params file riss_kfpci_calibrate writes (--ros-args --params-file)."""

import signal

from nav_msgs.msg import Odometry
import pytest
from sensor_msgs.msg import NavSatFix

from riss_kfpci.cli import calibrate
from riss_kfpci.io.simulator import simulate_drive, write_drive_bag
from test_node import INPUT_TOPICS, wait_for_node, wait_until_quiet

pytestmark = pytest.mark.ros


def test_node_runs_with_the_calibrated_params_file(ros, collect, tmp_path):
    bag, params = tmp_path / 'bag', tmp_path / 'calibrated.yaml'
    write_drive_bag(bag, simulate_drive(seed=8, duration_s=150.0))  # a 30 s stop, then driving
    assert calibrate.main([str(bag), '--output', str(params), '-q']) == 0
    node = ros.node('--params-file', str(params), '-p', 'input_reliability:=reliable')
    collector = collect({'/riss_kfpci/fix': NavSatFix, '/riss_kfpci/odometry': Odometry})
    wait_for_node(collector)
    play = ros.play(bag, '--topics', *INPUT_TOPICS, '--wait-for-subscribers', '1',
                    '--start-delay', '0.5', '--rate', '5')
    assert play.wait(300.0) == 0, play.output()
    wait_until_quiet(collector, '/riss_kfpci/fix')
    assert len(collector.get('/riss_kfpci/fix')) > 100
    assert node.stop(signal.SIGINT) == 0
    output = node.output()
    assert 'unknown parameter' not in output and '[ERROR]' not in output, output
