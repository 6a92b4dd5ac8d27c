"""Benchmark planning: the search against the paper's grid, the fitted laws, a request storm."""

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402 -- after the environment
from domains import bench_domain_id  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from subdive_ros.core.fitted_laws import load_laws  # noqa: E402
from subdive_ros.core.model import DepthModel  # noqa: E402
from subdive_ros.core.planner import plan_maneuver  # noqa: E402
from subdive_ros.core.search import (ManeuverRequest, paper_grid_search,  # noqa: E402
                                     search_exponential)
from subdive_ros.mission import rss_kib, SpunNode, stop_node  # noqa: E402
from subdive_ros.nodes import interfaces as ifc  # noqa: E402

RATES_PER_S = (100, 1000, 3000, 10000, 30000, 30000, 30000)
"""Storm rates, increasing, then the highest again: RSS must not rise from repeat to repeat."""
QUICK_RATES_PER_S = (1000, 30000)
BURST = 5000
"""Mixed ``initial_depth`` messages published at once, as fast as the publisher goes."""
BURST_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_ALL,
                       reliability=ReliabilityPolicy.RELIABLE)
"""The burst's publisher keeps every message until acknowledged, so many reach the planner."""
DEPTHS_M = (float('nan'), -1.0, 0.0, 1e6, 100.0, 200.0, 300.0, float('inf'))
"""What a storm sends in turn: half of it invalid, the rest refused while a maneuver runs."""
WAIT_S = 60.0
ABSORBED_SHARE = 0.99
ABSORBED_LATENCY_S = 0.5


def median_time_s(function, repeats):
    """Return the median wall time of ``function()`` over ``repeats`` calls [s]."""
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def bench_search(quick):
    """Print the search at 100 m beside the paper's two-loop grid."""
    request = ManeuverRequest(100.0)
    result = search_exponential(request)
    search_s = median_time_s(lambda: search_exponential(request), 5 if quick else 30)
    steps = {'t_f_step_s': 5.0, 'k_step_per_s': 5e-5} if quick else {}
    started = time.perf_counter()
    grid_t_f, grid_k = paper_grid_search(100.0, **steps)
    grid_s = time.perf_counter() - started
    grid = ('coarse grid (5 s, 5e-5 1/s)' if quick
            else 'two-loop grid (1 s in t_f, 1e-5 1/s in k)')
    print('direct search, 100 m')
    print(f'  t_f {result.t_f_s:.3f} s (paper 580 s), k {result.k_per_s:.6e} 1/s, '
          f'max |u| {result.profile.max_abs_u:.6g}')
    print(f'  median planning time {search_s * 1e3:.2f} ms (target < 20 ms)')
    print(f"  paper's {grid}: t_f {grid_t_f:.0f} s, k {grid_k:.2e} 1/s, {grid_s:.2f} s -> "
          f'{grid_s / search_s:.0f}x the time of the search')


def bench_fitted(quick):
    """Print the fitted laws' planning time and their t_f against the search; return ok."""
    model, laws = DepthModel(), load_laws()
    request = ManeuverRequest(100.0)
    fitted_s = median_time_s(lambda: plan_maneuver(request, 'fitted', laws), 20 if quick else 200)
    step = 100 if quick else 10
    worst_ratio, worst_u, methods = 0.0, 0.0, set()
    for depth in range(100, 1001, step):
        depth_request = ManeuverRequest(float(depth))
        plan = plan_maneuver(depth_request, 'fitted', laws)
        methods.add(plan.method)
        ratio = plan.trajectory.t_f_s / search_exponential(depth_request).t_f_s - 1.0
        worst_ratio = max(worst_ratio, abs(ratio))
        worst_u = max(worst_u, plan.trajectory.max_abs_u)
    print(f'fitted laws, 100 .. 1000 m every {step} m')
    print(f'  median planning time {fitted_s * 1e3:.3f} ms (target < 1 ms)')
    print(f'  worst |t_f / t_f(search) - 1| = {worst_ratio * 100:.3f} % (target < 1 %)')
    print(f'  max |u| {worst_u:.6g} <= u_max {model.u_max:g}: {worst_u <= model.u_max}; '
          f'methods used: {sorted(methods)}')
    return worst_ratio < 0.01 and worst_u <= model.u_max


class Observer(SpunNode):
    """The storm's node: its publishers, and what the planner reports and publishes."""

    def __init__(self, domain_id):
        super().__init__('storm_bench', domain_id)
        self.condition = threading.Condition()
        self.values, self.plans = {}, []

    def _create_endpoints(self):
        self.node.create_subscription(DiagnosticArray, ifc.DIAGNOSTICS_TOPIC, self._on_diag,
                                      ifc.DIAGNOSTICS_QOS)
        self.node.create_subscription(JointState, ifc.PLAN_TOPIC, self._on_plan,
                                      ifc.LATCHED_QOS)
        self.initial = self.node.create_publisher(Float64, ifc.INITIAL_DEPTH_TOPIC,
                                                  ifc.COMMAND_QOS)
        self.burst = self.node.create_publisher(Float64, ifc.INITIAL_DEPTH_TOPIC, BURST_QOS)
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

    def replan_latency_s(self, target_m):
        """Publish ``target_depth``; return the wall seconds until its plan arrives."""
        count = len(self.plans)
        published = time.monotonic()
        self.target.publish(Float64(data=target_m))
        self.wait(lambda: len(self.plans) > count
                  and self.plans[-1][1]['target_depth'] == target_m, 'the replan')
        latency_s = self.plans[-1][0] - published
        self.wait(lambda: self.values.get('requests_pending') == '0', 'the counts')
        return latency_s


