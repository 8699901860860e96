"""Packaging: entry points, data files and package.xml against the code; a real colcon build."""

import ast
import importlib.util
import os
from pathlib import Path
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / 'riss_kfpci'
SCRIPTS = ('riss_kfpci_replay', 'riss_kfpci_evaluate', 'riss_kfpci_import_navinst',
           'riss_kfpci_simulate', 'riss_kfpci_node', 'riss_kfpci_play', 'riss_kfpci_record',
           'riss_kfpci_calibrate')
# Python distributions and the rosdep keys that provide them.
PYTHON_KEYS = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy',
               'matplotlib': 'python3-matplotlib', 'yaml': 'python3-yaml',
               'rosbags': 'python3-rosbags-pip', 'zstandard': 'python3-zstandard'}
STDLIB = set(sys.stdlib_module_names)


def console_scripts() -> dict[str, str]:
    text = (ROOT / 'setup.py').read_text()
    return dict(re.findall(r"f?'(riss_kfpci_\w+) = \{PACKAGE\}\.([\w.]+:\w+)'", text))


def imported_top_level_modules() -> set[str]:
    names = set()
    for path in PACKAGE.rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(alias.name.split('.')[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split('.')[0])
    return names - STDLIB - {'riss_kfpci'}


def exec_depends() -> set[str]:
    tree = ElementTree.parse(ROOT / 'package.xml')
    return {element.text for element in tree.getroot().iter('exec_depend')}


def test_every_console_script_points_at_a_main_function():
    scripts = console_scripts()
    assert set(scripts) == set(SCRIPTS)
    for target in scripts.values():
        module, function = target.split(':')
        source = (PACKAGE / Path(*module.split('.'))).with_suffix('.py')
        tree = ast.parse(source.read_text())
        assert any(isinstance(n, ast.FunctionDef) and n.name == function for n in tree.body)


def test_package_xml_declares_every_imported_package():
    depends = exec_depends()
    for module in imported_top_level_modules():
        assert PYTHON_KEYS.get(module, module) in depends, f'{module} missing from package.xml'


def test_package_xml_declares_nothing_unused():
    used = {PYTHON_KEYS.get(m, m) for m in imported_top_level_modules()}
    # Run-time only: message packages loaded by name, and the default-rosbag typestore.
    runtime_only = {'sensor_msgs', 'nav_msgs', 'geometry_msgs', 'std_msgs', 'std_srvs',
                    'diagnostic_msgs', 'rosgraph_msgs', 'builtin_interfaces'}
    runtime_only |= launch_file_imports()  # the launch file is installed, not a module
    assert exec_depends() - used <= runtime_only


def launch_file_imports() -> set[str]:
    tree = ast.parse((ROOT / 'launch' / 'riss_kfpci.launch.py').read_text())
    return {node.module.split('.')[0] for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module}


def test_the_launch_file_starts_the_node_with_the_typical_stack_parameters():
    """Parsed (no launch on the pip route; the next test runs it where launch_ros exists)."""
    text = (ROOT / 'launch' / 'riss_kfpci.launch.py').read_text()
    tree = ast.parse(text)
    assert any(isinstance(n, ast.FunctionDef) and n.name == 'generate_launch_description'
               for n in tree.body)
    assert "executable='riss_kfpci_node'" in text and "'typical_stack.yaml'" in text
    assert launch_file_imports() <= exec_depends()
    assert "glob('launch/*.launch.py')" in (ROOT / 'setup.py').read_text()
    typical = PACKAGE / 'params' / 'typical_stack.yaml'
    from riss_kfpci.io.params import load_parameters
    loaded = load_parameters(typical)  # every key known: a typo would only warn
    assert set(loaded.node) <= set(load_parameters(PACKAGE / 'params.yaml').node)
    assert loaded.node['speed_msg_type'] == 'Odometry' and loaded.node['publish_tf'] is True


@pytest.mark.skipif(importlib.util.find_spec('launch_ros') is None,
                    reason='launch_ros is not installed (the PyPI wheels have none)')
def test_the_launch_file_builds_its_description():
    spec = importlib.util.spec_from_file_location('launch_file', ROOT / 'launch' /
                                                  'riss_kfpci.launch.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.generate_launch_description().entities


def test_installed_data_files_exist():
    assert (PACKAGE / 'params.yaml').is_file()
    assert list((PACKAGE / 'params').glob('*.yaml'))
    assert (ROOT / 'resource' / 'riss_kfpci').is_file()
    assert (ROOT / 'bags' / 'sim_urban' / 'metadata.yaml').is_file()
    setup = (ROOT / 'setup.py').read_text()
    assert "'params/*.yaml'" in setup and "glob('bags/sim_urban/*')" in setup


@pytest.mark.slow
@pytest.mark.skipif(shutil.which('colcon', path=str(Path(sys.executable).parent)) is None
                    and not os.environ.get('CI'), reason='colcon is not installed')
def test_colcon_build_installs_runnable_executables(tmp_path):
    """Colcon build in a fresh workspace; the executables ros2 run starts work with it sourced."""
    source = tmp_path / 'ws' / 'src' / 'riss_kfpci'
    files = subprocess.run(['git', 'ls-files'], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
    for name in files:
        (source / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, source / name)
    env = dict(os.environ, PATH=f'{Path(sys.executable).parent}:{os.environ["PATH"]}')
    build = subprocess.run(['colcon', 'build', '--packages-select', 'riss_kfpci'],
                           cwd=tmp_path / 'ws', env=env, capture_output=True, text=True,
                           timeout=600)
    assert build.returncode == 0, build.stdout + build.stderr
    lib = tmp_path / 'ws' / 'install' / 'riss_kfpci' / 'lib' / 'riss_kfpci'
    assert {p.name for p in lib.iterdir()} >= set(SCRIPTS)
    share = tmp_path / 'ws' / 'install' / 'riss_kfpci' / 'share' / 'riss_kfpci'
    assert (share / 'params.yaml').is_file() and (share / 'package.xml').is_file()
    assert (share / 'params' / 'typical_stack.yaml').is_file()
    assert (share / 'launch' / 'riss_kfpci.launch.py').is_file()
    out_bag = tmp_path / 'out'
    script = (f'source install/setup.bash && {lib}/riss_kfpci_replay --help >/dev/null && '
              f'{lib}/riss_kfpci_node --help >/dev/null && '
              f'{lib}/riss_kfpci_replay {share}/bags/sim_urban --output {out_bag} '
              f'--outage 300:60 -q')
    run = subprocess.run(['bash', '-c', script], cwd=tmp_path / 'ws', env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    assert (out_bag / 'metadata.yaml').is_file()
