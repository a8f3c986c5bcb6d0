"""One planned episode of a run directory as plain data, and how a worker process runs it."""

from __future__ import annotations

import os
import signal
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from intersect.config import from_dict
from intersect.episode import run_episode
from recordings.format.mcap_writer import McapRecorder
from recordings.format.run import PlannedEpisode, rrd_file
from recordings.rerun.recorder import RerunRecorder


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


TaskOutcome = tuple[EpisodeTask, "dict[str, Any] | BaseException"]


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
