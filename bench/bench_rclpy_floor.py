"""
Benchmark the floor under a fleet's wall time: rclpy alone, with the fleet's messages.

The fleet's target is 4 vehicles of 100 m in under 60 s of wall time. This benchmark
says how much of that time rclpy itself takes here, whatever the package does. It flies
two things side by side in one run, with the same vehicles and the same simulated
seconds:

- ``package``: ``subdive mission --depth 100 100 100 100 --rtf 0`` (``run_fleet``, one
  ``vehicle`` process per vehicle: the runner's default);
- ``floor``: the same lockstep and the same messages per vehicle tick, between processes
  that do nothing but pass them. They are plain rclpy nodes, each spun by a
  ``SingleThreadedExecutor``, without parameter services or QoS-event handlers:
  - a world: one node publishes ``/clock``, then each vehicle's ``depth`` and ``state``,
    and goes on to the next tick once every vehicle's ``reference`` of this tick has come
    (its ``u_ref`` goes out just before); it also takes each ``u_ref``, as the plants do;
  - one process per vehicle: a node on simulated time, taking ``depth``, whose 0.1 s
    timer publishes ``u_ref`` and ``reference``;
  - a recorder and a witness: raw subscriptions to each vehicle's four streams, kept in
    memory (the runner's witness keeps a raw copy of what it records, to check the bag).
    What they kept is printed.

For each it prints the wall seconds, the CPU seconds of all its processes, the CPU per
vehicle tick, and then the package's figures over the floor's. The floor's own work per
tick is a few dictionary lookups, so its CPU is what rclpy and Fast DDS cost for these
messages in Python: the wall time no rclpy pipeline of this shape can go under on this
machine. Run: ``.venv/bin/python bench/bench_rclpy_floor.py [--vehicles 4] [--depth 100]``.
"""

import argparse
import os
import resource
import subprocess
import sys
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from bench_fleet import cpu_s as process_cpu_s  # noqa: E402
from domains import bench_domain_id, DOMAIN_COUNT, FIRST_DOMAIN_ID  # noqa: E402
from subdive_ros.mission import run_fleet  # noqa: E402
from subdive_ros.mission.processes import dds_environment  # noqa: E402

STEP_NS = 100_000_000
STREAMS = ('depth', 'state', 'u_ref', 'reference')
RECORDERS = ('recorder', 'witness')
MATCH_TIMEOUT_S = 120.0
"""Wall seconds that the floor's processes may take to discover each other."""
TICK_TIMEOUT_S = 30.0
"""Wall seconds the floor's world waits for one tick's answers before it gives up."""
START_WAIT_S = 1.0
"""Wall seconds the world waits for a tick's answers before every vehicle has answered."""


def cpu_s():
    """Return the CPU seconds (user + system) of this process and its reaped children."""
    return process_cpu_s(resource.RUSAGE_SELF) + process_cpu_s(resource.RUSAGE_CHILDREN)


def _spin_until(executor, done, what):
    """Spin ``executor`` until ``done()``; raise ``RuntimeError`` after ``MATCH_TIMEOUT_S``."""
    deadline = time.monotonic() + MATCH_TIMEOUT_S
    while not done():
        if time.monotonic() > deadline:
            raise RuntimeError(f'floor: timed out waiting for {what}')
        executor.spin_once(timeout_sec=0.05)


def _wait_for_readers(publishers, count):
    """
    Wait until each of ``publishers`` has matched ``count`` readers.

    DDS matches endpoints on its own threads, so a publisher's count grows while the
    executor is not spun; until then its messages are lost to the readers not yet matched.
    """
    deadline = time.monotonic() + MATCH_TIMEOUT_S
    while any(publisher.get_subscription_count() < count for publisher in publishers):
        if time.monotonic() > deadline:
            raise RuntimeError('floor: timed out waiting for the readers of a vehicle: '
                               f'{[p.get_subscription_count() for p in publishers]}')
        time.sleep(0.01)


def _node(name, namespace=None, sim_time=False):
    """Return a bare node: no parameter services, no QoS-event handlers (``LeanNode``)."""
    from rclpy.parameter import Parameter

    from subdive_ros.runtime.node_runtime import LeanNode
    return LeanNode(name, namespace=namespace, start_parameter_services=False,
                    parameter_overrides=[Parameter('use_sim_time', value=sim_time)])


