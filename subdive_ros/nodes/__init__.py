"""
The rclpy nodes (planner, controller, plant, recorder), their topics, QoS and parameters.

The only layer that makes rclpy nodes: each is thin (parameters, topics, timers, a call
into ``control`` or ``core``). Nothing is re-exported here, so that a node's process
imports its own module alone (``python -m subdive_ros.nodes.planner_node``).
"""
