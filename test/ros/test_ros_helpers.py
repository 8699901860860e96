"""The DDS tests' own plumbing: which ROS domain their processes use."""

from ros_helpers import ros_environment, unique_domain_id


def test_domain_id_honours_the_environment(monkeypatch):
    monkeypatch.setenv('ROS_DOMAIN_ID', '42')
    assert unique_domain_id() == 42
    assert ros_environment(unique_domain_id())['ROS_DOMAIN_ID'] == '42'


def test_domain_ids_differ_between_tests_when_unset(monkeypatch):
    monkeypatch.delenv('ROS_DOMAIN_ID', raising=False)
    first, second = unique_domain_id(), unique_domain_id()
    assert first != second
    assert 1 <= first <= 100 and 1 <= second <= 100
