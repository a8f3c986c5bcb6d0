"""The recording's codec: every MCAP topic and the episode header in both directions, side by side.
Encoding turns the loop's typed records (EpisodeHeader, StepRecord, EpisodeResult) into the JSON
messages and metadata of recordings.format.schema; decoding turns those back into the same types,
and recordings.format.columns reads them into the columnar forms analysis takes (the truth as
arrays, /belief and /prediction_error as frames). Nothing else in the project builds or parses a
topic's message.

Units and frames: recordings.format.schema and docs/recording-format.md.
"""

from __future__ import annotations

import json
import math
import operator
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson

from intersect.config import KINDS, EpisodeConfig, from_recorded
from intersect.episode import EpisodeHeader, EpisodeResult, Event, StepRecord
from intersect.geometry import EgoPath
from intersect.occlusion import Obstacle
from intersect.policies.base import Decision
from intersect.prediction_error import PredictionError
from intersect.seeds import EpisodeSeeds
from intersect.state import (
    Belief,
    CarState,
    EgoState,
    Measurement,
    Observation,
    Phantom,
    Track,
    Visibility,
    WorldState,
)
from recordings.format.interactions import Interaction, InteractionTracker
from recordings.format.provenance import git_commit, path_json
from recordings.format.schema import FORMAT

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


def _car_message(car: CarState, row: list[float]) -> dict[str, Any]:
    """A car of /truth; its driver's true kind only in a world with a mix of kinds (absent: yielding)."""
    message = dict(zip(_CAR_KEYS, (car.id, *row), strict=True))
    if car.kind is not None:
        message["kind"] = car.kind
    return message


def _kind_fields(track: Track) -> dict[str, Any]:
    """A /belief track's kind posterior, {kind: probability}, where the belief keeps one."""
    if track.kinds is None:
        return {}
    return {"kinds": {kind: float(p) for kind, p in zip(KINDS, track.kinds, strict=True)}}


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
        "cars": [_car_message(c, row) for c, row in zip(cars, car_rows, strict=True)]})]
    if rec.observation is not None:
        ms = rec.observation.measurements
        rows = rounded([_measurement_values(m) for m in ms], len(_MEASUREMENT_KEYS) - 1)
        out.append(("/observation", {**rstamp, "measurements": [
            dict(zip(_MEASUREMENT_KEYS, (m.id, *row), strict=True)) for m, row in zip(ms, rows, strict=True)]}))
    if rec.observation is not None and rec.observation.visibility is not None:
        out.append(("/visibility", visibility_message(rec.observation.visibility, rstamp, rec.decision_index)))
    if rec.belief is not None:
        ego = rec.belief.ego
        out.append(("/belief", {**stamp, "decision": rec.decision_index, "ego": {
            "s": ego.s, "x": ego.x, "y": ego.y, "heading": ego.heading, "speed": ego.speed, "accel": ego.accel,
            "length": ego.length, "width": ego.width}, "tracks": [
            {"id": k.id, "mean": np.asarray(k.mean, float), "cov": np.asarray(k.cov, float).ravel(),
             "mu_cv": float(k.mu[0]), "mu_ca": float(k.mu[1]), "heading": k.heading, "length": k.length,
             "width": k.width, "age": k.age, **_kind_fields(k)} for k in rec.belief.tracks]}))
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


def visibility_message(v: Visibility, stamp: dict[str, Any], decision: int | None) -> dict[str, Any]:
    """/visibility: what the sensor could see at one measurement (intersect.state.Visibility)."""
    polygon = np.round(v.polygon, 3)
    return {**stamp, "decision": decision, "sensor": {"x": round(v.sensor[0], 4), "y": round(v.sensor[1], 4)},
            "polygon": {"x": polygon[:, 0].tolist(), "y": polygon[:, 1].tolist()},
            "seen": list(v.seen), "hidden": list(v.hidden),
            "lanes": [{"lane": lane, "visible_distance": v.visible_distance[lane],
                       "occluded_length": v.occluded_length[lane], "occlusion_edge": v.occlusion_edge[lane],
                        "occluded": [[round(a, 4), round(b, 4)] for a, b in v.stretches.get(lane, ())]}
                      for lane in sorted(v.visible_distance)],
            "phantoms": [{"lane": p.lane, "x": round(p.x, 4), "y": round(p.y, 4), "heading": p.heading,
                          "speed": round(p.speed, 4)} for p in v.phantoms]}


