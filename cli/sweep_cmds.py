"""`intersect sweep` (an experiment file -> one run directory per point) and `intersect report`."""

from __future__ import annotations

import dataclasses
import sys
import time
from collections import Counter
from contextlib import ExitStack
from pathlib import Path
from typing import Annotated, Any

import typer

from cli.errors import INTERRUPTED_EXIT, fail, guarded, say
from intersect import interrupts

OUTCOMES = ("success", "collision", "timeout")


@dataclasses.dataclass
class PointTally:
    """What this session saw of one point's episodes, for its summary line."""

    name: str
    todo: int
    before: int  # episodes already finished by an earlier (resumed) session
    outcomes: Counter[str] = dataclasses.field(default_factory=Counter)
    cross: list[float] = dataclasses.field(default_factory=list)

    @property
    def seen(self) -> int:
        return sum(self.outcomes.values())

    def line(self) -> str:
        n = self.seen - self.outcomes["error"]
        rates = ", ".join(f"{o} {100 * self.outcomes[o] / n:.1f}%" for o in OUTCOMES) if n else "no episodes"
        cross = f", time to cross {sum(self.cross) / len(self.cross):.2f} s" if self.cross else ""
        errors = f", {self.outcomes['error']} errors (rerun with --resume)" if self.outcomes["error"] else ""
        before = f" (+{self.before} from before)" if self.before else ""
        return f"point {self.name}: {n} episodes{before}: {rates}{cross}{errors}"


def _resume_command(experiment: Path, out: Path, episodes: int | None, points: str | None) -> str:
    extra = (f" --episodes {episodes}" if episodes is not None else "") + (f" --points '{points}'" if points else "")
    return f"intersect sweep {experiment} --out {out} --resume{extra}"


@guarded
def sweep(
    experiment: Annotated[Path, typer.Argument(help="Experiment file (TOML), see docs/experiments.md")],
    out: Annotated[Path | None, typer.Option(help="Sweep directory (default: runs/<experiment name>)")] = None,
    backend: Annotated[str, typer.Option(help="local (process pool) or ray")] = "local",
    address: Annotated[str | None, typer.Option(help="Ray cluster address (default: start a local one)")] = None,
    resume: Annotated[bool, typer.Option(help="Finish the missing episodes of an existing sweep")] = False,
    episodes: Annotated[int | None, typer.Option(help="Episodes per point, instead of the file's")] = None,
    workers: Annotated[int | None, typer.Option(help="Parallel workers (default: all cores / the cluster's CPUs)")
                       ] = None,
    rrd: Annotated[bool | None, typer.Option("--rrd/--no-rrd", help="Also keep a Rerun .rrd per episode "
                                             "(default: the file's rrd, else no)")] = None,
    points: Annotated[str | None, typer.Option(help="Only the points whose names match these comma-separated "
                                               "shell patterns (seeds unchanged)")] = None,
    dry_run: Annotated[bool, typer.Option(help="List the points, their settings and seeds; run nothing")] = False,
    quiet: Annotated[bool, typer.Option(help="No progress bar")] = False,
    allow_remote: Annotated[bool, typer.Option(help="With --backend ray and no --address: let the local Ray "
                                               "cluster listen on every interface, not only 127.0.0.1 "
                                               "(unauthenticated: only on a trusted network)")] = False,
) -> None:
    """Run an experiment: every point of its grid becomes a run directory DIR/<point>/. One process
    at a time writes a sweep directory and each of its points."""
    from recordings.format.lock import exclusive, missing_parents
    from recordings.runner import sweep as sw
    from recordings.runner.experiment import load_experiment
    from recordings.runner.ray_backend import import_ray

    if backend not in ("local", "ray"):
        fail(f"--backend {backend}: use local or ray")
    if workers is not None and workers < 1:
        fail(f"--workers {workers}: give at least 1")
    if address and backend != "ray":
        fail("--address is for --backend ray")
    if allow_remote and (backend != "ray" or address):
        fail("--allow-remote is for --backend ray without --address (the local Ray cluster it starts)")
    exp = load_experiment(experiment, episodes)
    if rrd is not None:
        exp = dataclasses.replace(exp, rrd=rrd)
    chosen = exp.select([p.strip() for p in points.split(",") if p.strip()] if points else [])
    root = out or Path("runs") / exp.name
    if dry_run:
        for p in chosen:
            print(f"{p.index:3d} {p.name}  seed {p.seed}  {exp.episodes} episodes  {p.settings}")
        return
    if backend == "ray":
        import_ray()  # before anything is written: Ray missing is one line, exit 2
    missing_parents(root)
    if resume and not (root / sw.SWEEP_FILE).exists():
        fail(f"--resume: {root} holds no sweep to finish (no {sw.SWEEP_FILE}): run without --resume")
    sw.check_sweep_dir(exp, root, chosen, resume)  # refusals first: they write nothing, not even a lock
    with exclusive(root), ExitStack() as point_locks:
        todo = sw.prepare(exp, root, chosen, resume, point_locks)
        _sweep(sw, exp, root, chosen, todo, SweepArgs(experiment, backend, workers, address, episodes, points, quiet,
                                                       allow_remote))


@dataclasses.dataclass(frozen=True)
class SweepArgs:
    experiment: Path
    backend: str
    workers: int | None
    address: str | None
    episodes: int | None
    points: str | None
    quiet: bool
    allow_remote: bool


