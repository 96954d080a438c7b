"""Where the batches run: in this process, on a `distributed.LocalCluster`, or on an existing Dask cluster.

Every mode evaluates the same batches with the same function
(`evaluate_batch`), so the results agree bit for bit. On a cluster each batch
is one task; the client writes each part as its task finishes. A worker that
dies loses nothing: the scheduler reruns its tasks on the other workers (or on
the nanny's replacement). Workers run one thread each: a batch's vmapped
program and its certificates use the process's cores.
"""

from __future__ import annotations

import uuid
from typing import Callable, Iterable

from .._errors import InputError
from ._evaluate import Job, evaluate_batch

__all__ = ["run_batches"]


def _in_process(job: Job, batches: Iterable, on_done: Callable) -> None:
    for b in batches:
        on_done(evaluate_batch(job, b))


def _client_for(workers, scheduler):
    """``(client, things to close)`` for ``workers`` (a LocalCluster) or ``scheduler`` (address or Client)."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        if isinstance(scheduler, Client):
            return scheduler, []
        if not isinstance(scheduler, str) or not scheduler.strip():
            raise InputError(
                f"scheduler must be the address of a Dask scheduler (e.g. tcp://10.0.0.5:8786) or a "
                f"distributed.Client; got {scheduler!r}."
            )
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise InputError(
                f"could not connect to the Dask scheduler at {scheduler!r} ({exc}). Start one with "
                "`dask scheduler` and workers with `dask worker ADDRESS --nthreads 1`, or check the address."
            ) from exc
        return client, [client]
    cluster = LocalCluster(
        n_workers=int(workers),
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",
        silence_logs=40,
    )
    client = Client(cluster)
    return client, [client, cluster]


def run_batches(job: Job, batches: list, on_done: Callable, *, workers=None, scheduler=None) -> None:
    """Evaluate ``batches`` and call ``on_done(result)`` in this process as each one finishes.

    Parameters
    ----------
    job : Job
    batches : list of Batch
    on_done : callable
        Receives each batch's result (writes its part, reports progress).
    workers : int or None
        Start a LocalCluster of this many worker processes (one thread each).
    scheduler : str, distributed.Client or None
        Use this existing cluster instead.

    Raises
    ------
    InputError
        Both ``workers`` and ``scheduler``, ``workers < 1``, or no scheduler at the address.
    """
    if workers is not None and scheduler is not None:
        raise InputError("give workers (a local cluster) or scheduler (an existing cluster), not both.")
    if workers is not None and (not isinstance(workers, int) or isinstance(workers, bool) or workers < 1):
        raise InputError(f"workers must be a positive integer (worker processes); got {workers!r}.")
    if not batches:
        return
    if workers is None and scheduler is None:
        _in_process(job, batches, on_done)
        return
    from distributed import as_completed

    client, closers = _client_for(workers, scheduler)
    token = uuid.uuid4().hex[:12]
    futures = []
    try:
        futures = [client.submit(evaluate_batch, job, b, key=f"pbctune-sweep-{token}-{b.id}") for b in batches]
        for fut in as_completed(futures):
            try:
                res = fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: recorded for its configurations
                res = _task_failed(batches, futures.index(fut), exc)
            on_done(res)
    finally:
        for f in futures:
            f.cancel()
        for c in closers:
            c.close()


def _task_failed(batches, i, exc) -> dict:
    """The result of a batch whose task itself failed (its worker died repeatedly, or it could not run)."""
    import math

    b = batches[i]
    k = len(b.index)
    why = f"the task failed on the cluster: {type(exc).__name__}: {exc}"
    return {
        "id": int(b.id),
        "index": [int(j) for j in b.index],
        "true_local_rate": [math.nan] * k,
        "certified_rate": [math.nan] * k,
        "proven_rate": [math.nan] * k,
        "status": ["error"] * k,
        "reason": [why] * k,
        "proof_status": ["not computed"] * k,
        "task_failed": True,
    }