def decode_visibility(m: dict[str, Any]) -> Visibility:
    lanes = m["lanes"]
    return Visibility(
        sensor=(m["sensor"]["x"], m["sensor"]["y"]),
        polygon=np.column_stack([m["polygon"]["x"], m["polygon"]["y"]]).astype(float).reshape(-1, 2),
        seen=tuple(m["seen"]), hidden=tuple(m["hidden"]),
        visible_distance={r["lane"]: r["visible_distance"] for r in lanes},
        occluded_length={r["lane"]: r["occluded_length"] for r in lanes},
        occlusion_edge={r["lane"]: r["occlusion_edge"] for r in lanes},
        phantoms=tuple(Phantom(p["lane"], p["x"], p["y"], p["heading"], p["speed"]) for p in m["phantoms"]),
        stretches={r["lane"]: tuple((float(a), float(b)) for a, b in r.get("occluded", ())) for r in lanes})


def obstacles_json(obstacles: tuple[Obstacle, ...], seeds: tuple[int, int] | None) -> str:
    """The header's "occlusion" record: the episode's obstacles and the streams they and the
    hidden-car hypotheses were drawn from."""
    assert seeds is not None
    return json.dumps({"obstacles": [ob.to_dict() for ob in obstacles], "obstacle_seed": seeds[0],
                       "phantom_seed": seeds[1]})


def decode_obstacles(text: str | None) -> tuple[Obstacle, ...]:
    """The header's obstacles (none on an open junction, whose header has no "occlusion" record)."""
    if text is None:
        return ()
    return tuple(Obstacle.from_dict(d) for d in loads(text)["obstacles"])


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


def episode_message(result: EpisodeResult) -> dict[str, Any]:
    """/episode: the summary, written last."""
    return {"episode_id": result.episode_id, "outcome": result.outcome, "t_end": result.t_end,
            "time_to_cross": result.time_to_cross, "collision_with": result.collision_with,
            "steps": result.steps, "decisions": result.decisions, "wall_time": result.wall_time}


class EpisodeEncoder:
    """One episode as the .mcap holds it: the header metadata, each step's messages (with the
    writers' derived /interaction topic and its onset events), the summary. McapRecorder writes
    what this encodes; `recordings.format.history.history_of` keeps it in memory instead."""

    def __init__(self, header: EpisodeHeader) -> None:
        self.header = header
        self.policy = header.config["policy"]
        self.prediction_dt = header.config["belief"]["prediction_dt"]
        self.interactions = InteractionTracker(header.config["world"]["lane_width"])

    def header_metadata(self) -> dict[str, str]:
        h = self.header
        fields = {"format": FORMAT, "episode_id": h.episode_id, "config": json.dumps(h.config),
                  "seeds": json.dumps(h.seeds.to_dict()), "path": path_json(h.path),
                  "versions": json.dumps(h.versions), "git_commit": git_commit(), "started_at": repr(h.started_at)}
        if h.occlusion_seeds is not None:
            fields["occlusion"] = obstacles_json(h.obstacles, h.occlusion_seeds)
        return fields

    def step(self, record: StepRecord) -> list[tuple[str, dict[str, Any]]]:
        current, onsets = self.interactions.update(record.truth)
        messages = step_messages(record, self.policy) + interaction_messages(record, current, onsets)
        for topic, message in messages:
            if topic == "/prediction":
                message["dt"] = self.prediction_dt
        return messages

    @staticmethod
    def result_metadata(result: EpisodeResult, ended_at: float) -> dict[str, str]:
        return {"outcome": result.outcome, "ended_at": repr(ended_at)}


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


# ---------------------------------------------------------------------------------------------------
# Decoding: messages (as JSON-decoded dicts) back into the loop's types
# ---------------------------------------------------------------------------------------------------


def loads(data: bytes | str) -> Any:
    """JSON -> Python with orjson (several times faster than json); what orjson refuses but json reads
    (NaN or Infinity tokens, integers beyond 64 bits) goes through json, so the result is the same."""
    try:
        return orjson.loads(data)
    except orjson.JSONDecodeError:
        return json.loads(data)


def decode_ego(e: dict[str, Any]) -> EgoState:
    return EgoState(e["s"], e["x"], e["y"], e["heading"], e["speed"], e["accel"], e["length"], e["width"])


def decode_car(c: dict[str, Any]) -> CarState:
    return CarState(c["id"], c["x"], c["y"], c["heading"], c["speed"], c["accel"], c["length"], c["width"],
                    c.get("kind"))


def decode_truth(row: dict[str, Any]) -> WorldState:
    """/truth -> the world's true state at that step."""
    return WorldState(row["t"], row["step"], decode_ego(row["ego"]), tuple(decode_car(c) for c in row["cars"]))