def _sweep(sw: Any, exp: Any, root: Path, chosen: list[Any], todo: dict[int, list[Any]], args: SweepArgs) -> None:
    experiment, backend, workers, address = args.experiment, args.backend, args.workers, args.address
    episodes, points, quiet = args.episodes, args.points, args.quiet
    from analysis.cache import SIDE_ROWS

    tasks = sw.tasks_for(exp, root, todo, SIDE_ROWS)
    tallies = {p.index: PointTally(p.name, len(todo[p.index]), exp.episodes - len(todo[p.index])) for p in chosen}
    print(f"{exp.name}: {len(chosen)} points x {exp.episodes} episodes -> {root} ({len(tasks)} to run, "
          f"backend {backend}, workers {workers or ('all' if backend == 'local' else 'cluster CPUs')})",
          file=sys.stderr)
    for tally in tallies.values():
        if tally.todo == 0:
            print(f"point {tally.name}: already complete ({tally.before} episodes)", file=sys.stderr)
    started = time.perf_counter()
    try:
        _run(sw.run_backend(backend, tasks, workers, address, args.allow_remote), tallies, len(tasks), quiet)
    except KeyboardInterrupt:
        for p in chosen:
            sw.RunDirectory(sw.point_dir(root, p)).remove_partials()
        done = sum(t.seen - t.outcomes["error"] for t in tallies.values())
        say(f"interrupted: {done} of {len(tasks)} episodes finished; finish with: "
            f"{_resume_command(experiment, root, episodes, points)}")
        raise typer.Exit(code=INTERRUPTED_EXIT) from None
    elapsed = time.perf_counter() - started
    _summary(tallies, tasks, elapsed, root, exp, experiment, episodes, points)


def _run(outcomes: Any, tallies: dict[int, PointTally], total: int, quiet: bool) -> None:
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    counts: Counter[str] = Counter()
    with Progress(TextColumn("[bold]sweep"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[status]}"),
                  TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(), disable=quiet,
                  console=None) as progress:
        bar = progress.add_task("sweep", total=total, status="")
        try:
            for task, outcome in outcomes:
                tally = tallies[task.key]
                if isinstance(outcome, BaseException) and interrupts.cut_short(outcome):
                    raise KeyboardInterrupt  # an episode in this process, cut short by the signal
                if isinstance(outcome, BaseException):
                    tally.outcomes["error"] += 1
                    counts["error"] += 1
                    text = str(outcome).strip()
                    say(f"{task.root}/{task.planned['file']}: "
                        f"{text.splitlines()[-1] if text else type(outcome).__name__}")
                else:
                    tally.outcomes[outcome["outcome"]] += 1
                    counts[outcome["outcome"]] += 1
                    if outcome["outcome"] == "success":
                        tally.cross.append(outcome["t_end"])
                progress.update(bar, advance=1, status=f"collisions {counts['collision']} timeouts {counts['timeout']}"
                                + (f" errors {counts['error']}" if counts["error"] else ""))
                if tally.seen == tally.todo:
                    progress.console.print(tally.line(), soft_wrap=True)
        finally:
            outcomes.close()


def _summary(tallies: dict[int, PointTally], tasks: list[Any], elapsed: float, root: Path, exp: Any,
             experiment: Path, episodes: int | None, points: str | None) -> None:
    errors = sum(t.outcomes["error"] for t in tallies.values())
    ran = sum(t.seen for t in tallies.values()) - errors
    policies = Counter(t.config["policy"] for t in tasks)
    if ran and elapsed > 0:
        per_policy = ", ".join(f"{n} {p}" for p, n in sorted(policies.items()))
        print(f"{ran} episodes ({per_policy}) in {elapsed:.1f} s: {60 * ran / elapsed:.1f} episodes/min",
              file=sys.stderr)
    keys = sorted({k for p in exp.points for k in p.settings} | {"policy", "scenario"})
    print(f"metrics: intersect metrics {root}/* --by {','.join(keys)}", file=sys.stderr)
    if errors:
        say(f"{errors} episodes raised (see above); rerun them with: "
            f"{_resume_command(experiment, root, episodes, points)}")
        raise typer.Exit(code=1)


@guarded
def report(
    dirs: Annotated[list[Path], typer.Argument(help="Run directories, or sweep directories (all their points)")],
    out: Annotated[Path, typer.Option(help="The Markdown report to write (required: nothing is written "
                                           "into docs/ unless asked)")],
    figures: Annotated[Path | None, typer.Option(help="Directory for its figures (default: results/ beside "
                                                 "the report)")] = None,
    discussion: Annotated[Path | None, typer.Option(help="Markdown file: the author's discussion of the "
                                                    "differences, included as its own section")] = None,
) -> None:
    """The paper's Tables IV and V and Figs. 4-6 from recordings, beside the paper's numbers."""
    from analysis.report import relative, write_report
    from recordings.runner.sweep import expand_run_dirs

    if out.exists() and out.is_dir():
        fail(f"--out {out} is a directory: give a .md file path")
    runs = expand_run_dirs(dirs)
    if not runs:
        fail(f"no run directories in {', '.join(map(str, dirs))}")
    fig_dir = figures or out.parent / "results"
    if discussion is not None and not discussion.is_file():
        fail(f"--discussion {discussion}: no such file")
    command = "intersect report " + " ".join(map(relative, dirs)) + f" --out {relative(out)}"
    if discussion is not None:
        command += f" --discussion {relative(discussion)}"
    text = discussion.read_text() if discussion is not None else None
    written, skipped = write_report(runs, out, fig_dir, command=command, discussion=text)
    for path in written:
        print(relative(path))
    for name, why in skipped:
        print(f"note: {name} {why}", file=sys.stderr)


def register(app: typer.Typer) -> None:
    app.command()(sweep)
    app.command()(report)
