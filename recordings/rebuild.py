"""An episode's .rrd rebuilt from its .mcap alone: the .mcap holds everything the loop handed to
the recorders, so a run made with `--no-rrd` (as sweeps are) can still be scrubbed in the viewer.

The .mcap's StepRecords are replayed into the same `RerunRecorder` the loop uses. Truth,
observations and prediction errors come back rounded to 0.1 mm (the .mcap's DECIMALS), the belief
and decisions at full precision; interactions are recomputed from the truth, as the writer does.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from intersect.belief import PredictionError
from intersect.episode import EpisodeHeader, EpisodeResult, Event, StepRecord
from intersect.geometry import EgoPath
from intersect.network import cache_dir
from intersect.policies.base import Decision
from intersect.seeds import EpisodeSeeds
from intersect.state import Belief, CarState, EgoState, Measurement, Observation, Track, WorldState
from recordings.mcap_reader import EpisodeRecording, RecordingError, read_episode
from recordings.rerun.recorder import RerunRecorder
from recordings.schema import META_RESULT

LOOP_EVENTS = ("collision", "success", "timeout")  # the loop's; "<kind>_for_ego" events are the writers'


def ego_state(e: dict[str, Any]) -> EgoState:
    return EgoState(e["s"], e["x"], e["y"], e["heading"], e["speed"], e["accel"], e["length"], e["width"])


def track(record: dict[str, Any]) -> Track:
    return Track(record["id"], np.asarray(record["mean"], float), np.asarray(record["cov"], float).reshape(6, 6),
                 np.array([record["mu_cv"], record["mu_ca"]], float), record["heading"], record["length"],
                 record["width"], record["age"])


def world_state(row: dict[str, Any]) -> WorldState:
    cars = tuple(CarState(c["id"], c["x"], c["y"], c["heading"], c["speed"], c["accel"], c["length"], c["width"])
                 for c in row["cars"])
    return WorldState(row["t"], row["step"], ego_state(row["ego"]), cars)


def header_of(recording: EpisodeRecording) -> EpisodeHeader:
    h = recording.header
    return EpisodeHeader(h["episode_id"], h["config"], EpisodeSeeds(**h["seeds"]), EgoPath.from_dict(h["path"]),
                         h["versions"], h["started_at"])


def result_of(recording: EpisodeRecording, events: tuple[Event, ...]) -> EpisodeResult:
    s = recording.summary
    return EpisodeResult(s["episode_id"], s["outcome"], s["t_end"], s["time_to_cross"], s["collision_with"],
                         s["steps"], s["decisions"], s["wall_time"], events)


def step_records(recording: EpisodeRecording) -> list[StepRecord]:
    """The StepRecords the loop made, one per /truth message, in step order."""
    by_step: dict[str, dict[int, Any]] = {topic: {r["step"]: r for r in recording.records(topic)}
                                          for topic in ("/observation", "/belief", "/prediction", "/prediction_error",
                                                        "/decision")}
    events: dict[int, list[Event]] = defaultdict(list)
    for e in recording.records("/event"):
        if e["kind"] in LOOP_EVENTS:
            events[e["step"]].append(Event(e["t"], e["step"], e["kind"], e["other_id"], e["x"], e["y"],
                                           e["relative_speed"], e["detail"]))
    records = []
    for row in recording.records("/truth"):
        truth, step = world_state(row), row["step"]
        observation = belief = predictions = decision = index = None
        if (o := by_step["/observation"].get(step)) is not None:
            observation = Observation(o["t"], step, truth.ego, tuple(
                Measurement(m["id"], m["x"], m["y"], m["heading"], m["speed"], m["length"], m["width"])
                for m in o["measurements"]))
        if (b := by_step["/belief"].get(step)) is not None:
            belief = Belief(b["t"], ego_state(b["ego"]) if "ego" in b else truth.ego,
                            tuple(track(k) for k in b["tracks"]))
        if (p := by_step["/prediction"].get(step)) is not None:
            predictions = {k["id"]: np.column_stack([k["x"], k["y"]]).astype(float) for k in p["tracks"]}
        if (d := by_step["/decision"].get(step)) is not None:
            decision, index = Decision(d["accel"], d["info"]), d["decision"]
        errors = tuple(PredictionError(e["t_made"], e["id"], e["horizon"], e["pred_x"], e["pred_y"], e["true_x"],
                                       e["true_y"], e["error"])
                       for e in (by_step["/prediction_error"].get(step) or {"errors": []})["errors"])
        records.append(StepRecord(truth, observation, belief, predictions, decision, index, errors,
                                  tuple(events.get(step, ()))))
    return records


def rebuilt_rrd(mcap: str | Path) -> Path:
    """The .rrd of `mcap`, rebuilt once into the user's cache (keyed by the file's name, size and
    modification time), for episodes recorded without one."""
    stat = Path(mcap).stat()
    folder = cache_dir() / "rrd"
    target = folder / f"{Path(mcap).stem}-{stat.st_size}-{stat.st_mtime_ns}.rrd"
    if not target.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        rebuild_rrd(mcap, target)
    return target


def rebuild_rrd(mcap: str | Path, rrd: str | Path) -> Path:
    """Write `rrd` (crash-safe, as the loop's writer does) from the episode recorded in `mcap`."""
    recording = read_episode(mcap)
    try:
        header = header_of(recording)
        records = step_records(recording)
        result = result_of(recording, records[-1].events if records else ())
    except (KeyError, TypeError, ValueError, json.JSONDecodeError) as err:
        raise RecordingError(f"{mcap}: cannot rebuild its .rrd: the recording lacks {err}") from None
    writer = RerunRecorder(Path(rrd), ended_at=float(recording.metadata[META_RESULT]["ended_at"]))
    writer.begin(header)
    try:
        for record in records:
            writer.on_step(record)
    except BaseException:
        writer.abort()
        raise
    writer.end(result)
    return Path(rrd)
