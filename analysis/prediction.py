"""Prediction error against horizon, over recordings: aggregation, breakdowns, plot, and the fit.

Every episode records, every `belief.prediction_dt` (0.25 s), each track's predicted position at
k = 1..15 steps ahead (/prediction), and the realised Euclidean error when that time comes
(/prediction_error: t_made, id, horizon, pred_x, pred_y, true_x, true_y, error). This module joins
each error with the track's belief at t_made (/belief: mean [x, vx, ax, y, vy, ay], mu_ca) to
break the curve down by

* model: the dominant model at prediction time, "ca" if mu_ca > 0.5 else "cv";
* speed band: the belief's speed |(vx, vy)| at t_made, in SPEED_BANDS (m/s);
* distance band: the belief's distance |(x, y)| to the junction centre at t_made, in DISTANCE_BANDS (m).

The second half replays the IMM tracker over the recorded true trajectories (/truth) on a grid of
(sigma_cv, sigma_ca, p_stay) (`intersect.prediction_error.prediction_rmse`) to choose those parameters by
measurement (`intersect fit-belief`). docs/prediction.md, docs/belief.md.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from intersect.config import BeliefConfig, SensorConfig
from intersect.paper import PREDICTION_ERROR_M as PAPER_ERROR_M
from intersect.paper import PREDICTION_HORIZON as PAPER_HORIZON
from recordings.format.columns import CarTracks
from recordings.format.history import EpisodeHistory, read_history
from recordings.format.run import RunError

SPEED_BANDS = (2.0, 6.0, 10.0)  # m/s: edges of [0, 2), [2, 6), [6, 10), [10, inf)
DISTANCE_BANDS = (20.0, 50.0, 100.0)  # m from the junction centre: [0, 20), [20, 50), [50, 100), [100, inf)
GROUPS = ("model", "speed_band", "distance_band")
QUANTILE = 0.95

ERROR_SCHEMA = {"episode": pl.String, "t_made": pl.Float64, "id": pl.String, "horizon": pl.Int64,
                "error": pl.Float64, "seconds": pl.Float64, "mu_ca": pl.Float64, "speed": pl.Float64,
                "distance": pl.Float64}


class PredictionDataError(RunError):
    """The recordings hold no prediction errors, or a requested breakdown does not exist."""


# ----------------------------------------------------------------------------------------------
# Per-episode frames
# ----------------------------------------------------------------------------------------------


def _time_key(col: str) -> pl.Expr:
    """Times to integer milliseconds, so that t_made and the belief's t join exactly."""
    return (pl.col(col) * 1000.0).round(0).cast(pl.Int64).alias("t_ms")


def belief_rows(tracks: pl.DataFrame) -> pl.DataFrame:
    """One row per (belief time, track) from the belief's columns: t_ms, id, mu_ca, speed, distance."""
    return tracks.select(_time_key("t"), "id", "mu_ca",
                         (pl.col("vx") ** 2 + pl.col("vy") ** 2).sqrt().cast(pl.Float64).alias("speed"),
                         (pl.col("x") ** 2 + pl.col("y") ** 2).sqrt().cast(pl.Float64).alias("distance"))


def episode_errors(history: EpisodeHistory) -> pl.DataFrame:
    """An episode's realised errors, each with its track's belief at t_made (ERROR_SCHEMA)."""
    dt = history.config.belief.prediction_dt
    errors = history.prediction_error_columns()
    beliefs = belief_rows(history.belief_columns())
    joined = (errors.with_columns(_time_key("t_made"))
              .join(beliefs, on=["t_ms", "id"], how="left")
              .with_columns(pl.lit(str(history.path)).alias("episode"),
                            (pl.col("horizon") * dt).alias("seconds")))
    return joined.select([pl.col(k).cast(v) for k, v in ERROR_SCHEMA.items()])


def _band(col: str, edges: Sequence[float], unit: str) -> pl.Expr:
    labels = [f"{lo:g}-{hi:g} {unit}" for lo, hi in zip((0.0, *edges), edges, strict=False)]
    labels.append(f">={edges[-1]:g} {unit}")
    expr = pl.when(pl.col(col).is_null()).then(pl.lit("unknown"))
    for edge, label in zip(edges, labels, strict=False):
        expr = expr.when(pl.col(col) < edge).then(pl.lit(label))
    return expr.otherwise(pl.lit(labels[-1])).alias(f"{col}_band")


def with_groups(errors: pl.DataFrame) -> pl.DataFrame:
    """Add the breakdown columns: model (dominant at t_made), speed_band, distance_band."""
    model = (pl.when(pl.col("mu_ca").is_null()).then(pl.lit("unknown"))
             .when(pl.col("mu_ca") > 0.5).then(pl.lit("ca")).otherwise(pl.lit("cv")).alias("model"))
    return errors.with_columns(model, _band("speed", SPEED_BANDS, "m/s"),
                               _band("distance", DISTANCE_BANDS, "m"))


