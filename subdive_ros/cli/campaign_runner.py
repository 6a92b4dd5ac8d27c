"""
Where a robustness campaign runs: here, on a local Dask cluster, or on an existing one.

``run_campaign`` picks ``campaign.run_robustness`` (no Dask), a ``LocalCluster`` of
``workers`` processes on loopback (``--workers``), or a ``Client`` of the scheduler at
``scheduler`` (``--scheduler``). A scheduler that cannot be reached within
``timeout_s`` is an ``OSError`` (one line, exit 2 in the CLI), never a hang. The progress
bar (tqdm, on stderr) counts runs as chunks finish.
"""

import sys

WORKER_MALLOC_TRIM_KEY = 'distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_'
"""
Dask's default for its workers' ``MALLOC_TRIM_THRESHOLD_`` (64 KiB), unset for a local cluster.

Any value of it fixes glibc's thresholds (``mallopt``): every array above 128 KiB is then
mapped afresh and its pages faulted in, and the batch engine, which makes such temporaries
all the time (the planner's ``(runs, 257)`` residuals), costs 2-3 times the CPU of a plain
process (``bench/bench_campaign.py``). Workers started by hand under a nanny need the
same: ``DASK_CONFIG=config/dask dask worker ...`` (``config/dask/worker.yaml``), or
``dask worker --no-nanny``.
"""


def run_campaign(config, workers=None, scheduler=None, timeout_s=10.0, show_progress=False):
    """Fly ``config``'s campaign where the flags say; return a ``RobustnessResult``."""
    from ..studies.campaign import run_on_dask, run_robustness
    if workers is not None and scheduler is not None:
        raise ValueError('give --workers (a local cluster) or --scheduler, not both')
    bar = _progress_bar(config.n_runs) if show_progress else None
    advance = None if bar is None else bar.update
    try:
        if workers is None and scheduler is None:
            return run_robustness(config, advance)
        with campaign_client(workers, scheduler, timeout_s) as client:
            return run_on_dask(config, client, advance)
    finally:
        if bar is not None:
            bar.close()


def campaign_client(workers, scheduler, timeout_s):
    """
    Return a ``dask.distributed.Client`` (a context manager that closes what it opened).

    ``scheduler`` (an address) is used as it is; else a ``LocalCluster`` of ``workers``
    single-threaded processes on loopback is started, without Dask's trim threshold
    (``WORKER_MALLOC_TRIM_KEY``).
    """
    import dask
    from dask.distributed import Client, LocalCluster
    if scheduler is not None:
        try:
            return Client(scheduler, timeout=f'{timeout_s}s')
        except (OSError, TimeoutError, ValueError) as error:
            raise OSError(f'no Dask scheduler reachable at {scheduler} within {timeout_s:g} s '
                          f'({type(error).__name__})') from None
    with dask.config.set({WORKER_MALLOC_TRIM_KEY: None}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               host='127.0.0.1', dashboard_address=None)
    return _OwnedClient(cluster)


class _OwnedClient:
    """A client of a ``LocalCluster`` this process started: both closed on exit."""

    def __init__(self, cluster):
        from dask.distributed import Client
        self.cluster = cluster
        self.client = Client(cluster)

    def __enter__(self):
        """Return the client."""
        return self.client

    def __exit__(self, *exc):
        """Close the client, then the cluster."""
        self.client.close()
        self.cluster.close()
        return False


def _progress_bar(total):
    """Return a tqdm bar of ``total`` runs on stderr."""
    from tqdm import tqdm
    return tqdm(total=total, unit='run', file=sys.stderr, desc='robustness')
