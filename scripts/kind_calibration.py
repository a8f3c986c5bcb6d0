"""The kind posterior's calibration on recorded runs: of the drivers the belief gave Pr(blind) = p,
what share were blind (docs/drivers.md).

    .venv/bin/python scripts/kind_calibration.py RUN_DIR... [--bins 10]

Every (decision, track) of every episode is one forecast, its outcome the car's true kind in /truth;
a table per bin of Pr(blind): forecasts, their mean p, the share truly blind; then the same over
the tracks' last forecasts only (one per driver), and the Brier score of both.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from analysis.tables import recording_paths
from intersect.config import KINDS
from recordings.format.history import read_history

BLIND = KINDS.index("blind")


def forecasts(paths: list[Path]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(p, blind) over every decision and track, and over each track's last decision."""
    every_p, every_y, last_p, last_y = [], [], [], []
    for path in paths:
        history = read_history(path, topics=("/truth", "/belief"))
        truth = {c.id: c.kind for w in history.truth_by_step.values() for c in w.cars}
        last: dict[str, float] = {}
        for _, belief in sorted(history.beliefs.items()):
            for track in belief.tracks:
                if track.kinds is None or truth.get(track.id) is None:
                    continue
                every_p.append(float(track.kinds[BLIND]))
                every_y.append(truth[track.id] == "blind")
                last[track.id] = float(track.kinds[BLIND])
        for car, p in last.items():
            last_p.append(p)
            last_y.append(truth[car] == "blind")
    return np.array(every_p), np.array(every_y, float), np.array(last_p), np.array(last_y, float)


def table(p: np.ndarray, y: np.ndarray, bins: int, title: str) -> str:
    edges = np.linspace(0.0, 1.0, bins + 1)
    index = np.clip(np.digitize(p, edges) - 1, 0, bins - 1)
    rows = [f"{title}: {len(p)} forecasts, Brier {np.mean((p - y) ** 2):.3f}",
            "| Pr(blind) | forecasts | mean p | share blind |", "|---|---|---|---|"]
    for b in range(bins):
        inside = index == b
        if inside.any():
            rows.append(f"| {edges[b]:.1f}-{edges[b + 1]:.1f} | {int(inside.sum())} | {p[inside].mean():.3f} | "
                        f"{y[inside].mean():.3f} |")
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--bins", type=int, default=10)
    args = parser.parse_args()
    every_p, every_y, last_p, last_y = forecasts(recording_paths(args.runs))
    if not len(every_p):
        raise SystemExit("error: no kind posterior in these runs: record them in a world with a mix (world.kinds)")
    print(table(every_p, every_y, args.bins, "every decision"))
    print()
    print(table(last_p, last_y, args.bins, "each driver's last decision"))


if __name__ == "__main__":
    main()
