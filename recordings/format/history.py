"""One recorded episode as one typed history, the type every reader takes (metrics, failures,
prediction, replan, reproduce, rebuild, the fitted driver model, the scripts), as POMDPTools'
SimHistory is for its simulators.

A history decodes a topic the first time it is asked for (through recordings.format.codec, the one
decoder), so a reader that needs only the truth and the summary never parses the beliefs; a
topic that was not read from the file is an error naming it, not an empty answer.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from intersect.config import EpisodeConfig
from intersect.episode import EpisodeHeader, EpisodeResult, Event, StepRecord
from intersect.geometry import EgoPath
from intersect.occlusion import Obstacle
from intersect.prediction_error import PredictionError
from intersect.seeds import EpisodeSeeds
from intersect.state import Belief, Observation, Visibility, WorldState
from recordings.format.codec import (
    EpisodeEncoder,
    Prediction,
    RecordedDecision,
    RecordedInteraction,
    decode_belief,
    decode_config,
    decode_decision,
    decode_episode,
    decode_event,
    decode_interaction,
    decode_observation,
    decode_obstacles,
    decode_path,
    decode_prediction,
    decode_prediction_errors,
    decode_seeds,
    decode_truth,
    decode_visibility,
    encode,
    episode_message,
    loads,
)
from recordings.format.columns import (
    CarTracks,
    EgoTrack,
    belief_columns,
    decode_truth_tracks_raw,
    prediction_error_columns,
)
from recordings.format.mcap_reader import EpisodeRecording, RecordingError, read_episode
from recordings.format.schema import META_HEADER, META_RESULT, TOPICS

if TYPE_CHECKING:
    import polars as pl

LOOP_EVENTS = ("collision", "success", "timeout")  # the loop's; "<kind>_for_ego" events are the writers'


@functools.lru_cache(maxsize=32)
def _parsed(text: str) -> Any:
    """Header JSON (config, seeds) shared by the episodes of a run: parsed once per process."""
    return loads(text)


@functools.lru_cache(maxsize=32)
def _ego_path(text: str) -> EgoPath:
    """The ego's path from its header JSON (~15 KB), parsed once per process for a run's episodes."""
    return decode_path(text)


@functools.lru_cache(maxsize=32)
def _config(text: str) -> EpisodeConfig:
    return decode_config(text)


class EpisodeHistory:
    """A finished episode as recorded: its header (typed config, seeds, path), its result, and the
    steps of every topic read from the file."""

    def __init__(self, recording: EpisodeRecording, topics: tuple[str, ...] = TOPICS) -> None:
        self.recording = recording
        self.topics = topics

    @property
    def path(self) -> Path:
        return self.recording.path

    # --- the header -------------------------------------------------------------------------------

    @property
    def header_fields(self) -> dict[str, str]:
        """The header metadata as stored (JSON text for structures)."""
        return self.recording.metadata[META_HEADER]

    @property
    def episode_id(self) -> str:
        return self.header_fields["episode_id"]

    @property
    def config_dict(self) -> dict[str, Any]:
        """The config exactly as recorded (a recording made before a field existed lacks it)."""
        return _parsed(self.header_fields["config"])

    @property
    def config(self) -> EpisodeConfig:
        """The config as the typed, frozen EpisodeConfig (missing fields at their defaults)."""
        return _config(self.header_fields["config"])

    @property
    def seeds(self) -> EpisodeSeeds:
        return decode_seeds(self.header_fields["seeds"])

    @property
    def ego_path(self) -> EgoPath:
        return _ego_path(self.header_fields["path"])

    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        """The occluded junction's obstacles (none on the open junction)."""
        return decode_obstacles(self.header_fields.get("occlusion"))

    @property
    def occlusion_seeds(self) -> tuple[int, int] | None:
        text = self.header_fields.get("occlusion")
        if text is None:
            return None
        record = _parsed(text)
        return int(record["obstacle_seed"]), int(record["phantom_seed"])

    @property
    def header(self) -> EpisodeHeader:
        h = self.recording.header
        return EpisodeHeader(h["episode_id"], h["config"], self.seeds, self.ego_path, h["versions"], h["started_at"],
                             self.obstacles, self.occlusion_seeds)

    @property
    def ended_at(self) -> float:
        return float(self.recording.metadata[META_RESULT]["ended_at"])

    # --- the result -------------------------------------------------------------------------------

    @functools.cached_property
    def result(self) -> EpisodeResult:
        """The summary of /episode, with the loop's events (collision, success, timeout) when /event
        was read (none otherwise)."""
        events = self.events if "/event" in self.topics else ()
        return decode_episode(self.recording.summary, tuple(e for e in events if e.kind in LOOP_EVENTS))

    @property
    def outcome(self) -> str:
        return self.recording.summary["outcome"]

    # --- the steps --------------------------------------------------------------------------------

    def _require(self, topic: str) -> None:
        if topic not in self.topics:
            raise ValueError(f"{self.path}: {topic} was not read (read_history(..., topics=...) must include it)")

    def _messages(self, topic: str) -> list[dict[str, Any]]:
        self._require(topic)
        return self.recording.records(topic)

    @functools.cached_property
    def truth(self) -> tuple[WorldState, ...]:
        """The true state at every step, in step order."""
        return tuple(decode_truth(row) for row in self._messages("/truth"))

    @functools.cached_property
    def truth_by_step(self) -> dict[int, WorldState]:
        return {w.step: w for w in self.truth}

    @functools.cached_property
    def tracks(self) -> tuple[EgoTrack, CarTracks]:
        """The ego's and the other cars' true rows as arrays (what the metrics read), decoded from the
        recorded bytes straight into arrays (columns.decode_truth_tracks_raw)."""
        self._require("/truth")
        try:
            return decode_truth_tracks_raw(self.recording.messages.get("/truth", []))
        except ValueError:
            raise RecordingError(f"{self.path}: a message of /truth is not JSON: the file is damaged") from None

    @functools.cached_property
    def visibility(self) -> dict[int, Visibility]:
        """What the sensor could see at each measurement, by step (empty on an open junction)."""
        return {v["step"]: decode_visibility(v) for v in self._messages("/visibility")}

    @functools.cached_property
    def observations(self) -> dict[int, Observation]:
        truth = self.truth_by_step
        seen = self.visibility if "/visibility" in self.topics else {}
        out = {o["step"]: decode_observation(o, truth[o["step"]].ego) for o in self._messages("/observation")}
        for step, visibility in seen.items():
            out[step] = dataclasses.replace(out[step], visibility=visibility)
        return out

    @functools.cached_property
    def beliefs(self) -> dict[int, Belief]:
        """The belief at every decision, by step."""
        return {b["step"]: decode_belief(b, None if "ego" in b else self.truth_by_step[b["step"]].ego)
                for b in self._messages("/belief")}

    @functools.cached_property
    def predictions(self) -> dict[int, Prediction]:
        return {p["step"]: decode_prediction(p) for p in self._messages("/prediction")}

    @functools.cached_property
    def prediction_errors(self) -> dict[int, tuple[PredictionError, ...]]:
        return {p["step"]: decode_prediction_errors(p) for p in self._messages("/prediction_error")}

    @functools.cached_property
    def decisions(self) -> tuple[RecordedDecision, ...]:
        return tuple(decode_decision(d) for d in self._messages("/decision"))

    @functools.cached_property
    def events(self) -> tuple[Event, ...]:
        """Every /event: the loop's and the writers' ("<kind>_for_ego")."""
        return tuple(decode_event(e) for e in self._messages("/event"))

    def frame(self, topic: str) -> pl.DataFrame:
        """A topic's messages as one polars frame, nested fields kept as polars lists and structs (for
        column-wise jobs over the beliefs and prediction errors; the truth is read through `tracks`)."""
        if topic == "/truth":
            raise ValueError("read the truth through EpisodeHistory.truth or .tracks: it is decoded in one place")
        self._require(topic)
        return self.recording.frame(topic)

    def interactions(self) -> tuple[RecordedInteraction, ...]:
        """/interaction by step (cars braking or standing for the ego; the writers' derived topic,
        recomputed from the truth on rebuild)."""
        return tuple(decode_interaction(m) for m in self._messages("/interaction"))

    def belief_columns(self) -> pl.DataFrame:
        """/belief as columns, one row per (belief time, track) (columns.belief_columns)."""
        return belief_columns(self.frame("/belief"))

    def prediction_error_columns(self) -> pl.DataFrame:
        """/prediction_error as columns, one row per realised error (columns.prediction_error_columns)."""
        return prediction_error_columns(self.frame("/prediction_error"))

    def steps(self) -> list[StepRecord]:
        """The StepRecords the loop made, one per step, in step order."""
        observations, beliefs, predictions = self.observations, self.beliefs, self.predictions
        errors = self.prediction_errors
        decisions = {d.step: d for d in self.decisions}
        events: dict[int, list[Event]] = {}
        for e in self.events:
            if e.kind in LOOP_EVENTS:
                events.setdefault(e.step, []).append(e)
        records = []
        for truth in self.truth:
            step = truth.step
            prediction, decision = predictions.get(step), decisions.get(step)
            records.append(StepRecord(truth, observations.get(step), beliefs.get(step),
                                      prediction.tracks if prediction else None,
                                      decision.decision if decision else None, decision.index if decision else None,
                                      errors.get(step, ()), tuple(events.get(step, ()))))
        return records


def history_of(header: EpisodeHeader, records: Iterable[StepRecord], result: EpisodeResult,
               ended_at: float = 0.0) -> EpisodeHistory:
    """The history of an episode held in memory (a MemoryRecorder's capture), encoded exactly as
    the .mcap writer encodes it: what the metrics and failure classes see without writing a file."""
    encoder = EpisodeEncoder(header)
    messages: dict[str, list[bytes]] = {}
    for record in records:
        for topic, message in encoder.step(record):
            messages.setdefault(topic, []).append(encode(message))
    messages["/episode"] = [encode(episode_message(result))]
    metadata = {META_HEADER: encoder.header_metadata(), META_RESULT: encoder.result_metadata(result, ended_at)}
    return EpisodeHistory(EpisodeRecording(Path(f"<memory:{header.episode_id}>"), metadata, messages))


def read_history(path: str | Path, topics: tuple[str, ...] = TOPICS) -> EpisodeHistory:
    """One finished episode's history (RecordingError naming the file if it is damaged)."""
    return EpisodeHistory(read_episode(path, topics), topics)
