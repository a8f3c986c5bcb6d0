"""The labelled failures: episodes made to fail by a known cause, and how often `intersect failures`
names that cause (docs/metrics.md, "Failure classes: the labelled set").

Each construction sets one cause and nothing else that fails:
- short_gap_accepted: the always-go policy, dense traffic (it never brakes and never reads the belief).
- driver_did_not_yield: the TTC rule at 3.5 s (gaps a yielding driver can stop in) among drivers blind
  to a car on the junction (world.idm.ignore_junction_foe_prob=1).
- stopped_in_lane: a policy that waits for a 6 s gap, drives in and stops 6 m past the stop line
  (tests.forced_policies:EnterAndStop), among the same blind drivers.
- belief_wrong: a policy that goes once the belief's means give every car a 6 s gap
  (tests.forced_policies:BeliefGo), among the same blind drivers, under a sensor with large noise
  (sigma_p 8 m, sigma_v 10 m/s) that the IMM assumes to be a hundredth of what it is
  (belief.noise_scale=0.01): the belief follows every noisy measurement and states a tiny
  uncertainty. With the noise assumed right (noise_scale 1) few of the same episodes collide, and
  none is belief_wrong (docs/metrics.md).
- stopped_in_lane_timeout (class stopped_in_lane): EnterAndStop among blind drivers in sparse traffic
  (density 0.05, timeout 20 s): the ego stands in the near lane; a blind driver never stands for it
  (it drives into it: a collision, not counted), so every timeout is a stand with no car waiting.
- never_found_gap: the TTC rule at 30 s, which no gap in this traffic meets.
- deadlock: EnterAndStop among drivers who yield (density 0.2, timeout 20 s): the ego stands in the
  junction, and a driver who arrives after it stops short of its path and stands for it, each
  waiting for the other (docs/forensics.md has the mechanism, as POMCP once met it).
Only the failures of the construction's kind count (a go run's timeouts are no short gap).

    .venv/bin/python scripts/failure_labels.py --episodes 30 --out runs/failure-labels
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from collections.abc import Iterable
from pathlib import Path
from typing import Any, NamedTuple

from analysis.failures import classify
from intersect.config import EpisodeConfig, with_overrides
from intersect.episode import run_episode
from intersect.seeds import episode_seed
from recordings.format.history import read_history
from recordings.format.mcap_writer import McapRecorder


class Construction(NamedTuple):
    kind: str  # the failures that count: collision | timeout
    overrides: dict[str, Any]
    failure_class: str | None = None  # the class it makes, when the label is not that class's name

    def expected(self, label: str) -> str:
        return self.failure_class or label


BLIND = {"world.idm.ignore_junction_foe_prob": 1.0}
ENTER_AND_STOP = {"policy": "tests.forced_policies:EnterAndStop", "policy_config.stop_at": 6.0}
CONSTRUCTIONS: dict[str, Construction] = {
    "short_gap_accepted": Construction("collision", {"policy": "go", "world.density": 0.6, "world.timeout": 15.0}),
    "driver_did_not_yield": Construction("collision", {"policy": "ttc", "ttc.threshold": 3.5, "world.density": 0.4,
                                                       "world.timeout": 25.0, **BLIND}),
    "stopped_in_lane": Construction("collision", {**ENTER_AND_STOP, "world.density": 0.4, "world.timeout": 25.0,
                                                  **BLIND}),
    "belief_wrong": Construction("collision", {"policy": "tests.forced_policies:BeliefGo", "policy_config.gap": 6.0,
                                               "sensor.sigma_p": 8.0, "sensor.sigma_v": 10.0,
                                               "belief.noise_scale": 0.01, "world.density": 0.4,
                                               "world.timeout": 25.0, **BLIND}),
    "stopped_in_lane_timeout": Construction("timeout", {**ENTER_AND_STOP, "world.density": 0.05,
                                                        "world.timeout": 20.0, **BLIND}, "stopped_in_lane"),
    "never_found_gap": Construction("timeout", {"policy": "ttc", "ttc.threshold": 30.0, "world.density": 0.4,
                                                "world.timeout": 15.0}),
    "deadlock": Construction("timeout", {**ENTER_AND_STOP, "world.density": 0.2, "world.timeout": 20.0}),
}


def construction(label: str, overrides: dict[str, Any] | None = None) -> EpisodeConfig:
    """The config of one construction (left turn), with `overrides` on top."""
    from intersect.policies.registry import settle

    return settle(with_overrides(EpisodeConfig(scenario="left"), {**CONSTRUCTIONS[label].overrides,
                                                                  **(overrides or {})}))


def record_episode(label: str, seed: int, path: Path, overrides: dict[str, Any] | None = None) -> Path:
    """One episode of a construction (with `overrides`), recorded to `path` (kept if it exists)."""
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        run_episode(construction(label, overrides), seed, [McapRecorder(path)], episode_id=path.stem)
    return path


def record(label: str, episodes: int, seed: int, out: Path) -> list[Path]:
    """Run one construction's episodes into OUT/LABEL/ (episode i's seed: episode_seed(seed, i))."""
    return [record_episode(label, episode_seed(seed, i), out / label / f"ep-{i:05d}.mcap") for i in range(episodes)]


def labelled(paths_by_label: dict[str, list[Path]]) -> list[dict[str, Any]]:
    """One row per failure of its construction's kind: the label and the class given."""
    rows = []
    for label, paths in paths_by_label.items():
        kind = CONSTRUCTIONS[label].kind
        for path in paths:
            failure = classify(read_history(path))
            if failure is not None and failure.kind == kind:
                rows.append({"label": label, "class": failure.failure_class, "file": str(path),
                             "seed": read_history(path, topics=("/episode",)).seeds.episode,
                             "detail": failure.detail})
    return rows


