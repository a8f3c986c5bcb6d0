"""The held-out cases that carry a driver model's NEES: the cases of one run directory ranked by
NEES at the horizon, with the share of the run's NEES each carries, the miss, the sampled spread,
the kind of case, the car's speed and the ego's motion (analysis.drivers; docs/pomcpow.md).

Usage: python scripts/nees_tail.py MODEL.json DIR [--limit N] [--top K]   (N episodes of DIR)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from analysis.drivers import case_scores, load_cases
from intersect.config import DriverModel


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("model", type=Path)
    parser.add_argument("dir", type=Path)
    parser.add_argument("--limit", type=int, default=100)
    parser.add_argument("--top", type=int, default=12)
    args = parser.parse_args()
    drivers = DriverModel(**json.loads(args.model.read_text())["drivers"])  # the whole fitted model
    cases = load_cases(sorted((args.dir / "episodes").glob("*.mcap"))[:args.limit])
    scores = case_scores(cases, drivers, seed=1)
    nees = scores["nees"]
    print(f"{len(cases)} cases: NEES mean {nees.mean():.3f}, median {np.median(nees):.3f}")
    share = 0.0
    for n in np.argsort(-nees)[:args.top]:
        case = cases[n]
        share += nees[n] / nees.sum()
        print(f"{case.episode} NEES {nees[n]:8.1f} (cumulative share {share:.2f}) miss {scores['miss'][n]:+6.2f} m, "
              f"spread {scores['spread'][n]:.2f} m, {case.kind:9s} car at {case.means[case.index, 1]:5.2f} m/s; "
              f"ego front {case.ego_s[0]:.1f} -> {case.ego_s[-1]:.1f} m from {case.ego_v[0]:.2f} m/s")

if __name__ == "__main__":
    main()
