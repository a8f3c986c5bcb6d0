"""`intersect bench planner` (pomcp) of several commits against the reference rollout floor, in one run.

    nice -n 5 .venv/bin/python scripts/bench_against_floor.py --floor ../shared/bench/rollout_floor_model.py \
        --commit main --commit speed-s6-same [--no-tree] [--rounds 5] [--repeats 30]

The machine is shared and noisy, so figures are only compared within one run: each round runs, one
after the other, `python -m cli.main bench planner --format json --no-cold` for every commit given
(each exported with `git archive` into a temporary directory, so its own code and numba cache are
used) and for this working tree (unless --no-tree), then the floor script (`--skip-tests`), whose
"floor, fast RNG" line is the fast floor (2000 bare depth-15 rollouts of the same model written as
tightly as numba allows, with xoshiro256++ and ziggurat normals). The order of the checkouts turns
by one each round, so a drift of the machine's load does not favour one of them. It prints each
round (with the 1-minute load average at its start), then per checkout the median over rounds of
the bench's median decision and its ratio to the median fast floor, and the load averages before
and after.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FAST_FLOOR = re.compile(r"floor, fast RNG\s+([0-9.]+) ms")
FLOOR = re.compile(r"floor median ([0-9.]+) ms")


def git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], check=True, capture_output=True, text=True).stdout.strip()


def export(commit: str, into: Path) -> Path:
    """The tree of `commit` of this repository, written under `into`."""
    target = into / commit.replace("/", "_")
    target.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(target)], input=archive, check=True)
    return target


def tree_label() -> str:
    dirty = "+uncommitted" if git("status", "--porcelain", "--untracked-files=no") else ""
    return f"this tree ({git('rev-parse', '--abbrev-ref', 'HEAD')} {git('rev-parse', '--short', 'HEAD')}{dirty})"


def bench(tree: Path, repeats: int) -> dict:
    out = subprocess.run([sys.executable, "-m", "cli.main", "bench", "planner", "--format", "json", "--no-cold",
                          "--repeats", str(repeats)], cwd=tree, env={**os.environ, "PYTHONPATH": str(tree)},
                         check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def floor(script: Path, repeats: int) -> tuple[float, float]:
    """(fast floor, floor with numba's generator) medians in ms."""
    out = subprocess.run([sys.executable, str(script), "--skip-tests", "--repeats", str(repeats)], check=True,
                         capture_output=True, text=True).stdout
    fast, slow = FAST_FLOOR.search(out), FLOOR.search(out)
    if fast is None or slow is None:
        raise RuntimeError(f"no floor figures in the floor script's output:\n{out}")
    return float(fast.group(1)), float(slow.group(1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--floor", type=Path, required=True, help="the reference rollout_floor_model.py")
    parser.add_argument("--commit", action="append", default=[], help="a commit to bench beside this tree")
    parser.add_argument("--no-tree", action="store_true", help="bench only the commits, not this working tree")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=30, help="decisions per bench (and floor repeats)")
    args = parser.parse_args()
    load_before = os.getloadavg()
    print(f"nice {os.nice(0)}; " + ", ".join(f"{c} = {git('rev-parse', '--short', c)}" for c in args.commit),
          flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        trees = {commit: export(commit, Path(tmp)) for commit in args.commit}
        if not args.no_tree:
            trees[tree_label()] = ROOT
        medians: dict[str, list[float]] = {name: [] for name in trees}
        fast_floors, floors = [], []
        names = list(trees)
        for round_ in range(args.rounds):
            load = os.getloadavg()[0]
            shift = round_ % len(names)
            line = []
            for name in names[shift:] + names[:shift]:
                result = bench(trees[name], args.repeats)
                medians[name].append(result["median_ms"])
                line.append(f"{name} {result['median_ms']:.2f} ms (bare {result['bare_rollouts_ms']:.2f})")
            fast, slow = floor(args.floor, args.repeats)
            fast_floors.append(fast)
            floors.append(slow)
            print(f"round {round_ + 1} (load {load:.2f}): " + "; ".join(line)
                  + f"; fast floor {fast:.2f} ms (numba RNG {slow:.2f})", flush=True)
    fast = statistics.median(fast_floors)
    print(f"fast floor: median {fast:.2f} ms over {args.rounds} rounds "
          f"(numba-RNG floor {statistics.median(floors):.2f})")
    for name, values in medians.items():
        median = statistics.median(values)
        print(f"{name}: median decision {median:.2f} ms, {median / fast:.2f} x the fast floor")
    print(f"load average before {load_before[0]:.2f} {load_before[1]:.2f} {load_before[2]:.2f}, after "
          + " ".join(f"{v:.2f}" for v in os.getloadavg()))


if __name__ == "__main__":
    main()
