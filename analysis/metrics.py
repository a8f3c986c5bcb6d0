"""Metrics of Section IV-B and the surrogate safety measures a reviewer asks for next, one small pure
function each, over an episode's recorded steps. docs/metrics.md has every definition beside the
paper's wording.

- collision: the episode ended with the ego's rectangle overlapping another car's.
- success: the ego's front reached the goal point on its target lane before the timeout.
- time to cross: seconds from the episode start (ego stopped at the stop line) to success.
- duration: seconds from the start to the end, whatever the outcome (the paper's likely "time to
  cross" for the random policy, which almost never succeeds).
- braking time: seconds during which at least one other car decelerates harder than BRAKING_THRESHOLD.
- waiting time: seconds during which at least one other car is stopped (speed below STOPPED_SPEED).
- min TTC / min PET: SUMO SSM's crossing-conflict time-to-collision and post-encroachment time at the
  conflict area of the ego's path and each car's lane (analysis.conflict).
- ego_at_fault / collision_type: who struck whom (nuPlan's at-fault collision).
- ego comfort: peak deceleration and peak absolute jerk of the ego.
"""

from __future__ import annotations

import functools
import math
import operator
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from analysis.conflict import CarTracks, EgoTrack, conflict_measures
from analysis.frames import car_rows, cars_frame
from intersect.geometry import EgoPath
from recordings.mcap_reader import EpisodeRecording, loads, read_episode
from recordings.schema import META_HEADER

BRAKING_THRESHOLD = 1.0  # m/s^2: deceleration that counts as braking
STOPPED_SPEED = 0.1  # m/s: slower than this counts as stopped
Z95 = 1.959963984540054
METRIC_TOPICS = ("/truth", "/event", "/episode")

__all__ = ["BRAKING_THRESHOLD", "STOPPED_SPEED", "braking_time", "car_rows", "collided", "collision_type",
           "ego_comfort", "episode_metrics", "episodes_frame", "group_metrics", "mean_ci", "time_to_cross",
           "waiting_time", "wilson"]


def steps_with(cars: CarTracks, flags: np.ndarray, dt: float) -> float:
    """Seconds (steps x dt) in which at least one car's row is flagged."""
    return dt * int(np.unique(cars.step[flags]).size)


def braking_steps_time(cars: CarTracks, dt: float, threshold: float = BRAKING_THRESHOLD) -> float:
    """Seconds with at least one other car braking harder than `threshold` m/s^2."""
    return steps_with(cars, cars.accel < -threshold, dt)


def waiting_steps_time(cars: CarTracks, dt: float, stopped: float = STOPPED_SPEED) -> float:
    """Seconds with at least one other car stopped (slower than `stopped` m/s)."""
    return steps_with(cars, cars.speed < stopped, dt)


def braking_time(truth: pl.DataFrame, dt: float, threshold: float = BRAKING_THRESHOLD) -> float:
    """braking_steps_time from a /truth frame."""
    return braking_steps_time(CarTracks.from_frame(cars_frame(truth)), dt, threshold)


def waiting_time(truth: pl.DataFrame, dt: float, stopped: float = STOPPED_SPEED) -> float:
    """waiting_steps_time from a /truth frame."""
    return waiting_steps_time(CarTracks.from_frame(cars_frame(truth)), dt, stopped)


def time_to_cross(summary: dict[str, Any]) -> float | None:
    """Seconds from start to success; None when the episode did not succeed."""
    return summary["time_to_cross"] if summary["outcome"] == "success" else None


def collided(summary: dict[str, Any]) -> bool:
    return summary["outcome"] == "collision"


def ego_comfort(accel: np.ndarray, dt: float) -> dict[str, float]:
    """Peak deceleration (m/s^2, positive) and peak |jerk| (m/s^3, step to step) of the ego's
    applied acceleration `accel` (one value per step)."""
    if accel.size == 0:
        return {"ego_max_decel": 0.0, "ego_max_abs_jerk": 0.0}
    jerk = np.abs(np.diff(accel)) / dt if accel.size > 1 else np.zeros(1)
    return {"ego_max_decel": float(max(0.0, -accel.min())), "ego_max_abs_jerk": float(jerk.max())}


