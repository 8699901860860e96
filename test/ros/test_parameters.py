"""The node's parameters without DDS: --help, the default parameter file, --dump-params."""

import math
from pathlib import Path
import subprocess
import sys

import pytest

from riss_kfpci.core.config import EngineConfig
from riss_kfpci.io.params import load_parameters, read_parameter_mapping
from riss_kfpci.ros import node, parameters
from ros_helpers import PROJECT_ROOT

PARAMS_FILE = Path(parameters.__file__).resolve().parents[1] / 'params.yaml'
REGENERATE = 'out of date: riss_kfpci_node --dump-params > riss_kfpci/params.yaml'


def test_help_lists_topics_services_and_parameters(capsys):
    with pytest.raises(SystemExit) as exit_info:
        node.main(['--help'])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for text in (' imu/data', ' vehicle/speed', ' gps/fix', ' gps/vel', ' riss_kfpci/odometry',
                 ' riss_kfpci/fix', '/diagnostics', '/tf', '~/reset', '~/save_pci_model',
                 '~/load_pci_model', '--params-file', 'speed_msg_type', 'datum_lat_deg'):
        assert text in out
    for spec in parameters.all_parameters():
        assert spec.name in out


def test_params_yaml_holds_every_default():
    values = read_parameter_mapping(PARAMS_FILE, 'riss_kfpci_node')
    expected = {spec.name: spec.default for spec in parameters.all_parameters()}
    assert set(values) == set(expected), REGENERATE
    for name, default in expected.items():
        if isinstance(default, float) and math.isnan(default):
            assert math.isnan(values[name]), (name, REGENERATE)
        else:
            assert values[name] == default, (name, REGENERATE)
    assert EngineConfig.from_mapping(
        {k: v for k, v in values.items() if k in EngineConfig.__dataclass_fields__}
    ) == EngineConfig()


def test_params_yaml_serves_the_offline_tools():
    # riss_kfpci_replay/evaluate --params take the node's file (io.params.load_parameters).
    loaded = load_parameters(PARAMS_FILE)
    assert loaded.engine == EngineConfig()
    assert loaded.node['method'] == 'kf'


def test_dump_params_reproduces_the_file(capsys):
    assert node.main(['--dump-params']) == 0
    assert capsys.readouterr().out == PARAMS_FILE.read_text(), REGENERATE


def test_default_params_file_with_and_without_the_ament_index(monkeypatch, tmp_path):
    monkeypatch.delenv('AMENT_PREFIX_PATH', raising=False)
    assert parameters.default_params_file() == PARAMS_FILE
    share = tmp_path / 'share'
    (share / 'ament_index' / 'resource_index' / 'packages').mkdir(parents=True)
    (share / 'ament_index' / 'resource_index' / 'packages' / 'riss_kfpci').touch()
    (share / 'riss_kfpci').mkdir()
    (share / 'riss_kfpci' / 'params.yaml').write_text(PARAMS_FILE.read_text())
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path))
    assert parameters.default_params_file() == share / 'riss_kfpci' / 'params.yaml'


def test_help_does_not_load_the_engine():
    """--help answers before the engine and scipy (seconds to load) are imported."""
    script = ('import sys\n'
              'from riss_kfpci.ros import node\n'
              'try:\n'
              '    node.main(["--help"])\n'
              'except SystemExit:\n'
              '    pass\n'
              'print([m for m in ("scipy", "riss_kfpci.core.engine") if m in sys.modules])\n')
    result = subprocess.run([sys.executable, '-c', script], cwd=PROJECT_ROOT, capture_output=True,
                            text=True, timeout=60, check=True)
    assert result.stdout.splitlines()[-1] == '[]'


def test_frames_must_be_named_and_differ():
    specs = {spec.name: spec for spec in parameters.all_parameters()}
    assert 'must not be empty' in specs['frame_id'].check('')
    assert 'must not be empty' in specs['child_frame_id'].check('')
    assert specs['odom_frame_id'].check('') is None  # unset: map -> base_link
    assert parameters.check_frames({'frame_id': 'map', 'child_frame_id': 'base_link',
                                    'odom_frame_id': ''}) is None
    for frames in ({'frame_id': 'base_link', 'child_frame_id': 'base_link'},
                   {'frame_id': 'map', 'child_frame_id': 'base_link',
                    'odom_frame_id': 'map'}):
        assert 'must differ' in parameters.check_frames(frames)


def test_unknown_keys_of_the_default_file_warn_with_the_closest(tmp_path, caplog):
    path = tmp_path / 'p.yaml'
    path.write_text('riss_kfpci_node:\n  ros__parameters:\n    speed_msg_typ: Odometry\n'
                    '    method: dr\n')
    with caplog.at_level('WARNING', logger='riss_kfpci'):
        assert parameters.load_defaults(path) == {'method': 'dr'}
    assert 'did you mean speed_msg_type?' in caplog.text
