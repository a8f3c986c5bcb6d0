"""The toolkit's numbers as polars frames, one call each (docs/api.md):

- `episodes(runs)`: one row per episode, every metric and every config field a column.
- `steps(runs)`: one row per car per step: its truth, what the sensor measured, the belief's
  estimate at decisions, and the realised prediction errors per horizon.
- `decisions(runs)`: one row per decision: the action and the policy's info record.

Every frame is built from the typed `EpisodeHistory` (recordings.format.history) and its codec; each
starts with the columns `run` (the run directory as given) and `episode_id`, and has a fixed column
order and fixed types whatever the runs hold (a column no episode fills is null, not missing).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from analysis.cache import run_episodes, run_recordings, unique_dirs, with_current_files
from intersect.config import EpisodeConfig, dotted, from_recorded, to_dict
from recordings.format.history import EpisodeHistory, read_history
from recordings.format.run import RunDirectory

__all__ = ["EPISODE_COLUMNS", "decisions", "episode_steps", "episodes", "histories", "interval_columns", "steps"]

Runs = str | Path | Sequence[str | Path]

# The metric columns of a per-episode row, in order, with their types (docs/metrics.md defines each).
EPISODE_COLUMNS: dict[str, type[pl.DataType] | pl.DataType] = {
    "run": pl.String, "episode_id": pl.String, "file": pl.String, "policy": pl.String, "scenario": pl.String,
    "density": pl.Float64, "seed": pl.Int64, "outcome": pl.String, "collision": pl.Boolean, "success": pl.Boolean,
    "timeout": pl.Boolean, "collision_with": pl.String, "duration": pl.Float64, "time_to_cross": pl.Float64,
    "braking_time": pl.Float64, "braking_near": pl.Float64, "traffic_max_decel": pl.Float64,
    "waiting_time": pl.Float64, "min_ttc": pl.Float64, "min_ttc_car": pl.String, "min_ttc_t": pl.Float64,
    "min_pet": pl.Float64, "min_pet_car": pl.String, "ego_max_decel": pl.Float64, "ego_max_abs_jerk": pl.Float64,
    "collision_t": pl.Float64, "collision_type": pl.String, "ego_at_fault": pl.Boolean,
    "collision_ego_speed": pl.Float64, "collision_relative_speed": pl.Float64, "commit_t": pl.Float64,
    "creep_time": pl.Float64, "creep_distance": pl.Float64, "visible_eastbound": pl.Float64,
    "visible_westbound": pl.Float64, "collision_seen_at_commit": pl.Boolean, "collision_unseen": pl.Boolean,
    "decisions": pl.Int64, "wall_time": pl.Float64,
}


def _dirs(runs: Runs) -> list[Path]:
    return unique_dirs([runs] if isinstance(runs, str | Path) else list(runs))


def _dtype(value: Any) -> pl.DataType:
    """A config field's column type, from its default value."""
    if isinstance(value, bool):
        return pl.Boolean()
    if isinstance(value, int):
        return pl.Int64()
    if isinstance(value, float):
        return pl.Float64()
    if isinstance(value, list | tuple):
        return pl.List(pl.Float64())
    return pl.String()


def config_columns() -> dict[str, pl.DataType]:
    """Every config field as `config.<dotted key>` with its type, in sorted order."""
    fields = dotted(to_dict(EpisodeConfig(), full=True))
    return {f"config.{k}": _dtype(v) for k, v in sorted(fields.items())}


def _run_config(run: Path) -> dict[str, Any]:
    """A run's config (one per run, from its manifest) with every field, as `config.<dotted key>`: it
    fills what a recording leaves out (list fields; the occlusion keys of an open junction)."""
    fields = dotted(to_dict(from_recorded(RunDirectory(run).manifest()["config"]), full=True))
    return {f"config.{k}": v for k, v in fields.items()}


