"""Benchmark a mission over DDS: the command timed, final states across real-time factors."""

import argparse
import json
import math
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from domains import bench_domain_id  # noqa: E402 -- after the environment above
import numpy as np  # noqa: E402
from subdive_ros.core.model import DepthModel  # noqa: E402
from subdive_ros.core.plan import plan_from_fields  # noqa: E402
from subdive_ros.mission import read_bag, run_mission, state_series  # noqa: E402
from subdive_ros.studies.simulation import simulate_feedforward  # noqa: E402

DEPTH_M = 100.0
QUICK_DEPTH_M = 10.0
PERIOD_S = 0.1
FACTORS = (20.0, 200.0, 0.0)
QUICK_FACTORS = (200.0, 0.0)
TOLERANCE_M = 1e-3
WALL_TARGET_S = 20.0
"""The target for the whole ``subdive mission --depth 100`` command; other depths report."""
RUNS = 3
QUICK_RUNS = 1
DOMAIN_ID = bench_domain_id()


def final_state(summary, bag):
    """Return the bag's state at the first tick at or after plan start + t_f."""
    times, states = state_series(bag)
    end_s = summary.plan_start_s + math.ceil(summary.t_f_s / PERIOD_S - 1e-9) * PERIOD_S
    index = int(np.argmin(np.abs(times - end_s)))
    return states[:3, index]


def offline_final_state(summary):
    """Return the final state of the offline sampled (10 Hz, mean-hold) simulation."""
    fields = summary.plan_fields
    plan = plan_from_fields(fields, DepthModel(fields['damping'], fields['u_limit']))
    result = simulate_feedforward(plan.trajectory, control_period_s=PERIOD_S)
    return result.states[:, -1]


def time_the_command(depth_m, runs):
    """Run ``subdive mission --depth D --json`` ``runs`` times; return whether all met."""
    ok, walls = True, []
    command = [str(Path(sys.executable).with_name('subdive')), 'mission', '--depth',
               f'{depth_m:g}', '--json', '--domain-id', str(DOMAIN_ID)]
    for run in range(runs):
        start = time.monotonic()
        done = subprocess.run(command, capture_output=True, text=True, timeout=600)
        walls.append(time.monotonic() - start)
        if done.returncode != 0:
            print(f'subdive mission failed ({done.returncode}): {done.stderr}')
            return False
        summary = json.loads(done.stdout)
        lost = sum(summary['lost_messages'].values())
        print(f'subdive mission --depth {depth_m:g}, run {run + 1}: {walls[-1]:.2f} s wall '
              f'(start-up {summary["startup_wall_s"]:.2f}, maneuver '
              f'{summary["maneuver_wall_s"]:.2f}), final |depth| '
              f'{abs(summary["final_depth_m"]):.3e} m, max |u| {summary["max_abs_u"]:.6e}, '
              f'lost {lost}')
        ok &= (abs(summary['final_depth_m']) < TOLERANCE_M
               and summary['max_abs_u'] <= summary['u_max'] and lost == 0)
    target = f' (target < {WALL_TARGET_S:g} s)' if depth_m == DEPTH_M else ''
    print(f'wall time of the command: median {statistics.median(walls):.2f} s, max '
          f'{max(walls):.2f} s{target}\n')
    return ok and (depth_m != DEPTH_M or max(walls) < WALL_TARGET_S)


def main(argv=None):
    """Parse the arguments, run the missions, print the figures, return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--quick', action='store_true',
                        help=f'{QUICK_RUNS} timed run from {QUICK_DEPTH_M:g} m, real-time '
                             f'factors {QUICK_FACTORS}')
    args = parser.parse_args(argv)
    depth_m = QUICK_DEPTH_M if args.quick else DEPTH_M
    ok = time_the_command(depth_m, QUICK_RUNS if args.quick else RUNS)
    finals = {}
    with tempfile.TemporaryDirectory() as scratch:
        for factor in QUICK_FACTORS if args.quick else FACTORS:
            bag_dir = Path(scratch) / f'bag_{factor:g}'
            summary = run_mission(depth_m, bag_dir=bag_dir, real_time_factor=factor,
                                  domain_id=DOMAIN_ID, timeout_s=600.0)
            bag = read_bag(bag_dir)
            finals[factor] = final_state(summary, bag)
            label = f'rtf {factor:g}' if factor else 'rtf unpaced'
            print(f'{label:>12}: final |depth| {abs(summary.final_depth_m):.3e} m, '
                  f'max |u| {summary.max_abs_u:.6e} (u_max {summary.u_max:.1e}), wall '
                  f'{summary.wall_time_s:.1f} s (start-up {summary.startup_wall_s:.1f}, '
                  f'maneuver {summary.maneuver_wall_s:.1f}), achieved rtf '
                  f'{summary.achieved_real_time_factor:.1f}')
            ok &= abs(summary.final_depth_m) < TOLERANCE_M
            ok &= summary.max_abs_u <= summary.u_max
            offline = offline_final_state(summary)
    for factor, state in finals.items():
        gap = np.abs(state - offline)
        print(f'rtf {factor:g}: final state {state} vs offline {offline}: |diff| {gap}')
        ok &= gap[0] < TOLERANCE_M
    spread = max(abs(a[0] - b[0]) for a in finals.values() for b in finals.values())
    print(f'final depth spread across factors: {spread:.3e} m')
    ok &= spread < TOLERANCE_M
    lost = summary.lost_messages
    print(f'highest factor (achieved {summary.achieved_real_time_factor:.1f}): bag counts '
          f'{summary.bag_counts}, received {summary.received_counts}, lost {lost}')
    ok &= not any(lost.values())
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
