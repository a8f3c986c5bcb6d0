"""Per-episode metric rows for whole run directories, computed file by file (in parallel processes when
there are many) and kept in a parquet cache beside each run: DIR/.cache/episodes.parquet.

Each cached row carries its file's name, size and mtime; a row is reused only while all three still
match, so the cache rebuilds exactly what changed (new, rewritten or deleted recordings).

A recording the cache does not hold is read from its side row (recordings.format.side: the same row,
written by the runner as the episode finished) when that row's key matches the .mcap now, and is
computed from the .mcap otherwise (its side row then rewritten). Either way the row is the same
dict, so the frame is the same frame.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import polars as pl

from analysis.metrics import METRIC_TOPICS, episode_row
from recordings.format.mcap_reader import EpisodeRecording
from recordings.format.run import RunDirectory, RunError
from recordings.format.side import RowMaker, read_side_row, write_side_row

CACHE_DIR = ".cache"
CACHE_FILE = "episodes.parquet"
CACHE_VERSION = 6  # bump when episode_row's columns or definitions change
PARALLEL_FROM = 64  # fewer files than this are read in-process (no pool start-up)
KEY_COLUMNS = ("_name", "_size", "_mtime_ns", "_version")


def unique_dirs(dirs: Sequence[Path]) -> list[Path]:
    """The directories in order, each once: two arguments naming the same directory (`a a`, `a ./a`,
    a symlink) are one."""
    seen: set[Path] = set()
    out = []
    for d in map(Path, dirs):
        key = d.resolve()
        if key not in seen:
            seen.add(key)
            out.append(d)
    return out


def run_recordings(run: Path) -> list[Path]:
    """The finished episode files of one run directory (RunError when there are none)."""
    if not Path(run).is_dir():
        raise RunError(f"{run} is not a directory: give run directories written by `intersect run`")
    done = RunDirectory(Path(run)).completed()
    if not done:
        raise RunError(f"{run} holds no finished episode recordings")
    return done


def file_key(path: Path) -> tuple[str, int, int]:
    st = path.stat()
    return (path.name, st.st_size, st.st_mtime_ns)


def keyed_row(path: Path, recording: EpisodeRecording | None = None) -> dict[str, Any]:
    """episode_row plus the file key it was computed from (top level: picklable for the pool)."""
    name, size, mtime = file_key(path)
    return {**episode_row(path, recording), "_name": name, "_size": size, "_mtime_ns": mtime,
            "_version": CACHE_VERSION}


SIDE_ROWS = RowMaker(METRIC_TOPICS, keyed_row)  # what `intersect run` and `sweep` write beside each .mcap


def side_row(path: Path, key: tuple[str, int, int]) -> dict[str, Any] | None:
    """The side row of `path` if it is this code's row of the .mcap as it is now (its key), with
    `file` naming the recording where it is now (as keyed_row(path) would); else None."""
    row = read_side_row(path)
    if row is None or row.get("_version") != CACHE_VERSION or (
            row.get("_name"), row.get("_size"), row.get("_mtime_ns")) != key or "file" not in row:
        return None
    row["file"] = str(path)
    return row


def recording_rows(paths: Sequence[Path], keys: dict[str, tuple[str, int, int]], workers: int | None = None,
                   side_rows: bool = True) -> list[dict[str, Any]]:
    """keyed_row of each path, in order: from its side row where that is current, else computed
    from the .mcap (and its side row rewritten)."""
    rows = [side_row(p, keys[p.name]) for p in paths] if side_rows else [None] * len(paths)
    todo = [i for i, row in enumerate(rows) if row is None]
    for i, row in zip(todo, compute_rows([paths[i] for i in todo], workers), strict=True):
        rows[i] = row
        if side_rows:
            write_side_row(paths[i], row)
    return rows  # type: ignore[return-value] - every None was filled


def _worker_init() -> None:
    os.environ.setdefault("POLARS_MAX_THREADS", "1")


def compute_rows(paths: Sequence[Path], workers: int | None = None,
                 row: Callable[[Path], dict[str, Any]] = keyed_row) -> list[dict[str, Any]]:
    """Rows of `paths` in order; in a process pool when there are many (memory: one episode per worker)."""
    workers = workers or min(os.cpu_count() or 1, 8)
    if len(paths) < PARALLEL_FROM or workers <= 1:
        return [row(p) for p in paths]
    os.environ["POLARS_MAX_THREADS"] = "1"  # inherited by spawned workers before they import polars
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init) as pool:
        return list(pool.map(row, paths, chunksize=max(1, len(paths) // (workers * 8))))


def cache_path(run: Path) -> Path:
    return Path(run) / CACHE_DIR / CACHE_FILE


def load_cached(run: Path) -> pl.DataFrame | None:
    try:
        frame = pl.read_parquet(cache_path(run))
    except (OSError, pl.exceptions.PolarsError):
        return None
    return frame if set(KEY_COLUMNS) <= set(frame.columns) else None


def reusable(cached: pl.DataFrame | None, keys: dict[str, tuple[str, int, int]]) -> pl.DataFrame | None:
    """The cached rows whose file is unchanged (same name, size, mtime and cache version)."""
    if cached is None or cached.is_empty():
        return None
    current = pl.DataFrame({"_name": [k[0] for k in keys.values()], "_size": [k[1] for k in keys.values()],
                            "_mtime_ns": [k[2] for k in keys.values()]},
                           schema={"_name": pl.String, "_size": pl.Int64, "_mtime_ns": pl.Int64})
    fresh = cached.filter(pl.col("_version") == CACHE_VERSION)
    return fresh.join(current, on=["_name", "_size", "_mtime_ns"], how="semi")


def save_cache(run: Path, frame: pl.DataFrame) -> None:
    """Atomic write; a read-only run directory (copied from elsewhere) just goes uncached."""
    target = cache_path(run)
    tmp = target.with_name(f".{target.name}.{os.getpid()}")
    try:
        target.parent.mkdir(exist_ok=True)
        frame.write_parquet(tmp)
        os.replace(tmp, target)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)  # a full disk: no half-written cache left behind


def run_episodes(run: Path, workers: int | None = None, use_cache: bool = True,
                 side_rows: bool | None = None) -> pl.DataFrame:
    """Per-episode rows of one run directory, from its cache where the files are unchanged, else from
    their side rows where those are current (`side_rows`, by default as `use_cache`), else from the
    recordings."""
    side_rows = use_cache if side_rows is None else side_rows
    paths = run_recordings(run)
    keys = {p.name: file_key(p) for p in paths}
    kept = reusable(load_cached(run), keys) if use_cache else None
    have = set(kept["_name"].to_list()) if kept is not None else set()
    todo = [p for p in paths if p.name not in have]
    if not todo and kept is not None and kept.height == len(paths):
        return kept.sort("_name")
    new = pl.DataFrame(recording_rows(todo, keys, workers, side_rows), infer_schema_length=None) if todo else None
    parts = [f for f in (kept, new) if f is not None and not f.is_empty()]
    frame = pl.concat(parts, how="diagonal_relaxed").sort("_name")
    if use_cache:
        save_cache(run, frame)
    return frame


def with_current_files(frame: pl.DataFrame, run: Path) -> pl.DataFrame:
    """`frame`'s rows of `run` with `file` where the recording is now: a cached row keeps the path it
    was computed under, stale once the run directory is moved or reached from another directory."""
    current = {p.name: str(p) for p in run_recordings(run)}
    return frame.with_columns(pl.col("_name").replace_strict(current, default=pl.col("file")).alias("file"))


def episodes(dirs: Sequence[Path], workers: int | None = None, use_cache: bool = True) -> pl.DataFrame:
    """Per-episode rows of many run directories (each with its own cache), one frame; a directory
    given twice (or by two paths) counts once."""
    frames = [run_episodes(d, workers, use_cache) for d in unique_dirs(dirs)]
    return pl.concat(frames, how="diagonal_relaxed")
