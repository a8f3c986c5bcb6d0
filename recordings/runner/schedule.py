"""The one scheduler of episodes, over a `Backend`: the local process pool, this process alone
(`recordings.runner.local`) or Ray actors (`recordings.runner.ray_backend`).

The scheduler keeps `backend.capacity` tasks in flight, takes the next tasks from its iterable only
as earlier ones finish (a lazy iterable stays lazy), refills before it reports, and yields each
finished task with its summary, or with the exception its episode raised. Closing the iterator
(Ctrl-C in the caller, or `break`) stops the backend's workers at once.
"""

from __future__ import annotations

import itertools
from collections.abc import Hashable, Iterable, Iterator, Mapping
from typing import Any, Protocol, TypeVar

from recordings.runner.task import EpisodeTask, TaskOutcome

Handle = TypeVar("Handle", bound=Hashable)


class Backend(Protocol[Handle]):
    """Where the episodes run; a handle stands for one submitted task."""

    capacity: int  # tasks kept in flight (two per worker: a worker never waits for its next task)

    def submit(self, task: EpisodeTask) -> Handle: ...

    def wait(self, pending: Mapping[Handle, EpisodeTask]) -> list[Handle]:
        """Block until some pending tasks have finished; those, in the order to report them."""
        ...

    def outcome(self, handle: Handle, task: EpisodeTask) -> dict[str, Any] | BaseException:
        """A finished task's summary, or the exception its episode raised; raises what must stop
        every task (a worker that died and cannot be replaced)."""
        ...

    def close(self, finished: bool) -> None:
        """Release the workers: gently once every task has `finished`, else at once."""
        ...


def schedule(backend: Backend[Any], tasks: Iterable[EpisodeTask]) -> Iterator[TaskOutcome]:
    """Run the tasks on the backend; yield (task, summary or exception) as they finish."""
    queue = iter(tasks)
    finished = False
    try:
        pending: dict[Any, EpisodeTask] = {}
        for task in itertools.islice(queue, backend.capacity):
            pending[backend.submit(task)] = task
        while pending:
            done = backend.wait(pending)
            for task in itertools.islice(queue, len(done)):
                pending[backend.submit(task)] = task
            for handle in done:
                task = pending.pop(handle)
                yield task, backend.outcome(handle, task)
        finished = True
    finally:
        backend.close(finished)
