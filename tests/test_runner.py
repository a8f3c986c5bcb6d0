"""The runner's own parts on real episodes and real run directories: the one scheduler takes tasks
only as a worker comes free, and the one resume check tells the same run from another."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

from intersect.config import EpisodeConfig, to_dict
from recordings.format.run import RunDirectory
from recordings.runner.local import iter_tasks
from recordings.runner.rundir import open_run, same_plan
from recordings.runner.task import EpisodeTask

QUICK = EpisodeConfig(scenario="right", policy="random")
QUICK = replace(QUICK, world=replace(QUICK.world, warmup=2.0, timeout=3.0)).validate()


def test_the_scheduler_takes_a_task_only_when_a_worker_comes_free(tmp_path: Path) -> None:
    run = RunDirectory(tmp_path)
    planned = run.create(QUICK, run_seed=5, episodes=3, rrd=False)
    taken: list[int] = []

    def tasks() -> Iterator[EpisodeTask]:
        for episode in planned:
            taken.append(episode.index)
            yield EpisodeTask(to_dict(QUICK), str(tmp_path), episode.to_dict(), rrd=False)

    seen = []
    for task, outcome in iter_tasks(tasks(), workers=1):
        assert isinstance(outcome, dict) and outcome["index"] == task.planned["index"]
        seen.append((outcome["index"], len(taken)))
    # one worker, this process: the episode that finished, and the next one, waiting its turn
    assert seen == [(0, 2), (1, 3), (2, 3)]
    assert len(run.completed()) == 3 and run.missing() == []


def test_the_resume_check_accepts_only_the_same_plan_and_opening_resumes_it(tmp_path: Path) -> None:
    run = RunDirectory(tmp_path / "run")
    planned, rrd = open_run(run, QUICK, seed=3, episodes=4, rrd=False)
    assert [p.index for p in planned] == [0, 1, 2, 3] and rrd is False and run.exists()
    assert same_plan(run, QUICK, 3, 4)
    other = replace(QUICK, world=replace(QUICK.world, density=0.3)).validate()
    assert not same_plan(run, QUICK, 4, 4) and not same_plan(run, QUICK, 3, 5) and not same_plan(run, other, 3, 4)
    (run.root / "episodes" / "ep-00001.mcap.part").write_bytes(b"half")
    (run.root / "episodes" / "ep-00002.mcap").write_bytes(b"done")
    again, rrd = open_run(run, QUICK, seed=3, episodes=4, rrd=True)  # resumed as begun: no .rrd
    assert [p.index for p in again] == [0, 1, 3] and rrd is False
    assert not list(run.root.glob("episodes/*.part"))
