"""`intersect view` (the Rerun viewer, or a headless screenshot) and `intersect bench recording`."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from cli.errors import fail, guarded
from cli.groups import bench_group


def view(
    episode: Annotated[Path, typer.Argument(help="An episode's .rrd (or its .mcap: the .rrd beside it)")],
    at: Annotated[float | None, typer.Option(help="Simulation time to show, seconds")] = None,
    screenshot: Annotated[Path | None, typer.Option(help="Render headless to this PNG instead")] = None,
) -> None:
    """Open an episode in the Rerun viewer at a time, or render it headless to a PNG."""
    from recordings.viewer import ViewerError, open_viewer
    from recordings.viewer import screenshot as take

    try:
        if screenshot is None:
            open_viewer(episode, at)
            return
        shot = take(episode, 0.0 if at is None else at)
    except ViewerError as err:
        fail(str(err))
        return
    screenshot.parent.mkdir(parents=True, exist_ok=True)
    screenshot.write_bytes(shot.png)
    problems = {name: r for name, r in shot.view_reports.items() if r}
    for name, reports in problems.items():
        print(f"warning: view {name!r}: {'; '.join(reports)}", file=sys.stderr)
    print(f"{screenshot}: {len(shot.png)} bytes at t={shot.at:g} s, {len(shot.view_reports)} views, "
          f"{len(problems)} with reports")


def bench_recording(
    policy: Annotated[str, typer.Option(help="Policy of the benchmark episodes")] = "pomcp",
    scenario: Annotated[str, typer.Option(help="right or left")] = "right",
    episodes: Annotated[int, typer.Option(help="Episodes per variant")] = 3,
    seed: Annotated[int, typer.Option(help="Run seed of the episodes")] = 0,
    format: Annotated[str, typer.Option("--format", help="table or json")] = "table",
) -> None:
    """Recording overhead (same episodes with and without recorders) and file sizes."""
    from intersect.config import EpisodeConfig
    from recordings.bench import measure_overhead

    if format not in ("table", "json"):
        fail(f"--format {format}: use table or json")
    if episodes < 1:
        fail(f"--episodes {episodes}: give at least 1")
    config = EpisodeConfig(scenario=scenario, policy=policy).validate()  # type: ignore[arg-type]
    report = measure_overhead(config, episodes, seed)
    if format == "json":
        print(json.dumps(report.to_dict(), indent=1))
        return
    print(f"{report.policy}/{report.scenario}: {report.episodes} episodes, {report.steps} steps")
    for variant, seconds in report.wall_s.items():
        extra = f"  overhead {100 * report.overhead[variant]:+.1f}%" if variant in report.overhead else ""
        print(f"  {variant:9s} {seconds:8.2f} s{extra}")
    print(f"  .mcap {report.mcap_bytes_per_episode / 1024:.0f} KiB/episode "
          f"({report.mcap_bytes_per_step:.0f} B/step); .rrd {report.rrd_bytes_per_episode / 1024:.0f} KiB/episode "
          f"({report.rrd_bytes_per_step:.0f} B/step)")


def register(app: typer.Typer) -> None:
    app.command("view")(guarded(view))
    bench_group(app).command("recording")(guarded(bench_recording))
