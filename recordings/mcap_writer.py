"""Episode -> .mcap with typed JSON channels; the file appears under its final name only when done."""

from __future__ import annotations

import contextlib
import functools
import json
import math
import operator
import os
import time
from pathlib import Path
from typing import IO, Any

import numpy as np
import orjson
from mcap.writer import CompressionType, Writer

from intersect.episode import EpisodeHeader, EpisodeResult, StepRecord
from recordings.interactions import Interaction, InteractionTracker
from recordings.provenance import git_commit, path_json
from recordings.schema import FORMAT, META_HEADER, META_RESULT, SCHEMAS, part_path

BOX_FIELDS = ("x", "y", "heading", "speed", "accel", "length", "width")
_EGO_KEYS = ("s", *BOX_FIELDS)
_CAR_KEYS = ("id", *BOX_FIELDS)
_MEASUREMENT_KEYS = ("id", "x", "y", "heading", "speed", "length", "width")
_ego_values = operator.attrgetter(*_EGO_KEYS)
_car_values = operator.attrgetter(*BOX_FIELDS)
_measurement_values = operator.attrgetter(*_MEASUREMENT_KEYS[1:])
_ERROR_KEYS = ("t_made", "pred_x", "pred_y", "true_x", "true_y", "error_m")
_error_values = operator.attrgetter(*_ERROR_KEYS)


def rounded(rows: list[tuple[float, ...]], width: int, decimals: int = 4) -> list[list[float]]:
    """Rows of floats rounded to `decimals` in one numpy call (the topic's DECIMALS); non-finite
    values stay as they are (the encoder turns them into null)."""
    if not rows:
        return []
    return np.round(np.array(rows, float).reshape(-1, width), decimals).tolist()


def step_messages(rec: StepRecord, policy: str) -> list[tuple[str, dict[str, Any]]]:
    """The messages of one step, topic by topic: the one place a StepRecord becomes data. Positions
    and speeds of the DECIMALS topics arrive rounded already (one numpy call per step, not a walk)."""
    truth = rec.truth
    stamp = {"t": truth.t, "step": truth.step}
    rstamp = {"t": round(truth.t, 4), "step": truth.step}  # the stamp of the DECIMALS topics
    cars = truth.cars
    car_rows = rounded([_car_values(c) for c in cars], len(BOX_FIELDS))
    out: list[tuple[str, dict[str, Any]]] = [("/truth", {
        **rstamp, "ego": dict(zip(_EGO_KEYS, rounded([_ego_values(truth.ego)], len(_EGO_KEYS))[0], strict=True)),
        "cars": [dict(zip(_CAR_KEYS, (c.id, *row), strict=True)) for c, row in zip(cars, car_rows, strict=True)]})]
    if rec.observation is not None:
        ms = rec.observation.measurements
        rows = rounded([_measurement_values(m) for m in ms], len(_MEASUREMENT_KEYS) - 1)
        out.append(("/observation", {**rstamp, "measurements": [
            dict(zip(_MEASUREMENT_KEYS, (m.id, *row), strict=True)) for m, row in zip(ms, rows, strict=True)]}))
    if rec.belief is not None:
        ego = rec.belief.ego
        out.append(("/belief", {**stamp, "decision": rec.decision_index, "ego": {
            "s": ego.s, "x": ego.x, "y": ego.y, "heading": ego.heading, "speed": ego.speed, "accel": ego.accel,
            "length": ego.length, "width": ego.width}, "tracks": [
            {"id": k.id, "mean": np.asarray(k.mean, float), "cov": np.asarray(k.cov, float).ravel(),
             "mu_cv": float(k.mu[0]), "mu_ca": float(k.mu[1]), "heading": k.heading, "length": k.length,
             "width": k.width, "age": k.age} for k in rec.belief.tracks]}))
    if rec.predictions is not None:
        out.append(("/prediction", {**rstamp, "decision": rec.decision_index, "dt": None, "tracks": [
            {"id": tid, "x": xy[0], "y": xy[1]}
            for tid, xy in ((tid, np.round(p, 4).T.tolist()) for tid, p in sorted(rec.predictions.items()))]}))
    if rec.prediction_errors:
        errors = rec.prediction_errors
        rows = rounded([_error_values(e) for e in errors], len(_ERROR_KEYS))
        out.append(("/prediction_error", {**rstamp, "errors": [
            {"t_made": row[0], "id": e.track_id, "horizon": e.horizon, "pred_x": row[1], "pred_y": row[2],
             "true_x": row[3], "true_y": row[4], "error": row[5]} for e, row in zip(errors, rows, strict=True)]}))
    if rec.decision is not None:
        out.append(("/decision", {**stamp, "decision": rec.decision_index, "policy": policy,
                                  "accel": rec.decision.accel, "info": rec.decision.info}))
    for ev in rec.events:
        out.append(("/event", {**stamp, "kind": ev.kind, "other_id": ev.other_id, "x": ev.x, "y": ev.y,
                               "relative_speed": ev.relative_speed, "detail": ev.detail}))
    return out


