"""The episode's per-step entities, built from its StepRecords when it ends: the ego and the cars
(outlines, filled bodies, velocity arrows), the measurements, the belief's tracks (estimates,
covariance ellipses, predictions), the decision panel, the text log with the event markers, and
the plots (ego speed, each track's CA probability, the planner's statistics, prediction errors).
One `add_<entity>` function per entity fills its rows of the EpisodeBuffer, with one numpy call
per kind of shape for all steps at once; recordings/rerun/buffer.py sends them."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from intersect.config import KINDS
from intersect.episode import Event, StepRecord
from intersect.state import CarState
from recordings.format.interactions import Interaction
from recordings.rerun.buffer import Batches, EpisodeBuffer, Series
from recordings.rerun.shapes import (
    CAR_COLOUR,
    EGO_COLOUR,
    KIND_COLOUR,
    box_filled,
    box_strips,
    colours,
    covariance_ellipses,
    mu_colours,
    velocity_arrows,
    with_alpha,
)

EGO_COLUMNS = ("speed (m/s)", "accel (m/s^2)")
KeptSteps = list[tuple[StepRecord, tuple[Interaction, ...], tuple[Interaction, ...]]]  # record, current, onsets


def build_buffer(kept: KeptSteps, actions: tuple[float, ...], horizons: int = 15,
                 prediction_dt: float = 0.25) -> EpisodeBuffer:
    """Every entity's rows from the episode's StepRecords (and each step's interactions: those
    under way, and those starting)."""
    b = EpisodeBuffer()
    if not kept:
        return b
    records = [r for r, _, _ in kept]
    steps = [r.truth.step for r in records]
    times = [r.truth.t for r in records]
    ego = add_ego(b, records, steps, times)
    cars = add_cars(b, kept, steps, times)
    add_bodies(b, steps, times, ego, cars)
    add_ego_plot(b, records, steps, times)
    add_measurements(b, records)
    add_tracks(b, records)
    add_predictions(b, records, horizons)
    add_decisions(b, records, actions)
    add_prediction_errors(b, records, horizons, prediction_dt)
    add_log(b, kept)
    return b


@dataclass(frozen=True)
class Bodies:
    """Every step's boxes of the ego or of the cars, stacked over the steps: rows (x, y, heading,
    length, width), their speeds and colours, and how many belong to each step."""

    boxes: np.ndarray
    speeds: np.ndarray
    colours: np.ndarray
    lengths: list[int]


def add_ego(b: EpisodeBuffer, records: list[StepRecord], steps: list[int], times: list[float]) -> Bodies:
    """The ego's outline, labelled with the acceleration in force."""
    egos = [r.truth.ego for r in records]
    n = len(records)
    ego = Bodies(np.array([(e.x, e.y, e.heading, e.length, e.width) for e in egos], float),
                 np.array([e.speed for e in egos], float), np.tile(np.array(EGO_COLOUR, np.uint8), (n, 1)), [1] * n)
    b.ego = Batches.joined(steps, times, ego.lengths, strips=box_strips(ego.boxes), labels=ego_labels(records),
                           colors=ego.colours)
    return ego


def ego_labels(records: list[StepRecord]) -> list[str]:
    """The ego's label at every step: "ego" and the acceleration last commanded (m/s^2)."""
    labels, accel = [], None
    for r in records:
        if r.decision is not None:
            accel = r.decision.accel
        labels.append("ego" if accel is None else f"ego {accel:+.0f} m/s²")
    return labels


def add_cars(b: EpisodeBuffer, kept: KeptSteps, steps: list[int], times: list[float]) -> Bodies:
    """The cars' outlines, coloured while braking or stopped for the ego, or colliding with it."""
    car_lengths = [len(r.truth.cars) for r, _, _ in kept]
    cars = [c for r, _, _ in kept for c in r.truth.cars]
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
    b.cars = Batches.joined(steps, times, car_lengths, strips=box_strips(boxes), labels=[car_label(c) for c in cars],
                            colors=car_colours)
    return Bodies(boxes, np.array([c.speed for c in cars], float), car_colours, car_lengths)


def car_label(car: CarState) -> str:
    """A car's label: its id, and its driver's true kind where the world has a mix of kinds."""
    return car.id if car.kind is None else f"{car.id} ({car.kind})"


