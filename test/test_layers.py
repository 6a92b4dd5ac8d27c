"""The package's layers, read from the source: imports only go down, and rclpy stays up."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / 'subdive_ros'
LAYERS = ('core', 'control', 'bag', 'nodes', 'studies', 'mission', 'cli')
MAY_IMPORT = {
    'core': set(),
    'control': {'core'},
    'bag': {'core'},
    'nodes': {'core', 'control', 'bag'},
    'studies': {'core', 'control'},
    'mission': {'core', 'bag', 'nodes', 'studies'},
    'cli': {'core', 'control', 'bag', 'studies', 'mission'},
}
"""Which other layers each layer may import (its own always)."""
NO_RCLPY = ('core', 'control', 'studies')
NO_MATPLOTLIB = ('core', 'control', 'bag', 'nodes')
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
