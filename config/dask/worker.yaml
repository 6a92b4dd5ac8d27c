# Dask configuration for workers that fly subdive_ros campaigns: DASK_CONFIG=config/dask.
# Dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536 in each worker it spawns; any value of it
# fixes glibc's mmap threshold at 128 KiB, and the batch engine's temporaries above that
# are then mapped and faulted in afresh: 2-3 times the CPU of a plain process
# (subdive_ros/cli/campaign_runner.py). null leaves glibc's own.
distributed:
  nanny:
    pre-spawn-environ:
      MALLOC_TRIM_THRESHOLD_: null
