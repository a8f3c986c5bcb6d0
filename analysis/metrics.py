"""Metrics of Section IV-B and the surrogate safety measures a reviewer asks for next, one small pure
function each, over an episode's recorded steps. docs/metrics.md has every definition beside the
paper's wording.

- collision: the episode ended with the ego's rectangle overlapping another car's.
- success: the ego's front reached the goal point on its target lane before the timeout.
- time to cross: seconds from the episode start (ego stopped at the stop line) to success.
- duration: seconds from the start to the end, whatever the outcome (the paper's likely "time to
  cross" for the random policy, which almost never succeeds).
- braking time: seconds during which at least one other car decelerates harder than BRAKING_THRESHOLD.
- braking near: the same, counting only cars within the sensor's range of the junction (beyond the
  paper): cars entering the main road 150 m out brake to their own desired speed whatever the ego
  does, and the paper's braking time counts that too.
- traffic peak deceleration: the hardest any car within that range brakes (beyond the paper): how
  hard a policy that forces its way makes others brake, which braking time cannot tell.
- waiting time: seconds during which at least one other car is stopped (speed below STOPPED_SPEED).
- min TTC / min PET: SUMO SSM's crossing-conflict time-to-collision and post-encroachment time at the
  conflict area of the ego's path and each car's lane (analysis.conflict).
- ego_at_fault / collision_type: who struck whom (nuPlan's at-fault collision).
- ego comfort: peak deceleration and peak absolute jerk of the ego.
- occluded junctions (beyond the paper; docs/occlusion.md): the commit (where the ego's last
  acceleration from rest or a creep began), creep time and distance before it, the
  visible distance along each main-road lane at the commit, and whether the car the ego collided
  with was in sight at the commit.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any

import numpy as np

from analysis.conflict import conflict_measures
from intersect.config import dotted
from intersect.episode import EpisodeResult
from intersect.measures import BRAKING_THRESHOLD, STOPPED_SPEED
from intersect.state import CarState, EgoState, Visibility
from recordings.format.codec import loads
from recordings.format.columns import CarTracks
from recordings.format.history import EpisodeHistory, read_history
from recordings.format.mcap_reader import EpisodeRecording

METRIC_TOPICS = ("/truth", "/event", "/episode", "/visibility")
CREEP_SPEED = 2.0  # m/s: up to this the ego creeps
ACCEL_EPS = 0.05  # m/s^2: a creep held at constant speed counts as not accelerating

__all__ = ["BRAKING_THRESHOLD", "STOPPED_SPEED", "braking_time", "braking_time_near", "collided", "collision_type",
           "ego_comfort", "episode_metrics", "episode_row", "time_to_cross", "traffic_max_decel", "waiting_time"]


def steps_with(cars: CarTracks, flags: np.ndarray, dt: float) -> float:
    """Seconds (steps x dt) in which at least one car's row is flagged."""
    return dt * int(np.unique(cars.step[flags]).size)


def braking_time(cars: CarTracks, dt: float, threshold: float = BRAKING_THRESHOLD) -> float:
    """Seconds with at least one other car braking harder than `threshold` m/s^2."""
    return steps_with(cars, cars.accel < -threshold, dt)


def near(cars: CarTracks, radius: float) -> np.ndarray:
    """Rows of cars within `radius` m of the junction centre (the origin)."""
    return np.hypot(cars.x, cars.y) <= radius


def braking_time_near(cars: CarTracks, dt: float, radius: float, threshold: float = BRAKING_THRESHOLD) -> float:
    """Seconds with at least one car within `radius` m of the junction braking harder than `threshold`."""
    return steps_with(cars, (cars.accel < -threshold) & near(cars, radius), dt)


def traffic_max_decel(cars: CarTracks, radius: float) -> float:
    """The hardest deceleration (m/s^2, positive; 0 if none) of any car within `radius` m of the junction."""
    braking = -cars.accel[near(cars, radius) & np.isfinite(cars.accel)]
    return float(max(0.0, braking.max())) if braking.size else 0.0


