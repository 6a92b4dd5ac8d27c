"""
The highest ``initial_depth`` message rate the planner absorbs without falling behind.

The planner runs as a process of its own (``python -m subdive_ros.nodes.planner_node``); this
script's node publishes ``initial_depth`` storms (valid and invalid depths mixed) at
increasing rates for a few seconds each. For each rate it prints the rate achieved, the
share of the messages the planner's callbacks received (the rest DDS drops at the
planner's KEEP_LAST 10 queue), the planner's RSS at the start and end of the storm, and
the latency of a valid ``target_depth`` sent right after it (a replan of the plan in
force): the planner has fallen behind if that grows. DDS stays on loopback, on a
domain of its own. Every process started is stopped in every outcome.
"""

import os
import subprocess
import sys
import tempfile
import threading
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402 -- after the environment
from domains import bench_domain_id  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from subdive_ros.mission import rss_kib, SpunNode, stop_node  # noqa: E402
from subdive_ros.nodes import interfaces as ifc  # noqa: E402

os.environ['ROS_DOMAIN_ID'] = str(bench_domain_id())  # the planner process inherits it
RATES_PER_S = (100, 1000, 3000, 10000, 30000, 30000, 30000)
"""Increasing rates, then the highest again: RSS must not keep rising from repeat to repeat."""
STAGE_S = 3.0
WAIT_S = 30.0
DEPTHS_M = (float('nan'), -1.0, 0.0, 1e6, 100.0, 200.0, 300.0, float('inf'))


class Observer(SpunNode):
    """The bench's node: publishers, and what the planner reports and publishes."""

    def __init__(self):
        super().__init__('storm_bench', int(os.environ['ROS_DOMAIN_ID']))
        self.condition = threading.Condition()
        self.values, self.plans = {}, []

    def _create_endpoints(self):
        self.node.create_subscription(DiagnosticArray, ifc.DIAGNOSTICS_TOPIC, self._on_diag,
                                      ifc.DIAGNOSTICS_QOS)
        self.node.create_subscription(JointState, ifc.PLAN_TOPIC, self._on_plan,
                                      ifc.LATCHED_QOS)
        self.initial = self.node.create_publisher(Float64, ifc.INITIAL_DEPTH_TOPIC,
                                                  ifc.COMMAND_QOS)
        self.target = self.node.create_publisher(Float64, ifc.TARGET_DEPTH_TOPIC,
                                                 ifc.COMMAND_QOS)

    def _on_diag(self, msg):
        with self.condition:
            for status in msg.status:
                if status.name == 'planner':
                    self.values = ifc.diagnostic_values(status)
                    self.condition.notify_all()

    def _on_plan(self, msg):
        with self.condition:
            self.plans.append((time.monotonic(), ifc.msg_to_plan_fields(msg)[0]))
            self.condition.notify_all()

    def wait(self, predicate, what):
        """Wait (bounded) until ``predicate()`` holds, under the lock."""
        with self.condition:
            if not self.condition.wait_for(predicate, WAIT_S):
                raise RuntimeError(f'timed out waiting for {what}')

    def counts(self):
        """Return the planner's request counters as last reported."""
        with self.condition:
            return {key: int(value) for key, value in self.values.items()
                    if key.startswith('requests_')}


def storm(publisher, rate_per_s, duration_s):
    """Publish mixed depths at ``rate_per_s`` for ``duration_s``; return (sent, seconds)."""
    sent, started = 0, time.monotonic()
    while (elapsed := time.monotonic() - started) < duration_s:
        due = int(elapsed * rate_per_s)
        while sent < due:
            publisher.publish(Float64(data=DEPTHS_M[sent % len(DEPTHS_M)]))
            sent += 1
        time.sleep(0.0005)
    return sent, time.monotonic() - started


def run_stages(observer, pid):
    """Run the storms and print one line per rate; return the rows."""
    observer.initial.publish(Float64(data=100.0))  # a maneuver in force: replans follow
    observer.wait(lambda: observer.plans, 'the first plan')
    rows = []
    print(f'{"rate/s":>8} {"achieved":>9} {"received":>9} {"share":>6} {"RSS start":>10} '
          f'{"RSS end":>9} {"latency":>8}')
    for stage, rate in enumerate(RATES_PER_S):
        before, rss_start = observer.counts()['requests_received'], rss_kib(pid)
        sent, seconds = storm(observer.initial, rate, STAGE_S)
        rss_end = rss_kib(pid)
        target, count = 10.0 + stage, len(observer.plans)
        published = time.monotonic()
        observer.target.publish(Float64(data=target))
        observer.wait(lambda: len(observer.plans) > count
                      and observer.plans[-1][1]['target_depth'] == target, 'the replan')
        latency_s = observer.plans[-1][0] - published
        observer.wait(lambda: observer.values.get('requests_pending') == '0', 'the counts')
        received = observer.counts()['requests_received'] - before - 1
        rows.append((rate, sent / seconds, received, received / sent, rss_start, rss_end,
                     latency_s))
        print(f'{rate:8d} {sent / seconds:9.0f} {received:9d} {received / sent:6.1%} '
              f'{rss_start:7d} KiB {rss_end:5d} KiB {latency_s * 1e3:5.0f} ms', flush=True)
    return rows


def main():
    """Start the planner, storm it, print the figures, stop everything."""
    log = tempfile.NamedTemporaryFile(prefix='planner_storm_', suffix='.log', delete=False)
    planner = subprocess.Popen(
        [sys.executable, '-m', 'subdive_ros.nodes.planner_node', '--ros-args', '-p',
         'use_sim_time:=false', '-p', 'max_state_age_s:=3600.0'],
        stdout=log, stderr=subprocess.STDOUT)
    try:
        with Observer() as observer:
            observer.wait(lambda: observer.values, 'the planner')
            rss_first = rss_kib(planner.pid)
            rows = run_stages(observer, planner.pid)
            absorbed = [row for row in rows if row[3] >= 0.99 and row[6] < 0.5]
            print(f'planner RSS {rss_first} KiB before the storms, {rss_kib(planner.pid)} KiB '
                  f'after; counts {observer.counts()}')
            print('highest rate absorbed (>= 99 % received, replan < 0.5 s): '
                  + (f'{absorbed[-1][1]:.0f} messages/s' if absorbed else 'none'))
            print(f'planner log: {log.name}')
    finally:
        stop_node(planner)
        log.close()


if __name__ == '__main__':
    main()
