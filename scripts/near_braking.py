"""Where the braking a policy imposes near the junction happens: each second of `braking_near` (a car
within the sensor's range braking harder than 1 m/s^2) split by the braking car's direction
(eastbound, westbound: the lane it drives) and by where the ego was (at the stop line, on the
junction, past its exit), per run directory.

    python scripts/near_braking.py RUN_DIR... [--limit N]
"""

from __future__ import annotations

import argparse
import math
from collections import Counter
from pathlib import Path

import numpy as np

from analysis.metrics import BRAKING_THRESHOLD, near
from recordings.format.history import read_history


def ego_phase(s: float, s_entry: float, s_exit: float) -> str:
    return "stop line" if s <= s_entry else ("junction" if s < s_exit else "past exit")


def split(path: Path) -> tuple[Counter, float]:
    """(seconds of near braking by (lane, ego phase), episode seconds) of one recording."""
    history = read_history(path)
    ego, cars = history.tracks
    dt, radius = history.config.world.step_length, history.config.sensor.range
    route = history.ego_path
    flagged = (cars.accel < -BRAKING_THRESHOLD) & near(cars, radius)
    by: Counter = Counter()
    ego_s = dict(zip(ego.step.astype(int), ego.s, strict=True))
    for step in np.unique(cars.step[flagged]).astype(int):
        rows = flagged & (cars.step == step)
        lanes = {"eastbound" if math.cos(h) > 0 else "westbound" for h in cars.heading[rows]}
        by[("+".join(sorted(lanes)), ego_phase(ego_s[step], route.s_entry, route.s_exit))] += dt
    return by, float(ego.t[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("dirs", type=Path, nargs="+")
    parser.add_argument("--limit", type=int, default=1000)
    args = parser.parse_args()
    for run in args.dirs:
        files = sorted((run / "episodes").glob("*.mcap"))[:args.limit]
        total: Counter = Counter()
        for f in files:
            total.update(split(f)[0])
        print(f"{run} ({len(files)} episodes): braking near the junction, s per episode")
        for (lane, phase), seconds in sorted(total.items(), key=lambda kv: -kv[1]):
            print(f"  {lane:22s} ego {phase:10s} {seconds / len(files):.3f}")


if __name__ == "__main__":
    main()
