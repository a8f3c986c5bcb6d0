"""The labelled failures: episodes made to fail by a known cause, and how often `intersect failures`
names that cause (docs/metrics.md, "Failure classes: the labelled set").

Each construction sets one cause and nothing else that fails:
- short_gap_accepted: the always-go policy, dense traffic (it never brakes and never reads the belief).
- driver_did_not_yield: the TTC rule at 3.5 s (gaps a yielding driver can stop in) among drivers blind
  to a car on the junction (world.idm.ignore_junction_foe_prob=1).
- stopped_in_lane: a policy that waits for a 6 s gap, drives in and stops 6 m past the stop line
  (tests.forced_policies:EnterAndStop), among the same blind drivers.
- never_found_gap: the TTC rule at 30 s, which no gap in this traffic meets.
- deadlock: not forced but known: the two left-turn deadlocks of 300 episodes of POMCP imagining
  yielding drivers (run seed 11, episodes 131 and 254; docs/forensics.md establishes the mechanism:
  the ego stands in the junction, a driver stands for it with its nose in the ego's path).
Only the failures of the construction's kind count (a go run's timeouts are no short gap).

    .venv/bin/python scripts/failure_labels.py --episodes 30 --out runs/failure-labels
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path
from typing import Any

from analysis.failures import classify
from intersect.config import EpisodeConfig, with_overrides
from intersect.episode import run_episode
from intersect.seeds import episode_seed
from recordings.format.history import read_history
from recordings.format.mcap_writer import McapRecorder

BLIND = {"world.idm.ignore_junction_foe_prob": 1.0}
CONSTRUCTIONS: dict[str, tuple[str, dict[str, Any]]] = {
    "short_gap_accepted": ("collision", {"policy": "go", "world.density": 0.6, "world.timeout": 15.0}),
    "driver_did_not_yield": ("collision", {"policy": "ttc", "ttc.threshold": 3.5, "world.density": 0.4,
                                           "world.timeout": 25.0, **BLIND}),
    "stopped_in_lane": ("collision", {"policy": "tests.forced_policies:EnterAndStop", "policy_config.stop_at": 6.0,
                                      "world.density": 0.4, "world.timeout": 25.0, **BLIND}),
    "never_found_gap": ("timeout", {"policy": "ttc", "ttc.threshold": 30.0, "world.density": 0.4,
                                    "world.timeout": 15.0}),
    "deadlock": ("timeout", {"policy": "pomcp", "planner.yielding": True}),
}
KNOWN = {"deadlock": (11, (131, 254))}  # label -> (run seed, episode indices): the known cases


def construction(label: str) -> EpisodeConfig:
    """The config of one construction (left turn)."""
    from intersect.policies.registry import settle

    return settle(with_overrides(EpisodeConfig(scenario="left"), CONSTRUCTIONS[label][1]))


def record_episode(label: str, seed: int, path: Path) -> Path:
    """One episode of a construction, recorded to `path` (kept if it exists)."""
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        run_episode(construction(label), seed, [McapRecorder(path)], episode_id=path.stem)
    return path


def record(label: str, episodes: int, seed: int, out: Path) -> list[Path]:
    """Run one construction's episodes into OUT/LABEL/ (episode i's seed: episode_seed(seed, i)); a
    known case's own episodes."""
    seed, indices = KNOWN.get(label, (seed, tuple(range(episodes))))
    return [record_episode(label, episode_seed(seed, i), out / label / f"ep-{i:05d}.mcap") for i in indices]


def labelled(paths_by_label: dict[str, list[Path]]) -> list[dict[str, Any]]:
    """One row per failure of its construction's kind: the label and the class given."""
    rows = []
    for label, paths in paths_by_label.items():
        kind = CONSTRUCTIONS[label][0]
        for path in paths:
            failure = classify(read_history(path))
            if failure is not None and failure.kind == kind:
                rows.append({"label": label, "class": failure.failure_class, "file": str(path),
                             "seed": read_history(path, topics=("/episode",)).seeds.episode,
                             "detail": failure.detail})
    return rows


def accuracy(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per label: the failures, how many were classed right, and the classes given."""
    out = {}
    for label in CONSTRUCTIONS:
        mine = [r for r in rows if r["label"] == label]
        right = sum(r["class"] == label for r in mine)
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
    args = parser.parse_args()
    paths = {label: record(label, args.episodes, args.seed, args.out) for label in CONSTRUCTIONS}
    rows = labelled(paths)
    scores = accuracy(rows)
    if args.markdown:
        print("| label | episodes | failures of its kind | classed right | accuracy | classes given |")
        print("|---|---|---|---|---|---|")
        for label, row in scores.items():
            given = ", ".join(f"{k} {v}" for k, v in sorted(row["classes"].items()))
            share = "-" if row["accuracy"] is None else f"{row['accuracy']:.0%}"
            count = len(KNOWN[label][1]) if label in KNOWN else args.episodes
            print(f"| `{label}` | {count} | {row['failures']} | {row['right']} | {share} | {given or '-'} |")
    else:
        for label, row in scores.items():
            print(json.dumps({"label": label, **row}))
    if args.cases:
        for row in rows:
            print(json.dumps(row))


if __name__ == "__main__":
    main()
