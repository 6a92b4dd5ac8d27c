"""
The ament linters the ROS norm runs on every package (copyright has no wheel here).

flake8 runs in a process of its own: it forks a pool of checkers, and a fork of this
process, whose earlier tests started DDS threads, was seen to segfault in the child and
hang the run (after ``test_plant_water``).
"""

import pathlib
import subprocess
import sys

from ament_pep257.main import main as pep257_main
import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PATHS = ['subdive_ros', 'test', 'bench', 'launch', 'setup.py']


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    run = subprocess.run([sys.executable, '-m', 'ament_flake8.main', *PATHS], cwd=ROOT,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, f'code style errors / warnings:\n{run.stdout}{run.stderr}'


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    rc = pep257_main(argv=[str(ROOT / path) for path in PATHS])
    assert rc == 0, 'Found code style errors / warnings'
