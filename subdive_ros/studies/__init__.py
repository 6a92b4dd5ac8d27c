"""
Offline studies: simulations, Monte Carlo, robustness, replanning, planner comparisons.

They fly ``core`` and ``control`` without ROS and may plot (matplotlib, imported where a
plot is drawn). Imports ``core`` and ``control``, never rclpy.
"""
