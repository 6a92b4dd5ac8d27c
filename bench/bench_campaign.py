"""
Benchmark the robustness campaign: batch engine vs the per-run reference, side by side.

Prints, from one run of this script: the machine's load, the batch engine's wall and CPU
time for ``RUNS`` runs (both loops) with the targets and the worst share of samples at
``u_max``, the reference engine (``--engine loop``) timed on ``LOOP_RUNS`` of the same
runs and checked against the batch engine's numbers for them, the per-run cost ratio,
and the peak RSS. ``python bench/bench_campaign.py [RUNS [LOOP_RUNS [WORKERS]]]``;
WORKERS > 0 also flies the campaign on a local Dask cluster of that many processes.
"""

from dataclasses import replace
import os
import resource
import sys
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import numpy as np  # noqa: E402
from subdive_ros.cli.campaign_runner import campaign_client  # noqa: E402
from subdive_ros.studies.campaign import run_on_dask, run_robustness  # noqa: E402
from subdive_ros.studies.robustness import (format_robustness_table,  # noqa: E402
                                            RobustnessConfig, targets_met)


def timed(function, *args):
    """Return ``(result, wall s, CPU s of this process)``."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = function(*args)
    return result, time.perf_counter() - wall, time.process_time() - cpu


def load():
    """Return the 1-minute load average and the number of cores, as text."""
    return f'load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores'


def main(runs=20_000, loop_runs=3, workers=0):
    """Run the comparison; return 0 if the targets hold and the engines agree."""
    config = RobustnessConfig(n_runs=runs)
    print(f'before: {load()}')
    result, wall, cpu = timed(run_robustness, config)
    print(format_robustness_table(result))
    share = float(np.max(result.closed_loop.saturated_share))
    held = all(targets_met(result).values())
    print(f'batch engine: {runs} runs in {wall:.1f} s wall, {cpu:.1f} s CPU '
          f'({1e3 * wall / runs:.2f} ms a run wall, {1e3 * cpu / runs:.2f} ms CPU); '
          f'targets {"HOLD" if held else "DO NOT HOLD"}; closed loop at u_max in at most '
          f'{share:.3%} of the samples of a run (runs above 1 %: '
          f'{int(np.count_nonzero(result.closed_loop.saturated_share > 0.01))}); '
          f'{result.searched_runs} plans by the reference search, '
          f'{result.reflown_runs} runs re-flown')
    subset = replace(config, n_runs=loop_runs, batch_size=loop_runs)
    loop, loop_wall, loop_cpu = timed(run_robustness, replace(subset, engine='loop'))
    same = all(np.allclose(getattr(loop, m).final_errors,
                           getattr(result, m).final_errors[:, :loop_runs], rtol=1e-9,
                           atol=1e-9) for m in ('open_loop', 'closed_loop'))
    print(f'loop engine: {loop_runs} runs in {loop_wall:.1f} s wall, {loop_cpu:.1f} s CPU '
          f'({loop_cpu / loop_runs:.2f} s CPU a run); same numbers as the batch engine: '
          f'{"yes" if same else "NO"}')
    print(f'per-run cost ratio loop / batch: {(loop_cpu / loop_runs) / (cpu / runs):.0f}x CPU, '
          f'{(loop_wall / loop_runs) / (wall / runs):.0f}x wall')
    if workers:
        started = time.perf_counter()
        with campaign_client(workers, None, 60.0) as client:
            client.wait_for_workers(workers)
            start_wall = time.perf_counter() - started
            _, dask_wall, _ = timed(run_on_dask, config, client)
        print(f'dask, {workers} local workers (subdive montecarlo --workers {workers}): '
              f'{runs} runs in {dask_wall:.1f} s wall, after {start_wall:.1f} s to start them')
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f'peak RSS {peak_mb:.0f} MB (this process); after: {load()}')
    return 0 if held and same else 1


if __name__ == '__main__':
    sys.exit(main(*(int(a) for a in sys.argv[1:4])))
