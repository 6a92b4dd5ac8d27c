"""
Minimum-time submarine depth maneuvers: the paper's planner and ROS 2 nodes that fly it.

The package is layered; each layer imports only the ones listed before it:

- ``core``: the model, the reference profiles and the planners (numpy and scipy only);
- ``control``: the per-tick control logic (filter, feedback, lockstep; no rclpy);
- ``bag``: crash-safe MCAP bags, reindexing, reading back (rosbags and mcap, no rclpy);
- ``nodes``: the rclpy nodes (planner, controller, plant, recorder) and their interfaces;
- ``studies``: offline simulations and studies, which may plot;
- ``mission``: the launch-free runner that flies the nodes as processes;
- ``cli``: the ``subdive`` command.
"""

import importlib
import sys

__version__ = '0.1.0'


def lazy_exports(package, exports):
    """
    Return ``(__all__, __getattr__, __dir__)`` of a layer that imports its API on first use.

    ``exports`` maps each module of ``package`` to the names it exports. Eager re-exports
    made every import of one module of a layer import all of it: a node importing
    ``control.limits`` got the whole control loop, and through ``core`` scipy.optimize,
    0.8 s of the recorder's start for nothing it used. No exported name may be a module's.
    """
    owner = {name: module for module, names in exports.items() for name in names}

    def __getattr__(name):
        if name not in owner:
            raise AttributeError(f'module {package!r} has no attribute {name!r}')
        value = getattr(importlib.import_module(f'{package}.{owner[name]}'), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__():
        return sorted(owner)
    return sorted(owner), __getattr__, __dir__
