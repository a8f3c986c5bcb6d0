"""Sweep directories: an experiment (`recordings.runner.experiment`) run as one run directory per point.

Point `i` of the experiment is a run directory DIR/<point name>/ in the format of `intersect run`;
DIR/.sweep.json holds the experiment's plan, which `--resume` must match. The episodes run on a
backend: "local" (a process pool of long-lived workers, `recordings.runner.local`) or "ray" (Ray
actors, `recordings.runner.ray_backend`), both through the one scheduler (`recordings.runner.schedule`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from intersect.config import to_dict
from recordings.format.lock import DirectoryLock, in_use
from recordings.format.run import MANIFEST, PlannedEpisode, RunDirectory, atomic_write_text
from recordings.format.side import RowMaker
from recordings.runner.experiment import SWEEP_FORMAT, Experiment, ExperimentError, Point
from recordings.runner.local import iter_tasks
from recordings.runner.ray_backend import run_ray
from recordings.runner.rundir import open_run, same_plan
from recordings.runner.task import EpisodeTask, TaskOutcome

SWEEP_FILE = ".sweep.json"  # hidden, so that `intersect metrics DIR/*` sees only the point directories


def point_dir(out: Path, point: Point) -> Path:
    return Path(out) / point.name


def read_sweep_file(out: Path) -> dict[str, Any]:
    """The sweep directory's plan (.sweep.json), or ExperimentError naming the file and what is wrong."""
    path = Path(out) / SWEEP_FILE
    try:
        stored = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, OSError) as err:
        raise ExperimentError(f"{path} is damaged ({type(err).__name__}): not a sweep directory's plan") from None
    points = stored.get("points") if isinstance(stored, dict) else None
    if not isinstance(points, list) or stored.get("format") != SWEEP_FORMAT:
        raise ExperimentError(f"{path} is not an intersect sweep plan (format {SWEEP_FORMAT})")
    return stored


def check_sweep_dir(experiment: Experiment, out: Path, points: Sequence[Point], resume: bool,
                    locked: bool = False) -> None:
    """Every refusal `prepare` would make, without writing anything (not even a lock file); a
    directory in another writer's hands is refused too, unless `locked` (this process holds it)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ExperimentError(f"--out {out} is a file: give a directory")
    for root in ([] if locked else [out, *(point_dir(out, p) for p in points)]):
        in_use(root)
    if (out / SWEEP_FILE).exists():
        if not resume:
            raise ExperimentError(f"{out} already holds a sweep: pass --resume to finish it, or choose another --out")
        _check_same(read_sweep_file(out), experiment.plan(), out)
    else:
        taken = [p.name for p in points if (point_dir(out, p) / MANIFEST).exists()]
        if taken:
            raise ExperimentError(f"{out / taken[0]} already holds a run: choose another --out")
    for point in points:
        run = RunDirectory(point_dir(out, point))
        run.check_no_orphans()
        if run.exists() and not same_plan(run, point.config, point.seed, experiment.episodes):
            raise ExperimentError(f"{run.root} was run with other settings than point {point.name}")


def prepare(experiment: Experiment, out: Path, points: Sequence[Point], resume: bool,
            locks: ExitStack | None = None) -> dict[int, list[PlannedEpisode]]:
    """Create (or, with `resume`, check and clean) the sweep directory and the points' run
    directories, each point's locked into `locks` for the caller's life; returns each chosen
    point's episodes still to run."""
    out = Path(out)
    check_sweep_dir(experiment, out, points, resume, locked=True)
    sweep_file = out / SWEEP_FILE
    if not sweep_file.exists():
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(sweep_file, json.dumps({**experiment.plan(), "source": str(experiment.source),
                                                  "description": experiment.description}, indent=1))
    todo: dict[int, list[PlannedEpisode]] = {}
    for point in points:
        run = RunDirectory(point_dir(out, point))
        if locks is not None:
            run.root.mkdir(exist_ok=True)
            locks.enter_context(DirectoryLock(run.root))
        todo[point.index], _ = open_run(run, point.config, point.seed, experiment.episodes, experiment.rrd)
    return todo


def _check_same(stored: dict[str, Any], plan: dict[str, Any], out: Path) -> None:
    for key, what in (("name", "experiment"), ("seed", "seed"), ("episodes", "--episodes"), ("rrd", "--rrd")):
        if stored.get(key) != plan[key]:
            raise ExperimentError(f"{out} was swept with {what} {stored.get(key)!r}, not {plan[key]!r}: "
                                  "--resume needs the same experiment and options")
    if stored.get("points") != plan["points"]:
        raise ExperimentError(f"{out} was swept with other points or settings: --resume needs the same experiment file")


def tasks_for(experiment: Experiment, out: Path, todo: dict[int, list[PlannedEpisode]],
              rows: RowMaker | None = None) -> list[EpisodeTask]:
    """Every episode still to run, point by point in grid order (given `rows`, each with its side row)."""
    by_index = {p.index: p for p in experiment.points}
    return [EpisodeTask(to_dict(by_index[i].config), str(point_dir(out, by_index[i])), e.to_dict(), experiment.rrd,
                        key=i, rows=rows) for i in sorted(todo) for e in todo[i]]


def expand_run_dirs(paths: Sequence[Path]) -> list[Path]:
    """Run directories from arguments that may be sweep directories (then: their points, in order)."""
    out: list[Path] = []
    for path in map(Path, paths):
        sweep_file = path / SWEEP_FILE
        if sweep_file.exists() and not (path / MANIFEST).exists():
            stored = read_sweep_file(path)
            out += [path / p["name"] for p in stored["points"] if (path / p["name"] / MANIFEST).exists()]
        else:
            out.append(path)
    return out


def run_backend(backend: str, tasks: Sequence[EpisodeTask], workers: int | None,
                address: str | None = None, allow_remote: bool = False) -> Iterator[TaskOutcome]:
    if backend == "local":
        return iter_tasks(tasks, workers or os.cpu_count() or 1)
    if backend == "ray":
        return run_ray(tasks, workers, address, allow_remote)
    raise ExperimentError(f"--backend {backend}: use local or ray")
