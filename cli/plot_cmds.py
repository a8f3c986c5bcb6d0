"""`intersect plot`: a metric against a config field, one point per group of runs (analysis.plot)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from cli.errors import fail, guarded


def plot(
    dirs: Annotated[list[Path], typer.Argument(help="Run directories, or sweep directories (all their points)",
                                               metavar="RUN...")],
    x: Annotated[str, typer.Option("--x", help="A numeric config field (dotted key, as `intersect config` "
                                               "lists them), e.g. world.density, ttc.threshold")],
    y: Annotated[str, typer.Option("--y", help="A metric, as `intersect metrics --columns` names them: collision, "
                                               "success, timeout, time_to_cross, braking, waiting, ... (a wrong "
                                               "name lists them all)")],
    by: Annotated[str | None, typer.Option(help="Comma-separated config fields (or `run`): one line per "
                                                "value")] = None,
    out: Annotated[Path | None, typer.Option(help="The figure to write: .png, .svg or .pdf (default: "
                                                  "Y-vs-X.png in the current directory)")] = None,
) -> None:
    """Plot one metric against one config field: one point per group of episodes sharing x (and the
    --by fields), with the 95% interval `intersect metrics` gives it (Wilson for rates, Student t for
    means) and its N; groups are split further by any other config field that differs within them."""
    from analysis.plot import PlotError, check_out, draw, field, metric, plot_table, save
    from recordings.runner.sweep import expand_run_dirs

    target = out if out is not None else Path(f"{y}-vs-{x}.png")
    fields = [b.strip() for b in (by or "").split(",") if b.strip()]
    try:
        metric(y)
        field(x, "--x", numeric=True)
        for b in fields:
            field(b, "--by", numeric=False)
        check_out(target)
    except PlotError as err:
        fail(str(err))
    runs = expand_run_dirs(dirs)
    if not runs:
        fail(f"no run directories in {', '.join(map(str, dirs))}: give run or sweep directories with finished "
             "episodes")
    try:
        result = plot_table(runs, x, y, fields)
    except PlotError as err:
        fail(str(err))
    if result.table.is_empty():
        fail(f"no episodes in {', '.join(map(str, dirs))}")
    if result.split:
        print(f"note: the runs differ in {', '.join(result.split)}: lines are split by "
              f"{'it' if len(result.split) == 1 else 'them'} too, so that no point mixes configurations",
              file=sys.stderr)
    save(draw(result, x, y), target)
    for row in result.table.iter_rows(named=True):
        where = f"{row['line']}: " if row["line"] else ""
        value = "-" if row["value"] is None else f"{row['value']:.3g}"
        interval = f" [{row['lo']:.3g}, {row['hi']:.3g}]" if row["lo"] is not None and row["hi"] is not None else ""
        print(f"{where}{x}={row['x']:g}  {y} {value}{interval}  N={row['n']}")
    lines = result.table["line"].n_unique()
    print(f"{target}: {target.stat().st_size} bytes, {result.table.height} points on {lines} "
          f"line{'s' if lines != 1 else ''}")


def register(app: typer.Typer) -> None:
    app.command()(guarded(plot))
