"""Benchmark the min-time planner: its ratio to the bound, planning times, the switch grid."""

import argparse
import os
import sys
import time

import numpy as np
from subdive_ros.core.min_time import DEFAULT_RATE_LIMIT_PER_S, plan_min_time, time_optimal_bound
from subdive_ros.core.search import ManeuverRequest
from subdive_ros.studies.planner_comparison import (compare_planners, format_comparison,
                                                    rate_limit_sweep)
from subdive_ros.studies.switch_grid import GOAL_RATIO, grid_rows

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

N_PLANS = 50
QUICK_PLANS = 10


def print_ratios():
    """Print min-time over bound at 100 m and 1000 m with the default rate limit."""
    print(f'rate limit {DEFAULT_RATE_LIMIT_PER_S:g} m/s^3 per s')
    for depth_m, target in ((100.0, 1.02), (1000.0, 1.01)):
        request = ManeuverRequest(start_depth_m=depth_m)
        plan = plan_min_time(request).duration_s
        bound = time_optimal_bound(request).total_time_s
        print(f'  {depth_m:6.0f} m: min-time {plan:8.2f} s, bound {bound:8.2f} s, '
              f'ratio {plan / bound:.5f} (target <= {target})')


def print_planning_time(n_plans):
    """Print the median and worst time to plan from ``n_plans`` varied starts."""
    rng = np.random.default_rng(6)
    durations, cpu = [], []
    for _ in range(n_plans):
        request = ManeuverRequest(start_depth_m=rng.uniform(100.0, 1000.0),
                                  target_depth_m=rng.uniform(0.0, 50.0),
                                  start_velocity_mps=rng.uniform(-0.1, 0.1))
        started, started_cpu = time.perf_counter(), time.process_time()
        plan_min_time(request)
        durations.append(time.perf_counter() - started)
        cpu.append(time.process_time() - started_cpu)
    print(f'planning time over {n_plans} plans: median {1e3 * np.median(durations):.1f} ms, '
          f'max {1e3 * np.max(durations):.1f} ms (CPU time: median '
          f'{1e3 * np.median(cpu):.1f} ms, max {1e3 * np.max(cpu):.1f} ms; goal < 50 ms)')


def print_bound_time():
    """Print the median time of the bang-bang bound from a moving start."""
    request = ManeuverRequest(start_depth_m=300.0, start_velocity_mps=0.05)
    durations = []
    for _ in range(9):
        started = time.perf_counter()
        time_optimal_bound(request)
        durations.append(time.perf_counter() - started)
    print(f'bound from 300 m at 0.05 m/s: median {1e3 * np.median(durations):.1f} ms')


def print_grid():
    """Print min-time / bound over the grid of switch states, and the planning times."""
    rows = grid_rows()
    ratios = np.array([np.inf if r['ratio'] is None else r['ratio'] for r in rows])
    times = np.array([r['plan_ms'] for r in rows])
    print(f'switch grid: {len(rows)} cases, {np.sum(ratios <= GOAL_RATIO)} within '
          f'{GOAL_RATIO}x the bound, {np.sum(ratios <= 1.10)} within 1.10x, worst '
          f'{np.max(ratios):.4f}; planning median {np.median(times):.1f} ms, '
          f'max {np.max(times):.1f} ms')
    for row, ratio in zip(rows, ratios):
        if ratio > GOAL_RATIO:
            print(f'  {row["label"]:>26}: bound {row["bound_s"]:7.1f} s, '
                  f'min-time {row["min_time_s"] or float("nan"):7.1f} s, ratio {ratio:.4f}')


def print_sweep(depth_m=100.0):
    """Print the gap to the bound for several rate limits."""
    print(f'rate-limit sweep at {depth_m:g} m:')
    for entry in rate_limit_sweep(depth_m, (2.5e-6, 5e-6, 1e-5, 5e-5)):
        print(f'  rate {entry["rate_per_s"]:8.2e}/s: {entry["min_time_s"]:8.2f} s, '
              f'gap {entry["gap_s"]:6.2f} s, ratio {entry["ratio"]:.5f}')


def main(argv=None):
    """Parse the arguments, run the benchmark and print its report."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--quick', action='store_true',
                        help=f'{QUICK_PLANS} timed plans, not {N_PLANS}')
    args = parser.parse_args(argv)
    print_ratios()
    print_planning_time(QUICK_PLANS if args.quick else N_PLANS)
    print_bound_time()
    print_grid()
    print_sweep()
    print('comparison (surfacing from rest):')
    print(format_comparison(compare_planners()))
    return 0


if __name__ == '__main__':
    sys.exit(main())
