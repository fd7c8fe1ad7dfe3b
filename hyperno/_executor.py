"""One way to run many independent tasks: in this process, in local processes, or on Dask.

Dataset generation (:func:`hyperno.learn.generate_dataset`) and the sampling and multistart
runs of the bounds (:func:`hyperno.verify.kernel_bounds`) both go through :func:`run_tasks`:
``workers = 1`` runs the tasks here, in order; ``workers > 1`` in that many spawned local
processes; a ``scheduler`` (an address or a ``distributed.Client``) on a Dask cluster. Results
come back as they complete, each with the position of its task, so a caller that needs a fixed
order sorts them and gets the same answer whatever the executor.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from hyperno._validation import ParameterError, check_int


def run_tasks(fn: Callable[..., Any], args: Sequence[tuple], *, workers: int = 1,
              scheduler: Any = None, progress: str | None = None) -> Iterator[tuple[int, Any]]:
    """Yield ``(k, fn(*args[k]))`` for every task, in order of completion.

    Parameters
    ----------
    fn : callable
        A module-level function (it is pickled for processes and Dask workers).
    args : sequence of tuples
        The arguments of each task.
    workers : int
        ``1``: run here, in order; more: that many spawned local processes (at most one per
        task). Ignored when ``scheduler`` is given.
    scheduler : str or distributed.Client, optional
        Dask distributed scheduler address, or a client (kept open); needs ``hyperno[cluster]``.
    progress : str, optional
        If given, a tqdm progress bar with this description counts the completed tasks.

    Raises
    ------
    ImportError
        ``scheduler`` given without Dask distributed installed.
    """
    workers = check_int("workers", workers, low=1)
    tasks = [tuple(a) for a in args]
    if scheduler is not None:
        it = _dask(fn, tasks, scheduler)
    elif workers == 1 or len(tasks) <= 1:
        it = ((k, fn(*a)) for k, a in enumerate(tasks))
    else:
        it = _local(fn, tasks, workers)
    if progress is None:
        yield from it
        return
    from tqdm.auto import tqdm

    with tqdm(total=len(tasks), desc=progress, unit="task") as bar:
        for item in it:
            bar.update()
            yield item


def _local(fn: Callable[..., Any], tasks: list[tuple], workers: int
           ) -> Iterator[tuple[int, Any]]:
    ctx = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=ctx,
                                initializer=_exit_with_parent, initargs=(os.getpid(),)) as ex:
        futures = {ex.submit(fn, *a): k for k, a in enumerate(tasks)}
        try:
            for fut in cf.as_completed(futures):
                yield futures[fut], fut.result()
        finally:
            for fut in futures:
                fut.cancel()


PARENT_POLL_S = 0.5
"""How often (s) a local worker checks that the process that started it is still alive."""


def _exit_with_parent(parent: int) -> None:
    """Worker initializer: exit as soon as the parent process ``parent`` is gone.

    A pool's workers wait for tasks on a pipe; when the parent is killed (SIGKILL: no cleanup
    runs) nothing tells them, and they (and multiprocessing's resource tracker, which waits for
    them) would stay alive for ever. A daemon thread polls the parent id and ends the worker
    when the worker has been handed to another parent.
    """

    def watch() -> None:
        while True:
            time.sleep(PARENT_POLL_S)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="hyperno-parent-watch", daemon=True).start()


def _dask(fn: Callable[..., Any], tasks: list[tuple], scheduler: Any
          ) -> Iterator[tuple[int, Any]]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ImportError("scheduler= needs Dask distributed: pip install 'hyperno[cluster]'"
                          ) from None
    own = not isinstance(scheduler, Client)
    try:
        client = Client(scheduler) if own else scheduler
    except (OSError, TimeoutError) as exc:
        raise ParameterError(f"the Dask scheduler {scheduler} cannot be reached ({exc}); check "
                             "the address (tcp://HOST:PORT) and that the scheduler runs, or "
                             "leave out --scheduler to use local processes.", name="scheduler",
                             value=scheduler, allowed="a running Dask scheduler's address"
                             ) from None
    try:
        futures = {client.submit(fn, *a, pure=False): k for k, a in enumerate(tasks)}
        for fut in as_completed(list(futures)):
            result = fut.result()
            k = futures[fut]
            fut.release()
            yield k, result
    finally:
        if own:
            client.close()
