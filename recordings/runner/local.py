"""Run planned episodes on this machine: in this process, or on a pool of long-lived worker
processes (libsumo: one simulation per process).

`run_batch` runs one run directory's episodes (`intersect run`); `iter_tasks` runs any mix of
episodes of many run directories on one pool of long-lived workers (`intersect sweep`): each worker
imports the simulator and loads the compiled planner once, then runs episode after episode.
"""

from __future__ import annotations

import concurrent.futures
import itertools
import multiprocessing
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from intersect.config import EpisodeConfig, to_dict
from recordings.format.run import PlannedEpisode
from recordings.format.side import RowMaker
from recordings.runner.schedule import schedule
from recordings.runner.task import EpisodeTask, TaskOutcome, quiet_imports, run_task, worker_init


class InProcess:
    """The backend of one worker, this process: a task runs when waited for, one at a time."""

    capacity = 1

    def __init__(self) -> None:
        quiet_imports()
        self._handles = itertools.count()
        self._outcomes: dict[int, dict[str, Any] | BaseException] = {}

    def submit(self, task: EpisodeTask) -> int:
        return next(self._handles)

    def wait(self, pending: Mapping[int, EpisodeTask]) -> list[int]:
        handle, task = next(iter(pending.items()))
        try:
            self._outcomes[handle] = task.run()
        except Exception as err:  # noqa: BLE001 - reported to the caller with its task
            self._outcomes[handle] = err
        return [handle]

    def outcome(self, handle: int, task: EpisodeTask) -> dict[str, Any] | BaseException:
        return self._outcomes.pop(handle)

    def close(self, finished: bool) -> None:
        pass


class ProcessPool:
    """The backend of `workers` long-lived worker processes."""

    def __init__(self, workers: int) -> None:
        context = multiprocessing.get_context("spawn")  # libsumo's global state must not be forked
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=worker_init)
        self.capacity = 2 * workers

    def submit(self, task: EpisodeTask) -> Future[dict[str, Any]]:
        return self.pool.submit(run_task, task)

    def wait(self, pending: Mapping[Future[dict[str, Any]], EpisodeTask]) -> list[Future[dict[str, Any]]]:
        done, _ = concurrent.futures.wait(pending, return_when=concurrent.futures.FIRST_COMPLETED)
        return sorted(done, key=lambda f: (pending[f].key, pending[f].planned["index"]))

    def outcome(self, future: Future[dict[str, Any]], task: EpisodeTask) -> dict[str, Any] | BaseException:
        error = future.exception()
        if isinstance(error, BrokenProcessPool):
            raise error  # a worker died outright (killed, out of memory): nothing more runs
        return error if error is not None else future.result()

    def close(self, finished: bool) -> None:
        if finished:
            self.pool.shutdown(wait=True)
        else:
            stop_pool(self.pool)


def iter_tasks(tasks: Iterable[EpisodeTask], workers: int = 1) -> Iterator[TaskOutcome]:
    """Run the tasks (taken from `tasks` only as workers come free: a lazy iterable stays lazy);
    yield (task, summary) in completion order, or (task, exception) for an episode that raised.
    Workers live for the whole batch. Closing the iterator (Ctrl-C in the caller, or `break`) stops
    the workers at once: unfinished episodes leave only `.part` files behind."""
    queue = iter(tasks)
    first = list(itertools.islice(queue, 2))
    backend = InProcess() if workers <= 1 or len(first) <= 1 else ProcessPool(workers)
    yield from schedule(backend, itertools.chain(first, queue))


def stop_pool(pool: ProcessPoolExecutor) -> None:
    """End a pool's workers now (Python 3.11 has no public way: ProcessPoolExecutor._processes and
    _executor_manager_thread)."""
    processes = list(getattr(pool, "_processes", {}).values())
    manager = getattr(pool, "_executor_manager_thread", None)  # shutdown() forgets it
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=10)
    # Python 3.11's exit hook writes to the manager thread's wakeup pipe unless the thread has closed
    # it first (a race that prints "Bad file descriptor" at exit): wait for the thread to finish.
    if manager is not None:
        manager.join(timeout=10)


def run_batch(config: EpisodeConfig, root: Path, planned: Iterable[PlannedEpisode], workers: int = 1,
              on_done: Callable[[dict[str, Any]], None] | None = None, rrd: bool = True,
              rows: RowMaker | None = None) -> list[dict[str, Any]]:
    """Run every planned episode (given `rows`, each with its side row); results come back in
    completion order through `on_done`. The first episode that raises stops the batch and re-raises."""
    data = to_dict(config)
    tasks = (EpisodeTask(data, str(root), p.to_dict(), rrd, rows=rows) for p in planned)
    results = []
    outcomes = iter_tasks(tasks, workers)
    try:
        for _, summary in outcomes:
            if isinstance(summary, BaseException):
                raise summary
            results.append(summary)
            if on_done is not None:
                on_done(summary)
    finally:
        outcomes.close()
    return sorted(results, key=lambda r: r["index"])
