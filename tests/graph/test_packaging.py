"""Packaging checks on the built colcon workspace (ros2_ws/install) and the ftc_core pip package.

Run after scripts/setup.sh (scripts/test.sh does that). No ROS graph is started.
"""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
INSTALL = ROOT / 'ros2_ws' / 'install'
VENV_PYTHON = ROOT / '.venv' / 'bin' / 'python'

# package -> console-script executables it declares
EXECUTABLES = {
    'ftc_common': [],
    'ftc_plant_sim': ['plant_sim_node'],
    'ftc_observer': ['observer_node'],
    'ftc_diagnoser': ['diagnoser_node'],
    'ftc_controller': ['controller_node'],
    'ftc_bag': ['recorder_node'],
}
EXE_PARAMS = [(pkg, exe) for pkg, exes in EXECUTABLES.items() for exe in exes]


@pytest.fixture(scope='module', autouse=True)
def _workspace_built():
    if not (INSTALL / 'setup.bash').is_file():
        pytest.fail(f'{INSTALL} is not built: run scripts/setup.sh first')


@pytest.mark.parametrize('pkg', EXECUTABLES)
def test_ament_index_marker(pkg):
    marker = INSTALL / pkg / 'share' / 'ament_index' / 'resource_index' / 'packages' / pkg
    assert marker.is_file(), f'missing ament index marker {marker}'


@pytest.mark.parametrize('pkg', EXECUTABLES)
def test_package_xml_installed(pkg):
    xml = INSTALL / pkg / 'share' / pkg / 'package.xml'
    assert xml.is_file(), f'missing {xml}'
    assert f'<name>{pkg}</name>' in xml.read_text()


@pytest.mark.parametrize('pkg,exe', EXE_PARAMS)
def test_executable_installed(pkg, exe):
    path = INSTALL / pkg / 'lib' / pkg / exe
    assert path.is_file(), f'missing executable {path}'
    assert os.access(path, os.X_OK), f'{path} is not executable'
    first = path.read_text().splitlines()[0]
    assert first.startswith('#!'), f'{path} has no shebang'
    interpreter = first[2:].split()[0]
    assert os.access(interpreter, os.X_OK), f'{path}: shebang interpreter {interpreter} missing'


def test_config_presets_installed():
    presets = sorted(p.name for p in (ROOT / 'config').glob('*.yaml'))
    installed = INSTALL / 'ftc_common' / 'share' / 'ftc_common' / 'config'
    missing = [name for name in presets if not (installed / name).is_file()]
    assert not missing, f'config presets not installed into {installed}: {missing}'


def test_ftc_core_not_built_by_colcon():
    # src/ftc_core is a pip package; its COLCON_IGNORE keeps it out of the workspace
    assert not (INSTALL / 'ftc_core').exists()


def test_ftc_core_imports_without_rclpy(tmp_path):
    python = str(VENV_PYTHON) if VENV_PYTHON.is_file() else sys.executable
    proc = subprocess.run(
        [python, '-c', "import sys, ftc_core; assert 'rclpy' not in sys.modules, 'ftc_core imported rclpy'"],
        cwd=tmp_path, capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
