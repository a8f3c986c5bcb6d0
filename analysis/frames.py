"""Recorded topics as typed polars frames: parsed with a fixed schema (fast), one row per step or
per (step, car)."""

from __future__ import annotations

import io

import numpy as np
import polars as pl

from recordings.mcap_reader import EpisodeRecording

BOX = {"x": pl.Float64, "y": pl.Float64, "heading": pl.Float64, "speed": pl.Float64, "accel": pl.Float64,
       "length": pl.Float64, "width": pl.Float64}
TRUTH_SCHEMA = pl.Schema({
    "t": pl.Float64, "step": pl.Int64,
    "ego": pl.Struct({"s": pl.Float64, **BOX}),
    "cars": pl.List(pl.Struct({"id": pl.String, **BOX})),
})
CAR_COLUMNS = {"step": pl.Int64, "t": pl.Float64, "id": pl.String, **BOX}


def truth_frame(recording: EpisodeRecording) -> pl.DataFrame:
    """/truth as a frame with TRUTH_SCHEMA (empty frame of that schema when the topic is absent)."""
    raw = recording.messages.get("/truth", [])
    if not raw:
        return pl.DataFrame(schema=TRUTH_SCHEMA)
    return pl.read_ndjson(io.BytesIO(b"\n".join(raw)), schema=TRUTH_SCHEMA)


def ego_frame(truth: pl.DataFrame) -> pl.DataFrame:
    """One row per step: t, step and the ego's fields (s, x, y, heading, speed, accel, length, width)."""
    return pl.DataFrame([truth["t"], truth["step"], *truth["ego"].struct.unnest().get_columns()])


def cars_frame(truth: pl.DataFrame) -> pl.DataFrame:
    """One row per (step, other car) with t, step, id and its box (eager Series work: no query plans)."""
    if truth.is_empty():
        return pl.DataFrame(schema=CAR_COLUMNS)
    cars = truth["cars"].explode().drop_nulls()
    if cars.is_empty():
        return pl.DataFrame(schema=CAR_COLUMNS)
    row = np.repeat(np.arange(truth.height), truth["cars"].list.len().fill_null(0).to_numpy())
    step = pl.Series("step", truth["step"].to_numpy()[row])
    t = pl.Series("t", truth["t"].to_numpy()[row])
    return pl.DataFrame([step, t, *cars.struct.unnest().get_columns()])


def car_rows(truth: pl.DataFrame) -> pl.DataFrame:
    """One row per (step, other car) from the /truth frame (kept for the first metrics' callers)."""
    return cars_frame(truth)
