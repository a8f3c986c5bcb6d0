"""The episode's entities as columns, and their sending: rows are buffered during `end()` and each
entity goes to rerun in one `send_columns` (one chunk), which was 16x faster than a `log` per step.
What each entity holds is built in recordings/rerun/entities.py."""

from __future__ import annotations

import functools
import math
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun as rr

from recordings.rerun import private_api
from recordings.rerun.blueprint import DECISION, LOG, PLOTS, WORLD


@dataclass
class Batches:
    """Rows of one entity: per row a step, a time and any number of instances. Numeric components
    arrive as arrays, one row of instances each, and are joined once: rerun converts one (n, P, 2)
    array of strips some 50 times faster than a list of n small arrays."""

    steps: list[int] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    values: dict[str, list[Any]] = field(default_factory=lambda: defaultdict(list))

    def add(self, step: int, t: float, **instances: Any) -> None:
        counts = {len(v) for v in instances.values()}
        assert len(counts) == 1, "every component of a row needs one value per instance"
        if self.steps and self.steps[-1] == step:  # one row per step: readers see one row per time
            self._extend_last(counts.pop(), instances)
            return
        self.steps.append(step)
        self.times.append(t)
        self.lengths.append(counts.pop())
        for name, items in instances.items():
            self.values[name].append(items)

    def _extend_last(self, count: int, instances: dict[str, Any]) -> None:
        self.lengths[-1] += count
        for name, items in instances.items():
            last = self.values[name][-1]
            self.values[name][-1] = np.concatenate([last, items]) if isinstance(last, np.ndarray) else [*last, *items]

    def columns(self) -> dict[str, Any]:
        """Every component joined over the rows: arrays concatenated, lists of text chained."""
        out: dict[str, Any] = {}
        for name, rows in self.values.items():
            if isinstance(rows[0], np.ndarray):
                out[name] = np.concatenate(rows)
            else:
                out[name] = [item for row in rows for item in row]
        return out

    def indexes(self) -> list[rr.TimeColumn]:
        return time_columns(self.steps, self.times)

    @classmethod
    def joined(cls, steps: list[int], times: list[float], lengths: list[int], **components: Any) -> Batches:
        """Rows whose components are already joined over the rows (one array or list each)."""
        return cls(steps, times, lengths, defaultdict(list, {k: [v] for k, v in components.items()}))


def time_columns(steps: list[int], times: list[float]) -> list[rr.TimeColumn]:
    """The `step` and `sim_time` index columns, converted as arrays (rerun converts a list of
    durations one element at a time); nanoseconds rounded, as rerun rounds a float."""
    nanos = np.round(np.asarray(times, float) * 1e9).astype(np.int64).astype("timedelta64[ns]")
    return [rr.TimeColumn("step", sequence=np.asarray(steps, np.int64)), rr.TimeColumn("sim_time", duration=nanos)]


@dataclass
class Series:
    """Scalars over time: one row per step, one value per column. A series of several columns is
    one entity whose columns are named lines (or points) of one plot: rerun sends one chunk per
    entity, so a POMCP episode sends 21 fewer and its .rrd is 12% smaller (docs/recording-format.md)."""

    names: tuple[str, ...] = ()  # the columns' names; () for a single unnamed column
    points: bool = False  # drawn as points (SeriesPoints), not lines
    steps: list[int] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)  # one float, or one row of len(names) floats

    def add(self, step: int, t: float, value: float | None) -> None:
        self.steps.append(step)
        self.times.append(t)
        self.values.append(math.nan if value is None else float(value))

    def add_row(self, step: int, t: float, row: Any) -> None:
        self.steps.append(step)
        self.times.append(t)
        self.values.append(row)

    def columns(self) -> np.ndarray:
        """(rows, columns) float64 values; None becomes NaN (a gap in the plot)."""
        return np.array(self.values, np.float64).reshape(len(self.steps), max(1, len(self.names)))


@dataclass
class EpisodeBuffer:
    """Everything one episode sends, entity by entity, in columns."""

    ego: Batches = field(default_factory=Batches)
    cars: Batches = field(default_factory=Batches)
    bodies: Batches = field(default_factory=Batches)  # ego and cars, filled
    velocities: Batches = field(default_factory=Batches)
    decision_text: Batches = field(default_factory=Batches)
    measurements: Batches = field(default_factory=Batches)
    estimates: Batches = field(default_factory=Batches)
    covariances: Batches = field(default_factory=Batches)
    predictions: Batches = field(default_factory=Batches)
    events: Batches = field(default_factory=Batches)
    log: Batches = field(default_factory=Batches)
    series: dict[str, Series] = field(default_factory=lambda: defaultdict(Series))