def storm(publisher, rate_per_s, duration_s):
    """Publish mixed depths at ``rate_per_s`` for ``duration_s``; return (sent, seconds)."""
    sent, started = 0, time.monotonic()
    while (elapsed := time.monotonic() - started) < duration_s:
        due = int(elapsed * rate_per_s)
        while sent < due:
            publisher.publish(Float64(data=DEPTHS_M[sent % len(DEPTHS_M)]))
            sent += 1
        time.sleep(0.0005)  # pacing the storm's rate; nothing is waited for here
    return sent, time.monotonic() - started


def run_burst(observer):
    """Publish ``BURST`` depths at once, then a target; print what the planner made of it."""
    before = observer.counts()
    started = time.monotonic()
    for i in range(BURST):
        observer.burst.publish(Float64(data=DEPTHS_M[i % len(DEPTHS_M)] + (i % 7) * (i % 8 > 4)))
    publish_s = time.monotonic() - started
    latency_s = observer.replan_latency_s(50.0)
    after = observer.counts()
    received = after['requests_received'] - before['requests_received'] - 1
    superseded = after['requests_superseded'] - before['requests_superseded']
    print(f'burst of {BURST} (published in {publish_s:.2f} s): {received} received, '
          f'{superseded} superseded; a target_depth right after it planned in '
          f'{latency_s * 1e3:.0f} ms')


def run_stages(observer, pid, rates, stage_s):
    """Run the storms at ``rates`` and print one line per rate; return the rows."""
    rows = []
    print(f'{"rate/s":>8} {"achieved":>9} {"received":>9} {"share":>6} {"RSS start":>10} '
          f'{"RSS end":>9} {"replan":>8}')
    for stage, rate in enumerate(rates):
        before, rss_start = observer.counts()['requests_received'], rss_kib(pid)
        sent, seconds = storm(observer.initial, rate, stage_s)
        rss_end = rss_kib(pid)
        latency_s = observer.replan_latency_s(10.0 + stage)
        received = observer.counts()['requests_received'] - before - 1
        rows.append((rate, sent / seconds, received / sent, latency_s))
        print(f'{rate:8d} {sent / seconds:9.0f} {received:9d} {received / sent:6.1%} '
              f'{rss_start:7d} KiB {rss_end:5d} KiB {latency_s * 1e3:5.0f} ms', flush=True)
    return rows


def bench_storm(rates, stage_s):
    """Storm a planner process with requests; print how it copes."""
    domain_id = bench_domain_id()
    environment = {**os.environ, 'ROS_DOMAIN_ID': str(domain_id)}
    log = tempfile.NamedTemporaryFile(prefix='planner_storm_', suffix='.log', delete=False)
    planner = subprocess.Popen(
        [sys.executable, '-m', 'subdive_ros.nodes.planner_node', '--ros-args', '-p',
         'use_sim_time:=false', '-p', 'max_state_age_s:=3600.0'],
        stdout=log, stderr=subprocess.STDOUT, env=environment)
    try:
        with Observer(domain_id) as observer:
            observer.wait(lambda: observer.values, 'the planner')
            rss_first = rss_kib(planner.pid)
            print(f'request storms on a planner process (domain {domain_id}): a 100 m maneuver '
                  'in force, so every storm request is refused or superseded')
            observer.initial.publish(Float64(data=100.0))
            observer.wait(lambda: observer.plans, 'the first plan')
            run_burst(observer)
            rows = run_stages(observer, planner.pid, rates, stage_s)
            absorbed = [row for row in rows
                        if row[2] >= ABSORBED_SHARE and row[3] < ABSORBED_LATENCY_S]
            print(f'planner RSS {rss_first} KiB before the storms, {rss_kib(planner.pid)} KiB '
                  f'after; counts {observer.counts()}')
            print(f'highest rate absorbed (>= {ABSORBED_SHARE:.0%} received, replan < '
                  f'{ABSORBED_LATENCY_S:g} s): '
                  + (f'{absorbed[-1][1]:.0f} messages/s' if absorbed else 'none'))
    except BaseException:
        print(f'the planner process left its log in {log.name}')
        raise
    else:
        os.unlink(log.name)
    finally:
        stop_node(planner)
        log.close()


def main(argv=None):
    """Parse the arguments, print the figures; exit 1 if the fitted laws miss a target."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--quick', action='store_true',
                        help='fewer repeats, a coarse grid, two short storms')
    parser.add_argument('--no-storm', action='store_true',
                        help='plan only: no planner process, no DDS')
    parser.add_argument('--rates', type=int, nargs='+', help='storm rates [messages/s]')
    parser.add_argument('--stage-s', type=float, help='wall seconds per storm rate (3; 1 quick)')
    args = parser.parse_args(argv)
    bench_search(args.quick)
    ok = bench_fitted(args.quick)
    if not args.no_storm:
        rates = args.rates or (QUICK_RATES_PER_S if args.quick else RATES_PER_S)
        bench_storm(rates, args.stage_s or (1.0 if args.quick else 3.0))
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
