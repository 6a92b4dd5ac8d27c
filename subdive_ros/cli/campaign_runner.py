"""
Where a robustness campaign runs: on this machine's cores, or on an existing Dask cluster.

``run_campaign`` picks ``campaign.run_robustness`` on ``workers`` processes (default:
one a core, ``campaign.available_cores``; 1: this process alone), or a ``Client`` of the
scheduler at ``scheduler`` (``--scheduler``). A scheduler that cannot be reached within
``timeout_s`` is an ``OSError`` (one line, exit 2 in the CLI), never a hang. The progress
bar (tqdm, on stderr) counts runs as chunks finish; ``out`` gets each chunk's rows as it
comes in (``campaign.RunsCsv``). Workers started by hand for a cluster need
``DASK_CONFIG=config/dask`` (``config/dask/worker.yaml``: the nanny's trim threshold off).
"""

import sys


def run_campaign(config, workers=None, scheduler=None, timeout_s=10.0, show_progress=False,
                 out=None):
    """Fly ``config``'s campaign where the flags say; return a ``RobustnessResult``."""
    from ..studies.campaign import available_cores, run_on_dask, run_robustness, RunsCsv
    if workers is not None and scheduler is not None:
        raise ValueError('give --workers (processes here) or --scheduler, not both')
    bar = _progress_bar(config.n_runs) if show_progress else None
    advance = None if bar is None else bar.update
    table = None if out is None else RunsCsv(out, config)
    sink = None if table is None else table.add
    try:
        if scheduler is None:
            return run_robustness(config, advance, workers or available_cores(), sink)
        with campaign_client(scheduler, timeout_s) as client:
            return run_on_dask(config, client, advance, sink)
    finally:
        if bar is not None:
            bar.close()
        if table is not None:
            table.close()


def where(workers, scheduler):
    """Return, for the report, where ``run_campaign`` flies for these flags."""
    from ..studies.campaign import available_cores
    if scheduler is not None:
        return f'Dask cluster at {scheduler}'
    count = workers or available_cores()
    return f'{count} process{"es" if count > 1 else ""} here'


def campaign_client(scheduler, timeout_s):
    """Return a ``dask.distributed.Client`` of the scheduler at ``scheduler`` (closes on exit)."""
    from dask.distributed import Client
    try:
        return Client(scheduler, timeout=f'{timeout_s}s')
    except (OSError, TimeoutError, ValueError) as error:
        raise OSError(f'no Dask scheduler reachable at {scheduler} within {timeout_s:g} s '
                      f'({type(error).__name__})') from None


def _progress_bar(total):
    """Return a tqdm bar of ``total`` runs on stderr."""
    from tqdm import tqdm
    return tqdm(total=total, unit='run', file=sys.stderr, desc='robustness')
