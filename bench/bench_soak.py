"""Benchmark a soak: missions back to back in one run of the nodes, their RSS, no leftovers."""

import argparse
import os
import shutil
import sys
import tempfile
import threading
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from domains import bench_domain_id  # noqa: E402 -- after the environment
from rclpy.event_handler import PublisherEventCallbacks  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from subdive_ros.mission import (NODES, rss_kib, SpunNode, start_nodes, stop_nodes,  # noqa: E402
                                 write_params_file)
from subdive_ros.nodes import interfaces as ifc  # noqa: E402

os.environ['ROS_DOMAIN_ID'] = str(bench_domain_id())
MISSIONS = 10
QUICK_MISSIONS = 5
SURFACE_TOLERANCE_M = 1e-3
SETTLE_NS = 1_000_000_000
WAIT_S = 120.0


def alive(pid):
    """Return whether a process ``pid`` exists (``os.kill(pid, 0)``)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


class Listener(SpunNode):
    """The bench's node (private context): plans, the last state, health reports."""

    def __init__(self, domain_id):
        super().__init__('soak_bench', domain_id)
        self.condition = threading.Condition()
        self.plans, self.state, self.clocked, self.ready, self.matched = [], None, set(), False, 0

    def _create_endpoints(self):
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory
        deep = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                          reliability=ifc.STREAM_QOS.reliability)
        self.node.create_subscription(JointState, ifc.PLAN_TOPIC, self._on_plan,
                                      ifc.LATCHED_QOS)
        self.node.create_subscription(JointTrajectory, ifc.STATE_TOPIC, self._on_state, deep)
        self.node.create_subscription(DiagnosticArray, ifc.DIAGNOSTICS_TOPIC,
                                      self._on_diagnostics, ifc.DIAGNOSTICS_QOS)
        self.publisher = self.node.create_publisher(
            Float64, ifc.INITIAL_DEPTH_TOPIC, ifc.COMMAND_QOS,
            event_callbacks=PublisherEventCallbacks(matched=self._on_matched))

    def _notify(self, change):
        with self.condition:
            change()
            self.condition.notify_all()

    def _on_plan(self, msg):
        self._notify(lambda: self.plans.append(ifc.msg_to_plan_fields(msg)))

    def _on_state(self, msg):
        state = (ifc.stamp_to_ns(msg.header.stamp), msg.points[0].positions[0])
        self._notify(lambda: setattr(self, 'state', state))

    def _on_diagnostics(self, msg):
        def change():
            for status in msg.status:
                if ifc.stamp_to_ns(msg.header.stamp) > 0:
                    self.clocked.add(status.name)
                if status.name == 'recorder':
                    self.ready = ifc.diagnostic_values(status).get('ready') == 'true'
        self._notify(change)

    def _on_matched(self, info):
        self._notify(lambda: setattr(self, 'matched', info.current_count))

    def wait(self, what, predicate, processes, timeout=WAIT_S):
        """Wait until ``predicate()``; raise ``RuntimeError`` on a timeout or a dead node."""
        deadline = time.monotonic() + timeout
        with self.condition:
            while not predicate():
                dead = [name for name, p in processes.items() if p.poll() is not None]
                if dead or time.monotonic() > deadline:
                    raise RuntimeError(f'waiting for {what}: '
                                       + (f'{dead} exited' if dead else 'timed out'))
                self.condition.wait(0.25)


def fly(listener, processes, depth_m):
    """Fly one mission from ``depth_m``; return ``(t_f, final depth, wall s)``."""
    started = time.monotonic()
    with listener.condition:
        count = len(listener.plans)
    listener.publisher.publish(Float64(data=depth_m))
    listener.wait(f'the plan from {depth_m:g} m', lambda: len(listener.plans) > count,
                  processes)
    fields, start_ns = listener.plans[-1]
    if fields.get('start_depth') != depth_m:
        raise RuntimeError(f'plan from {fields.get("start_depth")} m, not {depth_m} m')
    end_ns = start_ns + round(fields['t_f'] * 1e9) + SETTLE_NS
    listener.wait('the end of the maneuver', lambda: listener.state[0] >= end_ns, processes)
    return fields['t_f'], listener.state[1], time.monotonic() - started


