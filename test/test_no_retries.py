"""
The project never retries a test: a retry that hides a failure is a defect.

These checks read the project's own configuration (the Makefile, pytest.ini, setup.cfg,
setup.py, requirements.txt and every test file), not the environment: a ROS install has
``pytest-rerunfailures`` (colcon-core requires it, for ``colcon test
--retest-until-pass``), and it retries nothing unless asked. They hold under ``make test``
and ``colcon test`` alike.
"""

from pathlib import Path
import re

import pytest

PACKAGE = Path(__file__).resolve().parent.parent
CONFIGURATION = ('Makefile', 'pytest.ini', 'setup.cfg', 'setup.py', 'requirements.txt',
                 'tox.ini', 'pyproject.toml')
RETRY_OPTIONS = re.compile(r'--reruns\b|--only-rerun\b|--rerun-except\b|--force-flaky\b'
                           r'|--max-runs\b|--retries\b'
                           r'|-p\s*(pytest_)?(rerunfailures|flaky|retry)\b'
                           r'|\breruns\s*=|\bretries\s*=')
"""Options and keywords of pytest-rerunfailures, flaky and pytest-retry."""
FLAKY_MARKER = re.compile(r'\bmark\.flaky\b|@flaky\b|^\s*flaky\s*:', re.MULTILINE)
RETRY_PACKAGES = ('pytest-rerunfailures', 'pytest_rerunfailures', 'flaky', 'pytest-retry',
                  'pytest_retry')


def project_files():
    """Return the configuration files present and every test file but this one."""
    files = [PACKAGE / name for name in CONFIGURATION if (PACKAGE / name).is_file()]
    files += [path for path in sorted((PACKAGE / 'test').glob('*.py'))
              if path != Path(__file__).resolve()]
    return files


def test_the_project_files_are_found():
    names = {path.name for path in project_files()}
    assert {'Makefile', 'pytest.ini', 'requirements.txt', 'conftest.py'} <= names
    assert len(names) > 20, names


@pytest.mark.parametrize('pattern', [RETRY_OPTIONS, FLAKY_MARKER], ids=['option', 'marker'])
def test_no_file_asks_for_a_retry(pattern):
    found = [f'{path.relative_to(PACKAGE)}:{text.count(chr(10), 0, match.start()) + 1}: '
             f'{match.group(0)!r}'
             for path in project_files()
             for text in [path.read_text(encoding='utf-8')]
             for match in pattern.finditer(text)]
    assert not found, found


def test_no_retry_plugin_is_required():
    lines = (PACKAGE / 'requirements.txt').read_text(encoding='utf-8').splitlines()
    names = {re.split(r'[\s\[<>=!~;]', line.strip(), maxsplit=1)[0].lower()
             for line in lines if line.strip() and not line.lstrip().startswith('#')}
    assert not names & set(RETRY_PACKAGES), names & set(RETRY_PACKAGES)
    setup = (PACKAGE / 'setup.py').read_text(encoding='utf-8')
    assert not any(package in setup for package in RETRY_PACKAGES)


def test_this_run_retries_nothing(pytestconfig):
    assert not pytestconfig.getoption('reruns', None)
    assert not pytestconfig.getoption('force_flaky', False)
    assert not pytestconfig.getoption('retries', None)
