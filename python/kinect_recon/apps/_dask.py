"""The Dask backend of :mod:`kinect_recon.batch` (optional: ``pip install kinect_recon[dask]``).

What travels: the model once, as the result of a task of its own (:func:`_the_model`) that the
chunk tasks depend on: the first worker to need it runs that task, the others fetch the result
from a peer when their first chunk starts (Dask moves it on demand). It is not scattered: data
scattered to workers has no recipe, so a worker lost while it held the only copy, or while the
scheduler replicated it (``broadcast=True`` raised ``KeyError: 'tcp://...'`` from the scheduler's
replicate when a worker died in the first seconds), lost the run. A task result is recomputed
from its recipe wherever a worker survives. Then per task a chunk of file paths and the
settings; back comes one small result per file. Workers read the inputs and write the outputs themselves,
so the paths must be the same on every machine (a shared filesystem); no file bytes travel.

Failures: an error in one file is that file's result, not a task failure. A task that raises
anyway is retried ``retries`` times; a task whose worker dies is re-run elsewhere by the
scheduler (up to ``distributed.scheduler.allowed-failures`` deaths). A re-run rewrites its files
identically, each through a temporary name and a rename, so no output is ever half written and
the summary counts every file once (one result per task is kept). Anything else the cluster
raises (the scheduler lost, every worker gone) ends the run with one ``error:`` line, never a
traceback.
"""

from __future__ import annotations

import contextlib
import logging
from typing import Any, Callable, Iterator, Sequence as Seq

from .batch_jobs import BatchSettings, FileJob, FileResult, ResultsCallback, failed_chunk, run_chunk
from ..errors import KinectReconError
from ..method.model import Model

RETRIES = 2
#: What a failed task's files say after their error.
TASK_FAILED = " (Dask task failed)"
#: Dask settings of the in-process local cluster: ``worker-saturation`` "inf" (Dask's default,
#: 1.1, keeps the chunk tasks on the scheduler and sends a worker its next one only when it
#: reports the last, an idle round trip per task with the event loops sharing the cores with the
#: work); the workers' sampling profiler off (it walks the worker thread's stack every 10 ms, about
#: 2,900 times in a 1.3 s batch, for a dashboard this cluster does not start).
LOCAL_CLUSTER_CONFIG: dict[str, Any] = {"distributed.scheduler.worker-saturation": "inf",
                                        "distributed.worker.profile.enabled": False}


def _import_distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise KinectReconError("--dask needs dask.distributed: pip install 'kinect_recon[dask]'") from None
    return distributed


@contextlib.contextmanager
def _quiet_logger(name: str, level: int) -> Iterator[None]:
    """Logger ``name`` at ``level`` or above inside the block (its level restored after)."""
    logger = logging.getLogger(name)
    old = logger.level
    logger.setLevel(max(level, old))
    try:
        yield
    finally:
        logger.setLevel(old)


#: Models of the running ``--dask local`` batches, by run token (their workers are threads of
#: this process).
_IN_PROCESS_MODELS: dict[str, Model] = {}


def _run_chunk_in_process(token: str, settings: BatchSettings, jobs: Seq[FileJob]) -> list[FileResult]:
    """:func:`kinect_recon.batch.run_chunk` on a worker of this process, with the model its run
    registered."""
    return run_chunk(_IN_PROCESS_MODELS[token], settings, jobs)


def _the_model(model: Model) -> Model:
    """The task whose result is the model every chunk task reads (see the module docstring)."""
    return model


def _task_error(fut: Any) -> BaseException:
    """Why a future did not finish (a cancelled one raises from ``exception()``)."""
    try:
        return fut.exception() or RuntimeError(f"task {fut.status}")
    except Exception as exc:  # noqa: BLE001
        return exc