def load_errors(paths: Iterable[Path]) -> pl.DataFrame:
    """Every realised error of many recordings, with its breakdown columns."""
    frames = [episode_errors(read_history(p, topics=("/prediction_error", "/belief"))) for p in paths]
    frame = pl.concat(frames) if frames else pl.DataFrame(schema=ERROR_SCHEMA)
    if frame.is_empty():
        raise PredictionDataError("the recordings hold no prediction errors (/prediction_error is empty): "
                                  "give runs whose episodes lasted longer than one prediction step")
    return with_groups(frame)


# ----------------------------------------------------------------------------------------------
# Aggregation
# ----------------------------------------------------------------------------------------------


def by_horizon(errors: pl.DataFrame, by: Sequence[str] = ()) -> pl.DataFrame:
    """Mean and 95th-percentile error per horizon (and per `by` group): horizon, seconds, mean_m,
    p95_m, n, sorted by the groups then the horizon. The percentile is polars' linear one."""
    unknown = [b for b in by if b not in GROUPS]
    if unknown:
        raise PredictionDataError(f"unknown breakdown {', '.join(unknown)}: use {', '.join(GROUPS)}")
    keys = [*by, "horizon"]
    return (errors.group_by(keys)
            .agg(pl.col("seconds").first(), pl.col("error").mean().alias("mean_m"),
                 pl.col("error").quantile(QUANTILE, interpolation="linear").alias("p95_m"),
                 pl.len().cast(pl.Int64).alias("n"))
            .sort(keys)
            .select(*by, "horizon", "seconds", "mean_m", "p95_m", "n"))


def error_at(curve: pl.DataFrame, horizon: int = PAPER_HORIZON) -> float:
    """The mean error at one horizon of an overall curve (NaN when that horizon has no pairs)."""
    row = curve.filter(pl.col("horizon") == horizon)
    return float(row["mean_m"][0]) if row.height else math.nan


def records(curve: pl.DataFrame) -> list[dict[str, Any]]:
    """The curve as JSON-able objects, one per (group,) horizon, floats rounded to 0.1 mm."""
    return [{k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}
            for row in curve.iter_rows(named=True)]


def plot_curve(errors: pl.DataFrame, out: Path, title: str = "") -> None:
    """Mean and 95th-percentile error against horizon, per dominant model too, and the paper's
    2.15 m at 2.5 s marked. Written with matplotlib's Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    overall = by_horizon(errors)
    models = by_horizon(errors, ["model"])
    fig, ax = plt.subplots(figsize=(7.0, 4.5), dpi=120)
    ax.plot(overall["seconds"], overall["mean_m"], "o-", color="C0", label="mean, all tracks")
    ax.plot(overall["seconds"], overall["p95_m"], "s--", color="C0", alpha=0.6, label="95th percentile")
    for i, model in enumerate(sorted(set(models["model"]))):
        part = models.filter(pl.col("model") == model)
        ax.plot(part["seconds"], part["mean_m"], ".:", color=("C2", "C4", "C7")[i % 3],
                label=f"mean, dominant {model.upper()} (n={int(part['n'].sum())})")
    dt = float(overall["seconds"][0]) / int(overall["horizon"][0])
    ax.plot([PAPER_HORIZON * dt], [PAPER_ERROR_M], "r*", markersize=14,
            label=f"Bouton et al. 2017: {PAPER_ERROR_M} m at {PAPER_HORIZON * dt:g} s")
    ax.axvline(PAPER_HORIZON * dt, color="r", lw=0.5, alpha=0.5)
    ax.set_xlabel("prediction horizon (s)")
    ax.set_ylabel("position error (m)")
    episodes = errors["episode"].n_unique()
    ax.set_title(title or f"IMM prediction error against horizon ({len(errors)} pairs)")
    ax.text(0.01, 0.98, f"{episodes} episodes", transform=ax.transAxes, va="top", fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(0.0, 0.93))
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


# ----------------------------------------------------------------------------------------------
# Fitting sigma_cv, sigma_ca, p_stay on recorded true trajectories
# ----------------------------------------------------------------------------------------------


def car_trajectories(tracks: CarTracks, sensor_range: float, min_rows: int = 2) -> list[np.ndarray]:
    """Each other car's true trajectory inside the sensor's range, as (T, 5) arrays of t, x, y,
    heading, speed (every SUMO step), one per contiguous stretch in range, ordered by id."""
    if tracks.step.size == 0:
        return []
    cars = pl.DataFrame({"t": tracks.t, "step": tracks.step, "id": pl.Series(tracks.id.tolist(), dtype=pl.String),
                         "x": tracks.x, "y": tracks.y, "heading": tracks.heading, "speed": tracks.speed})
    cars = (cars.filter((pl.col("x") ** 2 + pl.col("y") ** 2).sqrt() <= sensor_range)
            .sort("id", "step")
            .with_columns(((pl.col("step").diff().over("id").fill_null(1) != 1).cum_sum().over("id"))
                          .alias("stretch")))
    out = []
    for _, part in cars.group_by(["id", "stretch"], maintain_order=True):
        if part.height >= min_rows:
            out.append(part.select("t", "x", "y", "heading", "speed").to_numpy().astype(float))
    return out


def recorded_trajectories(paths: Iterable[Path]) -> tuple[list[np.ndarray], SensorConfig, float]:
    """The true trajectories of many recordings, with the sensor and decision period they ran with."""
    trajectories: list[np.ndarray] = []
    sensor, period = SensorConfig(), math.nan
    for path in paths:
        history = read_history(path, topics=("/truth",))
        sensor, period = history.config.sensor, history.config.decision_period()
        trajectories += car_trajectories(history.tracks[1], sensor.range)
    if not trajectories:
        raise PredictionDataError("the recordings hold no other car in the sensor's range: nothing to fit on")
    return trajectories, sensor, period


def _score(args: tuple[list[np.ndarray], BeliefConfig, SensorConfig, float, int]) -> dict[str, Any]:
    from intersect.prediction_error import prediction_rmse

    trajectories, config, sensor, period, seed = args
    score = prediction_rmse(trajectories, config, config.horizons, sensor=sensor, period=period, seed=seed)
    return {"sigma_cv": config.sigma_cv, "sigma_ca": config.sigma_ca, "p_stay": config.p_stay,
            "mean_m": [float(v) for v in score.mean], "rmse_m": [float(v) for v in score.rmse],
            "n": [int(v) for v in score.count]}


def objective(row: dict[str, Any], target: str = "mean") -> float:
    """What the fit minimises: the mean error over horizons 1..H ("mean", the planner uses every
    depth), or the mean error at ten steps ("h10", the paper's figure)."""
    if target == "h10":
        return float(row["mean_m"][PAPER_HORIZON - 1])
    return float(np.nanmean(row["mean_m"]))


def sweep(trajectories: list[np.ndarray], grid: Iterable[tuple[float, float, float]], base: BeliefConfig,
          sensor: SensorConfig, period: float, seed: int = 0, workers: int = 1) -> list[dict[str, Any]]:
    """prediction_rmse at every (sigma_cv, sigma_ca, p_stay) of the grid, on the same trajectories
    and the same sensor-noise draws (one seed: common random numbers across grid points)."""
    jobs = [(trajectories, replace(base, sigma_cv=cv, sigma_ca=ca, p_stay=p), sensor, period, seed)
            for cv, ca, p in grid]
    if workers <= 1:
        return [_score(j) for j in jobs]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(_score, jobs))