def interaction_messages(rec: StepRecord, current: tuple[Interaction, ...],
                         onsets: tuple[Interaction, ...]) -> list[tuple[str, dict[str, Any]]]:
    """/interaction when some car brakes or stands for the ego; an /event at each onset."""
    if not current:
        return []
    stamp = {"t": rec.truth.t, "step": rec.truth.step}
    cars = {c.id: c for c in rec.truth.cars}
    rstamp = {"t": round(rec.truth.t, 4), "step": rec.truth.step}
    out: list[tuple[str, dict[str, Any]]] = [("/interaction", {**rstamp, "cars": [
        {"id": i.id, "kind": i.kind, "gap": round(i.gap, 4), "speed": round(i.speed, 4),
         "accel": round(i.accel, 4)} for i in current]})]
    for i in onsets:
        out.append(("/event", {**stamp, "kind": f"{i.kind}_for_ego", "other_id": i.id, "x": cars[i.id].x,
                               "y": cars[i.id].y, "relative_speed": None,
                               "detail": f"gap {i.gap:.2f} m, speed {i.speed:.2f} m/s, accel {i.accel:.2f} m/s^2"}))
    return out


class McapRecorder:
    """Writes one episode to `path` (via `path.part`, renamed on success; deleted on abort)."""

    def __init__(self, path: Path, chunk_size: int = 256 * 1024) -> None:
        self.path = Path(path)
        self.part = part_path(self.path)
        self.chunk_size = chunk_size
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._policy = ""
        self._prediction_dt = 0.0
        self._interactions = InteractionTracker(3.2)

    def begin(self, header: EpisodeHeader) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.part, "wb")  # noqa: SIM115 - closed in end()/abort()
        self._writer = Writer(self._file, chunk_size=self.chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="intersect")
        for topic, name, data in _schema_records():
            sid = self._writer.register_schema(name=name, encoding="jsonschema", data=data)
            self._channels[topic] = self._writer.register_channel(topic=topic, message_encoding="json",
                                                                  schema_id=sid)
        self._policy = header.config["policy"]
        self._prediction_dt = header.config["belief"]["prediction_dt"]
        self._interactions = InteractionTracker(header.config["world"]["lane_width"])
        self._writer.add_metadata(META_HEADER, {
            "format": FORMAT, "episode_id": header.episode_id, "config": json.dumps(header.config),
            "seeds": json.dumps(header.seeds.to_dict()), "path": path_json(header.path),
            "versions": json.dumps(header.versions), "git_commit": git_commit(),
            "started_at": repr(header.started_at)})

    def _write(self, topic: str, t: float, message: dict[str, Any]) -> None:
        assert self._writer is not None
        stamp = int(round(t * 1e9))
        self._writer.add_message(self._channels[topic], log_time=stamp, data=encode(message), publish_time=stamp)

    def on_step(self, record: StepRecord) -> None:
        current, onsets = self._interactions.update(record.truth)
        for topic, message in step_messages(record, self._policy) + interaction_messages(record, current, onsets):
            if topic == "/prediction":
                message["dt"] = self._prediction_dt
            self._write(topic, record.truth.t, message)

    def end(self, result: EpisodeResult) -> None:
        assert self._writer is not None and self._file is not None
        self._write("/episode", result.t_end, {
            "episode_id": result.episode_id, "outcome": result.outcome, "t_end": result.t_end,
            "time_to_cross": result.time_to_cross, "collision_with": result.collision_with,
            "steps": result.steps, "decisions": result.decisions, "wall_time": result.wall_time})
        self._writer.add_metadata(META_RESULT, {"outcome": result.outcome, "ended_at": repr(time.time())})
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self.part, self.path)

    def abort(self) -> None:
        if self._file is not None and not self._file.closed:
            with contextlib.suppress(OSError):  # its buffer may not fit on a full disk either
                self._file.close()
        self.part.unlink(missing_ok=True)


# Decimal places kept per topic: 0.1 mm and 0.1 mm/s are far below the sensor's noise. The belief
# and decision keep full precision: re-planning from a recording must see exactly what the planner saw.
# step_messages and interaction_messages round these topics as they build them (numpy, per step).
DECIMALS = {"/truth": 4, "/observation": 4, "/prediction": 4, "/prediction_error": 4, "/interaction": 4}

_ORJSON = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS


def _default(value: Any) -> Any:
    """What orjson does not encode natively: non-contiguous numpy arrays, numpy scalars of other types."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot encode {type(value).__name__}")


def encode(message: dict[str, Any]) -> bytes:
    """Compact JSON bytes, non-finite floats as null (orjson maps NaN and +-inf to null itself);
    numpy arrays as lists. What orjson refuses (an int beyond 64 bits) goes through the json module."""
    try:
        return orjson.dumps(message, default=_default, option=_ORJSON)
    except orjson.JSONEncodeError:
        return json.dumps(_clean(message), separators=(",", ":"), allow_nan=False).encode()


@functools.cache
def _schema_records() -> tuple[tuple[str, str, bytes], ...]:
    """(topic, schema name, schema JSON) of every channel, encoded once per process."""
    return tuple((topic, f"intersect{topic.replace('/', '.')}", json.dumps(schema).encode())
                 for topic, schema in SCHEMAS.items())


def _clean(value: Any) -> Any:
    """Non-finite floats become null (JSON has no inf/nan); numpy values become Python's."""
    if isinstance(value, (np.ndarray, np.generic)):
        value = value.tolist()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value
