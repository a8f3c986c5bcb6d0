"""`intersect compare` (two runs paired by episode seed) and `intersect browse` (a run in the viewer)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from cli.errors import fail, guarded


def compare(
    run_a: Annotated[Path, typer.Argument(help="Run directory A")],
    run_b: Annotated[Path, typer.Argument(help="Run directory B (differences are B - A)")],
    format: Annotated[str, typer.Option("--format", help="table, json or markdown")] = "table",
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


def register(app: typer.Typer) -> None:
    app.command()(guarded(compare))
