"""
Robustness campaigns: runs in chunks, on this machine's cores or a Dask cluster, saved.

A campaign of ``n_runs`` is cut into chunks of consecutive run indexes (``chunk_bounds``).
A chunk is planned (``robustness.plan_runs``) and flown by an engine (``compiled_engine``,
``batch_engine``, or ``loop_engine`` one run at a time) into a ``ChunkResult``. Every
random number of a run comes from generators seeded by the campaign seed and that run's
index: a run's result is the same whatever the chunk size, the number of processes or
Dask workers, or which one flew it (or flew it again after another died).

``run_robustness`` flies the chunks here, in this process or a pool of ``workers``
(``local_pool``); ``run_on_dask`` sends them to a ``dask.distributed`` cluster. Both hand
each chunk in campaign order to a sink as it comes in: ``RunsCsv`` writes its rows (one
per run, ``RUN_COLUMNS``). ``replay_run`` flies one run again by the reference engine and
keeps its histories, for a plot.
"""

import concurrent.futures
import contextlib
import csv
from dataclasses import dataclass, replace
import multiprocessing
import os
import time

import numpy as np

from .batch_engine import fly_chunk, ModeRuns
from .compiled_engine import fly_chunk_compiled
from .loop_engine import fly_run
from .robustness import (draw_run, feedback_gain, final_index, HISTORY_PERIOD_S, ModeOutcome,
                         plan_runs, RobustnessResult, water_seed)
from ..core.exponential_profile import ExponentialProfile

ENGINES = ('compiled', 'batch', 'loop')
CHUNK_FLIGHTS = {'compiled': fly_chunk_compiled, 'batch': fly_chunk}
"""How each array engine flies a chunk (``loop`` flies run by run)."""


@dataclass(frozen=True, eq=False)
class ChunkResult:
    """
    The runs ``first .. first + n - 1`` of a campaign: draws, plans, both modes' outcomes.

    ``start_states`` ``(3, n)``; ``durations_s``, ``final_index`` and ``searched``
    ``(2, n)`` per mode (open, closed); ``modes`` ``(open, closed)``
    ``batch_engine.ModeRuns``; ``reflown`` how many runs the batch engine handed back to
    the reference (a gated reading).
    """

    first: int
    start_states: np.ndarray
    plant_damping_per_s: np.ndarray
    constant_disturbance_mps3: np.ndarray
    durations_s: np.ndarray
    final_index: np.ndarray
    searched: np.ndarray
    modes: tuple
    reflown: int = 0


def simulate_chunk(config, first, count, engine=None):
    """Plan and fly runs ``first .. first + count - 1`` of ``config``; return a ``ChunkResult``."""
    engine = config.engine if engine is None else engine
    if engine not in ENGINES:
        raise ValueError(f'engine must be one of {", ".join(ENGINES)}, got {engine!r}')
    draws = [draw_run(config, first + i) for i in range(count)]
    starts = np.array([d.start_state for d in draws]).T
    damping = np.array([d.conditions.plant_damping_per_s for d in draws])
    constant = np.array([d.conditions.constant_disturbance_mps3 for d in draws])
    stride = (max(int(round(HISTORY_PERIOD_S / config.control_period_s)), 1)
              if config.keep_histories else 0)
    if engine in CHUNK_FLIGHTS:
        plans, searched = plan_runs(config, starts)
        durations = np.array([p.t_f_s for p in plans])
        ticks = final_index(config, durations)
        rngs = [np.random.default_rng(water_seed(config, first + i)) for i in range(count)]
        opened, closed, gated = CHUNK_FLIGHTS[engine](
            plans, starts, damping, constant, rngs, draws[0].conditions, config.model,
            config.control_period_s, ticks, feedback_gain(config), config.filter_noise, stride)
        modes = (opened, closed)
        reflown = np.flatnonzero(gated)
        for i in reflown:
            single = _fly_one(config, first + int(i), draws[i], stride)
            modes = tuple(_replaced(mode, i, single.modes[m]) for m, mode in enumerate(modes))
    else:
        singles = [_fly_one(config, first + i, draws[i], stride) for i in range(count)]
        durations = np.hstack([s.durations_s for s in singles])
        ticks = np.hstack([s.final_index for s in singles])
        searched = np.hstack([s.searched for s in singles])
        modes = tuple(_stacked([s.modes[m] for s in singles]) for m in range(2))
        reflown = ()
    return ChunkResult(first, starts, damping, constant, durations, ticks, searched, modes,
                       len(reflown))