def add_bodies(b: EpisodeBuffer, steps: list[int], times: list[float], ego: Bodies, cars: Bodies) -> None:
    """Per step, the ego's and every car's filled body and velocity arrow (ego first)."""
    starts = np.concatenate([[0], np.cumsum(cars.lengths)]).astype(int)
    order = np.concatenate([np.concatenate([[len(cars.boxes) + i], np.arange(starts[i], starts[i + 1])])
                            for i in range(len(steps))]).astype(int) if steps else np.empty(0, int)
    all_boxes = np.concatenate([cars.boxes, ego.boxes])[order]
    speeds = np.concatenate([cars.speeds, ego.speeds])[order]
    rgb = np.concatenate([cars.colours, ego.colours])[order]
    lengths = [k + 1 for k in cars.lengths]
    segments, radii = box_filled(all_boxes)
    b.bodies = Batches.joined(steps, times, lengths, strips=segments, radii=radii.astype(np.float32),
                              colors=with_alpha(rgb, 150))
    origins, vectors = velocity_arrows(all_boxes, speeds)
    b.velocities = Batches.joined(steps, times, lengths, origins=origins, vectors=vectors, colors=rgb)


def add_ego_plot(b: EpisodeBuffer, records: list[StepRecord], steps: list[int], times: list[float]) -> None:
    b.series["ego"] = Series(EGO_COLUMNS, steps=steps, times=times,
                             values=[(float(r.truth.ego.speed), float(r.truth.ego.accel)) for r in records])


def add_measurements(b: EpisodeBuffer, records: list[StepRecord]) -> None:
    seen = [r for r in records if r.observation is not None]
    if not seen:
        return
    ms = [m for r in seen for m in r.observation.measurements]  # type: ignore[union-attr]
    b.measurements = Batches.joined([r.truth.step for r in seen], [r.truth.t for r in seen],
                                    [len(r.observation.measurements) for r in seen],  # type: ignore[union-attr]
                                    positions=np.array([(m.x, m.y) for m in ms], float).reshape(-1, 2))


def add_tracks(b: EpisodeBuffer, records: list[StepRecord]) -> None:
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
    b.estimates = Batches.joined(steps, times, lengths, positions=centres, colors=colors)  # labelled on the car
    b.covariances = Batches.joined(steps, times, lengths, strips=covariance_ellipses(centres, covs), colors=colors)
    for r in seen:
        for k in r.belief.tracks:  # type: ignore[union-attr]
            b.series[f"mu_ca/{k.id}"].add(r.truth.step, r.truth.t, float(k.mu[1]))
            if k.kinds is not None:  # the kind belief, beside mu_CA in its view
                b.series[f"mu_ca/p_blind/{k.id}"].add(r.truth.step, r.truth.t, float(k.kinds[KINDS.index("blind")]))


def add_predictions(b: EpisodeBuffer, records: list[StepRecord], horizons: int) -> None:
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


def _action_name(actions: tuple[float, ...], index: int) -> str:
    return f"a{index}_{actions[index]:+g}" if index < len(actions) else f"a{index}"


def add_decisions(b: EpisodeBuffer, records: list[StepRecord], actions: tuple[float, ...]) -> None:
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
    if v is None:
        return "none"
    if isinstance(v, float):
        return "never" if not math.isfinite(v) else f"{v:.2f}"
    return str(v)


def horizon_names(horizons: int, dt: float) -> tuple[str, ...]:
    return tuple(f"h{h:02d} ({h * dt:g} s)" for h in range(1, horizons + 1))


def add_prediction_errors(b: EpisodeBuffer, records: list[StepRecord], horizons: int, dt: float) -> None:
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


def add_log(b: EpisodeBuffer, kept: KeptSteps) -> None:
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
                b.events.add(step, t, positions=np.array([(ev.x, ev.y)]),  # named in the log, not on the map
                             colors=colours([KIND_COLOUR.get(ev.kind, (60, 200, 60))]))
        if onsets:
            cars = {c.id: c for c in record.truth.cars}
            for i in onsets:
                car = cars[i.id]
                texts.append(f"{i.id} {i.kind} for the ego: gap {i.gap:.1f} m, speed {i.speed:.2f} m/s, accel "
                             f"{i.accel:+.2f} m/s^2 at ({car.x:.1f}, {car.y:.1f})")
                levels.append("INFO")
        b.log.add(step, t, text=texts, level=levels)


def event_text(ev: Event) -> str:
    if ev.kind == "collision":
        return (f"COLLISION with {ev.other_id} at ({ev.x:.1f}, {ev.y:.1f}), relative speed "
                f"{ev.relative_speed:.2f} m/s")
    return f"{ev.kind.upper()} at t={ev.t:.2f} s {ev.detail}".rstrip()