def run_world(namespaces, ticks):
    """
    Tick ``ticks`` times in lockstep with every vehicle; print how many ticks it flew.

    The first tick is at 0.1 s: a vehicle's timer, made at simulated time 0, fires first
    when the clock reaches one period. A vehicle has answered a tick when its
    ``reference`` of that time has come. Until every vehicle has answered one tick, the
    world goes on to the next after ``START_WAIT_S``: rclpy's clock subscription is best
    effort, and a clock sent before the vehicle's reader had matched the world's writer is
    lost (the world's writer counts the reader matched earlier than that).
    """
    from builtin_interfaces.msg import Time as TimeMsg
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.time import Time
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64
    from trajectory_msgs.msg import JointTrajectory

    import subdive_ros.nodes.interfaces as ifc
    node, executor = _node('floor_world'), SingleThreadedExecutor()
    executor.add_node(node)
    clock_pub = node.create_publisher(Clock, ifc.CLOCK_TOPIC, ifc.CLOCK_QOS)
    answered = dict.fromkeys(namespaces, 0)
    streams = []
    for name in namespaces:
        streams.append((node.create_publisher(Float64, f'/{name}/depth', ifc.STREAM_QOS),
                        node.create_publisher(JointTrajectory, f'/{name}/state',
                                              ifc.STREAM_QOS)))
        node.create_subscription(Float64, f'/{name}/u_ref', lambda _: None, ifc.COMMAND_QOS)
        node.create_subscription(JointTrajectory, f'/{name}/reference', lambda msg, name=name:
                                 answered.__setitem__(name, ifc.stamp_to_ns(msg.header.stamp)),
                                 ifc.STREAM_QOS)
    readers = len(RECORDERS)
    _spin_until(executor, lambda: clock_pub.get_subscription_count() >= len(namespaces) and all(
        depth.get_subscription_count() >= readers + 1 and state.get_subscription_count() >= readers
        and node.count_publishers(f'/{name}/u_ref') and node.count_publishers(
            f'/{name}/reference') for name, (depth, state) in zip(namespaces, streams)),
        'the vehicles and recorders')
    state, started = (0.0, 0.0, 0.0), False
    for tick in range(ticks):
        t_ns = (tick + 1) * STEP_NS
        clock_pub.publish(Clock(clock=TimeMsg(sec=t_ns // 1_000_000_000,
                                              nanosec=t_ns % 1_000_000_000)))
        for depth_pub, state_pub in streams:
            depth_pub.publish(Float64(data=1.0))
            state_pub.publish(ifc.state_to_msg(Time(nanoseconds=t_ns), state, 0.0))
        deadline = time.monotonic() + (TICK_TIMEOUT_S if started else START_WAIT_S)
        while min(answered.values()) < t_ns and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=deadline - time.monotonic())
        if min(answered.values()) == t_ns:
            started = True
        elif started:
            raise RuntimeError(f'floor: tick {tick} unanswered: {answered}')
    print(f'world: {ticks} ticks')


def run_vehicle(namespace):
    """
    Answer every tick of the clock with ``u_ref`` and ``reference``, until SIGTERM.

    The first answer waits for the world, the recorder and the witness to match its
    writers: the world's next tick needs it, and the recorders should have it all.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from std_msgs.msg import Float64
    from trajectory_msgs.msg import JointTrajectory

    import subdive_ros.nodes.interfaces as ifc
    node = _node('floor_vehicle', namespace, sim_time=True)
    u_pub = node.create_publisher(Float64, 'u_ref', ifc.STREAM_QOS)
    reference_pub = node.create_publisher(JointTrajectory, 'reference', ifc.STREAM_QOS)
    latest, matched = [0.0], []
    node.create_subscription(Float64, 'depth', lambda msg: latest.__setitem__(0, msg.data),
                             ifc.STREAM_QOS)

    def tick():
        if not matched:
            _wait_for_readers((u_pub, reference_pub), len(RECORDERS) + 1)
            matched.append(True)
        now = node.get_clock().now()
        u_pub.publish(Float64(data=-latest[0] * 1e-6))
        reference_pub.publish(ifc.state_to_msg(now, (latest[0], 0.0, 0.0), 0.0, 0.0))

    node.create_timer(STEP_NS * 1e-9, tick)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except ExternalShutdownException:
        pass
    finally:
        rclpy.try_shutdown()


def run_recorder(name, namespaces):
    """Keep every message of every vehicle's streams, raw, until SIGTERM; print the count."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from std_msgs.msg import Float64
    from trajectory_msgs.msg import JointTrajectory

    import subdive_ros.nodes.interfaces as ifc
    node, kept = _node(f'floor_{name}'), []
    types = {'depth': Float64, 'state': JointTrajectory, 'u_ref': Float64,
             'reference': JointTrajectory}
    for namespace in namespaces:
        for stream in STREAMS:
            node.create_subscription(types[stream], f'/{namespace}/{stream}', kept.append,
                                     ifc.STREAM_QOS, raw=True)
    try:
        rclpy.spin(node, SingleThreadedExecutor())
    except ExternalShutdownException:
        pass
    finally:
        rclpy.try_shutdown()
    print(f'{name}: {len(kept)} messages')


