"""
Benchmark one executor walk over a vehicle's nodes: rclpy's, the lean one, and with the desk.

A ``vehicle`` (planner and controller in one executor) walks its 46 entities at each
wake-up: 3.4 a tick with rclpy's handler, 2.3 with the lean one. Prints the CPU time
of the spinning thread per walk (``spin_once`` with no wait, nothing ready, so no
callback is timed) for rclpy's ``SingleThreadedExecutor``, the package's
``LeanExecutor`` and ``ServiceDeskExecutor`` (the lean walk, the idle services at the
desk: what every node process runs), alternating in blocks, and each one's ratio to
rclpy's. One process, DDS on loopback.
Run: ``.venv/bin/python bench/bench_executor_walk.py``.
"""

import os
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from domains import bench_domain_id  # noqa: E402 -- after the environment above
import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from subdive_ros.nodes.controller_node import ControllerNode  # noqa: E402
from subdive_ros.nodes.planner_node import PlannerNode  # noqa: E402
from subdive_ros.runtime.lean_executor import LeanExecutor  # noqa: E402
from subdive_ros.runtime.service_desk import ServiceDeskExecutor  # noqa: E402

os.environ.setdefault('ROS_DOMAIN_ID', str(bench_domain_id()))  # read by rclpy.init
EXECUTORS = {'rclpy SingleThreadedExecutor': SingleThreadedExecutor,
             'LeanExecutor': LeanExecutor, 'ServiceDeskExecutor': ServiceDeskExecutor}
WALKS = 3000
BLOCKS = 4


def cpu_us_per_walk(make_executor, nodes):
    """Return the thread's CPU microseconds per walk of a fresh executor over ``nodes``."""
    executor = make_executor(context=nodes[0].context)
    for node in nodes:
        executor.add_node(node)
    try:
        for _ in range(100):  # the desk's first requests (the nodes' own start-up) served
            executor.spin_once(timeout_sec=0)
        start = time.thread_time()
        for _ in range(WALKS):
            executor.spin_once(timeout_sec=0)
        return (time.thread_time() - start) / WALKS * 1e6
    finally:
        for node in nodes:  # the desk gives the services back to their groups
            executor.remove_node(node)
        executor.shutdown()


def main():
    """Print the CPU per walk of each executor, side by side, and the ratios to rclpy's."""
    rclpy.init()
    sim_time = [Parameter('use_sim_time', value=True)]
    nodes = [node_class(namespace='/sub1', parameter_overrides=sim_time)
             for node_class in (PlannerNode, ControllerNode)]
    try:
        print(f"CPU us per walk over a vehicle's {len(nodes)} nodes "
              f'({WALKS} walks a block, nothing ready):')
        figures = {name: [] for name in EXECUTORS}
        for _ in range(BLOCKS):
            for name, make_executor in EXECUTORS.items():
                figures[name].append(cpu_us_per_walk(make_executor, nodes))
        base = min(figures['rclpy SingleThreadedExecutor'])
        for name, values in figures.items():
            print(f'{name:30s} ' + ' '.join(f'{value:6.1f}' for value in values)
                  + f"   best {min(values):6.1f}, {min(values) / base:.2f} of rclpy's")
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown()


if __name__ == '__main__':
    main()
