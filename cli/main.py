"""The `intersect` command: run episodes, aggregate recordings, inspect and benchmark.

The package's first lines (cli/__init__.py) guard the program: Ctrl-C or SIGTERM while these modules
load is one line and exit 130 (cli/startup.py)."""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path
from typing import Annotated, Any

import typer

warnings.filterwarnings("ignore", message=".*pyarrow.*")

from cli.errors import INTERRUPTED_EXIT, OneLineGroup, fail, guarded  # noqa: E402
from intersect import interrupts  # noqa: E402
from intersect.config import (  # noqa: E402
    POLICIES,
    SCENARIOS,
    EpisodeConfig,
    load_toml,
    parse_overrides,
    to_dict,
    with_overrides,
)
from intersect.schema import keys  # noqa: E402
from recordings.format.run import RunDirectory  # noqa: E402
from recordings.runner.rundir import check_run_dir, open_run  # noqa: E402

MAX_WORKERS = 256

app = typer.Typer(cls=OneLineGroup, add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Belief-state planning at an unsignalized T-junction: run, record, analyse.")


def build_config(scenario: str | None, policy: str | None, density: float | None, config_file: Path | None,
                 sets: list[str]) -> EpisodeConfig:
    """Defaults, then the --config file, then --scenario/--policy/--density when given, then --set."""
    overrides: dict[str, Any] = {}
    if config_file is not None:
        overrides.update(load_toml(config_file))
    for key, value in (("scenario", scenario), ("policy", policy), ("world.density", density)):
        if value is not None:
            overrides[key] = value
    overrides.update(parse_overrides(sets))
    from intersect.policies.registry import settle

    return settle(with_overrides(EpisodeConfig(), overrides))


def check_run_options(episodes: int, workers: int, seed: int) -> None:
    from recordings.format.run import MAX_EPISODES, MAX_SEED

    if not 1 <= episodes <= MAX_EPISODES:
        fail(f"--episodes {episodes}: give 1 to {MAX_EPISODES:,}")
    if not 1 <= workers <= MAX_WORKERS:
        fail(f"--workers {workers}: give 1 to {MAX_WORKERS}")
    if not 0 <= seed <= MAX_SEED:
        fail(f"--seed {seed}: give an integer from 0 to {MAX_SEED} (2^63 - 1)")


@app.command()
@guarded
def run(
    scenario: Annotated[str | None, typer.Option(help=f"One of: {', '.join(SCENARIOS)} (default: the --config "
                                                 "file's, else right)")] = None,
    policy: Annotated[str | None, typer.Option(help=f"One of: {', '.join(POLICIES)}; an installed policy's name "
                                               "(`intersect policies`); or package.module:Name (docs/policies.md). "
                                               "Default: the --config file's, else ttc")] = None,
    episodes: Annotated[int, typer.Option(help="Number of episodes")] = 10,
    seed: Annotated[int, typer.Option(help="Run seed: determines every episode's seeds")] = 0,
    density: Annotated[float | None, typer.Option(help="Vehicles entering per second, both directions")] = None,
    out: Annotated[Path, typer.Option(help="Run directory to write")] = Path("runs/latest"),
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override a config field: key=value")] = None,
    config: Annotated[Path | None, typer.Option("--config", help="TOML file of config overrides")] = None,
    workers: Annotated[int, typer.Option(help="Parallel worker processes")] = 1,
    resume: Annotated[bool, typer.Option(help="Finish the missing episodes of an existing run")] = False,
    quiet: Annotated[bool, typer.Option(help="No progress bar")] = False,
    rrd: Annotated[bool, typer.Option("--rrd/--no-rrd", help="Also record a Rerun .rrd per episode")] = True,
) -> None:
    """Run episodes, record each to DIR/episodes/, then print the run's metrics table. One process
    at a time writes a run directory (a second is refused, naming the first); Ctrl-C or SIGTERM
    stops the workers and leaves a run that --resume finishes."""
    try:
        _run(scenario, policy, episodes, seed, density, out, set_ or [], config, workers, resume, quiet, rrd)
    except KeyboardInterrupt:  # before the directory was taken, or after it was let go (the metrics)
        _interrupted(RunDirectory(out), episodes, locked=False)


def _run(scenario: str | None, policy: str | None, episodes: int, seed: int, density: float | None, out: Path,
         sets: list[str], config: Path | None, workers: int, resume: bool, quiet: bool, rrd: bool) -> None:
    from recordings.format.lock import exclusive, missing_parents

    cfg = build_config(scenario, policy, density, config, sets)
    if cfg.policy == "agent":
        from intersect.policies.agent import NOT_RUNNABLE

        fail(NOT_RUNNABLE)
    check_run_options(episodes, workers, seed)
    missing_parents(out)
    check_run_dir(RunDirectory(out), cfg, seed, episodes, resume)  # refusals first: no lock file written
    with exclusive(out):
        run_dir = RunDirectory(out)
        resuming = check_run_dir(run_dir, cfg, seed, episodes, resume, locked=True)  # again: no one else writes now
        try:
            planned, rrd = open_run(run_dir, cfg, seed, episodes, rrd)
            _run_with_progress(cfg, out, planned, workers, quiet, rrd)
        except KeyboardInterrupt:
            _interrupted(run_dir, episodes)
        except Exception as err:
            if interrupts.cut_short(err):
                _interrupted(run_dir, episodes)
            if not resuming:
                run_dir.discard_if_unstarted()  # a policy that fails at once: the corrected command must not be refused
            raise
    _print_metrics([out], "table", ["policy", "scenario", "density"])


def _interrupted(run_dir: RunDirectory, episodes: int, locked: bool = True) -> None:
    """Ctrl-C or SIGTERM during a run: its partial files go (while this process holds the directory),
    and the one line says how to finish it."""
    if locked:
        run_dir.remove_partials()
    if not run_dir.exists():
        fail("interrupted before the run began: nothing was written; run the command again", INTERRUPTED_EXIT)
    left = len(run_dir.missing())
    fail(f"interrupted: {episodes - left} of {episodes} episodes are finished; finish with the same "
         "command and --resume", INTERRUPTED_EXIT)


def _run_with_progress(cfg: EpisodeConfig, out: Path, planned: list, workers: int, quiet: bool,
                       rrd: bool = True) -> None:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from analysis.cache import SIDE_ROWS
    from recordings.runner.local import run_batch

    failures = {"collision": 0, "timeout": 0}
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[failures]}"), TimeRemainingColumn(),
                  disable=quiet, transient=False, console=None) as progress:
        task = progress.add_task(f"{cfg.policy}/{cfg.scenario}", total=len(planned), failures="")

        def done(summary: dict[str, Any]) -> None:
            if summary["outcome"] in failures:
                failures[summary["outcome"]] += 1
            progress.update(task, advance=1, failures=f"collisions {failures['collision']} "
                                                      f"timeouts {failures['timeout']}")

        run_batch(cfg, out, planned, workers, on_done=done, rrd=rrd, rows=SIDE_ROWS)


