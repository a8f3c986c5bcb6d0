"""One planned episode of a run directory as plain data, and how a worker process runs it."""

from __future__ import annotations

import os
import signal
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from intersect.config import from_dict
from intersect.episode import EpisodeHeader, EpisodeResult, StepRecord, run_episode
from recordings.format.mcap_writer import McapRecorder
from recordings.format.run import PlannedEpisode, rrd_file
from recordings.format.side import RowMaker, write_side_row
from recordings.rerun.recorder import RerunRecorder


class SideRowRecorder:
    """The episode's side row (recordings.format.side), made from what the .mcap recorder kept of the
    episode in memory once its file is final: it runs after that recorder ends."""

    def __init__(self, mcap: McapRecorder, rows: RowMaker) -> None:
        self.mcap, self.rows = mcap, rows

    def begin(self, header: EpisodeHeader) -> None:
        pass

    def on_step(self, record: StepRecord) -> None:
        pass

    def end(self, result: EpisodeResult) -> None:
        if self.mcap.recording is None:
            return
        try:
            row = self.rows.row(self.mcap.path, self.mcap.recording)
        except Exception:  # noqa: BLE001 - the recording is final and whole: analysis makes the row from it
            return
        write_side_row(self.mcap.path, row)

    def abort(self) -> None:
        pass


def episode_recorders(root: Path, planned: PlannedEpisode, rrd: bool = True,
                      rows: RowMaker | None = None) -> list[Any]:
    """The episode's file writers: the .rrd first and the .mcap after it, so that a final-named .mcap
    (what `RunDirectory` counts as done) implies its .rrd is complete too; then, given `rows`, the
    side row, which needs the final .mcap's size and mtime."""
    recorders: list[Any] = [RerunRecorder(root / rrd_file(planned.file))] if rrd else []
    mcap = McapRecorder(root / planned.file, keep=rows.topics if rows is not None else ())
    return [*recorders, mcap, *([SideRowRecorder(mcap, rows)] if rows is not None else [])]


def run_planned(config: dict[str, Any], root: str, planned: dict[str, Any], rrd: bool = True,
                rows: RowMaker | None = None) -> dict[str, Any]:
    """One episode, in whatever process: config and plan are plain data so they pickle small (`rows`
    is a reference to a function)."""
    episode = PlannedEpisode(**planned)
    result = run_episode(from_dict(config), episode.seed, episode_recorders(Path(root), episode, rrd, rows),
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
    rows: RowMaker | None = None  # the side row written beside the .mcap (None: none)

    def run(self) -> dict[str, Any]:
        return run_planned(self.config, self.root, self.planned, self.rrd, self.rows)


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
