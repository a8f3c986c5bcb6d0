"""The static scene under /world, logged once per episode: the map frame (y up), the road's kerbs
and lane lines, the stop line, the conflict zone, the goal line and the ego's path. One function
per entity returns its archetype; `log_static_map` logs them all, built once per (road, path)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import rerun as rr

from intersect.geometry import EgoPath
from recordings.rerun.blueprint import WORLD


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


def map_frame() -> rr.Transform3D:
    """The map's y axis up: 2D views draw in image coordinates (y down)."""
    return rr.Transform3D(scale=[1.0, -1.0, 1.0])


def road(main: float, minor: float, lane: float) -> rr.LineStrips2D:
    return rr.LineStrips2D(road_edges(main, minor, lane), colors=[(120, 120, 120)], radii=[0.15], draw_order=1.0)


def lanes(main: float, minor: float, lane: float) -> rr.LineStrips2D:
    return rr.LineStrips2D(lane_lines(main, minor, lane), colors=[(235, 235, 140)], radii=[0.06], draw_order=1.0)


def stop_line(path: EgoPath, lane: float) -> rr.LineStrips2D:
    return rr.LineStrips2D([line_across(path, 0.0, lane / 2)], colors=[(255, 255, 255)], radii=[0.25],
                           labels=["stop line"], draw_order=2.0)


def conflict_zone(lane: float) -> rr.LineStrips2D:
    zone = np.array([[-lane, -lane], [lane, -lane], [lane, lane], [-lane, lane], [-lane, -lane]])
    return rr.LineStrips2D([zone], colors=[(255, 120, 0)], radii=[0.12], draw_order=2.0)  # unlabelled: cars meet there


def goal(path: EgoPath, lane: float) -> rr.LineStrips2D:
    return rr.LineStrips2D([line_across(path, path.s_goal, lane / 2)], colors=[(60, 200, 60)], radii=[0.25],
                           labels=["goal"], draw_order=2.0)


def ego_path(path: EgoPath) -> rr.LineStrips2D:
    return rr.LineStrips2D([np.stack([path.x, path.y], axis=1)], colors=[(30, 144, 255)], radii=[0.08],
                           draw_order=1.5)


def static_map(path: EgoPath, main: float, minor: float, lane: float) -> dict[str, Any]:
    """The static entities' archetypes, in the order they are logged: the same for every episode of a run."""
    return {
        WORLD: map_frame(),
        f"{WORLD}/road/edges": road(main, minor, lane),
        f"{WORLD}/road/lane_lines": lanes(main, minor, lane),
        f"{WORLD}/stop_line": stop_line(path, lane),
        f"{WORLD}/conflict_zone": conflict_zone(lane),
        f"{WORLD}/goal": goal(path, lane),
        f"{WORLD}/ego_path": ego_path(path),
    }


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
