"""A run directory filled episode by episode, as an outside caller steps them (intersect.env's
Gymnasium environment, given one as its `recording`): the same manifest, .mcap and .rrd files as
`intersect run` writes, so `intersect metrics`, `failures`, `view` and `browse` read it like any run.

The manifest lists the episodes finished so far (rewritten whole after each); an episode left
before its end (a `reset()` mid-episode) leaves no file. The directory is locked for the
stream's life, like a run directory for its writer.
"""

from __future__ import annotations

import time
from pathlib import Path

from intersect.config import EpisodeConfig
from intersect.episode import Recorder, software_versions
from intersect.policies.registry import settle
from recordings.format.lock import DirectoryLock
from recordings.format.run import PlannedEpisode, RunDirectory, RunError
from recordings.runner.task import episode_recorders


class EpisodeStream:
    """`recorders(run_seed, seed)` gives the next episode's id and writers; `finished()` lists it in
    the manifest (an `intersect.env.EpisodeSink`)."""

    def __init__(self, root: str | Path, config: EpisodeConfig, rrd: bool = True) -> None:
        self.config, self.rrd = settle(config), rrd  # a policy that cannot be built leaves no directory
        self.run = RunDirectory(Path(root))
        if self.run.exists():
            raise RunError(f"{self.run.root} already holds a run: record into another directory")
        self.run.root.mkdir(parents=True, exist_ok=True)
        self.lock = DirectoryLock(self.run.root).acquire()
        self.done: list[PlannedEpisode] = []
        self.current: PlannedEpisode | None = None
        self.run_seed: int | None = None
        self.versions, self.created_at = software_versions(), time.time()
        (self.run.root / "episodes").mkdir(exist_ok=True)
        self._write()

    def recorders(self, run_seed: int, seed: int) -> tuple[str, list[Recorder]]:
        """The next episode's id and writers (its seed `seed`; the first episode's run seed names the run)."""
        if self.run_seed is None:
            self.run_seed = run_seed
        index = len(self.done)
        self.current = PlannedEpisode(index, f"ep-{index:05d}", seed, f"episodes/ep-{index:05d}.mcap")
        return self.current.episode_id, episode_recorders(self.run.root, self.current, self.rrd)

    def finished(self) -> PlannedEpisode:
        """The current episode's files are complete: list it."""
        assert self.current is not None
        self.done.append(self.current)
        self.current = None
        self._write()
        return self.done[-1]

    def _write(self) -> None:
        self.run.write_manifest(self.config, self.run_seed or 0, self.done, self.rrd, self.versions, self.created_at)

    def close(self) -> None:
        self.lock.release()