def run_role(argv):
    """Run one of the floor's processes (``--role``), under ``rclpy.init``."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    parser = argparse.ArgumentParser()
    parser.add_argument('--role', choices=('world', 'vehicle') + RECORDERS, required=True)
    parser.add_argument('--namespaces', nargs='+', required=True)
    parser.add_argument('--ticks', type=int, default=0)
    args = parser.parse_args(argv)
    rclpy.init(signal_handler_options=SignalHandlerOptions.ALL)
    if args.role == 'world':
        run_world(args.namespaces, args.ticks)
        rclpy.shutdown()
    elif args.role == 'vehicle':
        run_vehicle(args.namespaces[0])
    else:
        run_recorder(args.role, args.namespaces)


def fly_floor(namespaces, ticks, domain_id):
    """Fly the floor's lockstep for ``ticks`` ticks; return (wall s, CPU s, what it printed)."""
    env = dict(os.environ, **dds_environment(), ROS_DOMAIN_ID=str(domain_id))

    def command(role, names, *extra):
        return [sys.executable, __file__, '--role', role, '--namespaces', *names, *extra]

    start_cpu, start = cpu_s(), time.monotonic()
    others = []
    try:
        others += [subprocess.Popen(command(role, namespaces), env=env, stdout=subprocess.PIPE,
                                    text=True) for role in RECORDERS]
        others += [subprocess.Popen(command('vehicle', [name]), env=env) for name in namespaces]
        world = subprocess.run(command('world', namespaces, '--ticks', str(ticks)), env=env,
                               stdout=subprocess.PIPE, text=True, check=False)
    finally:
        for process in others:
            process.terminate()
    printed = [world.stdout.strip()] + [process.communicate()[0].strip()
                                        for process in others[:len(RECORDERS)]]
    for process in others:
        process.wait()
    if world.returncode != 0:
        raise RuntimeError(f'floor: the world exited with {world.returncode}')
    return time.monotonic() - start, cpu_s() - start_cpu, '; '.join(printed)


def main(argv=None):
    """Fly the package's fleet, then the floor with as many ticks; print both."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--vehicles', type=int, default=4)
    parser.add_argument('--depth', type=float, default=100.0, help='m (default 100)')
    args = parser.parse_args(argv)
    domain_id = bench_domain_id()
    namespaces = [f'sub{i + 1}' for i in range(args.vehicles)]
    print(f'load average before: {" ".join(f"{v:.2f}" for v in os.getloadavg())} '
          f'({os.cpu_count()} cores); domain {domain_id}')
    start_cpu = cpu_s()
    fleet = run_fleet([args.depth] * args.vehicles, domain_id=domain_id, timeout_s=1800.0,
                      real_time_factor=0.0)
    package_cpu = cpu_s() - start_cpu
    ticks = round(max(v.plan_start_s + v.t_f_s for v in fleet.vehicles) * 1e9 / STEP_NS)
    # A domain of its own: nothing left of the package's run is counted as a floor reader.
    floor_domain = FIRST_DOMAIN_ID + (domain_id + 1 - FIRST_DOMAIN_ID) % DOMAIN_COUNT
    floor_wall, floor_cpu, printed = fly_floor(namespaces, ticks, floor_domain)
    vehicle_ticks = args.vehicles * ticks
    print(f'{args.vehicles} vehicles of {args.depth:g} m, {ticks} ticks each '
          f'(to the end of the slowest maneuver)')
    print('what      wall_s  cpu_s  cpu_ms/vehicle_tick')
    for what, wall, cpu in (('package', fleet.wall_time_s, package_cpu),
                            ('floor', floor_wall, floor_cpu)):
        print(f'{what:8s}  {wall:6.1f}  {cpu:5.1f}  {cpu * 1e3 / vehicle_ticks:19.3f}')
    print(f'package / floor: wall {fleet.wall_time_s / floor_wall:.2f}, '
          f'CPU {package_cpu / floor_cpu:.2f}')
    print(f'floor: {printed}')
    print(f'load average after: {" ".join(f"{v:.2f}" for v in os.getloadavg())}')


if __name__ == '__main__':
    if '--role' in sys.argv:
        run_role(sys.argv[1:])
    else:
        main()
