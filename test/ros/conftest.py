"""Fixtures of the DDS tests: a ROS domain per test, its processes, an output collector."""

import pytest

from ros_helpers import Collector, Processes, unique_domain_id


@pytest.fixture
def ros(tmp_path):
    """Start the processes of one test on a ROS domain of its own; stop them at the end."""
    log_dir = tmp_path / 'logs'
    log_dir.mkdir()
    processes = Processes(unique_domain_id(), log_dir)
    yield processes
    processes.stop_all()


@pytest.fixture
def collect(ros):
    """Make Collectors on the test's domain, given {topic: msg_class}; close them at the end."""
    made = []

    def make(topics):
        collector = Collector(ros.domain_id, topics)
        made.append(collector)
        return collector
    yield make
    for collector in made:
        collector.close()
