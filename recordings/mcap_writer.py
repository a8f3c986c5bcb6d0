"""Episode -> .mcap with typed JSON channels; the file appears under its final name only when done."""

from __future__ import annotations

import functools
import json
import math
import operator
import os
import subprocess
import time
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.writer import CompressionType, Writer

from intersect.episode import EpisodeHeader, EpisodeResult, StepRecord
from recordings.interactions import Interaction, InteractionTracker
from recordings.schema import FORMAT, META_HEADER, META_RESULT, SCHEMAS


@functools.cache
def git_commit() -> str:
    """The source's commit, asked of git once per process."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent, check=False)
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


BOX_FIELDS = ("x", "y", "heading", "speed", "accel", "length", "width")
_EGO_KEYS = ("s", *BOX_FIELDS)
_CAR_KEYS = ("id", *BOX_FIELDS)
_MEASUREMENT_KEYS = ("id", "x", "y", "heading", "speed", "length", "width")
_ego_values = operator.attrgetter(*_EGO_KEYS)
_car_values = operator.attrgetter(*BOX_FIELDS)
_measurement_values = operator.attrgetter(*_MEASUREMENT_KEYS[1:])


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
            {"id": k.id, "mean": k.mean.tolist(), "cov": k.cov.ravel().tolist(), "mu_cv": float(k.mu[0]),
             "mu_ca": float(k.mu[1]), "heading": k.heading, "length": k.length, "width": k.width,
             "age": k.age} for k in rec.belief.tracks]}))
    if rec.predictions is not None:
        out.append(("/prediction", {**rstamp, "decision": rec.decision_index, "dt": None, "tracks": [
            {"id": tid, "x": xy[0], "y": xy[1]}
            for tid, xy in ((tid, np.round(p, 4).T.tolist()) for tid, p in sorted(rec.predictions.items()))]}))
    if rec.prediction_errors:
        out.append(("/prediction_error", {**rstamp, "errors": [
            {"t_made": round(e.t_made, 4), "id": e.track_id, "horizon": e.horizon, "pred_x": round(e.pred_x, 4),
             "pred_y": round(e.pred_y, 4), "true_x": round(e.true_x, 4), "true_y": round(e.true_y, 4),
             "error": round(e.error_m, 4)}
            for e in rec.prediction_errors]}))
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
        self.part = self.path.with_name(self.path.name + ".part")
        self.chunk_size = chunk_size
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._policy = ""
        self._prediction_dt = 0.0
        self._encoder = json.JSONEncoder(separators=(",", ":"), allow_nan=False)
        self._fast_encoder = json.JSONEncoder(separators=(",", ":"), allow_nan=True)
        self._interactions = InteractionTracker(3.2)

    def begin(self, header: EpisodeHeader) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.part, "wb")  # noqa: SIM115 - closed in end()/abort()
        self._writer = Writer(self._file, chunk_size=self.chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="intersect")
        for topic, schema in SCHEMAS.items():
            sid = self._writer.register_schema(name=f"intersect{topic.replace('/', '.')}",
                                               encoding="jsonschema",
                                               data=json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(topic=topic, message_encoding="json",
                                                                  schema_id=sid)
        self._policy = header.config["policy"]
        self._prediction_dt = header.config["belief"]["prediction_dt"]
        self._interactions = InteractionTracker(header.config["world"]["lane_width"])
        self._writer.add_metadata(META_HEADER, {
            "format": FORMAT, "episode_id": header.episode_id, "config": json.dumps(header.config),
            "seeds": json.dumps(header.seeds.to_dict()), "path": json.dumps(header.path.to_dict()),
            "versions": json.dumps(header.versions), "git_commit": git_commit(),
            "started_at": repr(header.started_at)})

    def _write(self, topic: str, t: float, message: dict[str, Any]) -> None:
        assert self._writer is not None
        stamp = int(round(t * 1e9))
        data = self._encode(message, DECIMALS.get(topic) if topic in ROUNDED_LATE else None)
        self._writer.add_message(self._channels[topic], log_time=stamp, data=data, publish_time=stamp)

    def _encode(self, message: dict[str, Any], decimals: int | None) -> bytes:
        """JSON bytes; non-finite floats as null. Without rounding, the message is encoded as it is
        and walked (slowly) only when the encoder met a non-finite float (rounded floats stay so)."""
        if decimals is None:
            data = self._fast_encoder.encode(message)
            if "NaN" not in data and "Infinity" not in data:
                return data.encode()
        return self._encoder.encode(_clean(message, decimals)).encode()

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
            self._file.close()
        self.part.unlink(missing_ok=True)


# Decimal places kept per topic: 0.1 mm and 0.1 mm/s are far below the sensor's noise. The belief
# and decision keep full precision: re-planning from a recording must see exactly what the planner saw.
DECIMALS = {"/truth": 4, "/observation": 4, "/prediction": 4, "/prediction_error": 4, "/interaction": 4}
# step_messages and interaction_messages round these topics as they build them; any other topic of
# DECIMALS would be rounded by a (slow) walk of the message at encoding.
ROUNDED_LATE = frozenset(DECIMALS) - {"/truth", "/observation", "/prediction", "/prediction_error", "/interaction"}


def _clean(value: Any, decimals: int | None = None) -> Any:
    """Non-finite floats become null (JSON has no inf/nan); floats rounded to `decimals`."""
    if isinstance(value, float):
        if not math.isfinite(value):
            return None
        return round(value, decimals) if decimals is not None else value
    if isinstance(value, dict):
        return {k: _clean(v, decimals) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v, decimals) for v in value]
    return value
