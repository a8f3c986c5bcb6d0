"""Episode -> .rrd for the Rerun viewer: buffered per episode, logged columnwise when it ends.

Nothing touches the disk until `end()`: the episode is then written to `<name>.part` in one go
(static map, per-step columns, properties, default blueprint), closed, and renamed. An aborted or
killed episode leaves at most a `.part` file, never a final-named one.
"""

from __future__ import annotations

import functools
import json
import math
import os
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr

from intersect.config import dotted
from intersect.episode import EpisodeHeader, EpisodeResult, Event, StepRecord
from intersect.geometry import EgoPath
from recordings.blueprint import DECISION, LOG, PLOTS, WORLD, default_blueprint
from recordings.interactions import Interaction, InteractionTracker
from recordings.mcap_writer import git_commit, path_json
from recordings.schema import part_path

APP_ID = "intersect"
EGO_COLOUR = (30, 144, 255)
CAR_COLOUR = (205, 205, 205)
KIND_COLOUR = {"braking": (255, 165, 0), "stopped": (230, 40, 40), "collision": (255, 0, 255)}
CV_COLOUR, CA_COLOUR = np.array([40, 120, 255]), np.array([255, 60, 40])
EGO_COLUMNS = ("speed (m/s)", "accel (m/s^2)")
ELLIPSE_POINTS = 32
SIGMAS = 2.0


def recording_id(episode_id: str, seed: int) -> str:
    return f"{episode_id}-{seed}"


CLOSED_BOX = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1], [1, 1]], float) / 2


def box_strips(boxes: np.ndarray) -> np.ndarray:
    """Closed (n, 5, 2) outlines of oriented rectangles given as rows (x, y, heading, length, width);
    the corners of `intersect.geometry.rectangle_corners`, first corner repeated."""
    x, y, heading, length, width = (boxes[:, i, None] for i in range(5))
    hx, hy = CLOSED_BOX[None, :, 0] * length, CLOSED_BOX[None, :, 1] * width
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([x + hx * c - hy * s, y + hx * s + hy * c], axis=-1)


