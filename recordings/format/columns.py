"""The columnar forms of a recording that analysis reads: the truth as arrays (`EgoTrack`,
`CarTracks`: what the metrics read, decoded from the recorded bytes straight into typed rows, or from
messages already parsed) and /belief and /prediction_error as polars frames: the codec's reading
half for analysis (recordings.format.codec holds every topic's message both ways).
"""

from __future__ import annotations

import operator
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import msgspec
import numpy as np

from recordings.format.codec import loads

if TYPE_CHECKING:
    import polars as pl


@dataclass(frozen=True)
class EgoTrack:
    """The ego's rows of /truth, one per step, as arrays."""

    t: np.ndarray
    step: np.ndarray
    s: np.ndarray  # front bumper's arc length along the path
    speed: np.ndarray
    accel: np.ndarray


@dataclass(frozen=True)
class CarTracks:
    """Every (step, car) row of the other cars in /truth, as arrays."""

    step: np.ndarray
    t: np.ndarray
    id: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    length: np.ndarray
    width: np.ndarray


_TRUTH_EGO = ("t", "step", "s", "speed", "accel")
_TRUTH_CAR = ("x", "y", "heading", "speed", "accel", "length", "width")
_truth_car_values = operator.itemgetter(*_TRUTH_CAR)


class _TruthEgo(msgspec.Struct):
    """The ego fields of a /truth message the metrics read (the others are skipped, not decoded)."""

    s: float | None
    speed: float | None
    accel: float | None


class _TruthCar(msgspec.Struct):
    """A car of a /truth message (its driver's kind, where recorded, is skipped)."""

    id: str
    x: float | None
    y: float | None
    heading: float | None
    speed: float | None
    accel: float | None
    length: float | None
    width: float | None


class _TruthRow(msgspec.Struct):
    t: float
    step: int
    ego: _TruthEgo
    cars: list[_TruthCar]


_TRUTH_ROWS = msgspec.json.Decoder(list[_TruthRow])


def decode_truth_tracks_raw(raw: Sequence[bytes]) -> tuple[EgoTrack, CarTracks]:
    """/truth messages as recorded (JSON bytes) -> the same arrays as `decode_truth_tracks`, decoded
    straight into typed rows of only the fields the metrics read (no dict per message and car). A
    message of another shape (a recording this decoder does not know) goes through the general path;
    bytes that are not JSON raise ValueError."""
    data = b"[" + b",".join(raw) + b"]"
    try:
        rows = _TRUTH_ROWS.decode(data)
    except msgspec.ValidationError:
        return decode_truth_tracks(loads(data))
    except msgspec.DecodeError as err:
        raise ValueError(str(err)) from None
    ego = np.array([(m.t, m.step, m.ego.s, m.ego.speed, m.ego.accel) for m in rows],
                   float).reshape(-1, len(_TRUTH_EGO))
    counts = [len(m.cars) for m in rows]
    cars = [c for m in rows for c in m.cars]
    box = np.array([(c.x, c.y, c.heading, c.speed, c.accel, c.length, c.width) for c in cars],
                   float).reshape(-1, len(_TRUTH_CAR))
    return _tracks(ego, box, counts, [c.id for c in cars])


def _tracks(ego: np.ndarray, box: np.ndarray, counts: list[int], ids: list[str]) -> tuple[EgoTrack, CarTracks]:
    row = np.repeat(np.arange(len(counts)), counts)
    step = ego[:, 1].astype(np.int64)
    car_ids = np.empty(len(ids), object)
    car_ids[:] = ids
    return (EgoTrack(ego[:, 0], step, ego[:, 2], ego[:, 3], ego[:, 4]),
            CarTracks(step[row], ego[row, 0], car_ids, *box.T))


def decode_truth_tracks(messages: Sequence[dict[str, Any]]) -> tuple[EgoTrack, CarTracks]:
    """/truth messages -> the ego's and the other cars' rows as arrays (nulls, i.e. non-finite values,
    become NaN), without building a WorldState per step: what the metrics read."""
    ego = np.array([(m["t"], m["step"], e["s"], e["speed"], e["accel"]) for m in messages for e in (m["ego"],)],
                   float).reshape(-1, len(_TRUTH_EGO))
    counts = [len(m["cars"]) for m in messages]
    cars = [c for m in messages for c in m["cars"]]
    box = np.array(list(map(_truth_car_values, cars)), float).reshape(-1, len(_TRUTH_CAR))
    return _tracks(ego, box, counts, [c["id"] for c in cars])


# --- columns: /belief and /prediction_error as polars frames (from the topic's raw frame) ------------

BELIEF_COLUMNS = ("t", "id", "mu_ca", "x", "vx", "ax", "y", "vy", "ay")
PREDICTION_ERROR_COLUMNS = ("t_made", "id", "horizon", "error")


def belief_columns(frame: pl.DataFrame) -> pl.DataFrame:
    """One row per (belief time, track): t, id, mu_ca and the track's mean [x, vx, ax, y, vy, ay]."""
    import polars as pl

    schema = {"t": pl.Float64, "id": pl.String, "mu_ca": pl.Float64,
              **{name: pl.Float64 for name in BELIEF_COLUMNS[3:]}}
    rows = frame.select("t", "tracks").explode("tracks").drop_nulls("tracks") if not frame.is_empty() else frame
    if rows.is_empty():
        return pl.DataFrame(schema=schema)
    track = pl.col("tracks").struct
    mean = track.field("mean").list
    return rows.select("t", track.field("id").alias("id"), track.field("mu_ca").cast(pl.Float64).alias("mu_ca"),
                       *(mean.get(k).alias(name) for k, name in enumerate(BELIEF_COLUMNS[3:])))


def prediction_error_columns(frame: pl.DataFrame) -> pl.DataFrame:
    """One row per realised prediction error: t_made (when the prediction was made), id, horizon
    (steps ahead), error (m)."""
    import polars as pl

    if frame.is_empty():
        return pl.DataFrame(schema={"t_made": pl.Float64, "id": pl.String, "horizon": pl.Int64,
                                    "error": pl.Float64})
    return (frame.select("errors").explode("errors").drop_nulls("errors").unnest("errors")
            .select(pl.col("t_made").cast(pl.Float64), pl.col("id").cast(pl.String),
                    pl.col("horizon").cast(pl.Int64), pl.col("error").cast(pl.Float64)))
