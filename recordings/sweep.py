"""Experiments: an experiment file -> a grid of settings (points) -> one run directory per point.

An experiment file (TOML, docs/experiments.md) names a base config (dotted overrides), a grid (the
cartesian product of its axes; several `[[grid]]` blocks add up) and/or a list of `[[points]]`, the
episodes per point and the experiment's seed. Point `i` of the experiment is a run directory
DIR/<point name>/ in the format of `intersect run`, whose run seed is `point_seed(seed, i)`; its
episode `j` then has the seed `episode_seed(point_seed(seed, i), j)`. So every episode's seed follows
from the experiment's seed and the episode's place in the grid alone: results do not depend on the
backend, the number of workers or the order in which episodes finish, and `intersect run --seed
<point seed>` with the point's settings reproduces a point.

Backends: "local" (a process pool of long-lived workers, recordings.batch) and "ray" (one Ray actor
per worker on an existing cluster, or a local one; recordings travel back to the driver as bytes, so
the cluster needs no shared file system).
"""

from __future__ import annotations

import fnmatch
import itertools
import json
import os
import re
import tempfile
import tomllib
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from intersect.config import ConfigError, EpisodeConfig, dotted, read_text, to_dict, with_overrides
from intersect.seeds import episode_seed
from recordings.batch import EpisodeTask, TaskOutcome, iter_tasks, run_planned, worker_init
from recordings.lock import DirectoryLock, in_use
from recordings.run import MANIFEST, MAX_EPISODES, MAX_SEED, PlannedEpisode, RunDirectory, atomic_write_text, rrd_file
from recordings.schema import part_path

SWEEP_FILE = ".sweep.json"  # hidden, so that `intersect metrics DIR/*` sees only the point directories
SWEEP_FORMAT = "intersect-sweep/1"
TOP_KEYS = ("name", "description", "seed", "episodes", "rrd", "paired", "base", "grid", "points")
NAME_CHARS = re.compile(r"[^A-Za-z0-9._=,+-]")
RAY_MISSING = "the Ray backend needs Ray: pip install 'intersect[ray]' (or use --backend local)"


class ExperimentError(ConfigError):
    """An experiment file or sweep directory is unusable; the message names the file and the fix."""


def point_seed(experiment_seed: int, index: int) -> int:
    """The run seed of point `index` of an experiment (the same derivation as a run's episodes)."""
    return episode_seed(experiment_seed, index)


@dataclass(frozen=True)
class Point:
    index: int  # place in the experiment's grid: with the experiment seed, it fixes every seed
    name: str  # the run directory's name
    settings: dict[str, Any]  # this point's dotted overrides (on top of the experiment's base)
    config: EpisodeConfig
    seed: int  # run seed of its directory

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "name": self.name, "settings": self.settings, "seed": self.seed,
                "config": to_dict(self.config)}


@dataclass(frozen=True)
class Experiment:
    name: str
    description: str
    seed: int
    episodes: int
    rrd: bool
    base: dict[str, Any]
    points: tuple[Point, ...]
    source: Path = field(default=Path("."))

    def plan(self) -> dict[str, Any]:
        """What must match for `--resume` to continue a sweep directory."""
        return {"format": SWEEP_FORMAT, "name": self.name, "seed": self.seed, "episodes": self.episodes,
                "rrd": self.rrd, "points": [p.to_dict() for p in self.points]}

    def select(self, patterns: Sequence[str]) -> list[Point]:
        """The points whose name matches one of the shell patterns (all points without patterns)."""
        if not patterns:
            return list(self.points)
        chosen = [p for p in self.points if any(fnmatch.fnmatchcase(p.name, pat) for pat in patterns)]
        if not chosen:
            raise ExperimentError(f"--points {','.join(patterns)} matches no point of {self.source}: "
                                  f"its points are {', '.join(p.name for p in self.points)}")
        return chosen


def _label(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, dict):
        return str(value.get("name", "+".join(_label(v) for v in dotted(value).values())))
    return str(value)


def _safe_name(text: str) -> str:
    return NAME_CHARS.sub("_", text)


def _axis_settings(key: str, value: Any) -> dict[str, Any]:
    """One axis value as dotted overrides: a table bundles several fields set together."""
    if isinstance(value, dict):
        return {f"{key}.{k}": v for k, v in dotted(value).items() if k != "name"}
    return {key: value}


def _grid_points(block: Any, where: str) -> list[tuple[str, dict[str, Any]]]:
    if not isinstance(block, dict):
        raise ExperimentError(f"{where} must be a table of axes (key = [values, ...])")
    axes = _axes(block, where)
    if not axes:
        raise ExperimentError(f"{where} has no axes: give at least one key = [values, ...]")
    out = []
    for combo in itertools.product(*(values for _, values in axes)):
        settings: dict[str, Any] = {}
        for (key, _), value in zip(axes, combo, strict=True):
            settings.update(_axis_settings(key, value))
        name = ",".join(f"{key}={_label(value)}" for (key, _), value in zip(axes, combo, strict=True))
        out.append((_safe_name(name), settings))
    return out


