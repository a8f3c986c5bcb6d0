"""The recording's identity (application id, one recording id per episode) and its properties:
config, seeds, versions, commit, the ego's path and the episode's outcome and wall clock."""

from __future__ import annotations

import functools
import json
import math
import time
from typing import Any

import rerun as rr

from intersect.config import dotted
from intersect.episode import EpisodeHeader, EpisodeResult
from recordings.format.provenance import git_commit, path_json

APP_ID = "intersect"


def recording_id(episode_id: str, seed: int) -> str:
    return f"{episode_id}-{seed}"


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
