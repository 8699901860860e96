"""Tests of the engine configuration: validation, enums, replace, parameter descriptions."""

import dataclasses
import enum
import math

import pytest

from riss_kfpci.core.config import ConfigError, EngineConfig, ErrorModelKind, Method


def test_defaults_are_within_their_ranges():
    config = EngineConfig()
    for f in dataclasses.fields(EngineConfig):
        value = getattr(config, f.name)
        if isinstance(value, enum.Enum):
            assert f.metadata['range'] == (None, None), f.name
            continue
        if f.metadata['unset_nan'] and math.isnan(value):
            continue  # not set
        low, high = f.metadata['range']
        assert low is None or value >= low, f.name
        assert high is None or value <= high, f.name
        assert math.isfinite(value), f.name
    assert config.error_model is ErrorModelKind.CLOSED_LOOP


def test_from_mapping_round_trip():
    config = EngineConfig()
    mapping = config.to_mapping()
    assert mapping['error_model'] == 'closed_loop'
    assert EngineConfig.from_mapping(mapping) == config
    assert EngineConfig.from_mapping({}) == config


def test_from_mapping_rejects_unknown_keys_by_name():
    with pytest.raises(ConfigError, match='gyro_nosie_radps') as info:
        EngineConfig.from_mapping({'gyro_nosie_radps': 0.1, 'gnss_timeout_s': 2.0})
    assert 'gnss_timeout_s' in str(info.value)  # the known keys are listed
    with pytest.raises(ConfigError, match='a_key, b_key'):
        EngineConfig.from_mapping({'b_key': 1, 'a_key': 2})


@pytest.mark.parametrize('key, value', [
    ('gnss_timeout_s', 0.0),         # below 0.1
    ('gnss_timeout_s', 61.0),        # above 60
    ('gnss_gate_probability', 1.0),  # above 0.999999999
    ('gyro_noise_radps', -1e-3),
    ('odo_lag_s', -3.0),
    ('max_speed_mps', 1000.0),
])
def test_from_mapping_rejects_out_of_range_values_by_name(key, value):
    with pytest.raises(ConfigError, match=key) as info:
        EngineConfig.from_mapping({key: value})
    assert 'outside' in str(info.value)


@pytest.mark.parametrize('value', [math.nan, math.inf, -math.inf])
def test_from_mapping_rejects_non_finite_values(value):
    with pytest.raises(ConfigError, match='gnss_timeout_s: must be finite'):
        EngineConfig.from_mapping({'gnss_timeout_s': value})


@pytest.mark.parametrize('value', ['2.0', None, True, [1.0]])
def test_from_mapping_rejects_non_numbers(value):
    with pytest.raises(ConfigError, match='speed_timeout_s: expected a number'):
        EngineConfig.from_mapping({'speed_timeout_s': value})


def test_range_bounds_are_inclusive():
    config = EngineConfig.from_mapping({'gnss_timeout_s': 0.1, 'odo_lag_s': 2.0})
    assert config.gnss_timeout_s == 0.1 and config.odo_lag_s == 2.0


def test_integers_are_accepted_as_numbers():
    config = EngineConfig.from_mapping({'gnss_timeout_s': 2, 'gnss_reanchor_count': 5})
    assert config.gnss_timeout_s == 2.0 and isinstance(config.gnss_timeout_s, float)
    assert config.gnss_reanchor_count == 5 and isinstance(config.gnss_reanchor_count, int)


COUNTS = ('gnss_reanchor_count', 'pci_memory_length', 'pci_polynomial_degree',
          'pci_max_cascades', 'pci_seed')


@pytest.mark.parametrize('key', COUNTS)
def test_counts_are_integers(key):
    assert isinstance(getattr(EngineConfig(), key), int)
    with pytest.raises(ConfigError, match=f'{key}: expected an integer, got 8.7'):
        EngineConfig.from_mapping({key: 8.7})
    with pytest.raises(ConfigError, match=f'{key}: expected an integer'):
        EngineConfig.from_mapping({key: 8.0})


def test_direct_construction_is_validated():
    with pytest.raises(ConfigError, match='gnss_timeout_s: -1.0 outside'):
        EngineConfig(gnss_timeout_s=-1.0)
    with pytest.raises(ConfigError, match="error_model: 'kalman' is not one of"):
        EngineConfig(error_model='kalman')
    assert EngineConfig(error_model='paper').error_model is ErrorModelKind.PAPER


def test_enums_from_strings():
    config = EngineConfig.from_mapping({'error_model': 'paper'})
    assert config.error_model is ErrorModelKind.PAPER
    config = EngineConfig.from_mapping({'error_model': ErrorModelKind.CLOSED_LOOP})
    assert config.error_model is ErrorModelKind.CLOSED_LOOP
    with pytest.raises(ConfigError, match="error_model: 'kalman' is not one of paper, "
                                          'closed_loop'):
        EngineConfig.from_mapping({'error_model': 'kalman'})
    assert Method('kf') is Method.KF and Method('dr') is Method.DR
    assert Method('kfpci') is Method.KFPCI
    assert ErrorModelKind('closed_loop') is ErrorModelKind.CLOSED_LOOP


def test_replace_validates_and_keeps_the_rest():
    config = EngineConfig()
    changed = config.replace(gnss_timeout_s=3.0, error_model='paper')
    assert changed.gnss_timeout_s == 3.0
    assert changed.error_model is ErrorModelKind.PAPER
    assert changed.speed_timeout_s == config.speed_timeout_s
    assert config.gnss_timeout_s == 1.5  # the original is untouched
    with pytest.raises(ConfigError, match='gnss_timeout_s'):
        config.replace(gnss_timeout_s=-1.0)
    with pytest.raises(ConfigError, match='no_such_parameter'):
        config.replace(no_such_parameter=1.0)


def test_config_is_frozen_and_hashable():
    config = EngineConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.gnss_timeout_s = 2.0
    assert hash(config) == hash(EngineConfig())
