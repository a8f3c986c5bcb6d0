"""What an episode's side row costs the runner: the row made from the messages in memory (as the
.mcap recorder keeps them), CPU time per recorded step and per episode, best of three passes, over
the finished episodes of the runs given (their messages read first, untimed).

    .venv/bin/python scripts/side_row_cost.py runs/a [more run dirs]
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

warnings.filterwarnings("ignore")

from analysis.cache import keyed_row  # noqa: E402
from analysis.metrics import METRIC_TOPICS  # noqa: E402
from recordings.format.mcap_reader import read_episode  # noqa: E402
from recordings.format.run import RunDirectory  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    args = parser.parse_args()
    paths = [p for run in args.runs for p in RunDirectory(run).completed()]
    recordings = [read_episode(p, METRIC_TOPICS) for p in paths]
    steps = sum(r.summary["steps"] for r in recordings)
    keyed_row(paths[0], recordings[0])  # the compiled kernels loaded before timing
    best = float("inf")
    for _ in range(3):
        start = time.process_time()
        for path, recording in zip(paths, recordings, strict=True):
            keyed_row(path, recording)
        best = min(best, time.process_time() - start)
    print(f"{len(paths)} episodes, {steps} steps: the side row from memory {1e6 * best / steps:.1f} us/step, "
          f"{1e3 * best / len(paths):.1f} ms per episode (CPU)")


if __name__ == "__main__":
    main()
