"""Run planned episodes into a run directory, in parallel processes (libsumo: one sim per process)."""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from intersect.config import EpisodeConfig, from_dict, to_dict
from intersect.episode import run_episode
from recordings.mcap_writer import McapRecorder
from recordings.rerun_writer import RerunRecorder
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
            "t_end": result.t_end, "wall_time": result.wall_time}


def _worker_init() -> None:
    import warnings

    warnings.filterwarnings("ignore")


def run_batch(config: EpisodeConfig, root: Path, planned: list[PlannedEpisode], workers: int = 1,
              on_done: Callable[[dict[str, Any]], None] | None = None, rrd: bool = True) -> list[dict[str, Any]]:
    """Run every planned episode; results come back in completion order through `on_done`."""
    results = []
    for summary in _iter_results(config, root, planned, workers, rrd):
        results.append(summary)
        if on_done is not None:
            on_done(summary)
    return sorted(results, key=lambda r: r["index"])


def _iter_results(config: EpisodeConfig, root: Path, planned: list[PlannedEpisode],
                  workers: int, rrd: bool) -> Iterator[dict[str, Any]]:
    data = to_dict(config)
    if workers <= 1 or len(planned) <= 1:
        for p in planned:
            yield run_planned(data, str(root), p.to_dict(), rrd)
        return
    context = multiprocessing.get_context("spawn")  # libsumo's global state must not be forked
    with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_worker_init) as pool:
        pending: set[Future[dict[str, Any]]] = set()
        queue = list(planned)
        while queue or pending:
            while queue and len(pending) < 2 * workers:
                pending.add(pool.submit(run_planned, data, str(root), queue.pop(0).to_dict(), rrd))
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                yield future.result()
