"""The Dask cluster the studies run their cases on (``dask.distributed``).

A LocalCluster of ``workers`` processes on 127.0.0.1 (no dashboard) unless a
``scheduler`` address is given (``tcp://host:8786``), then that cluster's
workers. One numba thread per local worker: the workers are the parallelism.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

__all__ = ["dask_client", "run_tasks"]


@contextmanager
def dask_client(workers: int = 2, scheduler: str | None = None) -> Iterator[Any]:
    """A ``distributed.Client``: of a local cluster, or of the one at ``scheduler``."""
    from dask.distributed import Client, LocalCluster

    if scheduler is None:
        # the workers' environment only: this process's numba keeps its own threads
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None, scheduler_port=0,
                               silence_logs=40, env={"NUMBA_NUM_THREADS": "1"})
        client = Client(cluster)
    else:
        cluster, client = None, Client(scheduler, timeout="20s")
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_tasks(function: Callable, tasks: Sequence[tuple], workers: int = 2,
              scheduler: str | None = None) -> tuple[list, int]:
    """``function(*task)`` for every task, as Dask tasks, in order; and the worker count."""
    with dask_client(workers, scheduler) as client:
        futures = [client.submit(function, *task, pure=True) for task in tasks]
        results = client.gather(futures)
        return results, len(client.scheduler_info()["workers"])