def _fly_one(config, index, draw, stride):
    """Plan and fly run ``index`` alone with the reference engine; return a ``ChunkResult``."""
    start = draw.start_state[:, np.newaxis]
    plans, searched = plan_runs(config, start)
    trajectories = tuple(ExponentialProfile(float(p.t_f_s[0]), float(p.k_per_s[0]),
                                            *draw.start_state, float(p.target_depth_m[0]),
                                            model=config.model) for p in plans)
    durations = np.array([[t.duration_s] for t in trajectories])
    ticks = final_index(config, durations)
    modes = fly_run(trajectories, draw.start_state, draw.conditions, water_seed(config, index),
                    config.model, config.control_period_s, ticks[:, 0], feedback_gain(config),
                    config.filter_noise, stride)
    return ChunkResult(index, start, np.array([draw.conditions.plant_damping_per_s]),
                       np.array([draw.conditions.constant_disturbance_mps3]), durations, ticks,
                       searched, modes)


def _stacked(runs):
    """Return one ``ModeRuns`` of the single-run ``ModeRuns`` in ``runs`` (histories padded)."""
    histories = None
    if runs[0].histories is not None:
        rows = max(r.histories[0].shape[0] for r in runs)
        histories = tuple(np.hstack([np.vstack([r.histories[i], np.full(
            (rows - r.histories[i].shape[0], 1), np.nan)]) for r in runs]) for i in range(2))
    return ModeRuns(np.hstack([r.final_states for r in runs]),
                    np.concatenate([r.min_depths_m for r in runs]),
                    np.concatenate([r.max_abs_u for r in runs]),
                    np.concatenate([r.saturated_samples for r in runs]), histories)


def _replaced(mode, i, single):
    """Return ``mode`` with run ``i``'s outcomes taken from the single-run ``single``."""
    final_states = mode.final_states.copy()
    final_states[:, i] = single.final_states[:, 0]
    arrays = [a.copy() for a in (mode.min_depths_m, mode.max_abs_u, mode.saturated_samples)]
    for array, value in zip(arrays, (single.min_depths_m, single.max_abs_u,
                                     single.saturated_samples)):
        array[i] = value[0]
    return ModeRuns(final_states, *arrays, mode.histories)


