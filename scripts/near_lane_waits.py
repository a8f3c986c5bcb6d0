"""Left turns: the episodes in which the ego stood or crawled inside the near (eastbound) lane.

    python scripts/near_lane_waits.py RUN_DIR... [--first N]

Per run: of its episodes (the first N by name, if given), how many had the ego slower than
CRAWL with its body across the near lane for more than WAIT seconds in all, and how many collided.
That wait is where a driver who does not yield finds the ego (docs/drivers.md, crossing in one).
Also the seconds the ego stood at the stop line while pomcpow's crossing in one held it
(`crossing_clear` false) and while the rule left the choice to the search (true).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from recordings.format.history import read_history

CRAWL = 2.7  # m/s: the fastest of the crawls inside the near lane before a collision, rounded up
WAIT = 0.5  # s: one decision period
NEAR_LANE = (-3.2, 0.0)  # y of the eastbound lane's edges (lane width 3.2 m)


def stood_at_the_line(path: Path) -> tuple[float, float]:
    """Seconds the ego stood at the stop line held by crossing in one, and with the choice the search's."""
    history = read_history(path)
    truth = history.truth_by_step
    held = searched = 0.0
    period = history.config.planner.period  # pomcpow decides every planner period
    for d in history.decisions:
        ego = truth[d.step].ego
        clear = d.decision.info.get("crossing_clear")
        if ego.s <= 0.0 and ego.speed < 0.1 and clear is not None:
            held += period if clear is False else 0.0
            searched += period if clear is True else 0.0
    return held, searched


def near_lane_wait(path: Path) -> tuple[float, str]:
    """Seconds the ego spent slower than CRAWL with its body across the near lane, and the outcome."""
    history = read_history(path)
    waited, before = 0.0, None
    for world in history.truth:
        ego = world.ego
        half = 0.5 * ego.length * math.sin(ego.heading)
        low, high = min(ego.y - half, ego.y + half), max(ego.y - half, ego.y + half)
        across = low < NEAR_LANE[1] and high > NEAR_LANE[0] and ego.s > 0.0
        if before is not None and across and ego.speed < CRAWL:
            waited += world.t - before
        before = world.t
    return waited, history.outcome


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--first", type=int, default=None)
    args = parser.parse_args()
    for run in args.runs:
        episodes = sorted((run / "episodes").glob("*.mcap"))[: args.first]
        found = [near_lane_wait(p) for p in episodes]
        waits = sum(w > WAIT for w, _ in found)
        collisions = sum(outcome == "collision" for _, outcome in found)
        stood = [stood_at_the_line(p) for p in episodes]
        held, searched = sum(h for h, _ in stood), sum(s for _, s in stood)
        print(f"{run}: {len(found)} episodes, {waits} waited inside the near lane, {collisions} collided; "
              f"stood at the line {held:.2f} s held by crossing in one, {searched:.2f} s the search's choice")


if __name__ == "__main__":
    main()
