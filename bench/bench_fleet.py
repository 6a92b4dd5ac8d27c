"""
Benchmark fleets of 1, 2, 4 and 8 vehicles of 100 m in one world, in both process layouts.

Each fleet is flown as ``subdive mission --depth 100 100 ... --rtf 0`` flies it
(``run_fleet``, unpaced: the figures are what the pipeline costs, not the pacing), once
with each vehicle's planner and controller in one ``vehicle`` process (``combined``) and
once as two processes (``separate``), the layouts alternating so that a change of the
machine's load hits both alike. Prints per fleet and layout:

- wall seconds (all of it, start-up included) and wall seconds per simulated second
  during the maneuver;
- CPU milliseconds per vehicle tick: the node processes' CPU (user + system of the reaped
  children, ``RUSAGE_CHILDREN``: world, recorder, planners, controllers, start-up
  included) over vehicles x ticks; the runner's own (its witnesses, ``RUSAGE_SELF``)
  apart; then, on a line of its own, each node process's CPU seconds (``/proc``, sampled
  every ``SAMPLE_S``: which process the CPU is, ``world``, ``recorder``, ``vehicle /sub1``);
- DDS participants, counted, not inferred: the metatraffic unicast ports Fast DDS binds in
  the domain (``7400 + 250 d + 10 + 2 i`` for participant ``i``, ``/proc/net/udp``),
  sampled while the fleet flies, the runner's own (one witness per vehicle, and this
  benchmark's graph probe) taken off; and the ROS nodes in the graph
  (``get_node_names_and_namespaces``), the runner's taken off;
- bytes on ``lo`` during the run (``/proc/net/dev``): discovery, and whatever of the
  streams and their acknowledgements Fast DDS sends over UDP; then, apart, discovery
  alone: the fleet's node processes started without the world (no clock, so no streams),
  the bytes on ``lo`` until the graph has every node, and the rate over
  ``IDLE_WINDOW_S`` after that (announcements, heartbeats, 1 Hz reports). Reliable only in
  a network namespace of the benchmark's own (``unshare -n sh -c 'ip link set lo up &&
  .venv/bin/python bench/bench_fleet.py'``, as root): it says whether ``lo`` is the only
  interface it sees; elsewhere ``lo`` carries every other process's traffic as well;
- messages lost, answers the plants missed (a broken lockstep), and whether every
  vehicle's states equal, to the bit, those of the same vehicle flown alone
  (``run_mission``).

``--executors lean stock`` flies each fleet and layout under both executors, one after
the other (``SUBDIVE_EXECUTOR`` in the node processes' environment), and ends with the
ratios stock / lean of wall time, wall time per simulated second and CPU per vehicle
tick: what the lean executor buys. The load average is printed before and after: the
machine is shared. Exit status 1 if a
target is missed: 4 vehicles of 100 m under 60 s of wall time, every result bit-identical
to the solo run, 0 messages lost. ``--depth``, ``--fleets`` and ``--layouts`` pick a
smaller run (per tick the figures change little with the depth, start-up being spread
over fewer ticks; the wall-time target is checked at 100 m only).
"""

import argparse
import gc
import os
import resource
import sys
import tempfile
import threading
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from domains import bench_domain_id  # noqa: E402
from subdive_ros.mission import read_bag, run_fleet, run_mission, SpunNode  # noqa: E402
from subdive_ros.mission.fleet import FLEET_COMMAND_WAIT_S, FLEET_PLAN_WAIT_S  # noqa: E402
from subdive_ros.mission.fleet import fleet_namespaces, fleet_params_file  # noqa: E402
from subdive_ros.mission.fleet import VEHICLE_PROCESSES  # noqa: E402
from subdive_ros.mission.processes import start_node, stop_together  # noqa: E402
from subdive_ros.runtime.executors import CHOICES, SWITCH  # noqa: E402

FLEETS = (1, 2, 4, 8)
STEP_S = 0.1
WALL_TARGET_S = 60.0
TARGET_FLEET = 4
TARGET_DEPTH_M = 100.0
"""The wall-time target is for 4 vehicles of 100 m; a shorter run only reports its time."""
DOMAIN_ID = bench_domain_id()
RUNNER_NODES = ('mission_runner', 'mission_witness', 'bench_probe')
SAMPLE_S = 0.5
IDLE_WINDOW_S = 10.0
"""Wall seconds over which the discovery traffic of an idle fleet is measured."""
NODES_PER_VEHICLE = 4
"""planner, its two readers (``planner_state_reader``, ``planner_clock_reader``), controller."""
GRAPH_TIMEOUT_S = 120.0