def _tidy(frame: pl.DataFrame, schema: dict[str, Any]) -> pl.DataFrame:
    """`frame` with exactly `schema`'s columns, in its order and types (absent ones null); columns it
    has beyond the schema (a config field of a newer version) follow, sorted."""
    extra = sorted(c for c in frame.columns if c not in schema and not c.startswith("_"))
    present = [(pl.col(c) if c in frame.columns else pl.lit(None)).cast(t, strict=False).alias(c)
               for c, t in schema.items()]
    return frame.select(*present, *extra)


def episodes(runs: Runs, use_cache: bool = True) -> pl.DataFrame:
    """One row per finished episode of the run directories `runs`: the metrics of EPISODE_COLUMNS, then
    every config field as `config.<dotted key>` (sorted). Rows come from each run's cache
    (analysis.cache), rebuilt from the recordings where they changed."""
    frames, types = [], config_columns()
    for run in _dirs(runs):
        frame = with_current_files(run_episodes(run, use_cache=use_cache), run)
        full = _run_config(run)
        frame = frame.with_columns(pl.lit(str(run)).alias("run"), *(
            pl.col(k).fill_null(pl.lit(v)) if k in frame.columns and not isinstance(v, list)
            else pl.lit(pl.Series(k, [v] * frame.height, dtype=types.get(k))) for k, v in full.items()))
        frames.append(_tidy(frame, {**EPISODE_COLUMNS, **config_columns()}))
    if not frames:
        return _tidy(pl.DataFrame(), {**EPISODE_COLUMNS, **config_columns()})
    return pl.concat(frames, how="diagonal_relaxed")


def interval_columns(frame: pl.DataFrame) -> pl.DataFrame:
    """Each interval column (a list of two numbers, e.g. a group's `collision_ci`) as two columns
    `<name>_lo`, `<name>_hi` in its place; other lists as JSON text (for CSV, which holds no lists)."""
    out = []
    for name, dtype in frame.schema.items():
        if not isinstance(dtype, pl.List | pl.Array):
            out.append(pl.col(name))
            continue
        lengths = frame[name].drop_nulls().list.len().unique().to_list()
        if name.endswith("_ci") or lengths == [2] and not name.startswith("config."):
            out += [pl.col(name).list.get(0, null_on_oob=True).alias(f"{name}_lo"),
                    pl.col(name).list.get(1, null_on_oob=True).alias(f"{name}_hi")]
        else:
            out.append(pl.col(name).map_elements(lambda v: json.dumps(list(v)), return_dtype=pl.String).alias(name))
    return frame.select(out)


def histories(runs: Runs, topics: tuple[str, ...] | None = None) -> Iterable[tuple[Path, EpisodeHistory]]:
    """Each finished episode's history with its run directory, one at a time (never all in memory)."""
    for run in _dirs(runs):
        for path in run_recordings(run):
            yield run, (read_history(path) if topics is None else read_history(path, topics))


STEP_TOPICS = ("/truth", "/observation", "/belief", "/prediction_error", "/visibility", "/episode")
TRUTH = ("x", "y", "heading", "speed", "accel")


def _truth_frame(history: EpisodeHistory) -> pl.DataFrame:
    """Every car's (the ego's too, as car "ego") true state at every step."""
    ego = [(w.step, w.t, "ego", w.ego.x, w.ego.y, w.ego.heading, w.ego.speed, w.ego.accel) for w in history.truth]
    _, cars = history.tracks
    frame = pl.DataFrame({"step": cars.step, "t": cars.t, "car": cars.id.astype(str),
                          **{k: getattr(cars, k) for k in TRUTH}},
                         schema={"step": pl.Int64, "t": pl.Float64, "car": pl.String,
                                 **dict.fromkeys(TRUTH, pl.Float64)})
    own = pl.DataFrame(ego, schema=frame.schema, orient="row")
    return pl.concat([own, frame]).sort("step", "car")


def _observed_frame(history: EpisodeHistory) -> pl.DataFrame:
    rows = [(o.step, m.id, m.x, m.y, m.heading, m.speed)
            for o in history.observations.values() for m in o.measurements]
    return pl.DataFrame(rows, orient="row", schema={"step": pl.Int64, "car": pl.String, "obs_x": pl.Float64,
                                                    "obs_y": pl.Float64, "obs_heading": pl.Float64,
                                                    "obs_speed": pl.Float64})