def _axes(block: dict[str, Any], where: str, prefix: str = "") -> list[tuple[str, list[Any]]]:
    """A grid's axes in file order: dotted key -> its list of values (tables nest dotted keys)."""
    axes: list[tuple[str, list[Any]]] = []
    for key, values in block.items():
        axis = f"{prefix}{key}"
        if isinstance(values, dict):
            axes += _axes(values, where, f"{axis}.")
            continue
        if not isinstance(values, list) or not values:
            raise ExperimentError(f"{where}: axis {axis!r} must be a non-empty list of values, got {values!r}")
        axes.append((axis, values))
    return axes


def _listed_points(items: Any, where: str) -> list[tuple[str, dict[str, Any]]]:
    if not isinstance(items, list) or not all(isinstance(i, dict) for i in items):
        raise ExperimentError(f"{where} must be an array of tables: [[points]] blocks")
    out = []
    for n, item in enumerate(items):
        settings = dotted({k: v for k, v in item.items() if k != "name"})
        lists = [k for k, v in settings.items() if isinstance(v, list) and k != "actions"]
        if lists:
            raise ExperimentError(f"{where}[{n}]: {lists[0]!r} is a list; a point sets single values "
                                  "(put lists of values in a [[grid]])")
        name = item.get("name") or ",".join(f"{k}={_label(v)}" for k, v in settings.items()) or "base"
        out.append((_safe_name(str(name)), settings))
    return out


def _require_int(data: dict[str, Any], key: str, source: Path, minimum: int, maximum: int) -> int:
    value = data.get(key)
    if value is None:
        raise ExperimentError(f"{source}: missing {key!r} (an integer)")
    if isinstance(value, bool) or not isinstance(value, int) or not minimum <= value <= maximum:
        raise ExperimentError(f"{source}: {key} must be an integer from {minimum} to {maximum}, got {value!r}")
    return value


def parse_experiment(data: dict[str, Any], source: Path, episodes: int | None = None) -> Experiment:
    """An experiment from its file's data; `episodes` overrides the file's (a quick look)."""
    unknown = sorted(set(data) - set(TOP_KEYS))
    if unknown:
        raise ExperimentError(f"{source}: unknown key {unknown[0]!r}: known keys are {', '.join(TOP_KEYS)}")
    seed = _require_int(data, "seed", source, 0, MAX_SEED)
    count = _require_int(data, "episodes", source, 1, MAX_EPISODES) if episodes is None else episodes
    if not 1 <= count <= MAX_EPISODES:
        raise ExperimentError(f"--episodes {count}: give 1 to {MAX_EPISODES:,}")
    rrd = data.get("rrd", False)
    if not isinstance(rrd, bool):
        raise ExperimentError(f"{source}: rrd must be true or false, got {rrd!r}")
    paired = data.get("paired", False)  # every point on the same traffic: the experiment's seed as run seed
    if not isinstance(paired, bool):
        raise ExperimentError(f"{source}: paired must be true or false, got {paired!r}")
    base_table = data.get("base", {})
    if not isinstance(base_table, dict):
        raise ExperimentError(f"{source}: base must be a table of config fields")
    base = dotted(base_table)
    grids = data.get("grid", [])
    grids = [grids] if isinstance(grids, dict) else grids
    if not isinstance(grids, list):
        raise ExperimentError(f"{source}: grid must be a table or [[grid]] blocks")
    raw: list[tuple[str, dict[str, Any]]] = []
    for n, block in enumerate(grids):
        raw += _grid_points(block, f"{source}: grid[{n}]" if len(grids) > 1 else f"{source}: grid")
    if "points" in data:
        raw += _listed_points(data["points"], f"{source}: points")
    if not raw:
        raw = [("base", {})]
    names = [name for name, _ in raw]
    hidden = next((n for n in names if n in ("", ".", "..") or n.startswith(".")), None)
    if hidden is not None:
        raise ExperimentError(f"{source}: point name {hidden!r} is not a directory name of its own (it is empty, "
                              "'.', '..' or hidden): name the point with letters or digits first")
    duplicate = next((n for n in names if names.count(n) > 1), None)
    if duplicate is not None:
        raise ExperimentError(f"{source}: two points are both named {duplicate!r}: name them apart")
    try:
        base_config = with_overrides(EpisodeConfig(), base)
    except ConfigError as err:
        raise ExperimentError(f"{source}: base: {err}") from None
    points = []
    for index, (name, settings) in enumerate(raw):
        try:
            config = with_overrides(base_config, settings)
        except ConfigError as err:
            raise ExperimentError(f"{source}: point {name}: {err}") from None
        points.append(Point(index, name, settings, config, seed if paired else point_seed(seed, index)))
    return Experiment(str(data.get("name", source.stem)), str(data.get("description", "")), seed, count, rrd,
                      base, tuple(points), source)