def chunk_bounds(config, workers=1):
    """
    Return ``[(first, count), ...]`` of the campaign's chunks for ``workers`` processes.

    At most ``batch_size`` runs a chunk, and at least ``CHUNKS_PER_WORKER`` chunks a worker
    when there are runs enough (``MIN_CHUNK_RUNS``): with as many chunks as workers, or
    one, a worker idles while the last chunk flies. A run's result does not depend on it.
    """
    size = max(int(config.batch_size), 1)
    if workers > 1:
        share = -(-config.n_runs // (CHUNKS_PER_WORKER * workers))
        size = min(size, max(share, MIN_CHUNK_RUNS))
    return [(first, min(size, config.n_runs - first))
            for first in range(0, config.n_runs, size)]


CHUNKS_PER_WORKER = 4
MIN_CHUNK_RUNS = 500
"""Below this many runs a chunk, the planner's arrays cost more CPU a run (1.8 ms at 200
runs against 1.0 at 2000, measured)."""


def merge_chunks(config, chunks, wall_time_s):
    """Return the ``RobustnessResult`` of a campaign's ``ChunkResult`` (any order)."""
    chunks = sorted(chunks, key=lambda c: c.first)
    targets = np.array([[0.0, 0.0, 0.0], [config.standoff_m, 0.0, 0.0]])
    outcomes = []
    for mode in range(2):
        runs = [c.modes[mode] for c in chunks]
        final_states = np.hstack([r.final_states for r in runs])
        ticks = np.concatenate([c.final_index[mode] for c in chunks])
        histories = None
        if config.keep_histories:
            histories = _merged_histories([r.histories for r in runs])
        outcomes.append(ModeOutcome(
            np.concatenate([c.durations_s[mode] for c in chunks]),
            final_states - targets[mode][:, np.newaxis], final_states[0],
            np.concatenate([r.min_depths_m for r in runs]),
            np.concatenate([r.max_abs_u for r in runs]),
            np.concatenate([r.saturated_samples for r in runs]) / ticks, histories))
    return RobustnessResult(
        config, np.hstack([c.start_states for c in chunks]),
        np.concatenate([c.plant_damping_per_s for c in chunks]),
        np.concatenate([c.constant_disturbance_mps3 for c in chunks]), *outcomes, wall_time_s,
        int(sum(np.count_nonzero(c.searched) for c in chunks)),
        int(sum(c.reflown for c in chunks)))


def _merged_histories(parts):
    """Return ``{'times_s', 'depth_m', 'u'}`` ``(n_runs, n)`` of the chunks' histories."""
    rows = max(p[0].shape[0] for p in parts)

    def pad(array):
        return np.vstack([array, np.full((rows - array.shape[0], array.shape[1]), np.nan)]).T

    return {'times_s': HISTORY_PERIOD_S * np.arange(rows),
            'depth_m': np.vstack([pad(p[0]) for p in parts]),
            'u': np.vstack([pad(p[1]) for p in parts])}


def run_robustness(config, progress=None, workers=1, sink=None):
    """
    Fly the campaign of ``config`` here; return a ``RobustnessResult``.

    ``workers`` > 1 flies the chunks in that many processes of this machine
    (``local_pool``), else one after another in this one. ``progress`` (optional) is called
    with the number of runs each finished chunk adds, ``sink`` with each ``ChunkResult``
    in campaign order as soon as it and those before it are in (``RunsCsv.add``).
    """
    started = time.perf_counter()
    bounds = chunk_bounds(config, workers)
    ordered = _InOrder(sink)
    if workers > 1 and len(bounds) > 1:
        with local_pool(min(workers, len(bounds))) as pool:
            futures = [pool.submit(simulate_chunk, config, first, count)
                       for first, count in bounds]
            for future in concurrent.futures.as_completed(futures):
                ordered.add(future.result(), progress)
    else:
        for first, count in bounds:
            ordered.add(simulate_chunk(config, first, count), progress)
    return merge_chunks(config, ordered.chunks, time.perf_counter() - started)


@contextlib.contextmanager
def local_pool(workers):
    """
    Yield a ``ProcessPoolExecutor`` of ``workers`` processes forked from a server.

    The server (``forkserver``) has imported this module, numpy, scipy and numba once:
    a worker starts in a fraction of a second, and shares no thread or lock of this
    process. On exit (or an exception) queued chunks are cancelled and the workers end.
    """
    context = multiprocessing.get_context('forkserver')
    context.set_forkserver_preload([__name__])
    pool = concurrent.futures.ProcessPoolExecutor(workers, mp_context=context)
    try:
        yield pool
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def available_cores():
    """Return the cores this process may run on (its affinity), at least 1."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:
        return os.cpu_count() or 1


class _InOrder:
    """Chunks as they come, handed to a sink in campaign order, all kept for the merge."""

    def __init__(self, sink):
        self.sink = sink
        self.chunks = []
        self._waiting = {}
        self._next = 0

    def add(self, chunk, progress):
        """Keep ``chunk``; pass it and any that waited on it to the sink; count its runs."""
        self.chunks.append(chunk)
        self._waiting[chunk.first] = chunk
        while self._next in self._waiting:
            ready = self._waiting.pop(self._next)
            self._next += ready.start_states.shape[1]
            if self.sink is not None:
                self.sink(ready)
        if progress is not None:
            progress(chunk.start_states.shape[1])


def run_on_dask(config, client, progress=None, sink=None):
    """
    Fly the campaign's chunks on a ``dask.distributed.Client``; return a ``RobustnessResult``.

    One task a chunk, cut for the cluster's workers (``chunk_bounds``; ``pure=False``: a
    rescheduled chunk is recomputed, with the same result, since its runs carry their own
    seeds). ``progress`` and ``sink`` as in ``run_robustness``.
    """
    from dask.distributed import as_completed
    started = time.perf_counter()
    bounds = chunk_bounds(config, max(len(client.scheduler_info()['workers']), 1))
    futures = client.map(simulate_chunk, [config] * len(bounds), [b[0] for b in bounds],
                         [b[1] for b in bounds], pure=False)
    ordered = _InOrder(sink)
    for future in as_completed(futures):
        ordered.add(future.result(), progress)
    return merge_chunks(config, ordered.chunks, time.perf_counter() - started)


RUN_COLUMNS = ('run', 'seed', 'start_depth_m', 'start_velocity_mps', 'plant_damping_per_s',
               'constant_disturbance_mps3')
MODE_COLUMNS = ('t_f_s', 'depth_error_m', 'velocity_error_mps', 'acceleration_error_mps2',
                'min_depth_m', 'max_abs_u_mps3', 'saturated_share', 'surfaced', 'broached')


def run_rows(result, first=0):
    """Yield one dict a run: ``RUN_COLUMNS`` then ``open_*`` and ``closed_*`` outcomes."""
    config = result.config
    for i in range(result.start_states.shape[1]):
        row = {'run': first + i, 'seed': config.seed,
               'start_depth_m': result.start_states[0, i],
               'start_velocity_mps': result.start_states[1, i],
               'plant_damping_per_s': result.plant_damping_per_s[i],
               'constant_disturbance_mps3': result.constant_disturbance_mps3[i]}
        for name, outcome in (('open', result.open_loop), ('closed', result.closed_loop)):
            values = (outcome.durations_s[i], *outcome.final_errors[:, i],
                      outcome.min_depths_m[i], outcome.max_abs_u[i],
                      outcome.saturated_share[i], bool(outcome.surfaced[i]),
                      bool(outcome.broached[i]))
            row.update({f'{name}_{column}': value
                        for column, value in zip(MODE_COLUMNS, values)})
        yield row


class RunsCsv:
    """
    A CSV of every run's draws and outcomes (``run_rows``), written chunk by chunk.

    A context manager; ``add`` is a ``run_robustness`` sink: the rows of a chunk are on
    disk as soon as it is merged in order, not kept until the campaign ends.
    """

    def __init__(self, path, config):
        self.path = path
        self.config = config
        self._stream = open(path, 'w', newline='', encoding='utf-8')
        self._writer = csv.DictWriter(self._stream, fieldnames=[
            *RUN_COLUMNS, *(f'{mode}_{column}' for mode in ('open', 'closed')
                            for column in MODE_COLUMNS)])
        self._writer.writeheader()

    def add(self, chunk):
        """Write the rows of ``chunk`` (a ``ChunkResult``) and flush them."""
        count = chunk.start_states.shape[1]
        part = merge_chunks(replace(self.config, n_runs=count, keep_histories=False),
                            [chunk], 0.0)
        self.write(part, chunk.first)

    def write(self, result, first=0):
        """Write the rows of ``result``'s runs, numbered from ``first``."""
        for row in run_rows(result, first):
            self._writer.writerow({k: repr(float(v)) if isinstance(v, (float, np.floating))
                                   else v for k, v in row.items()})
        self._stream.flush()

    def __enter__(self):
        """Return the writer."""
        return self

    def __exit__(self, *exc):
        """Close the file."""
        self.close()
        return False

    def close(self):
        """Close the file."""
        self._stream.close()