def decode_observation(o: dict[str, Any], ego: EgoState) -> Observation:
    """/observation -> what the sensor measured (the ego's exact state comes from /truth)."""
    return Observation(o["t"], o["step"], ego, tuple(
        Measurement(m["id"], m["x"], m["y"], m["heading"], m["speed"], m["length"], m["width"])
        for m in o["measurements"]))


def decode_track(record: dict[str, Any]) -> Track:
    return Track(record["id"], np.asarray(record["mean"], float), np.asarray(record["cov"], float).reshape(6, 6),
                 np.array([record["mu_cv"], record["mu_ca"]], float), record["heading"], record["length"],
                 record["width"], record["age"], decode_kinds(record.get("kinds")))


def decode_kinds(kinds: dict[str, float] | None) -> np.ndarray | None:
    """A track's recorded kind posterior as an array over KINDS (None: the belief kept none)."""
    if kinds is None:
        return None
    return np.array([kinds.get(kind, 0.0) for kind in KINDS], float)


def decode_belief(b: dict[str, Any], ego: EgoState | None = None) -> Belief:
    """/belief -> the belief at a decision (`ego`: the truth's, for recordings made before /belief
    carried the ego)."""
    own = decode_ego(b["ego"]) if "ego" in b else ego
    assert own is not None, "a /belief without its ego needs the truth's"
    return Belief(b["t"], own, tuple(decode_track(k) for k in b["tracks"]))


@dataclass(frozen=True)
class Prediction:
    """/prediction: each track's predicted positions at t + dt, ..., t + horizons * dt."""

    t: float
    step: int
    decision: int
    dt: float
    tracks: dict[str, np.ndarray]  # id -> (horizons, 2) x, y


def decode_prediction(p: dict[str, Any]) -> Prediction:
    return Prediction(p["t"], p["step"], p["decision"], p["dt"],
                      {k["id"]: np.column_stack([k["x"], k["y"]]).astype(float) for k in p["tracks"]})


def decode_prediction_errors(p: dict[str, Any] | None) -> tuple[PredictionError, ...]:
    return tuple(PredictionError(e["t_made"], e["id"], e["horizon"], e["pred_x"], e["pred_y"], e["true_x"],
                                 e["true_y"], e["error"]) for e in (p or {"errors": []})["errors"])


@dataclass(frozen=True)
class RecordedDecision:
    """/decision: what the policy chose at one decision, and its info record."""

    t: float
    step: int
    index: int
    policy: str
    accel: float
    info: dict[str, Any]

    @property
    def decision(self) -> Decision:
        return Decision(float(self.accel), self.info)


def decode_decision(d: dict[str, Any]) -> RecordedDecision:
    return RecordedDecision(d["t"], d["step"], d["decision"], d.get("policy", ""), d["accel"], d["info"])


def decode_event(e: dict[str, Any]) -> Event:
    return Event(e["t"], e["step"], e["kind"], e["other_id"], e["x"], e["y"], e["relative_speed"], e["detail"])


def decode_episode(s: dict[str, Any], events: tuple[Event, ...] = ()) -> EpisodeResult:
    """/episode -> the episode's result (its loop events passed in: /episode does not repeat them)."""
    return EpisodeResult(s["episode_id"], s["outcome"], s["t_end"], s["time_to_cross"], s["collision_with"],
                         s["steps"], s["decisions"], s["wall_time"], events)


@dataclass(frozen=True)
class RecordedInteraction:
    """One /interaction message: the cars braking or standing for the ego at one step."""

    t: float
    step: int
    cars: tuple[Interaction, ...]


def decode_interaction(m: dict[str, Any]) -> RecordedInteraction:
    return RecordedInteraction(m["t"], m["step"], tuple(
        Interaction(c["id"], c["kind"], c["gap"], c["speed"], c["accel"]) for c in m["cars"]))


# --- the header (the episode's metadata record; its structures are JSON text) ------------------------

HEADER_JSON = ("config", "seeds", "path", "versions")


def decode_header(fields: dict[str, str]) -> dict[str, Any]:
    """The header's fields as plain data: episode_id, config, seeds, path, versions, git_commit,
    started_at (a recording made before git_commit was recorded says "unknown")."""
    return {"episode_id": fields["episode_id"], **{key: loads(fields[key]) for key in HEADER_JSON},
            "git_commit": fields.get("git_commit", "unknown"), "started_at": float(fields["started_at"])}


def decode_config(text: str) -> EpisodeConfig:
    """The header's config as the typed EpisodeConfig (fields it lacks at their defaults, keys
    the config no longer has left out: intersect.config.from_recorded)."""
    return from_recorded(loads(text))


def decode_seeds(text: str) -> EpisodeSeeds:
    return EpisodeSeeds(**loads(text))


def decode_path(text: str) -> EgoPath:
    return EgoPath.from_dict(loads(text))
