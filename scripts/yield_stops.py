"""Where SUMO's drivers stop when they stop for the ego: how far their nose reaches past the edge of
the junction square (|x| = lane width), per car that stood for the ego in the runs given.

    .venv/bin/python scripts/yield_stops.py runs/left-yielding [more run dirs]

A nose past the edge may stand in the ego's swept path: the left turn's deadlock (docs/forensics.md).
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np

warnings.filterwarnings("ignore", message=".*pyarrow.*")

from analysis.tables import recording_paths  # noqa: E402
from intersect.state import CarState  # noqa: E402
from recordings.format.history import read_history  # noqa: E402


def nose_past_edge(car: CarState, lane_width: float) -> float:
    """Metres the car's front reaches past the junction square's edge on its side (negative: short)."""
    eastbound = abs(car.heading) < 1.0
    nose = car.x + car.length / 2 if eastbound else car.x - car.length / 2
    return nose + lane_width if eastbound else lane_width - nose


def stops(path: Path) -> dict[str, float]:
    """Per car that stood for the ego in this episode, the furthest its nose reached past the edge."""
    history = read_history(path, topics=("/truth", "/interaction", "/episode"))
    lane = history.config.world.lane_width
    truth = {world.step: {c.id: c for c in world.cars} for world in history.truth}
    out: dict[str, float] = {}
    for row in history.interactions():
        for c in row.cars:
            if c.kind == "stopped":
                out[c.id] = max(out.get(c.id, -np.inf), nose_past_edge(truth[row.step][c.id], lane))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dirs", type=Path, nargs="+")
    args = parser.parse_args()
    per_episode = {p.stem: stops(p) for p in recording_paths(args.dirs)}
    reach = np.array([v for cars in per_episode.values() for v in cars.values()])
    if reach.size == 0:
        print(json.dumps({"episodes": len(per_episode), "cars_stopped_for_ego": 0}))
        return
    print(json.dumps({
        "episodes": len(per_episode), "episodes_with_a_stop": sum(bool(c) for c in per_episode.values()),
        "cars_stopped_for_ego": int(reach.size),
        "nose_past_edge_m": {"p5": round(float(np.percentile(reach, 5)), 2),
                             "median": round(float(np.median(reach)), 2),
                             "p95": round(float(np.percentile(reach, 95)), 2), "max": round(float(reach.max()), 2)},
        "share_inside": round(float((reach > 0).mean()), 3),
        "share_over_half_metre": round(float((reach > 0.5).mean()), 3),
    }))


if __name__ == "__main__":
    main()
