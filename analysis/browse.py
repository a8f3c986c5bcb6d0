"""The per-episode table `intersect browse` shows beside the episodes: metrics and failure classes of
each run's episodes, filtered (`--where`, a SQL expression over the columns) and sorted (`--sort`)."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import polars as pl

from analysis.cache import episodes, with_current_files
from analysis.failures import CLASSIFY_TOPICS, classify
from recordings.format.history import read_history

# The columns shown, in order (failure_class: analysis.failures; "-" for a success).
COLUMNS = ("outcome", "failure_class", "time_to_cross", "braking_time", "waiting_time", "min_ttc",
           "min_pet", "duration", "collision_with", "seed", "policy", "scenario")


class BrowseError(Exception):
    """Bad --where or --sort, or nothing left to show; the message says why."""


def failure_classes(frame: pl.DataFrame) -> pl.Series:
    """The failure class of every failed episode of `frame` ("-" for the others)."""
    classes = []
    for outcome, file in zip(frame["outcome"], frame["file"], strict=True):
        if outcome in ("collision", "timeout"):
            failure = classify(read_history(Path(file), topics=CLASSIFY_TOPICS))
            classes.append(failure.failure_class if failure else "-")
        else:
            classes.append("-")
    return pl.Series("failure_class", classes, pl.String)


def episode_table(run: Path) -> pl.DataFrame:
    """One row per finished episode of the run: COLUMNS, plus `file`."""
    frame = with_current_files(episodes([run]), run)
    frame = frame.with_columns(failure_classes(frame))
    return frame.select([c for c in ("episode_id", *COLUMNS, "file") if c in frame.columns])


def select(frame: pl.DataFrame, where: str | None, sort: str | None) -> pl.DataFrame:
    """The rows matching `where` (SQL, e.g. "outcome = 'collision'" or "time_to_cross > 10"),
    in `sort` order (a column; "-column" for descending; nulls last)."""
    if where:
        try:
            frame = frame.filter(pl.sql_expr(where))
        except (pl.exceptions.PolarsError, ValueError) as err:
            raise BrowseError(f"--where {where!r}: {_first_line(err)}") from None
    if sort:
        column, descending = sort.removeprefix("-"), sort.startswith("-")
        if column not in frame.columns:
            raise BrowseError(f"--sort {sort}: no such column; choose from {', '.join(frame.columns)}")
        frame = frame.sort(column, descending=descending, nulls_last=True, maintain_order=True)
    return frame


def _first_line(err: Exception) -> str:
    return str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__


def dataset_names(runs: Sequence[Path]) -> list[str]:
    """One catalog entry name per run: its directory's name, made unique and entry-safe (no dot: the
    viewer's source list would split a sweep point's name, `ttc.threshold=4.5`, into a tree)."""
    names: list[str] = []
    for run in runs:
        base = re.sub(r"[^A-Za-z0-9_:\- ]", "_", Path(run).resolve().name) or "run"
        name, k = base, 2
        while name in names:
            name, k = f"{base}-{k}", k + 1
        names.append(name)
    return names


UNITS = {"time_to_cross": "s", "braking_time": "s", "waiting_time": "s", "min_ttc": "s", "min_pet": "s",
         "duration": "s"}


def label(column: str) -> str:
    """A column's header in the viewer's table: words and unit."""
    words = column.replace("_", " ")
    return f"{words} ({UNITS[column]})" if column in UNITS else words


TEXT = ("outcome", "failure_class", "collision_with", "policy", "scenario")


def metrics_of(row: dict[str, Any]) -> dict[str, Any]:
    """A row as the catalog's metrics properties: the shown columns, times to 0.01 s, a text column
    without a value as "-" (not NaN)."""
    out = {k: round(row[k], 2) if isinstance(row[k], float) else row[k] for k in COLUMNS if k in row}
    return {k: "-" if v is None and k in TEXT else v for k, v in out.items()}
