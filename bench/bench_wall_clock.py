"""Benchmark a mission on the wall clock: final state, max |u|, timer jitter, u_ref delay."""

import argparse
import os
import sys
import tempfile

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from domains import bench_domain_id  # noqa: E402 -- after the environment above
import numpy as np  # noqa: E402
from subdive_ros.mission import read_bag, run_mission  # noqa: E402
from subdive_ros.nodes.interfaces import diagnostic_values, stamp_to_ns  # noqa: E402

DEPTH_M = 0.5
QUICK_DEPTH_M = 0.2
PERIOD_S = 0.1
TOLERANCE_M = 1e-3
DOMAIN_ID = bench_domain_id()


def intervals_s(bag, topic):
    """Return the intervals [s] between consecutive stamps of ``topic`` in the bag."""
    stamps = np.array([stamp_to_ns(message.header.stamp) for _, _, message in bag[topic]])
    return np.diff(stamps) * 1e-9


def last_values(bag, name):
    """Return the values of the last ``/diagnostics`` status of node ``name`` in the bag."""
    statuses = [status for _, _, message in bag['/diagnostics'] for status in message.status
                if status.name == name]
    return diagnostic_values(statuses[-1])


def jitter_line(name, intervals):
    """Return one line of a timer's interval statistics [ms]."""
    error_ms = (intervals - PERIOD_S) * 1e3
    return (f'{name:<10} {intervals.size:6d} intervals: mean {intervals.mean() * 1e3:8.3f} ms, '
            f'std {error_ms.std():6.3f} ms, worst {intervals.max() * 1e3:7.1f} ms '
            f'(late by {error_ms.max():.1f} ms), shortest {intervals.min() * 1e3:.1f} ms')


def main(argv=None):
    """Parse the arguments, fly the mission on the wall clock, print state and jitter."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--quick', action='store_true', help=f'{QUICK_DEPTH_M:g} m')
    parser.add_argument('--depth', type=float,
                        help=f'start depth [m] ({DEPTH_M:g}; {QUICK_DEPTH_M:g} with --quick)')
    args = parser.parse_args(argv)
    depth_m = args.depth if args.depth is not None else (
        QUICK_DEPTH_M if args.quick else DEPTH_M)
    if not 0.0 < depth_m <= 1500.0:
        parser.error('need a depth in (0, 1500] m')
    with tempfile.TemporaryDirectory() as scratch:
        bag_dir = os.path.join(scratch, 'bag')
        summary = run_mission(depth_m, bag_dir=bag_dir, domain_id=DOMAIN_ID,
                              wall_clock=True, timeout_s=summary_timeout_s(depth_m))
        bag = read_bag(bag_dir, decode=('/state', '/reference', '/diagnostics'))
        print(f'wall-clock mission from {depth_m:g} m: t_f = {summary.t_f_s:.3f} s, '
              f'{summary.maneuver_wall_s:.1f} s of maneuver wall time')
        print(f'final depth {summary.final_depth_m:+.3e} m, velocity '
              f'{summary.final_velocity_mps:+.3e} m/s, acceleration '
              f'{summary.final_acceleration_mps2:+.3e} m/s^2')
        print(f'max |u_ref| {summary.max_abs_u:.6e} m/s^3 (u_max {summary.u_max:.6e}); '
              f'lost messages {sum(summary.lost_messages.values())}')
        print(jitter_line('controller', intervals_s(bag, '/reference')))
        print(jitter_line('plant', intervals_s(bag, '/state')))
        delay = last_values(bag, 'plant')
        print(f"u_ref transport to the plant: last {float(delay['u_ref_delay_last_ms']):.3f} ms, "
              f"worst {float(delay['u_ref_delay_max_ms']):.3f} ms (applied from when sent)")
    met = (abs(summary.final_depth_m) <= TOLERANCE_M and summary.max_abs_u <= summary.u_max)
    print(f'target |final depth| <= {TOLERANCE_M:g} m, |u| <= u_max: '
          f'{"met" if met else "MISSED"}')
    return 0 if met else 1


def summary_timeout_s(depth_m):
    """Return a wall bound for the mission: t_f grows with depth; 100 m takes ~575 s."""
    return 300.0 + 8.0 * depth_m


if __name__ == '__main__':
    sys.exit(main())