def load_experiment(path: Path, episodes: int | None = None) -> Experiment:
    try:
        text = read_text(path, "experiment file")
    except ConfigError as err:
        raise ExperimentError(str(err)) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ExperimentError(f"experiment file {path} is not valid TOML: {err}") from None
    return parse_experiment(data, Path(path), episodes)


# ----------------------------------------------------------------------------------------------
# Sweep directories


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
        if run.exists():
            manifest = run.manifest()
            if (manifest["config"] != to_dict(point.config) or manifest["run_seed"] != point.seed
                    or len(manifest["episodes"]) != experiment.episodes):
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
        if run.exists():
            run.remove_partials()
            todo[point.index] = run.missing()
        else:
            todo[point.index] = run.create(point.config, point.seed, experiment.episodes, rrd=experiment.rrd)
    return todo


def _check_same(stored: dict[str, Any], plan: dict[str, Any], out: Path) -> None:
    for key, what in (("name", "experiment"), ("seed", "seed"), ("episodes", "--episodes"), ("rrd", "--rrd")):
        if stored.get(key) != plan[key]:
            raise ExperimentError(f"{out} was swept with {what} {stored.get(key)!r}, not {plan[key]!r}: "
                                  "--resume needs the same experiment and options")
    if stored.get("points") != plan["points"]:
        raise ExperimentError(f"{out} was swept with other points or settings: --resume needs the same experiment file")


def tasks_for(experiment: Experiment, out: Path, todo: dict[int, list[PlannedEpisode]]) -> list[EpisodeTask]:
    """Every episode still to run, point by point in grid order."""
    by_index = {p.index: p for p in experiment.points}
    return [EpisodeTask(to_dict(by_index[i].config), str(point_dir(out, by_index[i])), e.to_dict(), experiment.rrd,
                        key=i) for i in sorted(todo) for e in todo[i]]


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


# ----------------------------------------------------------------------------------------------
# Backends


def run_local(tasks: Sequence[EpisodeTask], workers: int) -> Iterator[TaskOutcome]:
    return iter_tasks(tasks, workers)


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


def run_ray(tasks: Sequence[EpisodeTask], workers: int | None, address: str | None,
            allow_remote: bool = False) -> Iterator[TaskOutcome]:
    """Run the tasks on Ray actors, `workers` of them (default: the cluster's CPUs). Without
    `address`, a local cluster is started, listening on 127.0.0.1 only unless `allow_remote`."""
    import logging

    ray = import_ray()
    if not ray.is_initialized():
        options: dict[str, Any] = {"logging_level": logging.ERROR, "log_to_driver": False}
        if address:
            ray.init(address=address, **options)
        else:
            with nullcontext() if allow_remote else loopback_ray():
                ray.init(num_cpus=workers, include_dashboard=False, **options)
    count = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
    actor_class = ray.remote(num_cpus=1)(EpisodeWorker)
    actors = [actor_class.remote() for _ in range(min(count, max(1, len(tasks))))]
    pending: dict[Any, tuple[Any, EpisodeTask]] = {}
    queue = list(reversed(tasks))
    try:
        def submit(actor: Any) -> None:
            task = queue.pop()
            pending[actor.run.remote(task)] = (actor, task)

        for actor in actors:
            for _ in range(2):
                if queue:
                    submit(actor)
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            actor, task = pending.pop(done[0])
            try:
                summary = ray.get(done[0])
                write_episode_files(Path(task.root), summary.pop("files"))
                outcome: dict[str, Any] | BaseException = summary
            except ray.exceptions.RayActorError as err:
                if actor in actors:  # the actor died: a fresh one takes its place
                    actors.remove(actor)
                    actors.append(actor_class.remote())
                actor = actors[-1]
                outcome = err
            except ray.exceptions.RayTaskError as err:
                outcome = err
            if queue:
                submit(actor)
            yield task, outcome
    finally:
        for actor in actors:
            ray.kill(actor)
        ray.shutdown()


def run_backend(backend: str, tasks: Sequence[EpisodeTask], workers: int | None,
                address: str | None = None, allow_remote: bool = False) -> Iterator[TaskOutcome]:
    if backend == "local":
        return run_local(tasks, workers or os.cpu_count() or 1)
    if backend == "ray":
        return run_ray(tasks, workers, address, allow_remote)
    raise ExperimentError(f"--backend {backend}: use local or ray")