def accuracy(rows: list[dict[str, Any]], labels: Iterable[str] = CONSTRUCTIONS) -> dict[str, dict[str, Any]]:
    """Per label: the failures, how many were classed right, and the classes given."""
    out = {}
    for label in labels:
        mine = [r for r in rows if r["label"] == label]
        right = sum(r["class"] == CONSTRUCTIONS[label].expected(label) for r in mine)
        out[label] = {"failures": len(mine), "right": right, "accuracy": right / len(mine) if mine else None,
                      "classes": dict(Counter(r["class"] for r in mine))}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=30, help="episodes per construction")
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--out", type=Path, required=True, help="directory for the recordings")
    parser.add_argument("--markdown", action="store_true", help="the accuracy table of docs/metrics.md")
    parser.add_argument("--cases", action="store_true", help="also every labelled failure (JSON Lines)")
    parser.add_argument("--labels", default=",".join(CONSTRUCTIONS),
                        help="the constructions to run, comma-separated (default: all)")
    args = parser.parse_args()
    chosen = [label.strip() for label in args.labels.split(",") if label.strip()]
    unknown = [label for label in chosen if label not in CONSTRUCTIONS]
    if unknown or not chosen:
        raise SystemExit(f"error: --labels {args.labels}: give some of {', '.join(CONSTRUCTIONS)}")
    paths = {label: record(label, args.episodes, args.seed, args.out) for label in chosen}
    rows = labelled(paths)
    scores = accuracy(rows, chosen)
    if args.markdown:
        print("| label | class | episodes | failures of its kind | classed right | accuracy | classes given |")
        print("|---|---|---|---|---|---|---|")
        for label, row in scores.items():
            given = ", ".join(f"{k} {v}" for k, v in sorted(row["classes"].items()))
            share = "-" if row["accuracy"] is None else f"{row['accuracy']:.0%}"
            made = CONSTRUCTIONS[label]
            print(f"| `{label}` | {made.kind} `{made.expected(label)}` | {args.episodes} | {row['failures']} "
                  f"| {row['right']} | {share} | {given or '-'} |")
    else:
        for label, row in scores.items():
            print(json.dumps({"label": label, **row}))
    if args.cases:
        for row in rows:
            print(json.dumps(row))


if __name__ == "__main__":
    main()
