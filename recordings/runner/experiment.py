"""Experiment files: an experiment file (TOML, docs/experiments.md) -> a grid of settings (points).

An experiment file names a base config (dotted overrides), a grid (the cartesian product of its
axes; several `[[grid]]` blocks add up) and/or a list of `[[points]]`, the episodes per point and the
experiment's seed. Point `i` of the experiment becomes a run directory (`recordings.runner.sweep`)
whose run seed is `point_seed(seed, i)`; its episode `j` then has the seed `episode_seed(point_seed(seed,
i), j)`. So every episode's seed follows from the experiment's seed and the episode's place in the grid
alone: results do not depend on the backend, the number of workers or the order in which episodes
finish, and `intersect run --seed <point seed>` with the point's settings reproduces a point.
"""

from __future__ import annotations

import fnmatch
import itertools
import math
import re
import tomllib
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from intersect.config import ConfigError, EpisodeConfig, dotted, read_text, to_dict, with_overrides
from intersect.policies.registry import settle
from intersect.seeds import episode_seed
from recordings.format.run import MAX_EPISODES, MAX_SEED

SWEEP_FORMAT = "intersect-sweep/1"  # of a sweep directory's plan, which `Experiment.plan` writes
MAX_POINTS = 10_000  # points per experiment file: each is a run directory
TOP_KEYS = ("name", "description", "seed", "episodes", "rrd", "paired", "base", "grid", "points")
NAME_CHARS = re.compile(r"[^A-Za-z0-9._=,+-]")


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
    size = math.prod(len(values) for _, values in axes)
    if size > MAX_POINTS:
        raise ExperimentError(f"{where} has {size:,} points ({' x '.join(str(len(v)) for _, v in axes)}): an "
                              f"experiment holds at most {MAX_POINTS:,}; split it into several files")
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


def _check_points(raw: list[Any], source: Path) -> None:
    if len(raw) > MAX_POINTS:
        raise ExperimentError(f"{source}: {len(raw):,} points or more: an experiment holds at most {MAX_POINTS:,}; "
                              "split it into several files")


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
        _check_points(raw, source)
    if "points" in data:
        raw += _listed_points(data["points"], f"{source}: points")
        _check_points(raw, source)
    if not raw:
        raw = [("base", {})]
    names = [name for name, _ in raw]
    hidden = next((n for n in names if n in ("", ".", "..") or n.startswith(".")), None)
    if hidden is not None:
        raise ExperimentError(f"{source}: point name {hidden!r} is not a directory name of its own (it is empty, "
                              "'.', '..' or hidden): name the point with letters or digits first")
    counts = Counter(names)
    duplicate = next((n for n in names if counts[n] > 1), None)
    if duplicate is not None:
        raise ExperimentError(f"{source}: two points are both named {duplicate!r}: name them apart")
    try:
        base_config = settle(with_overrides(EpisodeConfig(), base))
    except ConfigError as err:
        raise ExperimentError(f"{source}: base: {err}") from None
    points = []
    for index, (name, settings) in enumerate(raw):
        try:
            config = settle(with_overrides(base_config, settings))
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

