"""
Benchmark robustness campaigns: the three engines, one and two processes, memory, targets.

Prints, from one run of this script, with the machine's load before and after:

- ms of CPU a run for the loop engine (``LOOP_RUNS`` runs), the numpy batch engine and
  the compiled engine (the same ``BATCH_RUNS`` runs), and whether they agree (1e-9);
- numba's compile time, cold (an empty cache) and warm (loaded from it), each in a
  fresh process: import and one run;
- runs per second of ``RUNS`` runs on 1 and on 2 processes (``run_robustness``), the
  campaign's table and targets, and the target scenario's harsher variant on 200 runs;
- the peak RSS of this process and of the largest worker (sampled from ``/proc``).

``python bench/bench_campaign.py [RUNS [BATCH_RUNS [LOOP_RUNS]]]`` (20000, 2000, 3).
"""

import argparse
from dataclasses import replace
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import numpy as np  # noqa: E402
from subdive_ros.studies.campaign import run_robustness  # noqa: E402
from subdive_ros.studies.robustness import (format_robustness_table,  # noqa: E402
                                            robustness_to_dict, RobustnessConfig, targets_met)

FIELDS = ('final_errors', 'min_depths_m', 'max_abs_u', 'saturated_share')
FIRST_RUN = ('import time; started = time.perf_counter(); '
             'from subdive_ros.studies.campaign import simulate_chunk; '
             'from subdive_ros.studies.robustness import RobustnessConfig; '
             'simulate_chunk(RobustnessConfig(n_runs=1), 0, 1); '
             'print(time.perf_counter() - started)')


def load():
    """Return the 1-minute load average and the number of cores, as text."""
    return f'load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores'


def cpu_per_run(config):
    """Return ``(result, ms of CPU a run)`` of ``config`` flown in this process."""
    cpu = time.process_time()
    result = run_robustness(config)
    return result, 1e3 * (time.process_time() - cpu) / config.n_runs


def largest_gap(a, b, runs):
    """Return the largest difference of ``FIELDS`` between two results' first ``runs``."""
    return max(float(np.max(np.abs(getattr(getattr(a, m), f)[..., :runs]
                                   - getattr(getattr(b, m), f)[..., :runs])))
               for m in ('open_loop', 'closed_loop') for f in FIELDS)


def statistics_gap(a, b):
    """Return the largest difference between two results' summary numbers."""
    def numbers(summary):
        if isinstance(summary, dict):
            return [v for k, s in sorted(summary.items()) if k != 'wall_time_s'
                    for v in numbers(s)]
        return [float(summary)] if isinstance(summary, (int, float, bool)) else []
    return max(abs(x - y) for x, y in zip(numbers(robustness_to_dict(a)),
                                          numbers(robustness_to_dict(b))))


def compile_times():
    """Return numba's ``(cold, warm)`` seconds to import and fly one run, in new processes."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        return tuple(float(subprocess.run([sys.executable, '-c', FIRST_RUN], env=env,
                                          capture_output=True, text=True,
                                          check=True).stdout) for _ in range(2))


class WorkerMemory:
    """The largest peak RSS (``VmHWM``) of this process's descendants, sampled [MB]."""

    def __init__(self, interval_s=0.2):
        self.peak_mb = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, args=(interval_s,), daemon=True)
        self._thread.start()

    def _sample(self, interval_s):
        while not self._stop.wait(interval_s):
            for pid in _descendants(os.getpid()):
                try:
                    with open(f'/proc/{pid}/status', encoding='ascii') as status:
                        for line in status:
                            if line.startswith('VmHWM:'):
                                self.peak_mb = max(self.peak_mb, int(line.split()[1]) / 1024)
                except OSError:
                    continue

    def stop(self):
        """Stop sampling; return the peak [MB]."""
        self._stop.set()
        self._thread.join()
        return self.peak_mb


def _descendants(root):
    """Return the pids whose ancestry in ``/proc`` reaches ``root``."""
    parents = {}
    for entry in os.listdir('/proc'):
        if entry.isdigit():
            try:
                with open(f'/proc/{entry}/stat', encoding='ascii') as stat:
                    parents[int(entry)] = int(stat.read().rsplit(')', 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
    found, frontier = set(), {root}
    while frontier:
        frontier = {pid for pid, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


def main(runs=20_000, batch_runs=2000, loop_runs=3):
    """Run the benchmark; return 0 if the targets hold and the engines agree."""
    print(f'before: {load()}')
    cold, warm = compile_times()
    print(f'numba: import and first run {cold:.1f} s cold (empty cache), {warm:.1f} s warm')
    config = RobustnessConfig(n_runs=batch_runs)
    compiled, compiled_ms = cpu_per_run(config)
    batch, batch_ms = cpu_per_run(replace(config, engine='batch'))
    loop, loop_ms = cpu_per_run(replace(config, n_runs=loop_runs, batch_size=loop_runs,
                                        engine='loop'))
    gaps = (largest_gap(compiled, loop, loop_runs), largest_gap(compiled, batch, batch_runs),
            statistics_gap(compiled, batch))
    agree = max(gaps) <= 1e-9
    print(f'CPU a run: loop {loop_ms:.0f} ms ({loop_runs} runs), numpy batch '
          f'{batch_ms:.2f} ms, compiled {compiled_ms:.2f} ms ({batch_runs} runs, one '
          f'process); compiled vs loop {gaps[0]:.1e}, vs batch {gaps[1]:.1e}, statistics '
          f'{gaps[2]:.1e}: {"agree" if agree else "DO NOT AGREE"} to 1e-9')
    memory = WorkerMemory()
    rates = {}
    for workers in (1, 2):
        wall = time.perf_counter()
        result = run_robustness(replace(RobustnessConfig(), n_runs=runs), workers=workers)
        wall = time.perf_counter() - wall
        rates[workers] = runs / wall
        print(f'{workers} process(es): {runs} runs in {wall:.1f} s, {rates[workers]:.0f} '
              f'runs/s ({load()})')
    worker_mb = memory.stop()
    print(format_robustness_table(result))
    held = all(targets_met(result).values())
    harsh = RobustnessConfig(dispersions=replace(RobustnessConfig().dispersions,
                                                 slow_disturbance_fraction=0.025,
                                                 slow_disturbance_time_constant_s=300.0))
    print('harsher, for information: slow part 2.5 % u_max, 300 s')
    print(format_robustness_table(run_robustness(harsh)))
    own_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f'targets {"HOLD" if held else "DO NOT HOLD"}; 2 processes / 1: '
          f'{rates[2] / rates[1]:.2f}x; peak RSS {own_mb:.0f} MB this process, '
          f'{worker_mb:.0f} MB the largest worker; after: {load()}')
    return 0 if held and agree else 1


def parse(argv=None):
    """Return ``main``'s sizes from the command line (``--quick``: a small campaign)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('runs', type=int, nargs='?', default=20_000)
    parser.add_argument('batch_runs', type=int, nargs='?', default=2000)
    parser.add_argument('loop_runs', type=int, nargs='?', default=3)
    parser.add_argument('--quick', action='store_true', help='2000 runs, 500, 1')
    args = parser.parse_args(argv)
    return (2000, 500, 1) if args.quick else (args.runs, args.batch_runs, args.loop_runs)


if __name__ == '__main__':
    sys.exit(main(*parse()))
