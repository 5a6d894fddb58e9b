"""`colcon build` of the ament_python package puts executables where `ros2 run` looks."""

from pathlib import Path
import shutil
import subprocess
import sys

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_colcon_build_installs_the_package(tmp_path):
    colcon = Path(sys.executable).with_name('colcon')
    if not colcon.exists():
        pytest.skip('colcon is not installed in this environment')
    source = tmp_path / 'src' / 'nco2_ros'
    shutil.copytree(REPO, source, ignore=shutil.ignore_patterns(
        '.venv', '.git', 'build', 'install', 'log', 'out', '*.egg-info', '__pycache__'))
    completed = subprocess.run(
        [str(colcon), 'build', '--base-paths', 'src'], cwd=tmp_path, capture_output=True,
        text=True, timeout=300,
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
    prefix = tmp_path / 'install' / 'nco2_ros'
    for executable in ('nco2-solve', 'nco2-train', 'planner'):
        assert (prefix / 'lib' / 'nco2_ros' / executable).is_file(), executable
    assert (prefix / 'share' / 'nco2_ros' / 'package.xml').is_file()
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'nco2_ros').exists()
    assert (prefix / 'share' / 'nco2_ros' / 'config' / 'planner.yaml').is_file()
    assert (prefix / 'share' / 'nco2_ros' / 'launch' / 'planner.launch.py').is_file()
    package = next(prefix.glob('lib/python3*/site-packages/nco2_ros'))
    for weights in ('nco2_pop.pt', 'nco2_fields.pt'):  # shipped weights are package data
        assert (package / 'weights' / weights).is_file()
    assert len(list((package / 'data').glob('*.npz'))) == 4
