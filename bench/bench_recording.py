"""
Benchmark lossless recording under load: missions flown beside a CPU hog on both cores.

Starts two ``yes > /dev/null`` (stopped in every outcome), flies ``--missions`` (default
20) ``subdive mission --depth 100`` missions at real-time factor ``--rtf`` (default: the
mission's; 0 is the hardest case, the lockstep unpaced), and for each prints the
runner's lost messages, whether the bag's ``/state`` stamps form an unbroken 0.1 s grid
from the first to the last state (checked from the bag itself), how many ticks the plant
waited for the recorder (its last ``recorder_waits`` in the bag) and the wall time.
``--no-hog`` flies the same missions without the hog, for the wall-time cost. Exit
status 1 if any mission lost a message or has a gap.
"""

import argparse
import os
from pathlib import Path
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from domains import bench_domain_id  # noqa: E402 -- after the environment above
import numpy as np  # noqa: E402
from subdive_ros.mission import read_bag, run_mission, state_series  # noqa: E402
from subdive_ros.mission.runner import DEFAULT_REAL_TIME_FACTOR  # noqa: E402

DEPTH_M = 100.0
PERIOD_S = 0.1
HOGS = 2


def grid_gaps(bag):
    """Return how many 0.1 s ticks are missing or repeated among the bag's ``/state``."""
    times, _ = state_series(bag)
    ticks = np.round(times / PERIOD_S).astype(int)
    steps = np.diff(ticks)
    return int(np.sum(np.abs(steps - 1))), int(ticks.size)


def recorder_waits(bag):
    """Return the plant's last reported ``recorder_waits`` in the bag (0 if none)."""
    waits = [int(pair.value) for _, _, msg in bag.get('/diagnostics', [])
             for status in msg.status if status.name == 'plant'
             for pair in status.values if pair.key == 'recorder_waits']
    return waits[-1] if waits else 0


def fly(missions, domain_id, scratch, real_time_factor):
    """Fly the missions; return ``[(lost, gaps, states, wall s)]`` and print each."""
    results = []
    for index in range(missions):
        bag_dir = scratch / f'bag_{index}'
        started = time.monotonic()
        summary = run_mission(DEPTH_M, bag_dir=bag_dir, domain_id=domain_id,
                              real_time_factor=real_time_factor)
        wall_s = time.monotonic() - started
        bag = read_bag(bag_dir, decode=('/state', '/diagnostics'))
        gaps, states = grid_gaps(bag)
        lost = sum(summary.lost_messages.values())
        results.append((lost, gaps, states, wall_s))
        where = {t: n for t, n in summary.lost_messages.items() if n}
        print(f'mission {index + 1:2d}: lost {lost}{f" {where}" if where else ""}, '
              f'/state grid gaps {gaps} '
              f'({states} states), plant waited for the recorder {recorder_waits(bag)} '
              f'times, final depth {summary.final_depth_m:+.2e} m, '
              f'wall {wall_s:.1f} s', flush=True)
        shutil.rmtree(bag_dir)
    return results


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--missions', type=int, default=20)
    parser.add_argument('--no-hog', action='store_true', help='fly without the CPU hog')
    parser.add_argument('--rtf', type=float, default=DEFAULT_REAL_TIME_FACTOR,
                        help='real-time factor of the plant (0: unpaced)')
    args = parser.parse_args()
    domain_id = bench_domain_id()
    scratch = Path(tempfile.mkdtemp(prefix='subdive_bench_recording_'))
    hogs = []
    try:
        if not args.no_hog:
            hogs = [subprocess.Popen(['yes'], stdout=subprocess.DEVNULL)
                    for _ in range(HOGS)]
        results = fly(args.missions, domain_id, scratch, args.rtf)
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
        shutil.rmtree(scratch, ignore_errors=True)
    walls = [wall for *_, wall in results]
    bad = [i + 1 for i, (lost, gaps, _, _) in enumerate(results) if lost or gaps]
    print(f'{len(results)} missions at rtf {args.rtf:g} '
          f'{"without" if args.no_hog else "beside"} {HOGS} x yes: '
          f'lost {sum(r[0] for r in results)} messages in all, grid gaps '
          f'{sum(r[1] for r in results)}; wall time mean {statistics.mean(walls):.1f} s, '
          f'min {min(walls):.1f} s, max {max(walls):.1f} s'
          + (f'; FAILED missions {bad}' if bad else ''))
    return 1 if bad else 0


if __name__ == '__main__':
    sys.exit(main())