def run_dask(chunks: Seq[list[FileJob]], model: Model, settings: BatchSettings, *,
             address: str | None = None, client: Any = None, n_workers: int = 1,
             retries: int = RETRIES, on_results: ResultsCallback,
             _before_chunks: Callable[[Any, Any], None] | None = None) -> int:
    """Run the chunks as Dask tasks and pass each chunk's results to ``on_results`` as they come.

    ``client``: an existing ``distributed.Client``; otherwise ``address`` is a scheduler
    address, or ``"local"`` for a LocalCluster of ``n_workers`` workers of one thread each in
    this process.
    Returns the number of workers the cluster had at the start. ``_before_chunks(client,
    model_future)``: for the tests, called once the model task is submitted, before the chunks.
    """
    distributed = _import_distributed()
    try:
        return _run(distributed, chunks, model, settings, address, client, n_workers, retries,
                    on_results, _before_chunks)
    except (KinectReconError, KeyboardInterrupt):
        raise
    except Exception as exc:  # noqa: BLE001 - the cluster's failures are one line, not a traceback
        where = "the local Dask cluster" if address == "local" else (address or "the Dask cluster")
        raise KinectReconError(f"{where}: the batch stopped ({type(exc).__name__}: {exc})") from None


def _run(distributed: Any, chunks: Seq[list[FileJob]], model: Model, settings: BatchSettings,
         address: str | None, client: Any, n_workers: int, retries: int,
         on_results: ResultsCallback, before_chunks: Callable[[Any, Any], None] | None) -> int:
    with contextlib.ExitStack() as stack:
        in_process = client is None and address == "local"
        if client is None:
            if address == "local":
                # An in-process cluster logs its comms closing at shutdown at INFO, with a
                # traceback; its own warnings stay visible.
                stack.enter_context(_quiet_logger("distributed", logging.WARNING))
                # Workers in this process (threads): the model is not copied and nothing is
                # spawned; the Rust reader, core and writer release the GIL (docs/batch.md).
                import dask
                with dask.config.set(LOCAL_CLUSTER_CONFIG):
                    cluster = stack.enter_context(distributed.LocalCluster(
                        n_workers=n_workers, threads_per_worker=1, processes=False, dashboard_address=None))
                client = stack.enter_context(distributed.Client(cluster))
            else:
                try:
                    client = stack.enter_context(distributed.Client(address, timeout="20s"))
                except (OSError, TimeoutError, ValueError) as exc:
                    raise KinectReconError(f"{address}: cannot reach the Dask scheduler ({exc})") from None
        workers = len(client.scheduler_info().get("workers", {}))
        if in_process:
            # The workers share this process's memory: the tasks name the model instead of
            # depending on a task that holds it, so none waits for it and Dask does not crowd
            # the tasks onto the worker that held it first (measured: 4 chunks of 75 files ran
            # in 1.20 s that way, 0.69 s this way).
            _IN_PROCESS_MODELS[settings.token] = model
            stack.callback(_IN_PROCESS_MODELS.pop, settings.token, None)
            model_ref: Any = settings.token
            task: Callable[..., list[FileResult]] = _run_chunk_in_process
        else:
            model_ref = client.submit(_the_model, model, key=f"model-kinect-recon-{settings.token}",
                                      pure=False, retries=retries)
            task = run_chunk
        if before_chunks is not None:
            before_chunks(client, model_ref)
        futures = [client.submit(task, model_ref, settings, chunk, retries=retries,
                                 key=f"kinect-recon-{settings.token}-{i}", pure=False)
                   for i, chunk in enumerate(chunks)]
        by_key = {f.key: chunk for f, chunk in zip(futures, chunks)}
        for fut in distributed.as_completed(futures):
            results: list[FileResult]
            if fut.status in ("error", "cancelled"):
                # Failed after the retries and allowed worker deaths: every file of it failed.
                results = failed_chunk(by_key[fut.key], _task_error(fut), TASK_FAILED)
            else:
                # Finished, or finished and then lost with the worker that held the result
                # (it is recomputed: wait for it, as its status says "lost" or "pending" now).
                try:
                    results = fut.result()
                except (KinectReconError, KeyboardInterrupt):
                    raise
                except Exception as exc:  # noqa: BLE001 - the task failed in the meantime
                    results = failed_chunk(by_key[fut.key], exc, TASK_FAILED)
            fut.release()
            on_results(results)
        if not in_process:
            model_ref.release()
        return workers