def collision_type(ego: dict[str, float], car: dict[str, float], stopped: float = STOPPED_SPEED) -> str:
    """Who struck whom at the collision step, in nuPlan's terms.

    "ego_stopped": the ego was stopped (not at fault); "other_stopped": the ego struck a stopped car;
    "ego_struck": the other car is further in front of the ego (in ego half-lengths) than the ego is in
    front of the other car, so the ego's front did the hitting; "other_struck": the reverse.
    """
    if ego["speed"] < stopped:
        return "ego_stopped"
    if car["speed"] < stopped:
        return "other_stopped"
    ahead_of_ego = _ahead(ego, car) / (ego["length"] / 2)
    ahead_of_car = _ahead(car, ego) / (car["length"] / 2)
    return "ego_struck" if ahead_of_ego >= ahead_of_car else "other_struck"


def _ahead(frm: dict[str, float], to: dict[str, float]) -> float:
    """How far `to`'s centre lies ahead of `frm`'s centre along `frm`'s heading (m)."""
    return (to["x"] - frm["x"]) * math.cos(frm["heading"]) + (to["y"] - frm["y"]) * math.sin(frm["heading"])


def ego_at_fault(kind: str | None) -> bool | None:
    """At fault when the moving ego struck the other car (or a stopped one); None without collision."""
    return None if kind is None else kind in ("ego_struck", "other_stopped")


def collision_rows(truth: pl.DataFrame | list[dict[str, Any]], step: int,
                   other_id: str | None) -> tuple[dict[str, float], dict[str, float] | None]:
    """The ego's and the involved car's true boxes at `step` (None if the car is not in /truth);
    `truth` is the /truth frame or its decoded messages."""
    if isinstance(truth, pl.DataFrame):
        row = truth.filter(pl.col("step") == step).row(0, named=True)
    else:
        row = next(m for m in truth if m["step"] == step)
    return row["ego"], next((c for c in row["cars"] if c["id"] == other_id), None)


def collision_summary(truth: pl.DataFrame | list[dict[str, Any]], events: list[dict[str, Any]]) -> dict[str, Any]:
    """collision_t, collision_type, ego_at_fault and ego speed at the (first) collision event."""
    hit = next((e for e in events if e["kind"] == "collision"), None)
    if hit is None:
        return {"collision_t": None, "collision_type": None, "ego_at_fault": None, "collision_ego_speed": None,
                "collision_relative_speed": None}
    ego, car = collision_rows(truth, hit["step"], hit["other_id"])
    kind = collision_type(ego, car) if car is not None else None
    return {"collision_t": hit["t"], "collision_type": kind, "ego_at_fault": ego_at_fault(kind),
            "collision_ego_speed": ego["speed"], "collision_relative_speed": hit["relative_speed"]}


_EGO = ("t", "step", "s", "speed", "accel")
_CAR = ("x", "y", "heading", "speed", "accel", "length", "width")


_car_values = operator.itemgetter(*_CAR)


def truth_tracks(messages: list[dict[str, Any]]) -> tuple[EgoTrack, CarTracks]:
    """The ego's and the other cars' rows of decoded /truth messages, as arrays (nulls, i.e. non-finite
    values, become NaN): the same arrays as through truth_frame, without building polars frames."""
    ego = np.array([(m["t"], m["step"], e["s"], e["speed"], e["accel"]) for m in messages for e in (m["ego"],)],
                   float).reshape(-1, len(_EGO))
    counts = [len(m["cars"]) for m in messages]
    cars = [c for m in messages for c in m["cars"]]
    box = np.array(list(map(_car_values, cars)), float).reshape(-1, len(_CAR))
    row = np.repeat(np.arange(len(messages)), counts)
    step = ego[:, 1].astype(np.int64)
    ids = np.empty(len(cars), object)
    ids[:] = [c["id"] for c in cars]
    return (EgoTrack(ego[:, 0], step, ego[:, 2], ego[:, 3], ego[:, 4]),
            CarTracks(step[row], ego[row, 0], ids, *box.T))


