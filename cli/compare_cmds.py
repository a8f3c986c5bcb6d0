"""`intersect compare` (two runs paired by episode seed) and `intersect browse` (a run in the viewer)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from cli.errors import check_output_file, fail, guarded


def compare(
    run_a: Annotated[Path, typer.Argument(help="Run directory A")],
    run_b: Annotated[Path, typer.Argument(help="Run directory B (differences are B - A)")],
    format: Annotated[str, typer.Option("--format", help="table, json (one JSON object on one line) or "
                                                          "markdown")] = "table",
) -> None:
    """Two runs on the same traffic: episodes paired by seed, paired differences with 95% intervals,
    exact McNemar tests on collision and success, and the episodes whose outcome differs."""
    from analysis.compare import CompareError, compare_runs, render_markdown, render_table
    from analysis.tables import terminal_width

    if format not in ("table", "json", "markdown"):
        fail(f"--format {format}: use table, json or markdown")
    try:
        result = compare_runs(run_a, run_b)
    except CompareError as err:
        fail(str(err))
        return
    if format == "json":
        print(json.dumps(result.to_dict()))
    elif format == "markdown":
        sys.stdout.write(render_markdown(result))
    else:
        sys.stdout.write(render_table(result, terminal_width()))


def browse(
    dirs: Annotated[list[Path], typer.Argument(help="Run directories (one dataset each)")],
    where: Annotated[str | None, typer.Option(help="Only the episodes matching this SQL condition, e.g. "
                                                   "\"outcome = 'collision'\" or \"time_to_cross > 10\"")] = None,
    sort: Annotated[str | None, typer.Option(help="Order the episodes by this column (-column: descending)")] = None,
    screenshot: Annotated[Path | None, typer.Option(help="Render the first run's table headless to this PNG")] = None,
    preview: Annotated[bool, typer.Option("--preview/--no-preview", help="A thumbnail of the junction in each row "
                                          "(rows grow to its height; without: one line per episode)")] = False,
) -> None:
    """A run's episodes in the Rerun viewer, through Rerun's catalog server on 127.0.0.1: a table of
    every episode's metrics and failure class, each row a link to the episode."""
    from analysis.browse import COLUMNS, BrowseError, dataset_names, episode_table, label, metrics_of, select
    from recordings.rerun.catalog import RANK, CatalogEpisode, serve, wait_forever
    from recordings.rerun.properties import recording_id
    from recordings.rerun.rrd_reader import damage
    from recordings.rerun.viewer import ViewerError, open_url, rrd_for, screenshot_url

    if screenshot is not None:
        check_output_file("--screenshot", screenshot)
    runs: dict[str, list[CatalogEpisode]] = {}
    skipped = 0
    try:
        for name, run in zip(dataset_names(dirs), dirs, strict=True):
            table = select(episode_table(run), where, sort)
            runs[name] = []
            for rank, row in enumerate(table.iter_rows(named=True)):
                rrd = rrd_for(row["file"])
                if (problem := damage(rrd)) is not None:
                    print(f"warning: {rrd}: {problem}: skipped (re-record the episode, or delete the .rrd to "
                          "view it rebuilt from its .mcap)", file=sys.stderr)
                    skipped += 1
                    continue
                runs[name].append(CatalogEpisode(rrd, recording_id(row["episode_id"], row["seed"]),
                                                 {RANK: rank, **metrics_of(row)}))
    except BrowseError as err:
        fail(str(err))
    runs = {name: episodes for name, episodes in runs.items() if episodes}
    if not runs:
        why = f"every matching episode's .rrd is damaged ({skipped})" if skipped else f"none matches --where {where!r}"
        fail(f"no episode of {', '.join(map(str, dirs))} to show: {why}")
    try:
        with serve(runs, preview, {c: label(c) for c in COLUMNS}) as catalog:
            first = next(iter(catalog.datasets.values()))
            if screenshot is not None:
                png, loaded = screenshot_url(first, previews=preview)
                screenshot.parent.mkdir(parents=True, exist_ok=True)
                screenshot.write_bytes(png)
                shown = sum(len(e) for e in runs.values())
                previews = f"{loaded} episode previews loaded" if preview else "no previews"
                print(f"{screenshot}: {len(png)} bytes, {shown} episodes in {len(runs)} dataset(s), {previews}")
                return
            for name, url in catalog.datasets.items():
                print(f"{name}: {len(runs[name])} episodes at {url}")
            open_url(first)
            print("serving on 127.0.0.1 until Ctrl-C", flush=True)
            wait_forever()
    except ViewerError as err:
        fail(str(err))


def register(app: typer.Typer) -> None:
    app.command()(guarded(compare))
    app.command()(guarded(browse))
