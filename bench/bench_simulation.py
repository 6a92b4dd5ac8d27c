"""Benchmark the offline simulation: Monte Carlo (Table 1), hold comparison, linear baseline."""

import argparse
import os
import sys

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import time  # noqa: E402

from scipy.optimize import brentq  # noqa: E402

from subdive_ros.core.fitted_laws import load_laws  # noqa: E402
from subdive_ros.core.model import DepthModel  # noqa: E402
from subdive_ros.core.planner import plan_maneuver  # noqa: E402
from subdive_ros.core.search import ManeuverRequest  # noqa: E402
from subdive_ros.studies.linear_baseline import (analytic_reach_time_s,  # noqa: E402
                                                 default_omega_per_s, LinearBaseline,
                                                 PAPER_SURFACING_TIMES_S)
from subdive_ros.studies.monte_carlo import PAPER_TABLE_1, run_monte_carlo  # noqa: E402
from subdive_ros.studies.simulation import (simulate_feedforward,  # noqa: E402
                                            simulate_linear_baseline)

MODEL = DepthModel()


def bench_monte_carlo(n_runs):
    """Print the wall time and the Table 1 statistics of ``n_runs`` next to the paper's."""
    result = run_monte_carlo(n_runs=n_runs, model=MODEL)
    summary = result.to_dict()
    print(f'Monte Carlo: {summary["runs"]} runs (h0 uniform in [100, 1000] m, 10 Hz mean '
          f'hold) in {summary["wall_time_s"]:.2f} s wall; methods {summary["methods"]}')
    print(f'  {"final error":26s} {"ours mean / min / max":40s} paper mean / min / max')
    for name, paper in PAPER_TABLE_1.items():
        ours = summary[name]
        print(f'  {name:26s} {ours["mean"]:+.3e} {ours["min"]:+.3e} {ours["max"]:+.3e}'
              f'     {paper["mean"]:+.3e} {paper["min"]:+.3e} {paper["max"]:+.3e}')
    print(f'  max |depth error| {summary["max_abs_depth_error_m"]:.3e} m (target < 7e-4 m)')
    print(f'  maneuver lengths {summary["duration_s"]["min"]:.1f}-'
          f'{summary["duration_s"]["max"]:.1f} s, surfacing (0.1 m) '
          f'{summary["surfacing_time_s"]["min"]:.1f}-{summary["surfacing_time_s"]["max"]:.1f}'
          f' s (paper: 580-1359 s)')
    print(f'  max |u| {summary["max_abs_u_mps3"]:.6e} m/s^3 (u_max {MODEL.u_max:g}), '
          f'runs over u_max: {summary["runs_over_u_max"]}')


def bench_holds():
    """Print the final depth error at 100 m: continuous, mean hold and naive hold at 10 Hz."""
    plan = plan_maneuver(ManeuverRequest(100.0, model=MODEL), 'fitted', load_laws())
    trajectory = plan.trajectory
    print(f'100 m maneuver ({plan.method}), t_f = {trajectory.duration_s:.1f} s:')
    for label, kwargs in (('continuous input', {}),
                          ('10 Hz mean hold', {'control_period_s': 0.1}),
                          ('10 Hz sample hold (naive)', {'control_period_s': 0.1,
                                                         'hold': 'sample'})):
        started = time.perf_counter()
        result = simulate_feedforward(trajectory, MODEL, **kwargs)
        elapsed_ms = (time.perf_counter() - started) * 1e3
        print(f'  {label:26s} final depth error {result.final_error[0]:+.3e} m, '
              f'velocity {result.final_error[1]:+.3e} m/s ({elapsed_ms:.1f} ms)')


def bench_linear_baseline():
    """Print the baseline's surfacing times from 100 m next to the paper's."""
    omega = default_omega_per_s(MODEL, 100.0)
    print(f'Linear baseline, triple pole, default omega = {omega:.6f} 1/s '
          f'(peak |u| = u_max at t = 0); paper: {PAPER_SURFACING_TIMES_S[0]:.0f} s '
          f'(abstract), about {PAPER_SURFACING_TIMES_S[1]:.0f} s (section 4)')
    for factor in (1.0, 1.5, 2.0, 3.0):
        free, clipped = (simulate_linear_baseline(LinearBaseline(factor * omega, MODEL, saturate),
                                                  duration_s=5000.0)
                         for saturate in (False, True))
        print(f'  omega x {factor:.1f}: unsaturated {free.surfacing_time_s:7.1f} s (peak |u| '
              f'{free.max_abs_u / MODEL.u_max:5.2f} u_max), saturated at u_max '
              f'{clipped.surfacing_time_s:7.1f} s (shallowest depth '
              f'{min(clipped.states[0]):+.3g} m)')
    for paper_time in PAPER_SURFACING_TIMES_S:
        matching = brentq(lambda w, t=paper_time: analytic_reach_time_s(w) - t, 1e-4, 1.0)
        print(f'  an unsaturated triple pole surfacing in {paper_time:.0f} s needs omega = '
              f'{matching:.6f} 1/s and peaks at {(matching / omega) ** 3:.2f} u_max')


def main(argv=None):
    """Parse the arguments and run the three benchmarks."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--quick', action='store_true', help='100 Monte Carlo runs, not 1000')
    parser.add_argument('--runs', type=int, help='Monte Carlo runs (1000; 100 with --quick)')
    args = parser.parse_args(argv)
    runs = args.runs or (100 if args.quick else 1000)
    if runs < 1:
        parser.error('need --runs >= 1')
    bench_monte_carlo(runs)
    bench_holds()
    bench_linear_baseline()
    return 0


if __name__ == '__main__':
    sys.exit(main())