@functools.lru_cache(maxsize=32)
def _json(text: str) -> Any:
    """Parsed header JSON (config), shared by the episodes of a run: parsed once per process."""
    return loads(text)


@functools.lru_cache(maxsize=32)
def _path(text: str) -> EgoPath:
    """The ego's path from its header JSON (~15 KB), parsed once per process for a run's episodes."""
    return EgoPath.from_dict(loads(text))


def episode_metrics(recording: EpisodeRecording) -> dict[str, Any]:
    """One row of per-episode metrics with the config it was run under (key "config")."""
    header = recording.metadata[META_HEADER]
    config = _json(header["config"])
    summary = recording.summary
    truth = recording.records("/truth")
    dt = config["world"]["step_length"]
    ego, cars = truth_tracks(truth)
    conflict = conflict_measures(ego, cars, _path(header["path"]), config["world"]["ego_length"],
                                 config["world"]["ego_width"])
    return {
        "episode_id": summary["episode_id"], "file": str(recording.path),
        "policy": config["policy"], "scenario": config["scenario"],
        "density": config["world"]["density"], "seed": loads(header["seeds"])["episode"],
        "outcome": summary["outcome"], "collision": collided(summary),
        "success": summary["outcome"] == "success", "timeout": summary["outcome"] == "timeout",
        "collision_with": summary["collision_with"], "duration": summary["t_end"],
        "time_to_cross": time_to_cross(summary), "braking_time": braking_steps_time(cars, dt),
        "waiting_time": waiting_steps_time(cars, dt), **conflict, **ego_comfort(ego.accel, dt),
        **collision_summary(truth, recording.records("/event")),
        "decisions": summary["decisions"], "wall_time": summary["wall_time"], "config": config,
    }


