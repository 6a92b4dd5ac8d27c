"""
``launch/subdive.launch.py`` names only what the package has: read with ``ast``.

``ros2 launch`` is not part of the PyPI wheels, so the file cannot run here; instead its
package, executables and parameter files are checked against ``package.xml``, the
``console_scripts`` of ``setup.py`` and ``config/``, and ``setup.py`` must install it.
"""

import ast
from pathlib import Path
import xml.etree.ElementTree as ElementTree

import pytest

REPO = Path(__file__).resolve().parents[1]
LAUNCH_FILE = REPO / 'launch' / 'subdive.launch.py'


def constants(path):
    """Return the module-level ``NAME = literal`` assignments of ``path``."""
    values = {}
    for node in ast.parse(path.read_text(encoding='utf-8')).body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1:
            target = node.targets[0]
            if isinstance(target, ast.Name):
                try:
                    values[target.id] = ast.literal_eval(node.value)
                except ValueError:
                    pass
    return values


def setup_call():
    """Return the keyword arguments of the ``setup(...)`` call of ``setup.py``, as nodes."""
    for node in ast.walk(ast.parse((REPO / 'setup.py').read_text(encoding='utf-8'))):
        if isinstance(node, ast.Call) and getattr(node.func, 'id', None) == 'setup':
            return {keyword.arg: keyword.value for keyword in node.keywords}
    raise AssertionError('setup.py has no setup() call')


def executables():
    """Return the names of the ``console_scripts`` of ``setup.py``."""
    entry_points = ast.literal_eval(setup_call()['entry_points'])
    return {line.split('=')[0].strip() for line in entry_points['console_scripts']}


def node_calls(path):
    """Return the keyword names of each ``Node(...)`` call in ``path``."""
    return [{keyword.arg for keyword in node.keywords}
            for node in ast.walk(ast.parse(path.read_text(encoding='utf-8')))
            if isinstance(node, ast.Call) and getattr(node.func, 'id', None) == 'Node']


@pytest.fixture(scope='module')
def launch():
    """Return the constants of the launch file."""
    return constants(LAUNCH_FILE)


def test_the_package_is_this_one(launch):
    name = ElementTree.parse(REPO / 'package.xml').getroot().findtext('name')
    assert launch['PACKAGE'] == name


def test_every_node_is_an_executable_of_setup_py(launch):
    assert set(launch['NODES']) == {'planner', 'controller', 'plant', 'recorder'}
    assert set(launch['NODES']) <= executables()


def test_every_parameter_file_is_in_config(launch):
    for key in ('PARAMETER_FILE', 'PROFILE_FILE'):
        assert (REPO / 'config' / launch[key]).is_file(), launch[key]


def test_each_node_names_its_package_executable_and_parameters():
    calls = node_calls(LAUNCH_FILE)
    assert calls, 'no Node(...) in the launch file'
    for keywords in calls:
        assert {'package', 'executable', 'parameters'} <= keywords


def test_setup_py_installs_the_launch_file():
    installed = [ast.unparse(entry) for entry in setup_call()['data_files'].elts]
    assert "('share/' + package_name + '/launch', glob('launch/*.launch.py'))" in installed
    assert LAUNCH_FILE.match('launch/*.launch.py')
