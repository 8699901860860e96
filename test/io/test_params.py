"""Tests of the yaml parameter loader (flat and ROS 2 forms)."""

import pytest

from riss_kfpci.core.config import ConfigError, EngineConfig, ErrorModelKind
from riss_kfpci.io.params import load_parameters, read_parameter_mapping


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
    with pytest.raises(ConfigError, match='unknown parameter.*topics.imu'):
        load_parameters(path)
    loaded = load_parameters(path, node_parameters={'topics.imu'})
    assert loaded.node == {'topics.imu': '/a'}


@pytest.mark.parametrize('text, message', [
    ('gyro_nois_radps: 0.1\n', 'unknown parameter.*gyro_nois_radps'),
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
