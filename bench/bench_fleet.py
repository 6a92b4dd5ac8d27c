"""
Benchmark fleets of 1, 2, 4 and 8 vehicles of 100 m in one world (issue 12 targets).

Each fleet is flown as ``subdive mission --depth 100 100 ...`` flies it (``run_fleet``, the
CLI's default real-time factor). Prints per fleet: wall seconds (all of it, start-up
included), wall seconds per simulated second during the maneuver, CPU seconds of all the
node processes per vehicle tick (start-up included), the DDS participants (one per
process: the world carries every vehicle's plant in one; the runner adds one witness per
vehicle), messages lost, answers the plants missed (a broken lockstep), and whether every
vehicle's states equal, to the bit, those of the same vehicle flown alone
(``run_mission``). The load average is printed before and after: the machine is shared.
Exit status 1 if a target is missed: 4 vehicles under 60 s of wall time, every result
bit-identical to the solo run, 0 messages lost.
"""

import os
import resource
import sys
import tempfile
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from subdive_ros.mission import read_bag, run_fleet, run_mission  # noqa: E402
from subdive_ros.mission.fleet import FLEET_COMMAND_WAIT_S, FLEET_PLAN_WAIT_S  # noqa: E402

DEPTH_M = 100.0
FLEETS = (1, 2, 4, 8)
STEP_S = 0.1
WALL_TARGET_S = 60.0
TARGET_FLEET = 4
DOMAIN_ID = 200 + os.getpid() % 30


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


def children_cpu_s():
    """Return the CPU seconds (user + system) of every reaped child process so far."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def main():
    """Fly the solo reference, then each fleet; print the figures; return the exit status."""
    print(f'load average before: {" ".join(f"{v:.2f}" for v in os.getloadavg())} '
          f'({os.cpu_count()} cores, shared)')
    with tempfile.TemporaryDirectory(prefix='bench_fleet_') as scratch:
        solo = run_mission(DEPTH_M, bag_dir=f'{scratch}/solo', domain_id=DOMAIN_ID,
                           timeout_s=900.0, plant_parameters={
                               'command_wait_s': FLEET_COMMAND_WAIT_S,
                               'plan_wait_s': FLEET_PLAN_WAIT_S})
        end_s = solo.t_f_s + 1.0
        reference = relative_states(f'{scratch}/solo', solo.plan_start_s,
                                    solo.plan_start_s + end_s)
        print(f'solo 100 m (plant node): wall {solo.wall_time_s:.1f} s, '
              f'{len(reference)} states from the plan start')
        ok = True
        print('vehicles  wall_s  wall_s/sim_s  cpu_ms/vehicle_tick  participants  '
              'lost  missed  bit_identical')
        for count in FLEETS:
            cpu_before = children_cpu_s()
            bag = f'{scratch}/fleet{count}'
            fleet = run_fleet([DEPTH_M] * count, bag_dir=bag, domain_id=DOMAIN_ID,
                              timeout_s=900.0)
            cpu_s = children_cpu_s() - cpu_before
            vehicles = fleet.vehicles
            sim_s = max(v.plan_start_s for v in vehicles) + end_s
            maneuver_wall_s = max(v.maneuver_wall_s for v in vehicles)
            lost = sum(sum(v.lost_messages.values()) for v in vehicles)
            missed = sum(fleet.missed_answers)
            identical = sum(relative_states(bag, v.plan_start_s, v.plan_start_s + end_s,
                                            f'/{name}') == reference
                            for name, v in zip(fleet.namespaces, vehicles))
            participants = 2 * count + 2  # planners, controllers, the world, the recorder
            print(f'{count:8d}  {fleet.wall_time_s:6.1f}  {maneuver_wall_s / end_s:12.4f}  '
                  f'{cpu_s * 1e3 / (count * sim_s / STEP_S):19.3f}  '
                  f'{participants:5d} (+{count} runner)  {lost:4d}  {missed:6d}  '
                  f'{identical}/{count}', flush=True)
            ok = ok and lost == 0 and identical == count
            if count == TARGET_FLEET and fleet.wall_time_s >= WALL_TARGET_S:
                print(f'MISSED: {count} vehicles took {fleet.wall_time_s:.1f} s '
                      f'(target {WALL_TARGET_S:g} s)')
                ok = False
    print(f'load average after: {" ".join(f"{v:.2f}" for v in os.getloadavg())}')
    print('targets met' if ok else 'TARGET MISSED')
    return 0 if ok else 1


if __name__ == '__main__':
    start = time.monotonic()
    status = main()
    print(f'bench wall time {time.monotonic() - start:.0f} s')
    sys.exit(status)