def write_runs_csv(result, path):
    """Write every run's draws and outcomes to the CSV ``path`` (``run_rows``); return it."""
    with RunsCsv(path, result.config) as table:
        table.write(result)
    return path


def read_run_row(path, run):
    """Return the saved row of run ``run`` from a ``write_runs_csv`` file (``ValueError``)."""
    with open(path, newline='', encoding='utf-8') as stream:
        for row in csv.DictReader(stream):
            if int(row['run']) == run:
                return row
    raise ValueError(f'run {run} is not in {path}')


def replay_run(config, run):
    """
    Fly run ``run`` of ``config`` again, by the reference engine, with its histories.

    Returns a one-run ``RobustnessResult`` (``histories`` every ``HISTORY_PERIOD_S``).
    """
    if not 0 <= run < config.n_runs:
        raise ValueError(f'run {run} is not in this campaign (0..{config.n_runs - 1})')
    single = replace(config, keep_histories=True)
    started = time.perf_counter()
    stride = max(int(round(HISTORY_PERIOD_S / config.control_period_s)), 1)
    chunk = _fly_one(single, run, draw_run(single, run), stride)
    chunk = ChunkResult(0, chunk.start_states, chunk.plant_damping_per_s,
                        chunk.constant_disturbance_mps3, chunk.durations_s, chunk.final_index,
                        chunk.searched, chunk.modes)
    return merge_chunks(replace(single, n_runs=1), [chunk], time.perf_counter() - started)