def box_filled(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Filled oriented rectangles as (n, 2, 2) segments and (n,) radii: a segment along the heading,
    half a width short of each end, drawn with a radius of half the width, covers the rectangle
    (with rounded corners). Rerun's 2D boxes can neither rotate nor fill."""
    x, y, heading, length, width = (boxes[:, i] for i in range(5))
    half = np.maximum(length - width, 0.0) / 2
    dx, dy = half * np.cos(heading), half * np.sin(heading)
    return np.stack([np.stack([x - dx, y - dy], -1), np.stack([x + dx, y + dy], -1)], axis=1), width / 2


VELOCITY_SECONDS = 1.0  # an arrow spans the distance covered in this time at the current speed


def velocity_arrows(boxes: np.ndarray, speeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, 2) origins (the box fronts) and (n, 2) vectors of VELOCITY_SECONDS of travel."""
    x, y, heading, length = (boxes[:, i] for i in range(4))
    c, s = np.cos(heading), np.sin(heading)
    origins = np.stack([x + length / 2 * c, y + length / 2 * s], -1)
    return origins, np.stack([c, s], -1) * (np.asarray(speeds, float) * VELOCITY_SECONDS)[:, None]


def with_alpha(rgb: np.ndarray, alpha: int) -> np.ndarray:
    return np.concatenate([rgb, np.full((len(rgb), 1), alpha, np.uint8)], axis=1)


def covariance_ellipses(centres: np.ndarray, covs: np.ndarray, sigmas: float = SIGMAS) -> np.ndarray:
    """Closed (n, ELLIPSE_POINTS + 1, 2) outlines of the `sigmas`-sigma ellipses of (n, 2, 2)
    position covariances around (n, 2) centres."""
    values, vectors = np.linalg.eigh(0.5 * (covs + np.swapaxes(covs, 1, 2)))
    radii = sigmas * np.sqrt(np.clip(values, 0.0, None))  # (n, 2)
    angle = np.linspace(0.0, 2 * math.pi, ELLIPSE_POINTS + 1)
    unit = np.stack([np.cos(angle), np.sin(angle)])  # (2, P)
    return np.einsum("nij,njp->npi", vectors, radii[:, :, None] * unit[None]) + centres[:, None, :]


def mu_colours(mu_ca: np.ndarray) -> np.ndarray:
    """(n, 3) colours: blue for a track believed constant-velocity, red for constant-acceleration."""
    mix = np.clip(np.asarray(mu_ca, float), 0.0, 1.0)[:, None]
    return (CV_COLOUR + mix * (CA_COLOUR - CV_COLOUR)).astype(np.uint8)


def colours(rgbs: list[tuple[int, int, int]]) -> np.ndarray:
    return np.array(rgbs, np.uint8).reshape(-1, 3)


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


class RerunRecorder:
    """Writes one episode to `path` (.rrd) with the default blueprint, via `path.part`.

    During the episode each step costs one list append (the StepRecord and that step's interactions);
    `end()` builds every entity's columns in one vectorised pass over the kept records."""

    def __init__(self, path: Path, ended_at: float | None = None) -> None:
        self.path = Path(path)
        self.part = part_path(self.path)
        self.ended_at = ended_at  # wall clock of the episode's end; None: when end() is called
        self._header: EpisodeHeader | None = None
        self._steps: list[tuple[StepRecord, tuple[Interaction, ...], tuple[Interaction, ...]]] = []
        self._interactions = InteractionTracker(3.2)

    def begin(self, header: EpisodeHeader) -> None:
        self._header = header
        self._steps = []
        self._interactions = InteractionTracker(header.config["world"]["lane_width"])

    def on_step(self, record: StepRecord) -> None:
        current, onsets = self._interactions.update(record.truth)  # stateful: must run every step
        self._steps.append((record, current, onsets))

    # -- writing -----------------------------------------------------------------------------------

    def end(self, result: EpisodeResult) -> None:
        assert self._header is not None
        header = self._header
        belief = header.config["belief"]
        buffer = build_buffer(self._steps, tuple(header.config["actions"]), belief["horizons"],
                              belief["prediction_dt"])
        self.path.parent.mkdir(parents=True, exist_ok=True)
        rec = rr.RecordingStream(APP_ID, recording_id=recording_id(header.episode_id, header.seeds.episode),
                                 send_properties=False)
        try:
            save_with_blueprint(rec, self.part)
            rec.send_recording_name(header.episode_id)
            log_static_map(rec, header.path, header.config)
            send_buffer(rec, buffer)
            send_metadata(rec, header, result, self.ended_at)
            rec.flush()
            rec.disconnect()
        finally:
            del rec
            cleanup_recordings()
        _fsync(self.part)
        os.replace(self.part, self.path)
        self._steps = []

    def abort(self) -> None:
        self._steps = []
        self.part.unlink(missing_ok=True)


# -- the episode's columns, built once at its end -----------------------------------------------------


def _rows(steps: list[int], times: list[float], lengths: list[int], **components: Any) -> Batches:
    """A Batches whose components are already joined over the rows (one entry each)."""
    return Batches(steps, times, lengths, defaultdict(list, {k: [v] for k, v in components.items()}))


def _action_name(actions: tuple[float, ...], index: int) -> str:
    return f"a{index}_{actions[index]:+g}" if index < len(actions) else f"a{index}"


def build_buffer(kept: list[tuple[StepRecord, tuple[Interaction, ...], tuple[Interaction, ...]]],
                 actions: tuple[float, ...], horizons: int = 15, prediction_dt: float = 0.25) -> EpisodeBuffer:
    """Every entity's rows from the episode's StepRecords (and each step's interactions), with one
    numpy call per kind of shape: boxes, ellipses and strips of all steps at once."""
    b = EpisodeBuffer()
    if not kept:
        return b
    records = [r for r, _, _ in kept]
    steps = [r.truth.step for r in records]
    times = [r.truth.t for r in records]
    egos = [r.truth.ego for r in records]
    n = len(records)
    # ego and cars: one box_strips over every step's boxes
    ego_boxes = np.array([(e.x, e.y, e.heading, e.length, e.width) for e in egos], float)
    ego_colours = np.tile(np.array(EGO_COLOUR, np.uint8), (n, 1))
    b.ego = _rows(steps, times, [1] * n, strips=box_strips(ego_boxes), labels=ego_labels(records),
                  colors=ego_colours)
    car_lengths = [len(r.truth.cars) for r in records]
    cars = [c for r in records for c in r.truth.cars]
    boxes = np.array([(c.x, c.y, c.heading, c.length, c.width) for c in cars], float).reshape(-1, 5)
    car_colours = np.tile(np.array(CAR_COLOUR, np.uint8), (len(cars), 1))
    start = 0
    for (record, current, _), count in zip(kept, car_lengths, strict=True):
        hits = [e.other_id for e in record.events if e.kind == "collision" and e.other_id]
        if current or hits:
            kinds = {i.id: i.kind for i in current}
            kinds.update(dict.fromkeys(hits, "collision"))
            for offset, car in enumerate(record.truth.cars):
                if car.id in kinds:
                    car_colours[start + offset] = KIND_COLOUR[kinds[car.id]]
        start += count
    b.cars = _rows(steps, times, car_lengths, strips=box_strips(boxes), labels=[c.id for c in cars],
                   colors=car_colours)
    _add_bodies(b, steps, times, ego_boxes, boxes, car_lengths, np.array([e.speed for e in egos], float),
                np.array([c.speed for c in cars], float), ego_colours, car_colours)
    b.series["ego"] = Series(EGO_COLUMNS, steps=steps, times=times,
                             values=[(float(e.speed), float(e.accel)) for e in egos])
    _add_observations(b, records)
    _add_beliefs(b, records)
    _add_predictions(b, records, horizons)
    _add_decisions(b, records, actions)
    _add_prediction_errors(b, records, horizons, prediction_dt)
    _add_events(b, kept)
    return b


def ego_labels(records: list[StepRecord]) -> list[str]:
    """The ego's label at every step: "ego" and the acceleration last commanded (m/s^2)."""
    labels, accel = [], None
    for r in records:
        if r.decision is not None:
            accel = r.decision.accel
        labels.append("ego" if accel is None else f"ego {accel:+.0f} m/s²")
    return labels


def _add_bodies(b: EpisodeBuffer, steps: list[int], times: list[float], ego_boxes: np.ndarray, car_boxes: np.ndarray,
                car_lengths: list[int], ego_speeds: np.ndarray, car_speeds: np.ndarray, ego_colours: np.ndarray,
                car_colours: np.ndarray) -> None:
    """Per step, the ego's and every car's filled body and velocity arrow (ego first)."""
    starts = np.concatenate([[0], np.cumsum(car_lengths)]).astype(int)
    order = np.concatenate([np.concatenate([[len(car_boxes) + i], np.arange(starts[i], starts[i + 1])])
                            for i in range(len(steps))]).astype(int) if steps else np.empty(0, int)
    all_boxes = np.concatenate([car_boxes, ego_boxes])[order]
    speeds = np.concatenate([car_speeds, ego_speeds])[order]
    rgb = np.concatenate([car_colours, ego_colours])[order]
    lengths = [k + 1 for k in car_lengths]
    segments, radii = box_filled(all_boxes)
    b.bodies = _rows(steps, times, lengths, strips=segments, radii=radii.astype(np.float32),
                     colors=with_alpha(rgb, 150))
    origins, vectors = velocity_arrows(all_boxes, speeds)
    b.velocities = _rows(steps, times, lengths, origins=origins, vectors=vectors, colors=rgb)


def _add_observations(b: EpisodeBuffer, records: list[StepRecord]) -> None:
    seen = [r for r in records if r.observation is not None]
    if not seen:
        return
    ms = [m for r in seen for m in r.observation.measurements]  # type: ignore[union-attr]
    b.measurements = _rows([r.truth.step for r in seen], [r.truth.t for r in seen],
                           [len(r.observation.measurements) for r in seen],  # type: ignore[union-attr]
                           positions=np.array([(m.x, m.y) for m in ms], float).reshape(-1, 2),
                           labels=[m.id for m in ms])


def _add_beliefs(b: EpisodeBuffer, records: list[StepRecord]) -> None:
    seen = [r for r in records if r.belief is not None]
    if not seen:
        return
    tracks = [k for r in seen for k in r.belief.tracks]  # type: ignore[union-attr]
    steps, times = [r.truth.step for r in seen], [r.truth.t for r in seen]
    lengths = [len(r.belief.tracks) for r in seen]  # type: ignore[union-attr]
    mu_ca = np.array([k.mu[1] for k in tracks], float)
    if tracks:
        means = np.array([k.mean for k in tracks], float)
        centres = means[:, [0, 3]]
        covs = np.array([k.cov for k in tracks], float)[:, [0, 3]][:, :, [0, 3]]
    else:
        centres, covs = np.empty((0, 2)), np.empty((0, 2, 2))
    colors = mu_colours(mu_ca)
    b.estimates = _rows(steps, times, lengths, positions=centres, labels=[k.id for k in tracks], colors=colors)
    b.covariances = _rows(steps, times, lengths, strips=covariance_ellipses(centres, covs), colors=colors)
    for r in seen:
        for k in r.belief.tracks:  # type: ignore[union-attr]
            b.series[f"mu_ca/{k.id}"].add(r.truth.step, r.truth.t, float(k.mu[1]))


def _add_predictions(b: EpisodeBuffer, records: list[StepRecord], horizons: int) -> None:
    for record in records:
        if record.predictions is None or record.belief is None:
            continue
        tracks = {k.id: k for k in record.belief.tracks}
        ids = sorted(record.predictions)
        starts = np.array([(tracks[i].mean[0], tracks[i].mean[3]) if i in tracks else record.predictions[i][0]
                           for i in ids], float).reshape(-1, 1, 2)
        future = (np.array([record.predictions[i] for i in ids], float) if ids else np.empty((0, horizons, 2)))
        mu_ca = np.array([tracks[i].mu[1] if i in tracks else 0.0 for i in ids], float)
        b.predictions.add(record.truth.step, record.truth.t, strips=np.concatenate([starts, future], axis=1),
                          colors=mu_colours(mu_ca))


def _add_decisions(b: EpisodeBuffer, records: list[StepRecord], actions: tuple[float, ...]) -> None:
    series = b.series
    per_action = tuple(_action_name(actions, i) for i in range(len(actions)))
    for record in records:
        if record.decision is None:
            continue
        step, t, info = record.truth.step, record.truth.t, record.decision.info
        series["decision/action"].add(step, t, record.decision.accel)
        b.decision_text.add(step, t, text=[decision_markdown(record.decision_index, t, record.decision.accel, info,
                                                             actions)], media_type=["text/markdown"])
        for key, entity in (("q", "decision/q"), ("n", "planner/n")):
            if key in info:
                row = [math.nan] * len(per_action)
                row[: len(info[key])] = info[key]
                if entity not in series:
                    series[entity] = Series(per_action)
                series[entity].add_row(step, t, row)
        for key in ("nodes", "max_depth", "plan_ms"):
            if key in info:
                series[f"planner/{key}"].add(step, t, info[key])
        if "min_ttc" in info:
            series["decision/min_ttc"].add(step, t, info["min_ttc"])
        for car, ttc in info.get("ttc", {}).items():
            series[f"ttc/{car}"].add(step, t, ttc)


def decision_markdown(index: int | None, t: float, accel: float, info: dict[str, Any],
                      actions: tuple[float, ...]) -> str:
    """The decision in force, readable at a glance: the action, then the root Q and visits per
    action (POMCP; the chosen one marked) or the policy's own info (TTC: phase and smallest TTC)."""
    lines = [f"**{accel:+.1f} m/s²** (decision {index} at t = {t:.2f} s)", ""]
    if "q" in info:
        lines += ["| action (m/s²) | root Q | visits |", "|---:|---:|---:|"]
        for i, q in enumerate(info["q"]):
            a = actions[i] if i < len(actions) else math.nan
            n = info.get("n", [None] * len(info["q"]))[i]
            mark = " **◀**" if a == accel else ""
            lines.append(f"| {a:+g}{mark} | {q:.2f} | {'-' if n is None else n} |")
        lines += ["", " · ".join(f"{k} {info[k]:.4g}" for k in ("nodes", "max_depth", "plan_ms") if k in info)]
    else:
        lines += [f"- {k}: {_short_value(v)}" for k, v in info.items() if not isinstance(v, dict | list)]
    return "\n".join(lines)


def _short_value(v: Any) -> str:
    if isinstance(v, float):
        return "never" if not math.isfinite(v) else f"{v:.2f}"
    return str(v)


def horizon_names(horizons: int, dt: float) -> tuple[str, ...]:
    return tuple(f"h{h:02d} ({h * dt:g} s)" for h in range(1, horizons + 1))


def _add_prediction_errors(b: EpisodeBuffer, records: list[StepRecord], horizons: int, dt: float) -> None:
    """One row per step with errors falling due: per horizon the mean over tracks, NaN where none
    is due (the episode's first 3.75 s; and every other horizon when the decision period is not the
    prediction grid's, the random policy's 0.1 s against 0.25 s). Drawn as points, one colour per
    horizon: a line would break at every NaN."""
    errors = Series(horizon_names(horizons, dt), points=True)
    for record in records:
        if not record.prediction_errors:
            continue
        total, count = np.zeros(horizons), np.zeros(horizons)
        for e in record.prediction_errors:
            if 1 <= e.horizon <= horizons:
                total[e.horizon - 1] += e.error_m
                count[e.horizon - 1] += 1
        with np.errstate(invalid="ignore", divide="ignore"):
            errors.add_row(record.truth.step, record.truth.t, total / count)
    if errors.steps:
        b.series["prediction_error"] = errors


def _add_events(b: EpisodeBuffer, kept: list[tuple[StepRecord, tuple[Interaction, ...],
                                                     tuple[Interaction, ...]]]) -> None:
    """The text log (decisions, events, onsets, in that order within a step) and the event points."""
    for record, _, onsets in kept:
        if record.decision is None and not record.events and not onsets:
            continue
        step, t = record.truth.step, record.truth.t
        texts, levels = [], []
        if record.decision is not None:
            info = record.decision.info
            texts.append(f"decision {record.decision_index}: accel {record.decision.accel:+.2f} m/s^2 "
                         f"{json.dumps(info, separators=(',', ':'), default=float)}")
            levels.append("DEBUG")
        for ev in record.events:
            texts.append(event_text(ev))
            levels.append("WARN" if ev.kind == "collision" else "INFO")
            if ev.x is not None and ev.y is not None:
                b.events.add(step, t, positions=np.array([(ev.x, ev.y)]), labels=[ev.kind],
                             colors=colours([KIND_COLOUR.get(ev.kind, (60, 200, 60))]))
        if onsets:
            cars = {c.id: c for c in record.truth.cars}
            for i in onsets:
                car = cars[i.id]
                texts.append(f"{i.id} {i.kind} for the ego: gap {i.gap:.1f} m, speed {i.speed:.2f} m/s, accel "
                             f"{i.accel:+.2f} m/s^2 at ({car.x:.1f}, {car.y:.1f})")
                levels.append("INFO")
        b.log.add(step, t, text=texts, level=levels)


def save_with_blueprint(rec: rr.RecordingStream, path: Path) -> None:
    """`rec.save(path, default_blueprint=...)` without its leak and most of its cost: `save` builds
    the blueprint in a stream of its own that nothing ever closes (8 threads and ~2 MiB per episode
    in 0.41), and building it from the `rrb` objects costs ~15 ms. So the blueprint's chunks are
    built once per process (`blueprint_chunks`); each episode sends them into a fresh blueprint
    stream (the file sink drains its memory storage), closed as soon as the sink holds them."""
    from rerun import bindings

    stream = _blueprint_stream()
    try:
        stream.send_chunks(blueprint_chunks())
        memory = stream.memory_recording()
        bindings.save(path=str(path), default_blueprint=memory.storage, recording=rec.to_native(),
                      write_footer=True)
        del memory
    finally:
        stream.disconnect()
        del stream


def _blueprint_stream() -> rr.RecordingStream:
    from rerun import bindings
    from rerun.recording_stream import RecordingStream

    return RecordingStream._from_native(bindings.new_blueprint(
        application_id=APP_ID, make_default=False, make_thread_default=False, default_enabled=True))


@functools.cache
def blueprint_chunks() -> list[Any]:
    """The default blueprint as rerun chunks, built once per process (through a temporary file)."""
    import tempfile

    from rerun import bindings

    stream = _blueprint_stream()
    with tempfile.TemporaryDirectory(prefix="intersect-blueprint-") as tmp:
        try:
            stream.set_time("blueprint", sequence=0)
            default_blueprint().to_blueprint()._log_to_stream(stream)
            bindings.save_blueprint(str(Path(tmp) / "blueprint.rrd"), stream.to_native())
        finally:
            stream.disconnect()
            del stream
        reader = rr.chunk.RrdReader(Path(tmp) / "blueprint.rrd")
        (entry,) = reader.blueprints()
        return list(reader.stream(store=entry).to_chunks())


def cleanup_recordings() -> None:
    """Free the threads and memory a finished RecordingStream leaves behind (rerun 0.41 leak)."""
    from rerun_bindings import flush_and_cleanup_orphaned_recordings

    flush_and_cleanup_orphaned_recordings()


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def event_text(ev: Event) -> str:
    if ev.kind == "collision":
        return (f"COLLISION with {ev.other_id} at ({ev.x:.1f}, {ev.y:.1f}), relative speed "
                f"{ev.relative_speed:.2f} m/s")
    return f"{ev.kind.upper()} at t={ev.t:.2f} s {ev.detail}".rstrip()


# -- the static map ------------------------------------------------------------------------------


def road_edges(main: float, minor: float, lane: float) -> list[np.ndarray]:
    """Kerbs of the two-lane main road (along x) and the two-lane minor road (from the south)."""
    return [np.array([[-main, lane], [main, lane]]),
            np.array([[-main, -lane], [-lane, -lane], [-lane, -minor]]),
            np.array([[main, -lane], [lane, -lane], [lane, -minor]])]


def lane_lines(main: float, minor: float, lane: float) -> list[np.ndarray]:
    return [np.array([[-main, 0.0], [main, 0.0]]), np.array([[0.0, -lane], [0.0, -minor]])]


def line_across(path: EgoPath, s: float, half_width: float) -> np.ndarray:
    """A segment across the path at arc length s, `half_width` to each side."""
    x, y, heading = path.pose(s)
    nx, ny = -math.sin(heading), math.cos(heading)
    return np.array([[x - half_width * nx, y - half_width * ny], [x + half_width * nx, y + half_width * ny]])


def log_static_map(rec: rr.RecordingStream, path: EgoPath, config: dict[str, Any]) -> None:
    world = config["world"]
    key = (world["main_road_length"], world["minor_road_length"], world["lane_width"], path.s_goal,
           path.x.tobytes(), path.y.tobytes())
    if key not in _STATIC_MAPS:
        if len(_STATIC_MAPS) >= 8:
            _STATIC_MAPS.clear()
        _STATIC_MAPS[key] = static_map(path, *key[:3])
    for entity, archetype in _STATIC_MAPS[key].items():
        rec.log(entity, archetype, static=True)


_STATIC_MAPS: dict[tuple[Any, ...], dict[str, Any]] = {}  # built once per (road, path) in a process


def static_map(path: EgoPath, main: float, minor: float, lane: float) -> dict[str, Any]:
    """The static map's archetypes: the same for every episode of a run."""
    zone = np.array([[-lane, -lane], [lane, -lane], [lane, lane], [-lane, lane], [-lane, -lane]])
    return {
        WORLD: rr.Transform3D(scale=[1.0, -1.0, 1.0]),
        f"{WORLD}/road/edges": rr.LineStrips2D(road_edges(main, minor, lane), colors=[(120, 120, 120)],
                                               radii=[0.15], draw_order=1.0),
        f"{WORLD}/road/lane_lines": rr.LineStrips2D(lane_lines(main, minor, lane), colors=[(235, 235, 140)],
                                                    radii=[0.06], draw_order=1.0),
        f"{WORLD}/stop_line": rr.LineStrips2D([line_across(path, 0.0, lane / 2)], colors=[(255, 255, 255)],
                                              radii=[0.25], labels=["stop line"], draw_order=2.0),
        f"{WORLD}/conflict_zone": rr.LineStrips2D([zone], colors=[(255, 120, 0)], radii=[0.12],
                                                  labels=["conflict zone"], draw_order=2.0),
        f"{WORLD}/goal": rr.LineStrips2D([line_across(path, path.s_goal, lane / 2)], colors=[(60, 200, 60)],
                                         radii=[0.25], labels=["goal"], draw_order=2.0),
        f"{WORLD}/ego_path": rr.LineStrips2D([np.stack([path.x, path.y], axis=1)], colors=[(30, 144, 255)],
                                             radii=[0.08], draw_order=1.5),
    }


# -- columns -------------------------------------------------------------------------------------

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
    """Every series, one chunk each, straight to the native sender: what `send_columns` with
    `rr.Scalars.columns` sends (the same timeline arrays, the same list<double> component with one
    row of `columns` values per step, checked against rerun's own in the tests' recordings),
    without its ~0.1 ms of Python per series. Named columns get their names as a static
    SeriesLines, so the plot's legend reads "speed (m/s)", not "0"."""
    from rerun import bindings
    from rerun._send_columns import build_column_args

    descriptor, list_type = _scalars_component()
    native = rec.to_native()
    timelines: dict[tuple[tuple[int, ...], tuple[float, ...]], Any] = {}  # the decision series share theirs
    for name, s in series.items():
        key = (tuple(s.steps), tuple(s.times))
        if key not in timelines:
            timelines[key] = build_column_args(time_columns(s.steps, s.times), [])[0]
        table = s.columns()
        width = table.shape[1]
        values = pa.array(table.ravel(), pa.float64())
        offsets = pa.array(np.arange(0, len(values) + 1, width, dtype=np.int32))
        if s.names:
            rec.log(f"{PLOTS}/{name}", _series_style(s.names, s.points), static=True)
        bindings.send_arrow_chunk(f"{PLOTS}/{name}", timelines=timelines[key],
                                  components={descriptor: pa.ListArray.from_arrays(offsets, values, type=list_type)},
                                  recording=native)


@functools.lru_cache(maxsize=32)
def _series_style(names: tuple[str, ...], points: bool) -> rr.SeriesLines | rr.SeriesPoints:
    if points:
        return rr.SeriesPoints(names=list(names), marker_sizes=[2.5] * len(names))
    return rr.SeriesLines(names=list(names))


@functools.cache
def _scalars_component() -> tuple[Any, Any]:
    """The component descriptor and arrow list type `rr.Scalars.columns` sends (asked of rerun once)."""
    from rerun._send_columns import build_column_args

    ((descriptor, array),) = build_column_args([], rr.Scalars.columns(scalars=np.zeros(1)))[1].items()
    return descriptor, array.type


def send_shapes(rec: rr.RecordingStream, entity: str, archetype: Any, batches: Batches, radius: float,
                order: float) -> None:
    """Strips or points of every step in one `send_columns`, one partition per step."""
    values = batches.columns()
    n = len(values.get("strips", values.get("positions", [])))
    columns = archetype.columns(**values, radii=np.full(n, radius, np.float32),
                                draw_order=np.full(n, order, np.float32))
    rec.send_columns(entity, indexes=batches.indexes(), columns=columns.partition(batches.lengths))


def send_metadata(rec: rr.RecordingStream, header: EpisodeHeader, result: EpisodeResult,
                  ended_at: float | None = None) -> None:
    """Config, seeds, versions, commit and wall clock as recording properties."""
    send_property(rec, "episode", {
        "episode_id": header.episode_id, "outcome": result.outcome, "t_end": result.t_end,
        "time_to_cross": math.nan if result.time_to_cross is None else result.time_to_cross,
        "collision_with": result.collision_with or "", "steps": result.steps, "decisions": result.decisions,
        "wall_time": result.wall_time, "started_at": header.started_at,
        "ended_at": time.time() if ended_at is None else ended_at,
        "git_commit": git_commit(), "policy": header.config["policy"], "scenario": header.config["scenario"],
        "recording_id": recording_id(header.episode_id, header.seeds.episode)})
    rec.send_property("config", config_values(json.dumps(header.config)))
    send_property(rec, "seeds", header.seeds.to_dict())
    rec.send_property("versions", property_values("versions", json.dumps(header.versions)))
    rec.send_property("ego_path", property_values("ego_path", json.dumps({"json": path_json(header.path)})))


@functools.lru_cache(maxsize=8)
def config_values(config_json: str) -> rr.AnyValues:
    """The `config` property group (the whole config as JSON, and every scalar key flattened):
    built once per config, as every episode of a run shares it."""
    config = json.loads(config_json)
    return _any_values("config", {"json": config_json, **{
        k: v for k, v in dotted(config).items() if not isinstance(v, list)}})


@functools.lru_cache(maxsize=8)
def property_values(group: str, values_json: str) -> rr.AnyValues:
    """A property group that repeats across episodes (versions, path), built once."""
    return _any_values(group, json.loads(values_json))


def _any_values(group: str, values: dict[str, Any]) -> rr.AnyValues:
    return rr.AnyValues(**{f"{group}.{k}": v for k, v in values.items()})


def send_property(rec: rr.RecordingStream, group: str, values: dict[str, Any]) -> None:
    """One property group. Every property lands on the same entity, where components of the same
    name collide across groups (a seed named `policy` vanished beside the config's `policy`): so
    each name carries its group, `seeds.policy`, and readers strip it."""
    rec.send_property(group, _any_values(group, values))
