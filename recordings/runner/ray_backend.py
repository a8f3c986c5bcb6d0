"""The Ray backend: one Ray actor per worker, on an existing cluster or a local one. Each actor is a
long-lived process; an episode's files travel back to the driver as bytes, so the cluster needs no
shared file system."""

from __future__ import annotations

import os
import tempfile
from collections import deque
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Any

from recordings.format.run import PlannedEpisode, rrd_file
from recordings.format.schema import part_path
from recordings.runner.experiment import ExperimentError
from recordings.runner.schedule import schedule
from recordings.runner.task import EpisodeTask, TaskOutcome, run_planned, worker_init

RAY_MISSING = "the Ray backend needs Ray: pip install 'intersect[ray]' (or use --backend local)"


class EpisodeWorker:
    """One Ray actor: a long-lived process that runs episode after episode (imports and the compiled
    planner loaded once) and sends each episode's files back as bytes."""

    def __init__(self) -> None:
        worker_init()

    def run(self, task: EpisodeTask) -> dict[str, Any]:
        with tempfile.TemporaryDirectory(prefix="intersect-") as tmp:
            summary = run_planned(task.config, tmp, task.planned, task.rrd)
            planned = PlannedEpisode(**task.planned)
            names = [rrd_file(planned.file)] if task.rrd else []
            files = {name: (Path(tmp) / name).read_bytes() for name in [*names, planned.file]}
        return {**summary, "files": files}


def write_episode_files(root: Path, files: dict[str, bytes]) -> None:
    """Files an actor sent, each via `.part` and a rename, the .mcap last (it marks the episode done)."""
    for name in sorted(files, key=lambda n: n.endswith(".mcap")):
        target = Path(root) / name
        part = part_path(target)
        with open(part, "wb") as f:
            f.write(files[name])
            f.flush()
            os.fsync(f.fileno())
        os.replace(part, target)


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ExperimentError(RAY_MISSING) from None
    return ray


# Ray's own switch for a single-node cluster on the loopback address (meant for macOS and Windows,
# where it is the default; it works the same on Linux): the node's IP is then 127.0.0.1 and its GCS,
# raylet, workers and agents listen on 127.0.0.1 only. Without it they listen on every interface.
RAY_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


@contextmanager
def loopback_ray() -> Iterator[None]:
    """While a local Ray cluster starts in the body: its node's IP is 127.0.0.1 and every server
    of it listens there only (this process decides the IP; the processes it starts read the
    environment). Both switches are restored afterwards."""
    from ray._private import ray_constants

    before_env, before_flag = os.environ.get(RAY_LOOPBACK_ENV), ray_constants.ENABLE_RAY_CLUSTER
    os.environ[RAY_LOOPBACK_ENV] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = before_flag
        if before_env is None:
            os.environ.pop(RAY_LOOPBACK_ENV, None)
        else:
            os.environ[RAY_LOOPBACK_ENV] = before_env

class RayActors:
    """The backend of `workers` Ray actors (default: the cluster's CPUs), two tasks in flight on each;
    an actor that dies is replaced by a fresh one. Without `address`, a local cluster is started,
    listening on 127.0.0.1 only unless `allow_remote`."""

    def __init__(self, tasks: int, workers: int | None, address: str | None, allow_remote: bool) -> None:
        import logging

        self.ray = ray = import_ray()
        if not ray.is_initialized():
            options: dict[str, Any] = {"logging_level": logging.ERROR, "log_to_driver": False}
            if address:
                ray.init(address=address, **options)
            else:
                with nullcontext() if allow_remote else loopback_ray():
                    ray.init(num_cpus=workers, include_dashboard=False, **options)
        count = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        self.actor_class = ray.remote(num_cpus=1)(EpisodeWorker)
        self.actors = [self.actor_class.remote() for _ in range(min(count, max(1, tasks)))]
        self.free = deque(actor for actor in self.actors for _ in range(2))  # one entry per free slot
        self.capacity = len(self.free)
        self._actor_of: dict[Any, Any] = {}
        self._outcomes: dict[Any, dict[str, Any] | BaseException] = {}

    def submit(self, task: EpisodeTask) -> Any:
        actor = self.free.popleft()
        ref = actor.run.remote(task)
        self._actor_of[ref] = actor
        return ref

    def wait(self, pending: Mapping[Any, EpisodeTask]) -> list[Any]:
        """One finished task, fetched now: its actor's slot is free again (a dead actor's goes to its
        replacement) before the scheduler submits the next task."""
        done, _ = self.ray.wait(list(pending), num_returns=1)
        ref = done[0]
        actor = self._actor_of.pop(ref)
        try:
            self._outcomes[ref] = self.ray.get(ref)
        except self.ray.exceptions.RayActorError as err:
            if actor in self.actors:  # the actor died: a fresh one takes its place
                self.actors.remove(actor)
                self.actors.append(self.actor_class.remote())
            actor = self.actors[-1]
            self._outcomes[ref] = err
        except self.ray.exceptions.RayTaskError as err:
            self._outcomes[ref] = err
        self.free.append(actor)
        return [ref]

    def outcome(self, ref: Any, task: EpisodeTask) -> dict[str, Any] | BaseException:
        summary = self._outcomes.pop(ref)
        if not isinstance(summary, BaseException):
            write_episode_files(Path(task.root), summary.pop("files"))
        return summary

    def close(self, finished: bool) -> None:
        for actor in self.actors:
            self.ray.kill(actor)
        self.ray.shutdown()


def run_ray(tasks: Sequence[EpisodeTask], workers: int | None, address: str | None,
            allow_remote: bool = False) -> Iterator[TaskOutcome]:
    """Run the tasks on Ray actors (`RayActors`); yield (task, summary or exception) as they finish."""
    yield from schedule(RayActors(len(tasks), workers, address, allow_remote), tasks)
