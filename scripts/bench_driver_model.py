"""pomcpow's decision time with a fitted driver model's config keys (`--config MODEL.json`: the
planner keeps the world's IDM and the default structure) against the shipped defaults, alternated in
one run on bench planner's six-track belief (a ratio, not an absolute figure: the machine is shared).

Usage: python scripts/bench_driver_model.py MODEL.json [--repeats N]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from intersect.config import EpisodeConfig, load_toml, with_overrides
from intersect.planner.synthetic import six_track_belief, turn_path
from intersect.policies.pomcpow import root_of


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("model", type=Path)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    configs = {"defaults": EpisodeConfig(policy="pomcpow")}
    configs["fitted"] = with_overrides(configs["defaults"], load_toml(args.model))
    report = {}
    for scenario in ("right", "left"):
        path = turn_path(scenario)
        belief = six_track_belief(path, configs["defaults"])
        times: dict[str, list[float]] = {name: [] for name in configs}
        for config in configs.values():
            root_of(belief, path, config, 0)  # compiled and warm
        for seed in range(args.repeats):
            for name, config in configs.items():
                start = time.perf_counter()
                root_of(belief, path, config, seed)
                times[name].append((time.perf_counter() - start) * 1e3)
        medians = {name: float(np.median(t)) for name, t in times.items()}
        report[scenario] = {**{f"{n}_median_ms": round(m, 1) for n, m in medians.items()},
                            "ratio": round(medians["fitted"] / medians["defaults"], 3)}
    print(json.dumps(report))


if __name__ == "__main__":
    main()
