"""The ament linters the ROS norm runs on every package (copyright has no wheel here)."""

from ament_flake8.main import main_with_errors
from ament_pep257.main import main as pep257_main
import pytest

PATHS = ['subdive_ros', 'test', 'bench', 'setup.py']


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    rc, errors = main_with_errors(argv=PATHS)
    assert rc == 0, f'Found {len(errors)} code style errors / warnings:\n' + '\n'.join(errors)


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    rc = pep257_main(argv=PATHS)
    assert rc == 0, 'Found code style errors / warnings'