def relative_states(bag_path, start_s, end_s, namespace=''):
    """Return ``[(ns since the plan start, depth, velocity, acceleration, u)]`` to ``end_s``."""
    start_ns, end_ns = round(start_s * 1e9), round(end_s * 1e9)
    states = []
    for _, _, msg in read_bag(bag_path, decode=('/state',), namespace=namespace)['/state']:
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        point = msg.points[0]
        if start_ns <= stamp_ns <= end_ns:
            states.append((stamp_ns - start_ns, point.positions[0], point.velocities[0],
                           point.accelerations[0], point.effort[0]))
    return states


def cpu_s(who):
    """Return the CPU seconds (user + system) of ``RUSAGE_CHILDREN`` or ``RUSAGE_SELF``."""
    usage = resource.getrusage(who)
    return usage.ru_utime + usage.ru_stime


def participants_in_domain(domain_id):
    """
    Return how many DDS participants have bound their metatraffic port in the domain.

    The runner's finished witnesses hold theirs until the garbage collector frees them
    (reference cycles): ``gc.collect()`` first, or count them too.
    """
    base = 7400 + 250 * domain_id + 10
    ports = set()
    for table in ('/proc/net/udp', '/proc/net/udp6'):
        with open(table, encoding='ascii') as lines:
            for line in list(lines)[1:]:
                port = int(line.split()[1].rpartition(':')[2], 16) - base
                if 0 <= port < 240 and port % 2 == 0:
                    ports.add(port)
    return len(ports)


def lo_bytes():
    """Return the bytes received on ``lo`` so far, and whether ``lo`` is the only interface."""
    with open('/proc/net/dev', encoding='ascii') as lines:
        rows = {line.split(':')[0].strip(): line.split(':')[1].split()
                for line in list(lines)[2:]}
    return int(rows['lo'][0]), list(rows) == ['lo']


def node_process_cpu_s():
    """
    Return ``{pid: (role, CPU s)}`` of this process's children now (``/proc``).

    The role is the node module a child runs (``world``, ``recorder``, ``vehicle``...),
    with its namespace (``vehicle /sub1``): a child's own user + system time, which
    ``RUSAGE_CHILDREN`` only gives for all of them together, once they are reaped.
    """
    ticks, found = os.sysconf('SC_CLK_TCK'), {}
    for pid in filter(str.isdigit, os.listdir('/proc')):
        try:
            with open(f'/proc/{pid}/stat', encoding='ascii') as stat:
                fields = stat.read().rpartition(')')[2].split()
            with open(f'/proc/{pid}/cmdline', 'rb') as cmdline:
                args = cmdline.read().decode(errors='replace').split('\0')
        except OSError:  # gone meanwhile
            continue
        module = next((arg for arg in ' '.join(args).split() if arg.startswith(
            'subdive_ros.nodes.')), None)
        if int(fields[1]) != os.getpid() or module is None:
            continue
        namespace = next((arg[6:] for arg in args if arg.startswith('__ns:=')), '')
        role = module.removeprefix('subdive_ros.nodes.').removesuffix('_node')
        found[int(pid)] = (f'{role} {namespace}'.strip(), (int(fields[11]) + int(fields[12]))
                           / ticks)
    return found


class GraphSampler(SpunNode):
    """
    This benchmark's probe in the domain: the most participants and nodes seen at once.

    It also keeps each node process's CPU as last sampled (``node_cpu_s``: an exited
    process keeps its last sample, up to ``SAMPLE_S`` short of its total).
    """

    def __init__(self, domain_id):
        super().__init__('bench_probe', domain_id)
        self.participants, self.nodes = 0, 0
        self.node_cpu_s = {}
        self.changed = threading.Condition()
        self._stop = threading.Event()

    def _create_endpoints(self):
        self._sampler = threading.Thread(target=self._sample, daemon=True)

    def _sample(self):
        while not self._stop.wait(SAMPLE_S):
            names = self.node.get_node_names_and_namespaces()
            cpu = node_process_cpu_s()
            with self.changed:
                self.node_cpu_s.update(cpu)
                self.nodes = max(self.nodes, sum(name not in RUNNER_NODES for name, _ in names))
                self.participants = max(self.participants,
                                        participants_in_domain(self.domain_id))
                self.changed.notify_all()

    def __enter__(self):
        """Start the probe and its sampling thread."""
        super().__enter__()
        self._sampler.start()
        return self

    def __exit__(self, *exc_info):
        """Stop sampling, then the probe."""
        self._stop.set()
        self._sampler.join()
        return super().__exit__(*exc_info)


