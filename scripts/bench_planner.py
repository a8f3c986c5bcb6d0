"""Bench the POMCP planner: `scripts/bench_planner.py [--json] [--queries N] [--repeats R]`."""

from __future__ import annotations

import argparse

from intersect.policies.bench import bench_planner, format_result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--queries", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--scenario", choices=("right", "left"), default="right")
    parser.add_argument("--compile", action="store_true",
                        help="also time a fresh process compiling everything (empty numba cache)")
    args = parser.parse_args()
    result = bench_planner(queries=args.queries, repeats=args.repeats, scenario=args.scenario,
                           measure_compile=args.compile)
    print(format_result(result, args.json))


if __name__ == "__main__":
    main()