# -- sending ------------------------------------------------------------------------------------------

STRIP_ENTITIES = {"ego": ("ego", 0.12, 10.0), "cars": ("cars", 0.12, 9.0),
                  "covariances": ("tracks/covariance", 0.06, 7.0), "predictions": ("tracks/prediction", 0.05, 6.0)}
POINT_ENTITIES = {"measurements": ("measurements", 0.35, 8.0), "estimates": ("tracks/estimate", 0.25, 8.5),
                  "events": ("events", 1.2, 11.0)}


def send_buffer(rec: rr.RecordingStream, buffer: EpisodeBuffer) -> None:
    for attr, (name, radius, order) in STRIP_ENTITIES.items():
        batches: Batches = getattr(buffer, attr)
        if batches.steps:
            send_shapes(rec, f"{WORLD}/{name}", rr.LineStrips2D, batches, radius, order)
    for attr, (name, radius, order) in POINT_ENTITIES.items():
        batches = getattr(buffer, attr)
        if batches.steps:
            send_shapes(rec, f"{WORLD}/{name}", rr.Points2D, batches, radius, order)
    if buffer.bodies.steps:
        values = buffer.bodies.columns()
        n = len(values["strips"])
        rec.send_columns(f"{WORLD}/bodies", indexes=buffer.bodies.indexes(), columns=rr.LineStrips2D.columns(
            **values, draw_order=np.full(n, 5.0, np.float32)).partition(buffer.bodies.lengths))
    if buffer.velocities.steps:
        values = buffer.velocities.columns()
        n = len(values["origins"])
        rec.send_columns(f"{WORLD}/velocity", indexes=buffer.velocities.indexes(), columns=rr.Arrows2D.columns(
            **values, radii=np.full(n, 0.12, np.float32), draw_order=np.full(n, 9.5, np.float32)
        ).partition(buffer.velocities.lengths))
    if buffer.decision_text.steps:
        rec.send_columns(DECISION, indexes=buffer.decision_text.indexes(),
                         columns=rr.TextDocument.columns(**buffer.decision_text.columns()).partition(
                             buffer.decision_text.lengths))
    if buffer.log.steps:
        rec.send_columns(LOG, indexes=buffer.log.indexes(),
                         columns=rr.TextLog.columns(**buffer.log.columns()).partition(buffer.log.lengths))
    send_scalars(rec, buffer.series)


def send_scalars(rec: rr.RecordingStream, series: dict[str, Series]) -> None:
    """Every series, one chunk each, through `private_api.send_scalars` (what `send_columns` with
    `rr.Scalars.columns` sends, without its Python cost per series). Named columns get their names
    as a static SeriesLines, so the plot's legend reads "speed (m/s)", not "0"."""
    timelines: dict[tuple[tuple[int, ...], tuple[float, ...]], Any] = {}  # the decision series share theirs
    for name, s in series.items():
        key = (tuple(s.steps), tuple(s.times))
        if key not in timelines:
            timelines[key] = private_api.native_timelines(time_columns(s.steps, s.times))
        if s.names:
            rec.log(f"{PLOTS}/{name}", _series_style(s.names, s.points), static=True)
        private_api.send_scalars(rec, f"{PLOTS}/{name}", timelines[key], s.columns())


@functools.lru_cache(maxsize=32)
def _series_style(names: tuple[str, ...], points: bool) -> rr.SeriesLines | rr.SeriesPoints:
    if points:
        return rr.SeriesPoints(names=list(names), marker_sizes=[2.5] * len(names))
    return rr.SeriesLines(names=list(names))


def send_shapes(rec: rr.RecordingStream, entity: str, archetype: Any, batches: Batches, radius: float,
                order: float) -> None:
    """Strips or points of every step in one `send_columns`, one partition per step."""
    values = batches.columns()
    n = len(values.get("strips", values.get("positions", [])))
    columns = archetype.columns(**values, radii=np.full(n, radius, np.float32),
                                draw_order=np.full(n, order, np.float32))
    rec.send_columns(entity, indexes=batches.indexes(), columns=columns.partition(batches.lengths))
