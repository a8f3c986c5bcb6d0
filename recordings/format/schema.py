"""What a recording contains: MCAP topics, their JSON Schemas, and the metadata records.

Units: metres, seconds, m/s, m/s^2, radians (counter-clockwise from east). Frame: x east, y north,
origin at the junction centre. Positions of cars are their rectangle's centre. See
docs/recording-format.md for every field.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

FORMAT = "intersect-episode/1"

NUM = {"type": "number"}
NUM_OR_NULL = {"type": ["number", "null"]}
STR = {"type": "string"}
INT = {"type": "integer"}
STR_OR_NULL = {"type": ["string", "null"]}


def _obj(props: dict[str, Any], required: list[str] | None = None) -> dict[str, Any]:
    return {"type": "object", "properties": props, "required": required or list(props)}


def _arr(items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": items}


BOX = {"x": NUM, "y": NUM, "heading": NUM, "speed": NUM, "accel": NUM, "length": NUM, "width": NUM}
STAMP = {"t": NUM, "step": INT}
# a track's belief over its driver's kind, only where the world has a mix of kinds (docs/drivers.md)
KIND_PROBABILITIES = _obj({"yielding": NUM, "blind": NUM, "distracted": NUM}, [])

SCHEMAS: dict[str, dict[str, Any]] = {
    # a car's "kind" (its driver's true kind) only in a world with a mix of kinds
    "/truth": _obj({**STAMP, "ego": _obj({"s": NUM, **BOX}), "cars": _arr(_obj(
        {"id": STR, **BOX, "kind": STR}, ["id", *BOX]))}),
    "/observation": _obj({**STAMP, "measurements": _arr(_obj(
        {"id": STR, "x": NUM, "y": NUM, "heading": NUM, "speed": NUM, "length": NUM, "width": NUM}))}),
    "/belief": _obj({**STAMP, "decision": INT, "ego": _obj({"s": NUM, **BOX}), "tracks": _arr(_obj(
        {"id": STR, "mean": _arr(NUM), "cov": _arr(NUM), "mu_cv": NUM, "mu_ca": NUM, "heading": NUM,
         "length": NUM, "width": NUM, "age": INT, "kinds": KIND_PROBABILITIES},
        ["id", "mean", "cov", "mu_cv", "mu_ca", "heading", "length", "width", "age"]))}),
    "/prediction": _obj({**STAMP, "decision": INT, "dt": NUM, "tracks": _arr(_obj(
        {"id": STR, "x": _arr(NUM), "y": _arr(NUM)}))}),
    "/prediction_error": _obj({**STAMP, "errors": _arr(_obj(
        {"t_made": NUM, "id": STR, "horizon": INT, "pred_x": NUM, "pred_y": NUM, "true_x": NUM,
         "true_y": NUM, "error": NUM}))}),
    "/decision": _obj({**STAMP, "decision": INT, "policy": STR, "accel": NUM,
                       "info": {"type": "object"}}),
    "/event": _obj({**STAMP, "kind": STR, "other_id": STR_OR_NULL, "x": NUM_OR_NULL, "y": NUM_OR_NULL,
                    "relative_speed": NUM_OR_NULL, "detail": STR}),
    "/interaction": _obj({**STAMP, "cars": _arr(_obj(
        {"id": STR, "kind": STR, "gap": NUM, "speed": NUM, "accel": NUM}))}),
    "/visibility": _obj({**STAMP, "decision": {"type": ["integer", "null"]}, "sensor": _obj({"x": NUM, "y": NUM}),
                         "polygon": _obj({"x": _arr(NUM), "y": _arr(NUM)}), "seen": _arr(STR), "hidden": _arr(STR),
                         "lanes": _arr(_obj({"lane": STR, "visible_distance": NUM, "occluded_length": NUM,
                                             "occlusion_edge": NUM_OR_NULL, "occluded": _arr(_arr(NUM))},
                                            ["lane", "visible_distance", "occluded_length", "occlusion_edge"])),
                         "phantoms": _arr(_obj({"lane": STR, "x": NUM, "y": NUM, "heading": NUM, "speed": NUM}))}),
    "/episode": _obj({"episode_id": STR, "outcome": STR, "t_end": NUM, "time_to_cross": NUM_OR_NULL,
                      "collision_with": STR_OR_NULL, "steps": INT, "decisions": INT, "wall_time": NUM}),
}

TOPICS = tuple(SCHEMAS)
# Metadata records (string -> string maps; values that are structures are JSON text).
META_HEADER = "episode"  # format, episode_id, config, seeds, path, versions, git_commit, started_at[, occlusion]
META_RESULT = "result"  # outcome, ended_at: written last, so its presence marks a finished episode


def part_path(path: Path) -> Path:
    """Where a writer puts a file until it is whole: named per process (`ep-00003.mcap.<pid>.part`),
    so that no two processes ever write the same partial file; renamed into place when finished."""
    return path.with_name(f"{path.name}.{os.getpid()}.part")
