"""docs/pomcpow.md's density-sweep table from the sweep's complete points: per turn and density,
pomcpow and TTC's collisions, success, timeouts, time to cross and braking imposed.

    python scripts/density_table.py runs/beyond_pomcpow_density [--episodes 200]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from analysis.aggregate import group_metrics
from analysis.cache import run_episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("sweep", type=Path)
    parser.add_argument("--episodes", type=int, default=200, help="a point with fewer is left out as incomplete")
    args = parser.parse_args()
    print("| turn | density | policy | collisions | success | timeouts | time to cross | braking imposed |")
    print("|---|---|---|---|---|---|---|---|")
    for point in sorted(p for p in args.sweep.iterdir() if p.is_dir()):
        if len(list((point / "episodes").glob("*.mcap"))) < args.episodes:
            continue
        m = group_metrics(run_episodes(point), ["scenario", "density", "policy", "ttc.threshold"])[0]
        name = "pomcpow" if m["policy"] == "pomcpow" else f"TTC {m['ttc.threshold']} s"
        print(f"| {m['scenario']} | {m['density']} | {name} | {100 * m['collision_rate']:.1f}% | "
              f"{100 * m['success_rate']:.1f}% | {100 * m['timeout_rate']:.1f}% | {m['time_to_cross_mean']:.2f} s | "
              f"{m['braking_time_mean']:.2f} s |")


if __name__ == "__main__":
    main()
