"""Resident memory over many recorded episodes in one process (one worker's life).

    .venv/bin/python scripts/bench_recording.py --episodes 1000 --every 50 --policy ttc --out rss.json

Prints one JSON line per sample (episodes done, RSS MiB, Python and OS threads) and writes them all
to --out. Flat RSS and thread count mean the per-recording rerun leak is cleaned up.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

warnings.filterwarnings("ignore", message=".*pyarrow.*")

from intersect.config import EpisodeConfig  # noqa: E402
from recordings.runner.bench import measure_rss  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--every", type=int, default=50)
    parser.add_argument("--policy", default="ttc")
    parser.add_argument("--scenario", default="right")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    config = EpisodeConfig(scenario=args.scenario, policy=args.policy).validate()

    def show(sample: dict[str, float]) -> None:
        print(json.dumps(sample), flush=True)

    samples = measure_rss(config, args.episodes, args.every, progress=show)
    first, last = samples[1] if len(samples) > 1 else samples[0], samples[-1]
    summary = {"policy": args.policy, "episodes": args.episodes, "rss_after_first_sample_mib": first["rss_mib"],
               "rss_end_mib": last["rss_mib"], "rss_growth_mib": last["rss_mib"] - first["rss_mib"],
               "os_threads_end": last["os_threads"], "samples": samples}
    if args.out is not None:
        args.out.write_text(json.dumps(summary, indent=1))
    print(json.dumps({k: v for k, v in summary.items() if k != "samples"}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
