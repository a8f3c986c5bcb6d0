"""The kind posterior's calibration on recorded runs: of the drivers the belief gave Pr(blind) = p,
what share were blind (docs/drivers.md). Give runs the kind belief was not tuned on (it was tuned on
run seed 123): the held-out check.

    .venv/bin/python scripts/kind_calibration.py RUN_DIR... [--bins 5] [--markdown]

Every (decision, track) of every episode is one forecast, its outcome the car's true kind in /truth;
a table per bin of Pr(blind): forecasts, their mean p, the share truly blind; then the same over
each driver's last forecast (one per driver, so the share's 95% Wilson interval holds), and the
Brier score of both (analysis.kind_fit.calibration; `intersect fit-model --holdout` prints the same
for its held-out runs).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from analysis.kind_fit import calibration
from analysis.tables import recording_paths
from recordings.format.history import read_history
from recordings.format.run import MANIFEST, RunDirectory, RunError


def markdown(rows: list[dict[str, Any]]) -> str:
    head = list(rows[0])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(row[k]) for k in head) + " |" for row in rows]
    return "\n".join(lines)


def runs_line(paths: list[Path]) -> str:
    """What the runs are: policy, turn, density, blind share, run seed and episodes per run directory."""
    seen: dict[str, list[Any]] = {}
    for path in paths:
        run = str(path.parent.parent)
        if run not in seen:
            c = read_history(path, topics=("/episode",)).config
            seed = RunDirectory(Path(run)).manifest()["run_seed"] if (Path(run) / MANIFEST).is_file() else "-"
            seen[run] = [c.policy, c.scenario, c.world.density, c.world.kinds.blind, seed, 0]
        seen[run][-1] += 1
    return "\n".join(f"{run}: {p}, {s}, density {d}, blind {b}, run seed {seed}, {n} episodes"
                     for run, (p, s, d, b, seed, n) in seen.items())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--bins", type=int, default=5)
    parser.add_argument("--markdown", action="store_true", help="markdown tables (docs/drivers.md)")
    args = parser.parse_args()
    if not 1 <= args.bins <= 100:
        raise SystemExit(f"error: --bins {args.bins}: give 1 to 100")
    try:
        paths = recording_paths(args.runs)
    except RunError as err:
        raise SystemExit(f"error: {err}") from None
    result = calibration(paths, args.bins)
    if result is None:
        raise SystemExit("error: no kind posterior in these runs: record them in a world with a mix (world.kinds)")
    print(runs_line(paths))
    for title, rows, n, score in (("every decision", result["every_decision"], result["forecasts"], result["brier"]),
                                  ("each driver's last decision", result["last_decision"], result["drivers"],
                                   result["drivers_brier"])):
        print(f"\n{title}: {n} forecasts, Brier {score:.3f}")
        print(markdown(rows) if args.markdown else "\n".join(str(row) for row in rows))


if __name__ == "__main__":
    main()
