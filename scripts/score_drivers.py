"""Score driver models on held-out recordings: the shipped defaults, a fitted model (JSON from
`intersect fit-model`) and the IMM's own CV/CA prediction, on the same cases (analysis.drivers),
over all the directories together and, with --per-dir, for each one (with the fitted model's NEES
interval over each run's episodes).

Usage: python scripts/score_drivers.py MODEL.json DIR... [--limit N] [--per-dir] [--samples K]
(N episodes per directory, K draws per prediction)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from analysis.drivers import SCORE_SAMPLES, Case, imm_error, load_cases, per_run_scores, sampled_scores
from intersect.config import DriverModel


def scores(cases: list[Case], fitted: DriverModel, samples: int = SCORE_SAMPLES) -> dict[str, Any]:
    return {"cases": len(cases), "imm_mean_error_m": imm_error(cases),
            "defaults": sampled_scores(cases, DriverModel(), samples, seed=1),
            "fitted": sampled_scores(cases, fitted, samples, seed=1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("model", type=Path)
    parser.add_argument("dirs", type=Path, nargs="+")
    parser.add_argument("--limit", type=int, default=100)
    parser.add_argument("--per-dir", action="store_true", help="Also score each directory on its own")
    parser.add_argument("--samples", type=int, default=SCORE_SAMPLES, help="Draws per prediction")
    args = parser.parse_args()
    fitted = DriverModel(**json.loads(args.model.read_text())["drivers"])  # the whole fitted model
    per_dir = {d: load_cases(sorted((d / "episodes").glob("*.mcap"))[:args.limit]) for d in args.dirs}
    cases = [case for d in args.dirs for case in per_dir[d]]
    report: dict[str, Any] = {"episodes": sum(min(len(list((d / "episodes").glob("*.mcap"))), args.limit)
                                              for d in args.dirs), **scores(cases, fitted, args.samples)}
    if args.per_dir:
        report["per_dir"] = {str(d): scores(per_dir[d], fitted, args.samples) for d in args.dirs}
        report["fitted_per_run"] = per_run_scores(cases, fitted)
    print(json.dumps(report))


if __name__ == "__main__":
    main()