def waiting_time(cars: CarTracks, dt: float, stopped: float = STOPPED_SPEED) -> float:
    """Seconds with at least one other car stopped (slower than `stopped` m/s)."""
    return steps_with(cars, cars.speed < stopped, dt)


def time_to_cross(result: EpisodeResult) -> float | None:
    """Seconds from start to success; None when the episode did not succeed."""
    return result.time_to_cross if result.outcome == "success" else None


def collided(result: EpisodeResult) -> bool:
    return result.outcome == "collision"


def ego_comfort(accel: np.ndarray, dt: float) -> dict[str, float]:
    """Peak deceleration (m/s^2, positive) and peak |jerk| (m/s^3, step to step) of the ego's
    applied acceleration `accel` (one value per step)."""
    if accel.size == 0:
        return {"ego_max_decel": 0.0, "ego_max_abs_jerk": 0.0}
    jerk = np.abs(np.diff(accel)) / dt if accel.size > 1 else np.zeros(1)
    return {"ego_max_decel": float(max(0.0, -accel.min())), "ego_max_abs_jerk": float(jerk.max())}


def collision_type(ego: EgoState | CarState, car: CarState, stopped: float = STOPPED_SPEED) -> str:
    """Who struck whom at the collision step, in nuPlan's terms.

    "ego_stopped": the ego was stopped (not at fault); "other_stopped": the ego struck a stopped car;
    "ego_struck": the other car is further in front of the ego (in ego half-lengths) than the ego is in
    front of the other car, so the ego's front did the hitting; "other_struck": the reverse.
    """
    if ego.speed < stopped:
        return "ego_stopped"
    if car.speed < stopped:
        return "other_stopped"
    ahead_of_ego = _ahead(ego, car) / (ego.length / 2)
    ahead_of_car = _ahead(car, ego) / (car.length / 2)
    return "ego_struck" if ahead_of_ego >= ahead_of_car else "other_struck"


def _ahead(frm: EgoState | CarState, to: EgoState | CarState) -> float:
    """How far `to`'s centre lies ahead of `frm`'s centre along `frm`'s heading (m)."""
    return (to.x - frm.x) * math.cos(frm.heading) + (to.y - frm.y) * math.sin(frm.heading)


def ego_at_fault(kind: str | None) -> bool | None:
    """At fault when the moving ego struck the other car (or a stopped one); None without collision."""
    return None if kind is None else kind in ("ego_struck", "other_stopped")


def collision_summary(history: EpisodeHistory) -> dict[str, Any]:
    """collision_t, collision_type, ego_at_fault and ego speed at the (first) collision event."""
    hit = next((e for e in history.events if e.kind == "collision"), None)
    if hit is None:
        return {"collision_t": None, "collision_type": None, "ego_at_fault": None, "collision_ego_speed": None,
                "collision_relative_speed": None}
    world = history.truth_by_step[hit.step]
    car = next((c for c in world.cars if c.id == hit.other_id), None)
    kind = collision_type(world.ego, car) if car is not None else None
    return {"collision_t": hit.t, "collision_type": kind, "ego_at_fault": ego_at_fault(kind),
            "collision_ego_speed": world.ego.speed, "collision_relative_speed": hit.relative_speed}


def commit_index(s: np.ndarray, speed: np.ndarray, accel: np.ndarray, s_exit: float,
                 creep: float = CREEP_SPEED) -> int:
    """The step index at which the ego committed: where its last acceleration from rest or from a
    creep began, before its front left the junction (the last step before the exit at which it was
    no faster than `creep` and not accelerating, ACCEL_EPS aside)."""
    holding = np.flatnonzero((s < s_exit) & (speed <= creep) & (accel <= ACCEL_EPS))
    return int(holding[-1]) if holding.size else 0


def creep_time(speed: np.ndarray, commit: int, dt: float, stopped: float = STOPPED_SPEED) -> float:
    """Seconds before the commit that the ego moved, at no more than a creep."""
    upto = speed[:commit]
    return dt * int(np.count_nonzero((upto >= stopped) & (upto <= CREEP_SPEED)))


