"""``package.xml`` declares exactly what the code imports, so ``rosdep install`` brings it."""

import ast
from pathlib import Path
import sys
import xml.etree.ElementTree as ElementTree

REPO = Path(__file__).resolve().parents[1]
PYTHON_KEYS = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'yaml': 'python3-yaml',
               'matplotlib': 'python3-matplotlib', 'rosbags': 'python3-rosbags-pip',
               'mcap': 'python3-mcap-pip', 'dask': 'python3-dask', 'tqdm': 'python3-tqdm',
               'numba': 'python3-numba'}
"""rosdep keys of the Python packages imported under another name."""
IMPORTED_THROUGH_ANOTHER = {'python3-distributed'}
"""Needed, but imported through another package's name (``dask.distributed``)."""


def imported_modules(root):
    """Return the top-level modules that the ``.py`` files under ``root`` import."""
    modules = set()
    for path in root.rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
            if isinstance(node, ast.Import):
                modules.update(alias.name.split('.')[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                modules.add(node.module.split('.')[0])
    return modules - set(sys.stdlib_module_names) - {'subdive_ros'}


def declared(kind):
    """Return the ``<kind>`` entries of ``package.xml``."""
    root = ElementTree.parse(REPO / 'package.xml').getroot()
    return {element.text.strip() for element in root.iter(kind)}


def test_exec_depends_are_exactly_the_imports():
    modules = imported_modules(REPO / 'subdive_ros') | imported_modules(REPO / 'launch')
    needed = {PYTHON_KEYS.get(module, module) for module in modules}
    assert declared('exec_depend') == needed | IMPORTED_THROUGH_ANOTHER


def test_the_import_scan_sees_every_form(tmp_path):
    (tmp_path / 'a.py').write_text('import numpy as np\nfrom nav_msgs.msg import Odometry\n'
                                   'import os.path\nfrom . import b\n', encoding='utf-8')
    assert imported_modules(tmp_path) == {'numpy', 'nav_msgs'}
