"""The runner: what runs episodes into run directories, apart from the format they are written in.

`recordings/format/` keeps the format (schema, writers, readers, the run directory's layout and manifest,
its lock); this package holds the machinery that drives episodes, as nuPlan keeps its simulation
runner in `simulation/runner/`:

- `task`: one planned episode as plain data (`EpisodeTask`) and how a worker process runs it;
- `schedule`: the one scheduler, over a `Backend` (tasks in flight, refilled as they finish);
- `local`: the in-process and process-pool backends, and `run_batch` (`intersect run`);
- `ray_backend`: the Ray backend (long-lived actors; files travel back as bytes);
- `experiment`: experiment files (TOML) parsed and validated into points;
- `sweep`: sweep directories (one run directory per point) and the choice of backend;
- `rundir`: opening a run directory to run or resume it, with the one resume check;
- `rerun`: running a recorded episode again (`intersect reproduce`);
- `reproduce`: the re-run compared with its recording, step by step (the first divergence);
- `bench`: the episode driver of `intersect bench recording`;
- `stream`: episodes driven from outside (the Gymnasium env's) written as a run directory.

Why a sub-package of `recordings` and not a top-level package: the design card fixes the top level
(pyproject.toml, intersect, cli, recordings, analysis, tests), and the runner's product is the run
directory whose format `recordings` defines: it depends on the format (downwards), the format never
on it. Nothing is imported here, so importing one module of the runner loads only what it needs.
"""