def flatten(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in config.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        elif not isinstance(v, list):
            out[f"{prefix}{k}"] = v
    return out


def episode_row(path: Path) -> dict[str, Any]:
    """The per-episode metrics of one recording, config fields flattened as `config.<key>`."""
    recording = read_episode(path, topics=METRIC_TOPICS)
    row = episode_metrics(recording)
    row.pop("config")
    row.update(_flat_config(recording.metadata[META_HEADER]["config"]))
    return row


@functools.lru_cache(maxsize=32)
def _flat_config(text: str) -> dict[str, Any]:
    return {f"config.{k}": v for k, v in flatten(loads(text)).items()}


def episodes_frame(paths: Iterable[Path]) -> pl.DataFrame:
    """Per-episode metrics of many recordings, read one by one (analysis.cache does it in parallel)."""
    return rows_frame([episode_row(p) for p in paths])


def rows_frame(rows: list[dict[str, Any]]) -> pl.DataFrame:
    return pl.DataFrame(rows, infer_schema_length=None)


def wilson(successes: int, n: int) -> tuple[float, float]:
    """95% Wilson score interval of a binomial rate."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1 + Z95**2 / n
    centre = (p + Z95**2 / (2 * n)) / denom
    half = Z95 * math.sqrt(p * (1 - p) / n + Z95**2 / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def mean_ci(values: Sequence[float | None],
            support: tuple[float, float] = (-math.inf, math.inf)) -> tuple[float, float, float]:
    """Mean and its 95% Student-t interval (None values are left out), cut to the quantity's
    `support`: the mean of a non-negative quantity is non-negative, so the part of the interval
    below 0 holds no possible value (20 episodes of waiting times, mostly 0, gave [-0.079, 1.059])."""
    xs = [v for v in values if v is not None and not math.isnan(v)]
    if not xs:
        return (math.nan, math.nan, math.nan)
    m = sum(xs) / len(xs)
    if len(xs) < 2:
        return (m, math.nan, math.nan)
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))
    half = t95(len(xs) - 1) * sd / math.sqrt(len(xs))
    return (m, max(support[0], m - half), min(support[1], m + half))


@functools.lru_cache(maxsize=4096)
def t95(dof: int) -> float:
    """The 97.5% quantile of Student's t with `dof` degrees of freedom (1.96 as dof grows)."""
    from scipy.stats import t

    return float(t.ppf(0.975, dof))


DEFAULT_GROUPS = ("policy", "scenario", "density")
RATES = ("collision", "success", "timeout", "ego_at_fault")
NON_NEGATIVE = (0.0, math.inf)  # the support of every one of MEANS: times, gaps and magnitudes
MEANS = ("time_to_cross", "braking_time", "waiting_time", "duration", "min_ttc", "min_pet", "ego_max_decel",
         "ego_max_abs_jerk")


def with_defaults(episodes: pl.DataFrame, keys: Sequence[str]) -> pl.DataFrame:
    """Config columns `keys` with each missing value (a recording made before its field existed)
    as the field's default: every field is added with the default that keeps the behaviour from
    before it, so such a recording ran with the default."""
    from intersect.config import EpisodeConfig, dotted, to_dict

    defaults = {f"config.{k}": v for k, v in dotted(to_dict(EpisodeConfig())).items()}
    fills = [pl.col(k).fill_null(pl.lit(defaults[k])) for k in keys
             if k in defaults and not isinstance(defaults[k], list) and episodes[k].null_count()]
    return episodes.with_columns(fills) if fills else episodes


def group_columns(episodes: pl.DataFrame, by: Sequence[str]) -> list[str]:
    """The frame's columns for the dotted config fields `by` (KeyError naming an unknown one)."""
    keys = [k if k in episodes.columns else f"config.{k}" for k in by]
    missing = [k for k in keys if k not in episodes.columns]
    if missing:
        raise KeyError(f"cannot group by {missing[0].removeprefix('config.')!r}: not a recorded field")
    return keys


def _none(x: float) -> float | None:
    return None if math.isnan(x) else x


def rate_fields(name: str, flags: pl.Series, n: int) -> dict[str, Any]:
    k = int(flags.fill_null(False).sum())
    lo, hi = wilson(k, n)
    return {f"{name}_rate": k / n, f"{name}_rate_ci": [lo, hi]}


def mean_fields(name: str, values: pl.Series) -> dict[str, Any]:
    finite = values.cast(pl.Float64).filter(values.is_not_null() & values.cast(pl.Float64).is_finite())
    m, lo, hi = mean_ci(finite.to_list(), NON_NEGATIVE)
    return {f"{name}_mean": _none(m), f"{name}_mean_ci": [_none(lo), _none(hi)], f"{name}_n": finite.len()}


def group_metrics(episodes: pl.DataFrame, by: Sequence[str] = DEFAULT_GROUPS) -> list[dict[str, Any]]:
    """The columns of Table IV per group, with N and 95% intervals. Rates are fractions in [0, 1].

    ego_at_fault_rate is over all episodes of the group; min_ttc/min_pet means are over the episodes
    where a conflict existed (their `_n` says how many)."""
    keys = group_columns(episodes, by)
    episodes = with_defaults(episodes, keys)
    out = []
    for group_key, group in episodes.sort(keys).group_by(keys, maintain_order=True):
        n = group.height
        row: dict[str, Any] = dict(zip([k.removeprefix("config.") for k in keys], group_key, strict=True))
        for name in DEFAULT_GROUPS:
            if name not in row:
                values = group[name].unique().to_list()
                row[name] = values[0] if len(values) == 1 else "mixed"
        row["episodes"] = n
        for name in RATES:
            row.update(rate_fields(name, group[name], n))
        for name in MEANS:
            if name in group.columns:
                row.update(mean_fields(name, group[name]))
        out.append(row)
    return out
