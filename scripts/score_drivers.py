"""Score driver models on held-out recordings: the shipped defaults, a fitted model (JSON from
`intersect fit-model`) and the IMM's own CV/CA prediction, on the same cases (analysis.drivers).

Usage: python scripts/score_drivers.py MODEL.json DIR... [--limit N]   (N episodes per directory)
"""

from __future__ import annotations

import argparse
import json
from dataclasses import fields
from pathlib import Path

from analysis.drivers import imm_error, load_cases, sampled_scores
from intersect.config import DriverModelConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("model", type=Path)
    parser.add_argument("dirs", type=Path, nargs="+")
    parser.add_argument("--limit", type=int, default=100)
    args = parser.parse_args()
    names = {f.name for f in fields(DriverModelConfig)}
    fitted = DriverModelConfig(**{k: v for k, v in json.loads(args.model.read_text())["drivers"].items()
                                  if k in names})
    paths = [p for d in args.dirs for p in sorted((d / "episodes").glob("*.mcap"))[:args.limit]]
    cases = load_cases(paths)
    print(json.dumps({"episodes": len(paths), "cases": len(cases), "imm_mean_error_m": imm_error(cases),
                      "defaults": sampled_scores(cases, DriverModelConfig(), seed=1),
                      "fitted": sampled_scores(cases, fitted, seed=1)}))


if __name__ == "__main__":
    main()