def _print_metrics(dirs: list[Path], fmt: str, by: list[str], columns: str | None = None,
                   wide: bool = False) -> None:
    from analysis.tables import metrics_table, parse_columns, render, split_fields

    chosen = parse_columns(columns) if columns is not None else None
    rows = metrics_table(dirs, by)
    added = split_fields(dirs, by)
    if added:
        print(f"note: the runs differ in {', '.join(added)}: groups are split by {'it' if len(added) == 1 else 'them'} "
              "too, so that no row mixes configurations", file=sys.stderr)
    sys.stdout.write(render(rows, fmt, chosen, wide))


@app.command()
@guarded
def metrics(
    dirs: Annotated[list[Path], typer.Argument(help="Run directories")],
    format: Annotated[str, typer.Option("--format", help="table, csv, json or markdown; json: JSON Lines, one "
                                                          "object per group")] = "table",
    by: Annotated[str, typer.Option(help="Comma-separated config fields to group by, or `run` (the run "
                                         "directory); groups are split further by every config field that "
                                         "differs within them, named on stderr")] = "policy,scenario,density",
    columns: Annotated[str | None, typer.Option(help="Table columns, comma-separated: collision, success, timeout, "
                                                     "time_to_cross, braking, waiting, duration, at_fault, min_ttc, "
                                                     "min_pet, peak_decel, braking_near, traffic_decel "
                                                     "(default: the paper's six)")] = None,
    wide: Annotated[bool, typer.Option(help="Table with 95% intervals (every column unless --columns)")] = False,
) -> None:
    """Aggregate recordings into the paper's metrics, per group, with 95% intervals (csv, json and
    markdown carry every field, markdown only the --columns when given; the table fits the terminal)."""
    if format not in ("table", "csv", "json", "markdown"):
        fail(f"--format {format}: use table, csv, json or markdown")
    _print_metrics(dirs, format, [b.strip() for b in by.split(",") if b.strip()], columns, wide)


@app.command("config")
@guarded
def show_config(
    format: Annotated[str, typer.Option(help="table: key, default, unit, allowed; json: the defaults as "
                                             "recorded")] = "table",
) -> None:
    """Print every key `--set` accepts with its default (the paper's values), unit and allowed
    values (a range, or the choices)."""
    if format not in ("table", "json"):
        fail(f"--format {format}: use table or json")
    if format == "json":
        print(json.dumps(to_dict(EpisodeConfig(), full=True), indent=2))
        return
    rows = [("key", "default", "unit", "allowed")] + [
        (key.name, json.dumps(list(key.value) if isinstance(key.value, tuple) else key.value), key.unit,
         key.allowed()) for key in keys(EpisodeConfig())]
    widths = [max(len(row[i]) for row in rows) for i in range(3)]
    for row in rows:
        print("  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=False)) + "  " + row[3])


@app.command("policies")
@guarded
def show_policies() -> None:
    """List the policies `--policy` takes by name: built in, and installed (entry points of the group
    `intersect.policies`); any other as package.module:Name (docs/policies.md)."""
    from intersect.policies.registry import BUNDLED, ENTRY_POINT_GROUP, installed, shadowed

    for name in POLICIES:
        print(f"{name:<12} built in")
    for name, target in BUNDLED.items():
        print(f"{name:<12} built in ({target}: a Gymnasium agent's decisions, through intersect.env)")
    hidden = shadowed()
    for name, target in sorted(installed().items()):
        if name not in hidden:
            print(f"{name:<12} installed ({target})")
    for name, target in sorted(hidden.items()):
        print(f"warning: the installed policy {name!r} ({target}) is ignored: {name} is a built-in policy's name "
              f"(run it as --policy {target})", file=sys.stderr)
    if not installed():
        print(f"(no installed policy: a package adds one with an entry point in the group {ENTRY_POINT_GROUP})")


from cli import prediction_cmds  # noqa: E402

prediction_cmds.register(app)

from cli import recording_cmds  # noqa: E402

recording_cmds.register(app)

from cli import analysis_cmds  # noqa: E402

analysis_cmds.register(app)

from cli import planner_cmds  # noqa: E402

planner_cmds.register(app)

from cli import sweep_cmds  # noqa: E402

sweep_cmds.register(app)

from cli import compare_cmds  # noqa: E402

compare_cmds.register(app)

from cli import api_cmds  # noqa: E402

api_cmds.register(app)

from cli import plot_cmds  # noqa: E402

plot_cmds.register(app)

if __name__ == "__main__":
    app()
