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


def _timed(fns: Sequence[Callable[[Path], Any]], paths: Sequence[Path], repeats: int) -> tuple[list[float], list]:
    """The best of `repeats` passes over `paths` (seconds) of each function, the passes interleaved
    (one of each in turn, so that a change of the machine's load falls on all alike), and the
    results of each function's last pass."""
    best, results = [float("inf")] * len(fns), [[] for _ in fns]
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            start = time.perf_counter()
            results[k] = [fn(p) for p in paths]
            best[k] = min(best[k], time.perf_counter() - start)
    return best, results


def json_truth(path: Path) -> object:
    return decode_truth_tracks(read_episode(path, ("/truth",)).records("/truth"))


def typed_truth(path: Path) -> object:
    return decode_truth_tracks_raw(read_episode(path, ("/truth",)).messages.get("/truth", []))


def bench_analysis(dirs: Sequence[Path], repeats: int = 3) -> dict[str, Any]:
    """Cold and cached microseconds per recorded step, JSON and typed truth, over the runs' episodes
    (in this process, one after the other; the best of `repeats` passes, files in the OS cache)."""
    runs = unique_dirs(dirs)
    paths = [p for run in runs for p in RunDirectory(run).completed()]
    if not paths:
        raise ValueError("the run directories hold no finished episodes")
    steps = sum(read_episode(p, ("/episode",)).summary["steps"] for p in paths)
    (json_s, typed_s), (json_rows, typed_rows) = _timed((json_row, typed_row), paths, repeats)
    (json_truth_s, typed_truth_s), _ = _timed((json_truth, typed_truth), paths, repeats)
    _frames(runs, side_rows=True)  # the side rows a run made before them lacks, written (as any analysis does)
    (mcap_s, side_s), (mcap_frames, side_frames) = _timed((_mcap_frames, _side_frames), [runs], repeats)
    for run in runs:
        run_episodes(run, workers=1)  # the cache, written
    (cached_s,), _ = _timed((_cached_frames,), [runs], repeats)
    return {"episodes": len(paths), "steps": steps, "repeats": repeats,
            "cold_json_us_per_step": 1e6 * json_s / steps, "cold_typed_us_per_step": 1e6 * typed_s / steps,
            "cold_frame_mcap_us_per_step": 1e6 * mcap_s / steps, "cold_frame_side_us_per_step": 1e6 * side_s / steps,
            "cached_us_per_step": 1e6 * cached_s / steps, "speedup": json_s / typed_s,
            "side_speedup_over_json": json_s / side_s, "side_speedup_over_mcap": mcap_s / side_s,
            "truth_read_json_us_per_step": 1e6 * json_truth_s / steps,
            "truth_read_typed_us_per_step": 1e6 * typed_truth_s / steps,
            "same_rows": _comparable(json_rows) == _comparable(typed_rows),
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