def fly_fleet(count, layout, depth_m, bag, end_s, reference, executor):
    """Fly one fleet; print its row; return whether it met the targets, and its figures."""
    gc.collect()
    children_before, self_before = cpu_s(resource.RUSAGE_CHILDREN), cpu_s(resource.RUSAGE_SELF)
    lo_before, _ = lo_bytes()
    with GraphSampler(DOMAIN_ID) as sampler:
        fleet = run_fleet([depth_m] * count, bag_dir=bag, domain_id=DOMAIN_ID,
                          timeout_s=1800.0, real_time_factor=0.0, vehicle_process=layout)
    lo_after, _ = lo_bytes()
    children = cpu_s(resource.RUSAGE_CHILDREN) - children_before
    runner = cpu_s(resource.RUSAGE_SELF) - self_before
    vehicles = fleet.vehicles
    sim_s = max(v.plan_start_s for v in vehicles) + end_s
    vehicle_ticks = count * sim_s / STEP_S
    lost = sum(sum(v.lost_messages.values()) for v in vehicles)
    identical = 0
    for name, vehicle in zip(fleet.namespaces, vehicles):
        states = relative_states(bag, vehicle.plan_start_s, vehicle.plan_start_s + end_s,
                                 f'/{name}')
        identical += states == reference
        if states != reference:
            differs = next((index for index, (state, solo) in enumerate(zip(states, reference))
                            if state != solo), min(len(states), len(reference)))
            print(f'/{name}: {len(states)} states against {len(reference)} solo; the first '
                  f'that differs, #{differs}: {states[differs:differs + 1]} against '
                  f'{reference[differs:differs + 1]}')
    wall_per_sim = max(v.maneuver_wall_s for v in vehicles) / end_s
    cpu_per_tick_ms = children * 1e3 / vehicle_ticks
    print(f'{count:8d}  {layout:8s}  {executor:8s}  {fleet.wall_time_s:6.1f}  '
          f'{wall_per_sim:12.4f}  '
          f'{cpu_per_tick_ms:25.2f}  {runner * 1e3 / vehicle_ticks:6.2f}  '
          f'{sampler.participants - count - 1:12d}  {sampler.nodes:5d}  '
          f'{(lo_after - lo_before) / 1e6:5.2f}  {lost:4d}  {sum(fleet.missed_answers):6d}  '
          f'{identical:>11d}/{count}', flush=True)
    by_role = {}
    for role, seconds in sampler.node_cpu_s.values():
        by_role[role] = by_role.get(role, 0.0) + seconds
    print('          CPU s per node process: ' + ', '.join(
        f'{role} {seconds:.1f}' for role, seconds in sorted(by_role.items())), flush=True)
    ok = lost == 0 and identical == count
    if (count, depth_m) == (TARGET_FLEET, TARGET_DEPTH_M) and fleet.wall_time_s >= WALL_TARGET_S:
        print(f'MISSED: {count} vehicles ({layout}) took {fleet.wall_time_s:.1f} s '
              f'(target {WALL_TARGET_S:g} s)')
        ok = False
    return ok, (fleet.wall_time_s, wall_per_sim, cpu_per_tick_ms)


def print_ratios(figures, executors):
    """Print, per fleet and layout, each executor's figures over the first executor's."""
    first, others = executors[0], executors[1:]
    if not others:
        return
    print(f'ratios to {first}: wall_s, wall_s/sim_s, cpu_ms/vehicle_tick:nodes')
    for (count, layout, executor), row in figures.items():
        if executor != first:
            base = figures[count, layout, first]
            print(f'{count:8d}  {layout:8s}  {executor}/{first}  ' + '  '.join(
                f'{value / reference:6.3f}' for value, reference in zip(row, base)))


def idle_discovery(count, layout, scratch):
    """Start a fleet's nodes without its world; print the discovery bytes on ``lo``."""
    gc.collect()
    names = fleet_namespaces(count)
    params = fleet_params_file(f'{scratch}/idle.yaml', names, [1.0] * count, 0.0, 'fitted',
                               f'{scratch}/idle_bag_{count}_{layout}')
    expected_nodes = 1 + NODES_PER_VEHICLE * count
    processes = []
    lo_before, _ = lo_bytes()
    start = time.monotonic()
    try:
        with GraphSampler(DOMAIN_ID) as sampler:
            processes.append(start_node('recorder', params, DOMAIN_ID, scratch,
                                        log_name='idle_recorder.log'))
            for name in names:
                for node in VEHICLE_PROCESSES[layout]:
                    processes.append(start_node(node, params, DOMAIN_ID, scratch,
                                                log_name=f'idle_{name}_{node}.log',
                                                ros_args=('-r', f'__ns:=/{name}')))
            with sampler.changed:
                while sampler.nodes < expected_nodes:
                    if time.monotonic() - start > GRAPH_TIMEOUT_S or any(
                            process.poll() is not None for process in processes):
                        raise RuntimeError(f'{count} {layout}: the graph never had every node')
                    sampler.changed.wait(GRAPH_TIMEOUT_S)
            up_s, lo_up = time.monotonic() - start, lo_bytes()[0]
            time.sleep(IDLE_WINDOW_S)  # the measurement window itself
            lo_idle = lo_bytes()[0]
            participants = sampler.participants
    finally:
        stop_together(processes)
    print(f'{count:8d}  {layout:8s}  {participants:12d}  {up_s:6.1f}  '
          f'{(lo_up - lo_before) / 1e3:12.1f}  {(lo_idle - lo_up) / IDLE_WINDOW_S / 1e3:10.1f}',
          flush=True)


