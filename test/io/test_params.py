"""Tests of the yaml parameter loader (flat and ROS 2 forms)."""

import logging

import pytest

from riss_kfpci.core.config import ConfigError, EngineConfig, ErrorModelKind
from riss_kfpci.io.bags import TopicNames
from riss_kfpci.io.params import (
    input_msgtypes,
    input_topics,
    load_parameters,
    read_parameter_mapping,
)


def write(tmp_path, text: str):
    path = tmp_path / 'params.yaml'
    path.write_text(text)
    return path


def test_flat_mapping_sets_engine_fields(tmp_path):
    config = load_parameters(write(tmp_path, 'gyro_noise_radps: 0.002\n'
                                             'error_model: paper\n')).engine
    assert config.gyro_noise_radps == 0.002
    assert config.error_model is ErrorModelKind.PAPER
    assert config.speed_noise_mps == EngineConfig().speed_noise_mps


def test_ros_form_merges_wildcard_then_node_and_ignores_other_nodes(tmp_path):
    path = write(tmp_path, '\n'.join([
        'other_node:',
        '  ros__parameters: {gyro_noise_radps: 0.9}',
        '/ns/riss_kfpci_node:',
        '  ros__parameters:',
        '    gyro_noise_radps: 0.003',
        '    method: kfpci',
        '    use_sim_time: true',
        '/**:',
        '  ros__parameters: {gyro_noise_radps: 0.001, speed_noise_mps: 0.2}', '']))
    loaded = load_parameters(path)
    assert loaded.engine.gyro_noise_radps == 0.003  # the node's entry overrides the wildcard
    assert loaded.engine.speed_noise_mps == 0.2
    assert dict(loaded.node) == {'method': 'kfpci', 'use_sim_time': True}


def test_nested_ros_parameters_become_dotted_names(tmp_path):
    path = write(tmp_path, 'riss_kfpci_node:\n  ros__parameters:\n    topics: {imu: /a}\n')
    assert read_parameter_mapping(path) == {'topics.imu': '/a'}
    assert load_parameters(path).node == {}  # unknown: left out with a warning
    loaded = load_parameters(path, node_parameters={'topics.imu'})
    assert loaded.node == {'topics.imu': '/a'}


def test_unknown_keys_warn_naming_the_closest_known_key(tmp_path, caplog):
    """A typo is left out with a warning that names the key meant; the rest is used."""
    path = write(tmp_path, 'riss_kfpci_node:\n  ros__parameters:\n    gyro_nois_radps: 0.1\n'
                           '    imu_topci: /imu/data_raw\n    speed_noise_mps: 0.3\n'
                           '    zzz_qqq: 1\n')
    with caplog.at_level(logging.WARNING, logger='riss_kfpci'):
        loaded = load_parameters(path)
    assert loaded.engine == EngineConfig(speed_noise_mps=0.3) and loaded.node == {}
    lines = [r.getMessage() for r in caplog.records]
    assert any('gyro_nois_radps (ignored); did you mean gyro_noise_radps?' in line
               for line in lines)
    assert any('imu_topci (ignored); did you mean imu_topic?' in line for line in lines)
    assert any(line.endswith('unknown parameter zzz_qqq (ignored)') for line in lines)


def test_the_node_topics_and_types_are_the_tools_too(tmp_path):
    """Relative names resolve to the root namespace in a bag; types by their short names."""
    loaded = load_parameters(write(tmp_path, 'imu_topic: imu/data_raw\nspeed_topic: /odom\n'
                                             'speed_msg_type: Odometry\ngps_fix_topic: fix\n'))
    topics = input_topics(loaded.node)
    assert (topics.imu, topics.speed, topics.gps_fix, topics.gps_vel) == (
        '/imu/data_raw', '/odom', '/fix', '/gps/vel')
    assert input_msgtypes(loaded.node) == {'speed': 'nav_msgs/msg/Odometry'}
    assert input_topics({}) == TopicNames()
    with pytest.raises(ConfigError, match='gps_vel_msg_type'):
        input_msgtypes({'gps_vel_msg_type': 'Odometry'})


@pytest.mark.parametrize('text, message', [
    ('gyro_noise_radps: -1.0\n', 'gyro_noise_radps.*outside'),
    ('error_model: linear\n', 'error_model.*not one of'),
    ('- 1\n- 2\n', 'mapping at the top level'),
    ('a: [unclosed\n', 'not valid yaml'),
    ('some_node:\n  ros__parameters: {}\n', "no parameters for node 'riss_kfpci_node'"),
    ('riss_kfpci_node:\n  ros__parameters: {}\nspeed_noise_mps: 1.0\n', 'mixes'),
])
def test_bad_files_raise_config_error_naming_the_problem(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message):
        load_parameters(write(tmp_path, text))


def test_empty_file_and_missing_file(tmp_path):
    assert load_parameters(write(tmp_path, '')).engine == EngineConfig()
    with pytest.raises(ConfigError, match='cannot read'):
        load_parameters(tmp_path / 'missing.yaml')


@pytest.mark.parametrize('text, value', [('1e-3', 0.001), ('1E-3', 0.001), ('-2e+2', -200.0),
                                         ('5e-4', 0.0005), ('1.0e-3', 0.001), ('.5', 0.5)])
def test_floats_without_a_dot_are_read_as_the_node_reads_them(tmp_path, text, value):
    """The node's parser (rcl, strtod) takes 1e-3 as a double; YAML 1.1 would give a string."""
    path = write(tmp_path, f'riss_kfpci_node:\n  ros__parameters:\n    speed_noise_mps: {text}\n')
    assert read_parameter_mapping(path) == {'speed_noise_mps': value}
