"""Opening a run directory to run episodes into it: a new run, or the missing episodes of the same run
(`--resume`). `same_plan` is the one resume check, for `intersect run` and every point of a sweep."""

from __future__ import annotations

from intersect.config import EpisodeConfig, to_dict
from recordings.format.lock import in_use
from recordings.format.run import PlannedEpisode, RunDirectory, RunError


def same_plan(run: RunDirectory, config: EpisodeConfig, seed: int, episodes: int) -> bool:
    """Whether the run there was planned with this config, run seed and number of episodes: only then
    may it be resumed (its episodes' seeds follow from these alone)."""
    manifest = run.manifest()
    return (manifest["config"] == to_dict(config) and manifest["run_seed"] == seed
            and len(manifest["episodes"]) == episodes)


def check_run_dir(run_dir: RunDirectory, cfg: EpisodeConfig, seed: int, episodes: int, resume: bool,
                  locked: bool = False) -> bool:
    """Whether the directory holds a run to resume (False: a new run goes there); refuses a run in
    another writer's hands (unless `locked`: this process holds it), a run over a run, a --resume of
    nothing, a --resume with other settings, and a directory holding another run's recordings without
    its manifest. Reads only."""
    if not locked:
        in_use(run_dir.root)
    if not run_dir.exists():
        run_dir.check_no_orphans()
        if resume:
            raise RunError(f"--resume: {run_dir.root} holds no run to finish (no manifest.json): run without --resume")
        return False
    if not resume:
        raise RunError(f"{run_dir.root} already holds a run: pass --resume to finish it, or choose another --out")
    if not same_plan(run_dir, cfg, seed, episodes):
        raise RunError(f"{run_dir.root} was run with other settings: --resume needs the same command")
    return True


def open_run(run: RunDirectory, config: EpisodeConfig, seed: int, episodes: int,
             rrd: bool) -> tuple[list[PlannedEpisode], bool]:
    """The episodes to run and whether they record a .rrd. A run already there (checked to be this one:
    `same_plan`) loses its `.part` files and gives its missing episodes, recorded as it was begun;
    otherwise a new run is planned."""
    if run.exists():
        run.remove_partials()
        return run.missing(), run.rrd
    return run.create(config, seed, episodes, rrd=rrd), rrd
