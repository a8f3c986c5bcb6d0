"""How fast the per-episode metrics come out of recordings, in microseconds per recorded step: cold
from the recordings (every .mcap read and decoded, no cache; the truth decoded the JSON way, orjson
into dicts, then arrays, and the typed way, msgspec straight into the fields the metrics read, what
`EpisodeHistory.tracks` does), cold from the side rows (no cache; each episode's row read from the
file the runner wrote beside its .mcap), and cached (the run's parquet cache). Both decodings must
give the same rows, and the side rows the same frame as the recordings."""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import polars as pl

from analysis.cache import run_episodes, unique_dirs
from analysis.metrics import METRIC_TOPICS, episode_metrics, episode_row
from recordings.format.columns import CarTracks, EgoTrack, decode_truth_tracks, decode_truth_tracks_raw
from recordings.format.history import EpisodeHistory
from recordings.format.mcap_reader import read_episode
from recordings.format.run import RunDirectory


class JsonTruthHistory(EpisodeHistory):
    """An EpisodeHistory whose truth goes through the JSON decoder (the reference path)."""

    @functools.cached_property
    def tracks(self) -> tuple[EgoTrack, CarTracks]:
        return decode_truth_tracks(self._messages("/truth"))


def json_row(path: Path) -> dict[str, Any]:
    history = JsonTruthHistory(read_episode(path, METRIC_TOPICS), METRIC_TOPICS)
    row = episode_metrics(history)
    row.pop("config")
    return row


def typed_row(path: Path) -> dict[str, Any]:
    row = episode_row(path)
    return {k: v for k, v in row.items() if not k.startswith("config.")}


def _timed(fns: Sequence[Callable[[Path], Any]], paths: Sequence[Path],
           repeats: int) -> tuple[list[tuple[float, float]], list]:
    """The best of `repeats` passes over `paths` of each function, as (wall, CPU) seconds (the CPU
    time of this process, all its threads: on a loaded machine the wall time also counts the time
    the process waited for a core), the passes interleaved (one of each in turn, so that a change of
    the machine's load falls on all alike), and the results of each function's last pass."""
    best, results = [(float("inf"), float("inf"))] * len(fns), [[] for _ in fns]
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            wall, cpu = time.perf_counter(), time.process_time()
            results[k] = [fn(p) for p in paths]
            best[k] = (min(best[k][0], time.perf_counter() - wall), min(best[k][1], time.process_time() - cpu))
    return best, results


def json_truth(path: Path) -> object:
    return decode_truth_tracks(read_episode(path, ("/truth",)).records("/truth"))


def typed_truth(path: Path) -> object:
    return decode_truth_tracks_raw(read_episode(path, ("/truth",)).messages.get("/truth", []))


def bench_analysis(dirs: Sequence[Path], repeats: int = 3, breakdown: bool = True) -> dict[str, Any]:
    """Cold and cached microseconds per recorded step (wall and CPU) over the runs' episodes: per row
    from the recordings with the truth as JSON (the reference) and, with `breakdown`, typed, and the
    truth alone both ways; the whole frame from the recordings and from the side rows; and from the
    cache (in this process, one after the other; the best of `repeats` passes, files in the OS cache)."""
    runs = unique_dirs(dirs)
    paths = [p for run in runs for p in RunDirectory(run).completed()]
    if not paths:
        raise ValueError("the run directories hold no finished episodes")
    steps = sum(read_episode(p, ("/episode",)).summary["steps"] for p in paths)
    json_row(paths[0])  # the compiled kernels and lazy imports loaded before any pass is timed
    (json_t, *typed), (json_rows, *typed_rows) = _timed((json_row, typed_row) if breakdown else (json_row,),
                                                        paths, repeats)
    truth = _timed((json_truth, typed_truth), paths, repeats)[0] if breakdown else []
    _frames(runs, side_rows=True)  # the side rows a run made before them lacks, written (as any analysis does)
    (mcap_t, side_t), (mcap_frames, side_frames) = _timed((_mcap_frames, _side_frames), [runs], repeats)
    for run in runs:
        run_episodes(run, workers=1)  # the cache, written
    (cached_t,), _ = _timed((_cached_frames,), [runs], repeats)
    timings = {"cold_json": json_t, "cold_typed": typed[0] if typed else None,
               "truth_read_json": truth[0] if truth else None, "truth_read_typed": truth[1] if truth else None,
               "cold_frame_mcap": mcap_t, "cold_frame_side": side_t, "cached": cached_t}
    out: dict[str, Any] = {"episodes": len(paths), "steps": steps, "repeats": repeats}
    for name, timing in timings.items():
        wall, cpu = timing if timing is not None else (None, None)
        out[f"{name}_us_per_step"] = None if wall is None else 1e6 * wall / steps
        out[f"{name}_cpu_us_per_step"] = None if cpu is None else 1e6 * cpu / steps
    return {**out, "speedup": json_t[0] / typed[0][0] if typed else None,
            "side_speedup_over_json": json_t[0] / side_t[0], "side_speedup_over_mcap": mcap_t[0] / side_t[0],
            "same_rows": _comparable(json_rows) == _comparable(typed_rows[0]) if typed else None,
            "same_frame": all(a.schema == b.schema and a.equals(b)
                              for a, b in zip(mcap_frames[0], side_frames[0], strict=True))}


def _frames(runs: Sequence[Path], use_cache: bool = False, side_rows: bool = False) -> list[pl.DataFrame]:
    """Each run's per-episode frame, as `intersect metrics` builds it (in this process)."""
    return [run_episodes(run, workers=1, use_cache=use_cache, side_rows=side_rows) for run in runs]


def _mcap_frames(runs: Sequence[Path]) -> list[pl.DataFrame]:
    return _frames(runs)


def _side_frames(runs: Sequence[Path]) -> list[pl.DataFrame]:
    return _frames(runs, side_rows=True)


def _cached_frames(runs: Sequence[Path]) -> list[pl.DataFrame]:
    return _frames(runs, use_cache=True)


def _comparable(rows: list[dict[str, Any]]) -> list[list[tuple[str, str]]]:
    """Rows as (key, repr) pairs without wall-clock fields: equal exactly when every value is."""
    return [sorted((k, repr(v)) for k, v in row.items()) for row in rows]
