"""`intersect episodes`: every episode's metrics and config as one table (analysis.api, docs/api.md)."""

from __future__ import annotations

import io
import sys
from pathlib import Path
from typing import Annotated

import typer

from cli.errors import fail, guarded

FORMATS = ("parquet", "csv", "json")


def write_frame(frame: object, fmt: str, out: Path | None) -> None:
    """The frame in `fmt` to `out` (whole or not at all: a temporary file, then a rename) or stdout."""
    import polars as pl

    from analysis.api import interval_columns

    assert isinstance(frame, pl.DataFrame)
    buf = io.BytesIO()
    if fmt == "parquet":
        frame.write_parquet(buf)
    elif fmt == "csv":
        interval_columns(frame).write_csv(buf)
    else:
        interval_columns(frame).write_ndjson(buf)
    if out is None:
        sys.stdout.buffer.write(buf.getvalue())
        sys.stdout.flush()
        return
    from recordings.format.run import atomic_write

    atomic_write(out, lambda f: f.write(buf.getvalue()))


def episodes(
    dirs: Annotated[list[Path], typer.Argument(help="Run directories")],
    format: Annotated[str, typer.Option("--format", help="parquet, csv or json (JSON Lines, one object per "
                                                          "episode)")] = "csv",
    out: Annotated[Path | None, typer.Option(help="File to write (default: stdout; parquet needs a file)")] = None,
) -> None:
    """One row per episode: run, episode_id, every metric (docs/metrics.md), then every config field as
    config.<key>; a fixed column order (docs/api.md). In csv and json an interval is two columns
    (<name>_lo, <name>_hi) and any other list is JSON text."""
    from analysis.api import episodes as episode_frame

    if format not in FORMATS:
        fail(f"--format {format}: use parquet, csv or json")
    if format == "parquet" and out is None:
        fail("--format parquet writes binary: give --out FILE")
    if out is not None and out.is_dir():
        fail(f"--out {out} is a directory: give a file name")
    if out is not None and not out.parent.is_dir():
        fail(f"--out {out}: its directory {out.parent} does not exist")
    write_frame(episode_frame(dirs), format, out)


def bench_analysis(
    dirs: Annotated[list[Path], typer.Argument(help="Run directories")],
    repeats: Annotated[int, typer.Option(help="Passes per path, interleaved; the best counts")] = 5,
    format: Annotated[str, typer.Option("--format", help="text or json")] = "text",
    breakdown: Annotated[bool, typer.Option(help="Also the typed per-row pass and the truth read alone "
                                                 "(three more passes over the recordings)")] = True,
) -> None:
    """Microseconds per recorded step for the per-episode metrics: cold from the recordings (every
    recording decoded, the truth the JSON way and the typed way), cold from the side rows written
    beside them, and cached (the run's parquet cache), in one run; the two decodings must give the
    same rows and the side rows the same frame (docs/api.md)."""
    import json

    from analysis.speed import bench_analysis as measure

    if format not in ("text", "json"):
        fail(f"--format {format}: use text or json")
    if not 1 <= repeats <= 100:
        fail(f"--repeats {repeats}: give 1 to 100")
    for d in dirs:
        if not d.is_dir():
            fail(f"{d} is not a directory: give run directories written by `intersect run`")
    try:
        result = measure(dirs, repeats, breakdown)
    except ValueError as err:
        fail(str(err))
    if format == "json":
        print(json.dumps(result))
        return
    print(f"{result['episodes']} episodes, {result['steps']} steps, best of {repeats}; us/step, wall and CPU")
    lines = (("cold, truth as JSON", "cold_json"), ("cold, truth typed", "cold_typed"),
             ("  reading /truth alone, JSON", "truth_read_json"), ("  reading /truth alone, typed", "truth_read_typed"),
             ("cold frame, recordings", "cold_frame_mcap"), ("cold frame, side rows", "cold_frame_side"),
             ("cached", "cached"))
    for label, key in lines:
        if result[f"{key}_us_per_step"] is not None:
            print(f"{label:<30} {result[f'{key}_us_per_step']:8.1f} {result[f'{key}_cpu_us_per_step']:8.1f}")
    print(f"side rows: {result['side_speedup_over_json']:.1f}x the JSON way, {result['side_speedup_over_mcap']:.1f}x "
          "the frame from the recordings (wall)")
    if breakdown:
        print(f"typed truth: {result['speedup']:.2f}x JSON (wall)")
        print(f"same rows both ways:  {'yes' if result['same_rows'] else 'NO'}")
    print(f"same frame from side rows and recordings: {'yes' if result['same_frame'] else 'NO'}")
    if result["same_rows"] is False or not result["same_frame"]:
        raise typer.Exit(1)


def foxglove(
    episode: Annotated[Path, typer.Argument(help="An episode's .mcap recording")],
    out: Annotated[Path | None, typer.Option(help="The scene file to write (default: EPISODE-NAME.foxglove.mcap "
                                                  "in the current directory)")] = None,
) -> None:
    """Write the episode's scene for Foxglove's 3D panel to a separate .mcap (foxglove.SceneUpdate and
    FrameTransform channels: road, ego, cars, obstacles, belief ellipses); open it in Foxglove beside
    the recording (docs/recording-format.md). The recording itself is not changed."""
    from recordings.format.foxglove import write_scene
    from recordings.format.history import read_history

    if episode.suffix != ".mcap":
        fail(f"{episode}: give an episode's .mcap recording")
    target = out if out is not None else Path(f"{episode.stem}.foxglove.mcap")
    if target.resolve() == episode.resolve():
        fail(f"--out {target} is the recording itself: give another file")
    if target.is_dir() or not target.parent.is_dir():
        fail(f"--out {target}: give a file in an existing directory")
    try:
        written = write_scene(read_history(episode), target)
    except ImportError as err:
        fail(str(err))
    print(f"{written}: {written.stat().st_size} bytes (open it in Foxglove: its 3D panel shows /scene)")


def register(app: typer.Typer) -> None:
    from cli.groups import bench_group

    app.command("episodes")(guarded(episodes))
    app.command("foxglove")(guarded(foxglove))
    bench_group(app).command("analysis")(guarded(bench_analysis))
