"""Same model under other random streams: pomcp's mean rollout return and root values of this tree
against another commit's, on the fixed beliefs of tests/test_planner_twins.py.

    nice -n 5 .venv/bin/python scripts/compare_streams.py --commit main [--batches 20] [--rollouts 10000] [--seeds 300]

For each case of the twins test (the bench belief, a merge that collides or crosses, the same with
lateral noise, braking inside the junction with no_reversing, the left turn), both checkouts run
`batches` x `rollouts` bare rollouts (model.bare_rollouts, seeds 0..batches-1) and, on the merge
and the left turn, `seeds` planned decisions (policies.pomcp.plan, seeds 1000..). The beliefs are
built here and handed to both checkouts pickled, so both see the same input. Printed: the mean
returns and root Q of each with the z of their difference (Welch); a change that keeps the model
gives |z| of order 1, a change of the model a growing |z| with more samples.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from intersect.config import EpisodeConfig  # noqa: E402
from intersect.planner.synthetic import turn_path  # noqa: E402
from tests.test_planner_twins import ROLLOUT_CASES  # noqa: E402

QUERIED = ("merge", "left turn")  # the cases whose root values are compared too

CHILD = """
import json, pickle, sys
from intersect.planner.model import bare_rollouts, model_of, root_belief_of
from intersect.policies.pomcp import plan
cases, batches, rollouts, seeds = pickle.load(open(sys.argv[1], "rb"))
out = {}
for name, (belief, path, config, queried) in cases.items():
    model, root = model_of(belief, path, config), root_belief_of(belief)
    means = [bare_rollouts(model, root, rollouts, config.planner.depth, seed) for seed in range(batches)]
    q = [plan(belief, path, config, seed=1000 + s).info["q"] for s in range(seeds)] if queried else []
    out[name] = {"means": means, "q": q}
print(json.dumps(out))
"""


def cases() -> dict[str, tuple]:
    """name: (belief, path, config, whether root values are compared), as the twins test builds them."""
    out = {}
    for name, (turn, make_belief, changes, _) in ROLLOUT_CASES.items():
        config = EpisodeConfig(policy="pomcp", scenario=turn)
        config = replace(config, planner=replace(config.planner, lateral_noise=changes.get("lateral_noise", 0.0)),
                         belief=replace(config.belief, no_reversing=changes.get("no_reversing", False)))
        path = turn_path(turn)
        out[name] = (make_belief(path, config), path, config, name in QUERIED)
    return out


def measure(tree: Path, inputs: Path) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(inputs)], cwd=tree,
                         env={**os.environ, "PYTHONPATH": str(tree)}, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def welch_z(a: np.ndarray, b: np.ndarray) -> float:
    return float((a.mean() - b.mean()) / np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--commit", default="main", help="the other checkout (old streams)")
    parser.add_argument("--batches", type=int, default=20)
    parser.add_argument("--rollouts", type=int, default=10_000)
    parser.add_argument("--seeds", type=int, default=300)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "old"
        old.mkdir()
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.commit], check=True, capture_output=True)
        subprocess.run(["tar", "-x", "-C", str(old)], input=archive.stdout, check=True)
        inputs = Path(tmp) / "cases.pickle"
        inputs.write_bytes(pickle.dumps((cases(), args.batches, args.rollouts, args.seeds)))
        before, now = measure(old, inputs), measure(ROOT, inputs)
    for name in before:
        a, b = np.array(before[name]["means"]), np.array(now[name]["means"])
        print(f"{name:30s} mean return {args.commit} {a.mean():9.3f}, this tree {b.mean():9.3f}, "
              f"z {welch_z(a, b):+.2f}")
        if before[name]["q"]:
            qa, qb = np.array(before[name]["q"]), np.array(now[name]["q"])
            zs = [welch_z(qa[:, k], qb[:, k]) for k in range(qa.shape[1])]
            print(f"{'':30s} root Q {np.round(qa.mean(0), 1)} and {np.round(qb.mean(0), 1)}, z {np.round(zs, 2)}; "
                  f"chosen {np.bincount(qa.argmax(1), minlength=4)} and {np.bincount(qb.argmax(1), minlength=4)}")


if __name__ == "__main__":
    main()