def main(argv=None):
    """Fly the solo reference, then each fleet in each layout; print; return the status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--depth', type=float, default=100.0, help='m (default 100)')
    parser.add_argument('--fleets', type=int, nargs='+', default=FLEETS)
    parser.add_argument('--layouts', nargs='+', choices=VEHICLE_PROCESSES,
                        default=list(VEHICLE_PROCESSES))
    parser.add_argument('--executors', nargs='+', choices=CHOICES, default=['lean'],
                        help=f"the node processes' executors ({SWITCH}), each flown in turn")
    parser.add_argument('--no-discovery', action='store_true',
                        help='skip the discovery measurement of idle fleets')
    parser.add_argument('--quick', action='store_true',
                        help='10 m, fleets of 1 and 2, combined, no discovery')
    args = parser.parse_args(argv)
    if args.quick:
        args.depth, args.fleets, args.no_discovery = 10.0, [1, 2], True
        args.layouts = args.layouts[:1]
    os.environ[SWITCH] = args.executors[0]
    _, private = lo_bytes()
    print(f'load average before: {" ".join(f"{v:.2f}" for v in os.getloadavg())} '
          f'({os.cpu_count()} cores, shared); domain {DOMAIN_ID}; lo '
          + ("in a network namespace of its own: its bytes are this benchmark's" if private
             else "shared with the host: its bytes include other processes'"))
    with tempfile.TemporaryDirectory(prefix='bench_fleet_') as scratch:
        solo = run_mission(args.depth, bag_dir=f'{scratch}/solo', domain_id=DOMAIN_ID,
                           timeout_s=900.0, real_time_factor=0.0, plant_parameters={
                               'command_wait_s': FLEET_COMMAND_WAIT_S,
                               'plan_wait_s': FLEET_PLAN_WAIT_S})
        end_s = solo.t_f_s + 1.0
        reference = relative_states(f'{scratch}/solo', solo.plan_start_s,
                                    solo.plan_start_s + end_s)
        print(f'solo {args.depth:g} m (plant node): wall {solo.wall_time_s:.1f} s, '
              f'{len(reference)} states from the plan start')
        print('vehicles  layout    executor  wall_s  wall_s/sim_s  cpu_ms/vehicle_tick:nodes  '
              'runner'
              '  participants  nodes  lo_MB  lost  missed  bit_identical')
        ok, figures = True, {}
        for count in args.fleets:
            for layout in args.layouts:
                for executor in args.executors:
                    os.environ[SWITCH] = executor
                    flown, figures[count, layout, executor] = fly_fleet(
                        count, layout, args.depth, f'{scratch}/fleet{count}_{layout}_{executor}',
                        end_s, reference, executor)
                    ok = flown and ok
        print_ratios(figures, args.executors)
        os.environ[SWITCH] = args.executors[0]
        if args.no_discovery:
            return finish(ok)
        print('discovery alone (no world): participants (this probe included), wall s until '
              'the graph has every node,\nkB on lo until then, kB/s on lo over the next '
              f'{IDLE_WINDOW_S:g} s')
        print('vehicles  layout    participants  up_s  kB_until_up  kB/s_idle')
        for count in args.fleets:
            for layout in args.layouts:
                idle_discovery(count, layout, scratch)
    return finish(ok)


def finish(ok):
    """Print the load average and whether the targets were met; return the exit status."""
    print(f'load average after: {" ".join(f"{v:.2f}" for v in os.getloadavg())}')
    print('targets met' if ok else 'TARGET MISSED')
    return 0 if ok else 1


if __name__ == '__main__':
    start = time.monotonic()
    status = main()
    print(f'bench wall time {time.monotonic() - start:.0f} s')
    sys.exit(status)