BELIEF = ("x", "vx", "ax", "y", "vy", "ay")


def _belief_frame(history: EpisodeHistory) -> pl.DataFrame:
    """The belief's mean and position standard deviations per track at each decision step."""
    rows = []
    for step, belief in history.beliefs.items():
        for k in belief.tracks:
            cov = np.asarray(k.cov)
            rows.append((step, k.id, *map(float, k.mean), float(np.sqrt(cov[0, 0])), float(np.sqrt(cov[3, 3])),
                         float(k.mu[1])))
    schema = {"step": pl.Int64, "car": pl.String, **{f"belief_{n}": pl.Float64 for n in BELIEF},
              "belief_sd_x": pl.Float64, "belief_sd_y": pl.Float64, "belief_mu_ca": pl.Float64}
    return pl.DataFrame(rows, orient="row", schema=schema)


def _error_frame(history: EpisodeHistory) -> pl.DataFrame:
    """Realised prediction errors (m), one column per horizon: `pred_error_h<k>` is the error at this
    step of the prediction made k * belief.prediction_dt seconds before."""
    horizons = history.config.belief.horizons
    rows = [(step, e.track_id, e.horizon, e.error_m) for step, errs in history.prediction_errors.items() for e in errs]
    long = pl.DataFrame(rows, orient="row", schema={"step": pl.Int64, "car": pl.String, "horizon": pl.Int64,
                                                    "error": pl.Float64})
    wide = long.pivot("horizon", index=["step", "car"], values="error", aggregate_function="first")
    columns = {str(h): f"pred_error_h{h}" for h in range(1, horizons + 1)}
    return wide.select("step", "car", *((pl.col(k) if k in wide.columns else pl.lit(None, pl.Float64)).alias(v)
                                        for k, v in columns.items()))


def episode_steps(history: EpisodeHistory) -> pl.DataFrame:
    """One episode's steps as one row per car per step (the ego as car "ego"): truth, observation
    (`obs_*`, null where the car was not measured), belief (`belief_*`, at decision steps) and the
    realised prediction errors (`pred_error_h<k>`)."""
    frame = _truth_frame(history)
    for part in (_observed_frame(history), _belief_frame(history), _error_frame(history)):
        frame = frame.join(part, on=["step", "car"], how="left")
    return frame.select(pl.lit(history.episode_id).alias("episode_id"), pl.all()).sort("step", "car")


def steps(runs: Runs) -> pl.DataFrame:
    """`episode_steps` of every finished episode of the run directories, with `run` first."""
    frames = [episode_steps(h).select(pl.lit(str(run)).alias("run"), pl.all())
              for run, h in histories(runs, STEP_TOPICS)]
    return pl.concat(frames, how="diagonal_relaxed") if frames else pl.DataFrame()


def _info_value(value: Any) -> Any:
    return json.dumps(value, sort_keys=True) if isinstance(value, dict) else value


def decisions(runs: Runs) -> pl.DataFrame:
    """One row per decision of every finished episode: run, episode_id, decision (its index), step, t,
    policy, accel (the action, m/s^2), then the policy's info record as `info.<key>` columns (scalars
    as they are, lists as polars lists, nested records as JSON text)."""
    rows = []
    for run, history in histories(runs, ("/decision", "/episode")):
        for d in history.decisions:
            rows.append({"run": str(run), "episode_id": history.episode_id, "decision": d.index, "step": d.step,
                         "t": d.t, "policy": d.policy, "accel": d.accel,
                         **{f"info.{k}": _info_value(v) for k, v in sorted(d.info.items())}})
    if not rows:
        return pl.DataFrame()
    frame = pl.DataFrame(rows, infer_schema_length=None)
    head = ["run", "episode_id", "decision", "step", "t", "policy", "accel"]
    return frame.select(*head, *sorted(c for c in frame.columns if c not in head))