def creep_distance(s: np.ndarray, commit: int) -> float:
    """Metres past the stop line the ego's front had crept by the commit."""
    return float(max(0.0, s[commit])) if s.size else 0.0


def sight_at(history: EpisodeHistory, step: int) -> Visibility | None:
    """The latest measurement's visibility at or before `step` (None on an open junction)."""
    seen = [k for k in history.visibility if k <= step]
    return history.visibility[max(seen)] if seen else None


def occlusion_metrics(history: EpisodeHistory) -> dict[str, Any]:
    """Creep time and distance, the visible distance per lane at the commit, and whether the car
    collided with was in sight then; None where they do not apply (an open junction's sight)."""
    ego, _ = history.tracks
    dt = history.config.world.step_length
    commit = commit_index(ego.s, ego.speed, ego.accel, history.ego_path.s_exit)
    out: dict[str, Any] = {"commit_t": float(ego.t[commit]) if ego.t.size else None,
                           "creep_time": creep_time(ego.speed, commit, dt),
                           "creep_distance": creep_distance(ego.s, commit),
                           "visible_eastbound": None, "visible_westbound": None, "collision_seen_at_commit": None,
                           "collision_unseen": None}
    if history.result.outcome == "timeout":
        out["commit_t"] = None  # it never went: no commit
    if not history.visibility:
        return out
    if out["commit_t"] is None:
        out["collision_unseen"] = False
        return out
    sight = sight_at(history, int(ego.step[commit])) if ego.step.size else None
    if sight is not None:
        out["visible_eastbound"] = sight.visible_distance.get("eastbound")
        out["visible_westbound"] = sight.visible_distance.get("westbound")
    result = history.result
    out["collision_unseen"] = False
    if result.outcome == "collision":
        seen = sight is not None and result.collision_with in sight.seen
        out["collision_seen_at_commit"] = seen
        out["collision_unseen"] = not seen
    return out


def episode_metrics(history: EpisodeHistory) -> dict[str, Any]:
    """One row of per-episode metrics with the config it was run under (key "config")."""
    config, world, result = history.config, history.config.world, history.result
    dt = world.step_length
    ego, cars = history.tracks
    conflict = conflict_measures(ego, cars, history.ego_path, world.ego_length, world.ego_width)
    return {
        "episode_id": result.episode_id, "file": str(history.path),
        "policy": config.policy, "scenario": config.scenario, "density": world.density,
        "seed": history.seeds.episode,
        "outcome": result.outcome, "collision": collided(result),
        "success": result.outcome == "success", "timeout": result.outcome == "timeout",
        "collision_with": result.collision_with, "duration": result.t_end,
        "time_to_cross": time_to_cross(result), "braking_time": braking_time(cars, dt),
        "braking_near": braking_time_near(cars, dt, config.sensor.range),
        "traffic_max_decel": traffic_max_decel(cars, config.sensor.range),
        "waiting_time": waiting_time(cars, dt), **conflict, **ego_comfort(ego.accel, dt),
        **collision_summary(history), **occlusion_metrics(history),
        "decisions": result.decisions, "wall_time": result.wall_time, "config": history.config_dict,
    }


def episode_row(path: Path, recording: EpisodeRecording | None = None) -> dict[str, Any]:
    """The per-episode metrics of one recording, config fields flattened as `config.<key>`; from
    `recording` when given (the messages its writer kept in memory), else read from `path`."""
    history = (EpisodeHistory(recording, METRIC_TOPICS) if recording is not None
               else read_history(path, topics=METRIC_TOPICS))
    row = episode_metrics(history)
    row.pop("config")
    row.update(_flat_config(history.header_fields["config"]))
    return row


@functools.lru_cache(maxsize=32)
def _flat_config(text: str) -> dict[str, Any]:
    """The recorded config's scalar fields as `config.<dotted key>` (lists, e.g. actions, left out)."""
    return {f"config.{k}": v for k, v in dotted(loads(text)).items() if not isinstance(v, list)}
