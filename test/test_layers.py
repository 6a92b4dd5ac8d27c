"""The package's layers, read from the source: imports only go down, and rclpy stays up."""

import ast
import importlib
from pathlib import Path
import subprocess
import sys

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / 'subdive_ros'
LAYERS = ('core', 'control', 'bag', 'runtime', 'nodes', 'studies', 'mission', 'cli')
MAY_IMPORT = {
    'core': set(),
    'control': {'core'},
    'bag': {'core'},
    'runtime': set(),
    'nodes': {'core', 'control', 'bag', 'runtime'},
    'studies': {'core', 'control'},
    'mission': {'core', 'bag', 'runtime', 'nodes', 'studies'},
    'cli': {'core', 'control', 'bag', 'studies', 'mission'},
}
"""Which other layers each layer may import (its own always). ``runtime`` is rclpy's
alone: the one layer that may use rclpy below its public API."""
NO_RCLPY = ('core', 'control', 'studies')
NO_MATPLOTLIB = ('core', 'control', 'bag', 'runtime', 'nodes')
PRIVATE_RCLPY = ('rclpy.impl', '_wait_for_ready_callbacks', '_make_handler', '_tasks',
                 '_service_change_state', 'librcl')
"""What reaches into rclpy below its public API: found only in ``runtime``."""
ROS_MODULES = {'rclpy', 'std_msgs', 'sensor_msgs', 'diagnostic_msgs', 'trajectory_msgs',
               'nav_msgs', 'geometry_msgs', 'std_srvs'}


def imports_of(path):
    """Return ``(subdive_ros layers, top-level third-party modules)`` that a file imports."""
    layer = path.parent.name
    layers, modules = set(), set()
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
        if isinstance(node, ast.Import):
            modules.update(alias.name.split('.')[0] for alias in node.names)
            layers.update(alias.name.split('.')[1] for alias in node.names
                          if alias.name.startswith('subdive_ros.'))
        elif isinstance(node, ast.ImportFrom):
            if node.level == 1:
                continue
            if node.level == 2:  # from ..layer import x, or from .. import layer (or root names)
                target = (node.module or '').split('.')[0]
                layers.update([target] if target else
                              [a.name for a in node.names if a.name in LAYERS])
            elif (node.module or '').startswith('subdive_ros'):
                parts = node.module.split('.')
                layers.update(parts[1:2] or [a.name for a in node.names])
            else:
                modules.add((node.module or '').split('.')[0])
    layers.discard(layer)
    return layers, modules


def modules_of(layer):
    return sorted((PACKAGE / layer).glob('*.py'))


def test_every_module_is_in_a_layer():
    assert [p.name for p in PACKAGE.glob('*.py')] == ['__init__.py']
    assert sorted(p.name for p in PACKAGE.iterdir() if p.is_dir()
                  and p.name != '__pycache__') == sorted(LAYERS)
    for layer in LAYERS:
        assert (PACKAGE / layer / '__init__.py').is_file()


@pytest.mark.parametrize('layer', LAYERS)
def test_imports_only_go_down(layer):
    for path in modules_of(layer):
        layers, _ = imports_of(path)
        assert layers <= MAY_IMPORT[layer], f'{path.name} imports {layers - MAY_IMPORT[layer]}'


@pytest.mark.parametrize('layer', NO_RCLPY)
def test_no_rclpy_below_the_nodes(layer):
    for path in modules_of(layer):
        _, modules = imports_of(path)
        assert not modules & (ROS_MODULES | {'rosbags'}), path.name


@pytest.mark.parametrize('layer', [layer for layer in LAYERS if layer != 'runtime'])
def test_rclpy_internals_only_in_the_runtime(layer):
    for path in modules_of(layer):
        text = path.read_text(encoding='utf-8')
        assert not [name for name in PRIVATE_RCLPY if name in text], path.name


def test_bags_without_rclpy():
    for path in modules_of('bag'):
        _, modules = imports_of(path)
        assert not modules & ROS_MODULES, path.name


@pytest.mark.parametrize('layer', NO_MATPLOTLIB)
def test_no_matplotlib_where_nothing_plots(layer):
    for path in modules_of(layer):
        _, modules = imports_of(path)
        assert 'matplotlib' not in modules, path.name


def test_the_checker_sees_a_violation(tmp_path):
    bad = tmp_path / 'core' / 'bad.py'
    bad.parent.mkdir()
    bad.write_text('import rclpy\nfrom ..nodes.interfaces import PLAN_TOPIC\n'
                   'from .. import __version__, mission\n', encoding='utf-8')
    assert imports_of(bad) == ({'nodes', 'mission'}, {'rclpy'})


@pytest.mark.parametrize('layer', ('core', 'control'))
def test_a_layer_exports_every_name_of_its_api_on_first_use(layer):
    package = importlib.import_module(f'subdive_ros.{layer}')
    assert package.__all__ and dir(package) == package.__all__
    for name in package.__all__:
        value = getattr(package, name)
        if callable(value):
            assert value.__module__.startswith(f'subdive_ros.{layer}.'), name
    with pytest.raises(AttributeError, match='no attribute'):
        package.not_a_name


@pytest.mark.parametrize('node, loads', [('controller', True), ('plant', True),
                                         ('world', True), ('recorder', False)])
def test_the_nodes_that_may_have_to_stop_the_vehicle_load_the_solver_at_start(node, loads):
    """
    A node that may have to stop the vehicle loads the stop's solver (scipy.optimize) at start.

    Loaded when a stop is first needed, it would take 0.3 s (seconds under load) just then.
    """
    loaded = subprocess.run(
        [sys.executable, '-c', f'import sys, subdive_ros.nodes.{node}_node; '
         "print('scipy.optimize' in sys.modules)"],
        capture_output=True, text=True, check=True, timeout=120).stdout.split()
    assert loaded == [str(loads)]
