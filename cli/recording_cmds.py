"""`intersect view` (the Rerun viewer, or a headless screenshot) and `intersect bench recording`."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Annotated

import typer

from cli.errors import check_output_file, fail, guarded
from cli.groups import bench_group


def view(
    episodes: Annotated[list[Path], typer.Argument(
        help="An episode's .rrd (or its .mcap: the .rrd beside it); a second episode of the same seed (e.g. "
             "another policy's) is drawn as a ghost in the first's scene", metavar="EPISODE [EPISODE_B]")],
    at: Annotated[float | None, typer.Option(help="Simulation time to show, seconds")] = None,
    screenshot: Annotated[Path | None, typer.Option(help="Render headless to this PNG instead")] = None,
    allow_remote: Annotated[bool, typer.Option(help="Let the viewer's server listen on every interface, not "
                                               "only 127.0.0.1 (unauthenticated: only on a trusted network)")
                            ] = False,
) -> None:
    """Open an episode in the Rerun viewer at a time, or render it headless to a PNG; given two
    episodes of the same seed, the second's ego rides along as a ghost on the shared sim_time. The
    viewer's server listens on 127.0.0.1 only, unless --allow-remote."""
    from recordings.rerun.viewer import ALL_INTERFACES, LOOPBACK, ViewerError, open_viewer
    from recordings.rerun.viewer import screenshot as take

    if len(episodes) > 2:
        fail(f"{len(episodes)} episodes given: view takes one, or two of the same seed")
    episode, ghost = episodes[0], (episodes[1] if len(episodes) == 2 else None)
    from intersect.config import EpisodeConfig
    from intersect.schema import ranges

    longest = ranges(EpisodeConfig())["world.timeout"].high  # no episode lasts longer
    if at is not None and not (math.isfinite(at) and 0 <= at <= longest):
        fail(f"--at {at}: give a time in seconds from 0 to {longest:g} (the longest episode)")
    if screenshot is not None:
        check_output_file("--screenshot", screenshot)
    if allow_remote and screenshot is not None:
        fail("--allow-remote is for the windowed viewer; --screenshot never listens beyond 127.0.0.1")
    try:
        if screenshot is None:
            open_viewer(episode, at, ALL_INTERFACES if allow_remote else LOOPBACK, ghost=ghost)
            return
        shot = take(episode, 0.0 if at is None else at, ghost=ghost)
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
    episodes: Annotated[int, typer.Option(help="Episodes per variant (a POMCP episode's time varies by "
                                                 "10-25% between identical runs: use 20 or more)")] = 20,
    repeats: Annotated[int, typer.Option(help="Replays of the writers per episode (median)")] = 3,
    seed: Annotated[int, typer.Option(help="Run seed of the episodes")] = 0,
    format: Annotated[str, typer.Option("--format", help="table or json")] = "table",
) -> None:
    """Recording overhead (same episodes with and without recorders, and the writers replayed) and
    file sizes."""
    from intersect.config import EpisodeConfig
    from recordings.runner.bench import measure_overhead

    if format not in ("table", "json"):
        fail(f"--format {format}: use table or json")
    if not 2 <= episodes <= 10_000:
        fail(f"--episodes {episodes}: give 2 to 10000 (the interval resamples episodes)")
    if not 1 <= repeats <= 1_000:
        fail(f"--repeats {repeats}: give 1 to 1000")
    config = EpisodeConfig(scenario=scenario, policy=policy).validate()  # type: ignore[arg-type]
    report = measure_overhead(config, episodes, seed, repeats)
    if format == "json":
        print(json.dumps(report.to_dict(), indent=1))
        return
    print(f"{report.policy}/{report.scenario}: {report.episodes} episodes, {report.steps} steps, "
          f"bare episode {1e3 * report.bare_episode_s:.0f} ms")
    print(f"  {'variant':9s} {'wall':>8s}  {'in the loop: wall [95%]':>26s}  {'cpu [95%]':>24s}  "
          f"{'replayed writers [95%]':>30s}")
    for variant, seconds in report.wall_s.items():
        if variant not in report.overhead:
            print(f"  {variant:9s} {seconds:7.2f}s")
            continue
        print(f"  {variant:9s} {seconds:7.2f}s  {_pct(report.overhead[variant], report.overhead_ci[variant]):>26s}  "
              f"{_pct(report.cpu_overhead[variant], report.cpu_overhead_ci[variant]):>24s}  "
              f"{report.writer_ms[variant]:6.1f} ms "
              f"{_pct(report.writer_fraction[variant], report.writer_fraction_ci[variant], '')}")
    print(f"  .mcap {report.mcap_bytes_per_episode / 1024:.0f} KiB/episode "
          f"({report.mcap_bytes_per_step:.0f} B/step); .rrd {report.rrd_bytes_per_episode / 1024:.0f} KiB/episode "
          f"({report.rrd_bytes_per_step:.0f} B/step)")
    verdict = "met" if report.meets_target() else "NOT met"
    print(f"  target: .mcap + .rrd under {100 * report.target:.0f}% of the episode's wall time (replayed interval "
          f"below it, in-the-loop interval reaching below it): {verdict}")


def _pct(value: float, interval: list[float], sign: str = "+") -> str:
    return f"{100 * value:{sign}.1f}% [{100 * interval[0]:{sign}.1f}, {100 * interval[1]:{sign}.1f}]"


def register(app: typer.Typer) -> None:
    app.command("view")(guarded(view))
    bench_group(app).command("recording")(guarded(bench_recording))
