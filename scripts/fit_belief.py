"""Choose the IMM's sigma_cv, sigma_ca and p_stay by measurement on recorded SUMO traffic.

    .venv/bin/python scripts/fit_belief.py /tmp/fit/train --holdout /tmp/fit/holdout --workers 2

The same as `intersect fit-belief DIR...` (see `--help`): replays the tracker
(intersect.belief.prediction_rmse) over the recordings' true trajectories (/truth, inside the
sensor's range) with the sensor's noise, on a grid of (sigma_cv, sigma_ca, p_stay), prints the best
points and the chosen one, and scores the choice and the current defaults on held-out runs.
Procedure and results: docs/belief.md.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cli.main import app  # noqa: E402

if __name__ == "__main__":
    app(["fit-belief", *sys.argv[1:]], prog_name="fit_belief.py")
