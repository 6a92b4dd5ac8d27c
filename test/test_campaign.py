"""Campaigns: chunk-free results, runs saved and replayed, Dask on loopback (and a lost worker)."""

import contextlib
import csv
import fcntl
import json
import os
import pty
import select
import signal
import socket
import struct
import subprocess
import sys
import termios
import time

import numpy as np
import pytest

from subdive_ros.studies.campaign import (read_run_row, replay_run, run_robustness,
                                          write_runs_csv)
from subdive_ros.studies.robustness import Dispersions, RobustnessConfig

SHALLOW = RobustnessConfig(n_runs=4, seed=2, batch_size=4,
                           dispersions=Dispersions(depth_range_m=(100.0, 120.0)))
SHALLOW_FLAGS = ['--robustness', '--runs', '6', '--seed', '2', '--min-depth', '100',
                 '--max-depth', '120', '--chunk-runs', '1']
BIN = os.path.dirname(sys.executable)
DASK_CONFIG_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'config',
                               'dask')
WAIT_S = 120.0
"""Generous bound for a process to come up or a campaign to end (waited on, not slept)."""


def subdive(*args, timeout=WAIT_S, **kwargs):
    return subprocess.run([os.path.join(BIN, 'subdive'), 'montecarlo', *args],
                          capture_output=True, text=True, timeout=timeout, **kwargs)


def read_csv(path):
    with open(path, newline='', encoding='utf-8') as stream:
        rows = list(csv.DictReader(stream))
    return np.array([[float(v == 'True') if v in ('True', 'False') else float(v)
                      for v in row.values()] for row in rows])


def test_result_does_not_depend_on_chunks_and_a_saved_run_replays(tmp_path):
    whole = run_robustness(SHALLOW)
    pieces = run_robustness(RobustnessConfig(**{**SHALLOW.__dict__, 'batch_size': 3}))
    for mode in ('open_loop', 'closed_loop'):
        np.testing.assert_array_equal(getattr(pieces, mode).final_errors,
                                      getattr(whole, mode).final_errors)
    path = write_runs_csv(whole, tmp_path / 'runs.csv')
    row = read_run_row(path, 3)
    assert float(row['start_depth_m']) == whole.start_states[0, 3]
    assert float(row['closed_depth_error_m']) == whole.closed_loop.final_errors[0, 3]
    replayed = replay_run(SHALLOW, 3)
    assert replayed.closed_loop.final_errors[0, 0] == pytest.approx(
        whole.closed_loop.final_errors[0, 3], abs=1e-9)
    assert replayed.closed_loop.histories['depth_m'].shape[0] == 1
    with pytest.raises(ValueError):
        replay_run(SHALLOW, 4)


def test_cli_saves_runs_and_replays_one_with_a_plot(tmp_path):
    out = tmp_path / 'runs.csv'
    done = subdive(*SHALLOW_FLAGS, '--out', str(out), '--json')
    assert done.returncode == 0, done.stderr
    assert done.stderr == ''
    report = json.loads(done.stdout)
    assert report['closed_loop']['surfaced_share'] == 1.0 and report['out'] == str(out)
    assert read_csv(out).shape[0] == 6
    plot = tmp_path / 'run4.png'
    replay = subdive(*SHALLOW_FLAGS, '--replay', '4', '--replay-from', str(out), '--plot',
                     str(plot), '--json')
    assert replay.returncode == 0, replay.stderr
    assert json.loads(replay.stdout)['run'] == 4 and plot.stat().st_size > 10_000
    other = subdive(*SHALLOW_FLAGS[:-4], '--seed', '3', '--replay', '4', '--replay-from',
                    str(out))
    assert other.returncode == 2 and len(other.stderr.splitlines()) == 1


@pytest.mark.parametrize('flags', [['--workers', '0'], ['--workers', 'two'], ['--runs', '0'],
                                   ['--runs', '-5'], ['--replay', 'x']])
def test_bad_numbers_get_one_line_and_exit_2(flags):
    done = subdive('--robustness', *flags, timeout=60)
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1 and done.stdout == ''


def free_port():
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def test_unreachable_scheduler_is_one_line_and_exit_2_in_bounded_time():
    started = time.monotonic()
    done = subdive('--robustness', '--runs', '2', '--scheduler',
                   f'tcp://127.0.0.1:{free_port()}', '--scheduler-timeout', '2')
    elapsed = time.monotonic() - started
    assert elapsed < 60.0, f'gave up after {elapsed:.0f} s, not about 2 s'
    assert done.returncode == 2, done.stderr
    assert len(done.stderr.splitlines()) == 1 and 'no Dask scheduler' in done.stderr