def grid(sigma_cv: Sequence[float], sigma_ca: Sequence[float], p_stay: Sequence[float]
         ) -> list[tuple[float, float, float]]:
    return list(itertools.product(sigma_cv, sigma_ca, p_stay))


def fit(train: Sequence[Path], points: Sequence[tuple[float, float, float]], base: BeliefConfig,
        holdout: Sequence[Path] = (), period: float | None = None, target: str = "mean", seed: int = 0,
        workers: int = 1) -> dict[str, Any]:
    """Sweep the grid on the training recordings' true trajectories, choose the point that minimises
    `objective(target)`, and score the choice and `base` on the held-out recordings.

    The replay measures every `period` seconds (default: base.prediction_dt, the planner's and the
    paper's 0.25 s) with the recordings' sensor noise. Returns plain data: the sweep rows (with
    their objective), the chosen point, and the held-out curves (mean_m, rmse_m, n per horizon).
    """
    if target not in ("mean", "h10"):
        raise PredictionDataError(f"objective {target!r}: use mean (over horizons 1..H) or h10")
    if not points:
        raise PredictionDataError("the grid is empty: give at least one value of each parameter")
    trajectories, sensor, _ = recorded_trajectories(train)
    period = period or base.prediction_dt
    rows = sweep(trajectories, points, base, sensor, period, seed, workers)
    for row in rows:
        row["objective_m"] = objective(row, target)
    best = min(rows, key=lambda r: r["objective_m"])
    chosen = replace(base, sigma_cv=best["sigma_cv"], sigma_ca=best["sigma_ca"], p_stay=best["p_stay"])
    out: dict[str, Any] = {
        "target": target, "period": period, "seed": seed, "train_trajectories": len(trajectories),
        "train_episodes": len(train), "rows": rows,
        "chosen": {"sigma_cv": chosen.sigma_cv, "sigma_ca": chosen.sigma_ca, "p_stay": chosen.p_stay},
        "base": {"sigma_cv": base.sigma_cv, "sigma_ca": base.sigma_ca, "p_stay": base.p_stay}}
    if holdout:
        held, held_sensor, _ = recorded_trajectories(holdout)
        (chosen_score, base_score) = sweep(held, [(chosen.sigma_cv, chosen.sigma_ca, chosen.p_stay),
                                                  (base.sigma_cv, base.sigma_ca, base.p_stay)],
                                           base, held_sensor, period, seed + 1, min(workers, 2))
        out.update(holdout_episodes=len(holdout), holdout_trajectories=len(held),
                   holdout_chosen=chosen_score, holdout_base=base_score)
    return out
