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

__version__ = '0.1.0'