def test_progress_bar_only_on_a_terminal_and_never_with_json():
    primary, secondary = pty.openpty()
    fcntl.ioctl(secondary, termios.TIOCSWINSZ, struct.pack('HHHH', 24, 100, 0, 0))
    try:
        shown = subprocess.run([os.path.join(BIN, 'subdive'), 'montecarlo', *SHALLOW_FLAGS[:-2],
                                '--runs', '2'], stdout=subprocess.PIPE, stderr=secondary,
                               text=True, timeout=WAIT_S)
        os.close(secondary)
        secondary = None
        seen = b''
        while select.select([primary], [], [], 0)[0]:
            try:
                chunk = os.read(primary, 65536)
            except OSError:
                break
            if not chunk:
                break
            seen += chunk
    finally:
        os.close(primary)
        if secondary is not None:
            os.close(secondary)
    assert shown.returncode == 0
    assert b'robustness' in seen and b'2/2' in seen
    quiet = subdive(*SHALLOW_FLAGS[:-2], '--runs', '2', '--json')
    assert quiet.stderr == '' and json.loads(quiet.stdout)['runs'] == 2


@contextlib.contextmanager
def dask_on_loopback(tmp_path, workers):
    """
    Start a ``dask scheduler`` and a ``dask worker`` per ``(flags, env)`` of ``workers``.

    Yields ``(address, client, worker processes)`` once every worker has joined; every
    process is stopped in every outcome, with its children (a nanny's worker).
    """
    from dask.distributed import Client
    port = free_port()
    address = f'tcp://127.0.0.1:{port}'
    dask = os.path.join(BIN, 'dask')
    env = dict(os.environ, DASK_DISTRIBUTED__WORKER__DAEMON='False')
    processes = [subprocess.Popen([dask, 'scheduler', '--host', '127.0.0.1', '--port',
                                   str(port), '--no-dashboard'], env=env, cwd=tmp_path,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                  start_new_session=True)]
    client = None
    try:
        for flags, extra_env in workers:
            processes.append(subprocess.Popen(
                [dask, 'worker', address, '--host', '127.0.0.1', '--nthreads', '1',
                 '--no-dashboard', *flags], env=dict(env, **extra_env), cwd=tmp_path,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        client = Client(address, timeout='60s')
        client.wait_for_workers(len(workers), timeout=WAIT_S)
        yield address, client, processes[1:]
    finally:
        if client is not None:
            client.close()
        for process in processes:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGKILL)
        for process in processes:
            process.wait(timeout=WAIT_S)


@pytest.fixture
def dask_cluster(tmp_path):
    """Two ``dask worker --no-nanny`` (a worker killed stays dead) and their scheduler."""
    with dask_on_loopback(tmp_path, [(['--no-nanny'], {})] * 2) as cluster:
        yield cluster


def trim_thresholds(client):
    """
    Return the set of the workers' ``MALLOC_TRIM_THRESHOLD_`` (``None``: not set).

    A lambda, so that the worker reads its own environment: ``os.environ.get`` would be
    pickled with this process's.
    """
    return set(client.run(lambda: os.environ.get('MALLOC_TRIM_THRESHOLD_')).values())


def test_workers_keep_glibcs_own_allocation_thresholds(tmp_path):
    """Dask's nanny would fix them (``config/dask/worker.yaml``): 2-3x the CPU."""
    with dask_on_loopback(tmp_path, [([], {'DASK_CONFIG': DASK_CONFIG_DIR})]) as (_, client, _):
        assert trim_thresholds(client) == {None}
    with dask_on_loopback(tmp_path, [([], {})]) as (_, client, _):
        assert trim_thresholds(client) == {'65536'}, 'the nanny no longer sets it'


def without_timing(report):
    return {k: v for k, v in report.items() if k not in ('wall_time_s', 'where', 'out')}


def test_dask_workers_give_the_local_result_to_the_bit(dask_cluster, tmp_path):
    address, _, _ = dask_cluster
    local, on_dask = tmp_path / 'local.csv', tmp_path / 'dask.csv'
    here = subdive(*SHALLOW_FLAGS, '--out', str(local), '--json')
    flown = subdive(*SHALLOW_FLAGS, '--scheduler', address, '--out', str(on_dask), '--json')
    assert here.returncode == 0 and flown.returncode == 0, here.stderr + flown.stderr
    assert without_timing(json.loads(flown.stdout)) == without_timing(json.loads(here.stdout))
    np.testing.assert_array_equal(read_csv(on_dask), read_csv(local))


CHUNK_GATE = """
import os
import threading

from subdive_ros.studies import campaign

flown = getattr(campaign.simulate_chunk, 'held_from', campaign.simulate_chunk)


def simulate_chunk(config, first, count, engine=None):
    try:
        claim = os.open(os.environ['CHUNK_GATE'] + '.claim', os.O_CREAT | os.O_EXCL)
    except FileExistsError:
        pass
    else:
        os.close(claim)
        with open(os.environ['CHUNK_GATE'], 'w') as gate:
            gate.write(f'{os.getpid()} {first}')
        threading.Event().wait()
    chunk = flown(config, first, count, engine)
    with open(os.environ['CHUNK_GATE'] + '.log', 'a') as log:
        log.write(f'{os.getpid()} {first}\\n')
    return chunk


simulate_chunk.held_from = flown
campaign.simulate_chunk = simulate_chunk
"""
"""
A worker preload: the first chunk any worker starts holds until that worker is killed.

It names its worker's pid and its first run on the FIFO ``CHUNK_GATE``; every chunk
flown to its end is logged (pid, first run) in ``CHUNK_GATE.log``. Dask loads a preload
file twice: the second load wraps the campaign's own function, not the first wrapper.
"""


def test_a_chunk_whose_worker_dies_mid_flight_is_flown_again(tmp_path):
    local = tmp_path / 'local.csv'
    assert subdive(*SHALLOW_FLAGS, '--out', str(local)).returncode == 0
    preload, gate = tmp_path / 'chunk_gate.py', tmp_path / 'gate'
    preload.write_text(CHUNK_GATE)
    os.mkfifo(gate)
    reader = os.open(gate, os.O_RDONLY | os.O_NONBLOCK)
    worker = (['--no-nanny', '--preload', str(preload)], {'CHUNK_GATE': str(gate)})
    survived = tmp_path / 'survived.csv'
    try:
        with dask_on_loopback(tmp_path, [worker] * 2) as (address, client, workers):
            campaign = subprocess.Popen(
                [os.path.join(BIN, 'subdive'), 'montecarlo', *SHALLOW_FLAGS, '--scheduler',
                 address, '--out', str(survived), '--json'], stdout=subprocess.PIPE,
                stderr=subprocess.PIPE, text=True)
            try:
                waiting = select.poll()
                waiting.register(reader, select.POLLIN)
                assert waiting.poll(WAIT_S * 1000), 'no chunk was ever started'
                pid, first = (int(v) for v in os.read(reader, 100).split())
                next(w for w in workers if w.pid == pid).kill()
                out, err = campaign.communicate(timeout=WAIT_S * 2)
            finally:
                campaign.kill()
                campaign.wait(timeout=WAIT_S)
            assert campaign.returncode == 0, err
            assert len(client.scheduler_info()['workers']) == 1
    finally:
        os.close(reader)
    flown = [tuple(int(v) for v in line.split())
             for line in (tmp_path / 'gate.log').read_text().splitlines()]
    assert pid not in {p for p, _ in flown}
    assert [f for _, f in flown].count(first) == 1, 'the held chunk was not flown again'
    assert sorted(f for _, f in flown) == list(range(6))
    np.testing.assert_array_equal(read_csv(survived), read_csv(local))


def test_local_processes_give_the_result_of_one(tmp_path):
    one, two = tmp_path / 'one.csv', tmp_path / 'two.csv'
    alone = subdive(*SHALLOW_FLAGS, '--workers', '1', '--out', str(one), '--json')
    pooled = subdive(*SHALLOW_FLAGS, '--workers', '2', '--out', str(two), '--json')
    assert alone.returncode == 0 and pooled.returncode == 0, alone.stderr + pooled.stderr
    assert pooled.stderr == ''
    assert json.loads(pooled.stdout)['where'] == '2 processes here'
    assert without_timing(json.loads(pooled.stdout)) == without_timing(json.loads(alone.stdout))
    np.testing.assert_array_equal(read_csv(two), read_csv(one))