def run(missions, depths, max_growth_mib):
    """
    Start the four nodes once, fly ``missions`` from ``depths`` in turn; return the status.

    Prints a line per mission and each node's RSS after start-up, after the first mission
    and at the end, then stops the nodes. Status 0 when every mission surfaced within
    ``SURFACE_TOLERANCE_M``, no node grew by more than ``max_growth_mib`` after the first
    mission and no process is left behind; 1 otherwise.
    """
    domain_id = int(os.environ['ROS_DOMAIN_ID'])
    scratch = tempfile.mkdtemp(prefix='subdive_soak_')
    logs = os.path.join(scratch, 'logs')
    os.makedirs(logs)
    params = write_params_file(os.path.join(scratch, 'soak.yaml'), {
        'plant': {'real_time_factor': 0.0, 'initial_depth_m': depths[0]},
        'recorder': {'bag_path': os.path.join(scratch, 'bag')}})
    from pathlib import Path
    processes, failures, rss, pids = {}, 0, {}, {}
    with Listener(domain_id) as listener:
        wall = time.monotonic()
        try:
            processes = start_nodes(params, domain_id, Path(logs))
            pids = {name: p.pid for name, p in processes.items()}
            listener.wait('the nodes', lambda: listener.matched >= 2 and {
                'planner', 'controller'} <= listener.clocked and listener.ready, processes)
            rss['start'] = {name: rss_kib(pid) for name, pid in pids.items()}
            print(f'{missions} missions, depths {", ".join(f"{d:g}" for d in depths)} m, '
                  f'domain {domain_id}, pids {pids}')
            for index in range(missions):
                depth = depths[index % len(depths)]
                t_f, final_m, seconds = fly(listener, processes, depth)
                surfaced = abs(final_m) < SURFACE_TOLERANCE_M
                failures += not surfaced
                print(f'mission {index + 1:3d}: from {depth:5g} m, t_f {t_f:7.2f} s, final depth '
                      f'{final_m:+.3e} m {"ok" if surfaced else "FAILED"} ({seconds:.1f} s wall)',
                      flush=True)
                if index == 0:
                    rss['warm'] = {name: rss_kib(pid) for name, pid in pids.items()}
            rss['end'] = {name: rss_kib(pid) for name, pid in pids.items()}
        finally:
            codes = stop_nodes(processes)
            shutil.rmtree(scratch, ignore_errors=True)
    left = [f'{name} ({pid})' for name, pid in pids.items() if alive(pid)]
    wall = time.monotonic() - wall
    print(f'\n{"node":<11}{"RSS start":>12}{"after 1st":>12}{"end":>12}{"growth":>12}'
          f'{"exit":>6}   (RSS in KiB; growth = end - after the 1st mission)')
    grown = []
    for name in NODES:
        start, warm, end = (rss[key][name] for key in ('start', 'warm', 'end'))
        print(f'{name:<11}{start:>12}{warm:>12}{end:>12}{end - warm:>+12}'
              f'{codes.get(name)!s:>6}')
        if end - warm > max_growth_mib * 1024:
            grown.append(name)
    print(f'\nmissions ok: {missions - failures}/{missions}; failures: {failures}; '
          f'wall {wall:.1f} s ({wall / missions:.1f} s per mission)')
    print(f'nodes grown by more than {max_growth_mib:g} MiB: {", ".join(grown) or "none"}; '
          f'processes left behind: {", ".join(left) or "none"}')
    return 0 if not failures and not grown and not left else 1


def main(argv=None):
    """Parse the arguments and run the soak."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--quick', action='store_true', help=f'{QUICK_MISSIONS} missions')
    parser.add_argument('--missions', type=int,
                        help=f'missions ({MISSIONS}; {QUICK_MISSIONS} with --quick)')
    parser.add_argument('--depths', default='1,2',
                        help='start depths [m] flown in turn, comma-separated (default 1,2)')
    parser.add_argument('--max-growth-mib', type=float, default=5.0,
                        help='largest RSS growth of a node after the first mission [MiB]')
    args = parser.parse_args(argv)
    depths = [float(d) for d in args.depths.split(',')]
    missions = args.missions if args.missions is not None else (
        QUICK_MISSIONS if args.quick else MISSIONS)
    if missions < 1 or not all(0.0 < d <= 1500.0 for d in depths):
        parser.error('need --missions >= 1 and depths in (0, 1500] m')
    return run(missions, depths, args.max_growth_mib)


if __name__ == '__main__':
    sys.exit(main())
