"""`intersect figures`, `failures`, `replan` and `reproduce`: analysis of recordings (and re-runs of them)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Annotated

import typer

from cli.errors import fail, guarded


def figures(
    dirs: Annotated[list[Path], typer.Argument(help="Run directories")],
    out: Annotated[Path, typer.Option(help="Directory for the PNGs and their CSVs (required)")],
) -> None:
    """Fig. 4, 5, 6, the beyond-the-paper trade-off and prediction error vs horizon, from whatever the
    runs hold (PNG + CSV each); each figure the runs cannot support is named on stderr with what it
    needs."""
    from analysis.figures import figures_and_skips
    from analysis.report import relative

    if out.exists() and not out.is_dir():
        fail(f"--out {out} is a file: give a directory")
    written, skipped = figures_and_skips(dirs, out)
    for path in written:
        print(relative(path))
    for name, why in skipped:
        print(f"note: {name} {why}", file=sys.stderr)


JSON_LINES = ("json: JSON Lines, one object per line (an empty result prints no line, "
              "exit 0)")


def failures(
    dirs: Annotated[list[Path], typer.Argument(help="Run directories")],
    kind: Annotated[str | None, typer.Option(help="collision or timeout")] = None,
    format: Annotated[str, typer.Option("--format", help=f"table or json; {JSON_LINES}")] = "table",
    explain: Annotated[str | None, typer.Option(help="The episode to explain: RUN/ep-N as listed (a bare ep-N "
                                                     "when one run holds it), or its .mcap file")] = None,
    seconds: Annotated[float, typer.Option(help="With --explain: seconds before the failure")] = 3.0,
) -> None:
    """Every failed episode with its run, time, car, ego state and failure class (docs/metrics.md);
    or --explain one, decision by decision."""
    from analysis import explain as account
    from analysis import failures as forensics
    from analysis.tables import recording_paths

    if kind not in (None, *forensics.KINDS):
        fail(f"--kind {kind}: use collision or timeout")
    if format not in ("table", "json"):
        fail(f"--format {format}: use table or json")
    paths = recording_paths(dirs)
    if explain is not None:
        try:
            print(account.explain(account.find_episode(paths, explain), seconds))
        except ValueError as err:
            fail(str(err))
        return
    found = forensics.failures(paths, kind)
    if format == "json":
        sys.stdout.write("".join(json.dumps(f.to_dict()) + "\n" for f in found))
        return
    width = max([len("run/episode"), *(len(f.key) for f in found)])
    print(f"{'run/episode':<{width}} {'kind':<9} {'t (s)':>6} {'car':<14} {'driver':<10} {'ego s':>6} {'ego v':>6} "
          f"{'class':<20} detail")
    for f in found:
        print(f"{f.key:<{width}} {f.kind:<9} {f.t:6.2f} {f.car or '-':<14} {f.driver_kind or '-':<10} "
              f"{f.ego_s:6.2f} {f.ego_speed:6.2f} {f.failure_class:<20} {f.detail}")
    print(f"{len(found)} failed of {len(paths)} episodes")


def replan(
    episode: Annotated[Path, typer.Argument(help="An episode's .mcap recording")],
    at: Annotated[float, typer.Option(help="Seconds into the episode: the decision in force then")],
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override a config field: key=value")] = None,
    repeats: Annotated[int, typer.Option(help="Re-plans (the first with the recorded seed)")] = 10,
    format: Annotated[str, typer.Option("--format", help="table or json (one JSON object)")] = "table",
) -> None:
    """Re-plan a recorded planner decision (pomcp, pomcpow, or an external policy with its own plan())
    from the recording alone, as often as asked."""
    from dataclasses import asdict

    from analysis.replan import ReplanError, replan_text
    from analysis.replan import replan as run_replan
    from intersect.config import parse_overrides

    if not 1 <= repeats <= 10_000:
        fail(f"--repeats {repeats}: give 1 to 10000")
    if not (math.isfinite(at) and at >= 0):
        fail(f"--at {at}: give a time in seconds, 0 or more")
    if format not in ("table", "json"):
        fail(f"--format {format}: use table or json")
    try:
        result = run_replan(episode, at, parse_overrides(set_ or []), repeats)
    except ReplanError as err:
        fail(str(err))
    if format == "json":
        print(json.dumps(asdict(result)))
    else:
        print(replan_text(result))


def reproduce(
    episode: Annotated[Path, typer.Argument(help="An episode's .mcap recording, or a run directory to audit")],
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override a config field: key=value "
                                                   "(a counterfactual in the same traffic)")] = None,
    sample: Annotated[int, typer.Option(help="For a run directory: episodes to re-run, evenly spaced")] = 10,
    out: Annotated[Path | None, typer.Option(help="Also record the re-run in this directory")] = None,
    rrd: Annotated[bool, typer.Option("--rrd/--no-rrd", help="With --out: a .rrd too")] = True,
    format: Annotated[str, typer.Option("--format", help=f"table or json; {JSON_LINES}")] = "table",
) -> None:
    """Re-run a recorded episode from its recording alone (its config and seeds) and compare, step by
    step. As recorded it must match (exit 1 if not); with --set, the first divergence is where the
    change first mattered. Given a run directory: re-run --sample of its episodes (a determinism
    audit, e.g. on another machine)."""
    from dataclasses import asdict

    from analysis.tables import recording_paths
    from intersect.config import parse_overrides
    from recordings.runner.reproduce import audit_line, reproduction_text, sample_episodes
    from recordings.runner.reproduce import reproduce as run_reproduce

    if format not in ("table", "json"):
        fail(f"--format {format}: use table or json")
    if out is not None and out.exists() and not out.is_dir():
        fail(f"--out {out} is a file: give a directory")
    if sample < 1:
        fail(f"--sample {sample}: give at least 1")
    overrides = parse_overrides(set_ or [])
    audit = episode.is_dir()
    paths = sample_episodes(recording_paths([episode]), sample) if audit else [episode]
    if audit and not paths:
        fail(f"{episode}: no finished episode to re-run")
    results = []
    for path in paths:
        result = run_reproduce(path, overrides, out, rrd)
        results.append(result)
        if format == "json":
            print(json.dumps({**asdict(result), "identical": result.identical}), flush=True)
        else:
            print(audit_line(result) if audit else reproduction_text(result), flush=True)
    differing = [r for r in results if not r.identical]
    if audit and format == "table":
        print(f"{len(results) - len(differing)} of {len(results)} episodes identical to their recordings")
    if not overrides and differing:
        print(f"error: {len(differing)} episode(s) did not reproduce as recorded (see above)", file=sys.stderr)
        raise typer.Exit(code=1)


def register(app: typer.Typer) -> None:
    app.command()(guarded(figures))
    app.command()(guarded(failures))
    app.command()(guarded(replan))
    app.command()(guarded(reproduce))
