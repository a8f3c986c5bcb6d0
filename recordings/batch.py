"""Run planned episodes into run directories, in parallel processes (libsumo: one sim per process).

`run_batch` runs one run directory's episodes (`intersect run`); `iter_tasks` runs any mix of
episodes of many run directories on one pool of long-lived workers (`intersect sweep`): each worker
imports the simulator and loads the compiled planner once, then runs episode after episode.
"""

from __future__ import annotations

import itertools
import multiprocessing
import os
import signal
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from intersect.config import EpisodeConfig, from_dict, to_dict
from intersect.episode import run_episode
from recordings.mcap_writer import McapRecorder
from recordings.rerun.recorder import RerunRecorder
from recordings.run import PlannedEpisode, rrd_file


def episode_recorders(root: Path, planned: PlannedEpisode, rrd: bool = True) -> list[Any]:
    """The episode's file writers: the .rrd first and the .mcap last, so that a final-named .mcap
    (what `RunDirectory` counts as done) implies its .rrd is complete too."""
    recorders: list[Any] = [RerunRecorder(root / rrd_file(planned.file))] if rrd else []
    return [*recorders, McapRecorder(root / planned.file)]


def run_planned(config: dict[str, Any], root: str, planned: dict[str, Any], rrd: bool = True) -> dict[str, Any]:
    """One episode, in whatever process: config and plan are plain data so they pickle small."""
    episode = PlannedEpisode(**planned)
    result = run_episode(from_dict(config), episode.seed, episode_recorders(Path(root), episode, rrd),
                         episode_id=episode.episode_id)
    return {"index": episode.index, "episode_id": episode.episode_id, "outcome": result.outcome,
            "t_end": result.t_end, "wall_time": result.wall_time, "worker": os.getpid()}


@dataclass(frozen=True)
class EpisodeTask:
    """One planned episode of one run directory, as plain data (it crosses process boundaries)."""

    config: dict[str, Any]  # to_dict(EpisodeConfig)
    root: str  # the run directory
    planned: dict[str, Any]  # PlannedEpisode.to_dict()
    rrd: bool = True
    key: int = 0  # the caller's tag, for example the sweep point's index

    def run(self) -> dict[str, Any]:
        return run_planned(self.config, self.root, self.planned, self.rrd)


def run_task(task: EpisodeTask) -> dict[str, Any]:
    return task.run()


def quiet_imports() -> None:
    """Import the simulator and the planner now, once per process (libsumo quietly: see
    `intersect.world.import_libsumo`)."""
    import warnings

    from intersect.world import import_libsumo

    warnings.filterwarnings("ignore")
    import_libsumo()
    import intersect.policies.pomcp  # noqa: F401 - the planners load once per worker, not per episode
    import intersect.policies.pomcpow  # noqa: F401


def worker_init() -> None:
    """A pool worker: quiet, and deaf to Ctrl-C (the parent decides when to stop it)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    quiet_imports()


TaskOutcome = tuple[EpisodeTask, "dict[str, Any] | BaseException"]


def iter_tasks(tasks: Iterable[EpisodeTask], workers: int = 1) -> Iterator[TaskOutcome]:
    """Run the tasks (taken from `tasks` only as workers come free: a lazy iterable stays lazy);
    yield (task, summary) in completion order, or (task, exception) for an episode that raised.
    Workers live for the whole batch. Closing the iterator (Ctrl-C in the caller, or `break`) stops
    the workers at once: unfinished episodes leave only `.part` files behind."""
    queue = iter(tasks)
    first = list(itertools.islice(queue, 2))
    queue = itertools.chain(first, queue)
    if workers <= 1 or len(first) <= 1:
        quiet_imports()
        for task in queue:
            try:
                yield task, task.run()
            except Exception as err:  # noqa: BLE001 - reported to the caller with its task
                yield task, err
        return
    context = multiprocessing.get_context("spawn")  # libsumo's global state must not be forked
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=worker_init)
    finished = False
    try:
        pending: dict[Future[dict[str, Any]], EpisodeTask] = {}
        for task in itertools.islice(queue, 2 * workers):
            pending[pool.submit(run_task, task)] = task
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for task in itertools.islice(queue, len(done)):
                pending[pool.submit(run_task, task)] = task
            for future in sorted(done, key=lambda f: (pending[f].key, pending[f].planned["index"])):
                task = pending.pop(future)
                error = future.exception()
                if isinstance(error, BrokenProcessPool):
                    raise error  # a worker died outright (killed, out of memory): nothing more runs
                yield (task, error) if error is not None else (task, future.result())
        finished = True
    finally:
        if finished:
            pool.shutdown(wait=True)
        else:
            stop_pool(pool)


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
              on_done: Callable[[dict[str, Any]], None] | None = None, rrd: bool = True) -> list[dict[str, Any]]:
    """Run every planned episode; results come back in completion order through `on_done`. The first
    episode that raises stops the batch and re-raises."""
    data = to_dict(config)
    tasks = (EpisodeTask(data, str(root), p.to_dict(), rrd) for p in planned)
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
