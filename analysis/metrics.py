"""Metrics of Section IV-B, one small pure function each, over an episode's recorded steps.

Definitions (docs/metrics.md has the paper's wording beside each):
- collision: the episode ended with the ego's rectangle overlapping another car's.
- success: the ego's front reached the goal point on its target lane (past the junction exit by its
  length plus `world.goal_margin`) without collision, before the timeout.
- time to cross: seconds from the episode start (ego stopped at the stop line) to success.
- braking time: seconds during which at least one other car decelerates harder than
  BRAKING_THRESHOLD.
- waiting time: seconds during which at least one other car is stopped (speed below STOPPED_SPEED).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import polars as pl

from recordings.mcap_reader import EpisodeRecording, read_episode

BRAKING_THRESHOLD = 1.0  # m/s^2: deceleration that counts as braking
STOPPED_SPEED = 0.1  # m/s: slower than this counts as stopped
Z95 = 1.959963984540054


def car_rows(truth: pl.DataFrame) -> pl.DataFrame:
    """One row per (step, other car) from the /truth frame."""
    if truth.is_empty():
        return pl.DataFrame(schema={"step": pl.Int64, "id": pl.String, "speed": pl.Float64,
                                    "accel": pl.Float64})
    rows = truth.select("step", "cars").explode("cars").drop_nulls("cars")
    if rows.is_empty():
        return pl.DataFrame(schema={"step": pl.Int64, "id": pl.String, "speed": pl.Float64,
                                    "accel": pl.Float64})
    return rows.unnest("cars")


def braking_time(truth: pl.DataFrame, dt: float, threshold: float = BRAKING_THRESHOLD) -> float:
    """Seconds with at least one other car braking harder than `threshold` m/s^2."""
    cars = car_rows(truth)
    return dt * cars.filter(pl.col("accel") < -threshold).select(pl.col("step").n_unique()).item()


def waiting_time(truth: pl.DataFrame, dt: float, stopped: float = STOPPED_SPEED) -> float:
    """Seconds with at least one other car stopped."""
    cars = car_rows(truth)
    return dt * cars.filter(pl.col("speed") < stopped).select(pl.col("step").n_unique()).item()


def time_to_cross(summary: dict[str, Any]) -> float | None:
    """Seconds from start to success; None when the episode did not succeed."""
    return summary["time_to_cross"] if summary["outcome"] == "success" else None


def collided(summary: dict[str, Any]) -> bool:
    return summary["outcome"] == "collision"


def episode_metrics(recording: EpisodeRecording) -> dict[str, Any]:
    """One row of per-episode metrics with the config fields it was run under."""
    config = recording.config
    summary = recording.summary
    truth = recording.frame("/truth")
    dt = config["world"]["step_length"]
    header = recording.header
    return {
        "episode_id": summary["episode_id"], "file": str(recording.path),
        "policy": config["policy"], "scenario": config["scenario"],
        "density": config["world"]["density"], "seed": header["seeds"]["episode"],
        "outcome": summary["outcome"], "collision": collided(summary),
        "success": summary["outcome"] == "success", "timeout": summary["outcome"] == "timeout",
        "collision_with": summary["collision_with"], "duration": summary["t_end"],
        "time_to_cross": time_to_cross(summary), "braking_time": braking_time(truth, dt),
        "waiting_time": waiting_time(truth, dt), "decisions": summary["decisions"],
        "wall_time": summary["wall_time"], "config": config,
    }


def flatten(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in config.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        elif not isinstance(v, list):
            out[f"{prefix}{k}"] = v
    return out


def episodes_frame(paths: Iterable[Path]) -> pl.DataFrame:
    """Per-episode metrics of many recordings, config fields flattened as `config.<key>` columns."""
    rows = []
    for path in paths:
        row = episode_metrics(read_episode(path, topics=("/truth", "/episode")))
        config = row.pop("config")
        row.update({f"config.{k}": v for k, v in flatten(config).items()})
        rows.append(row)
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


def mean_ci(values: Sequence[float]) -> tuple[float, float, float]:
    """Mean and its 95% normal-approximation interval."""
    xs = [v for v in values if v is not None]
    if not xs:
        return (math.nan, math.nan, math.nan)
    m = sum(xs) / len(xs)
    if len(xs) < 2:
        return (m, math.nan, math.nan)
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))
    half = Z95 * sd / math.sqrt(len(xs))
    return (m, m - half, m + half)


DEFAULT_GROUPS = ("policy", "scenario", "density")


def group_metrics(episodes: pl.DataFrame, by: Sequence[str] = DEFAULT_GROUPS) -> list[dict[str, Any]]:
    """The columns of Table IV per group, with N and 95% intervals. Rates are fractions."""
    keys = [k if k in episodes.columns else f"config.{k}" for k in by]
    missing = [k for k in keys if k not in episodes.columns]
    if missing:
        raise KeyError(f"cannot group by {missing[0].removeprefix('config.')!r}: not a recorded field")
    out = []
    for group_key, group in episodes.sort(keys).group_by(keys, maintain_order=True):
        n = group.height
        row: dict[str, Any] = dict(zip([k.removeprefix("config.") for k in keys], group_key, strict=True))
        row["episodes"] = n
        for name in ("collision", "success", "timeout"):
            k = int(group[name].sum())
            lo, hi = wilson(k, n)
            row[f"{name}_rate"] = k / n
            row[f"{name}_rate_ci"] = [lo, hi]
        for name in ("time_to_cross", "braking_time", "waiting_time", "duration"):
            m, lo, hi = mean_ci(group[name].to_list())
            row[f"{name}_mean"] = None if math.isnan(m) else m
            row[f"{name}_mean_ci"] = [None if math.isnan(lo) else lo, None if math.isnan(hi) else hi]
        out.append(row)
    return out
