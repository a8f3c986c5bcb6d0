"""Cost of one belief update (and one prediction) at a decision step with N tracked cars.

    .venv/bin/python scripts/bench_belief.py            # table
    .venv/bin/python scripts/bench_belief.py --json     # one JSON object

Six cars drive straight at 13.88 m/s in different directions, measured with the sensor's noise
every `--dt` seconds; the first `--warmup` updates (track starts, transients) are not timed.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from intersect.belief import BeliefTracker, predict_tracks  # noqa: E402
from intersect.config import BeliefConfig, SensorConfig  # noqa: E402
from intersect.state import EgoState, Measurement, Observation  # noqa: E402

EGO = EgoState(s=0.0, x=0.0, y=-20.0, heading=math.pi / 2, speed=0.0, accel=0.0, length=4.5, width=1.8)


def observations(cars: int, steps: int, dt: float, sensor: SensorConfig, seed: int) -> list[Observation]:
    rng = np.random.default_rng(seed)
    headings = np.linspace(0.0, 2 * math.pi, cars, endpoint=False)
    out = []
    for k in range(steps):
        s = 13.88 * k * dt - 50.0  # m along each car's line, through the junction centre
        ms = tuple(Measurement(id=f"car{i}", x=s * math.cos(h) + rng.normal(0, sensor.sigma_p),
                               y=s * math.sin(h) + rng.normal(0, sensor.sigma_p),
                               heading=float(h), speed=13.88 + rng.normal(0, sensor.sigma_v),
                               length=5.0, width=1.8)
                   for i, h in enumerate(headings))
        out.append(Observation(t=k * dt, step=k, ego=EGO, measurements=ms))
    return out


def microseconds(samples: list[float]) -> dict[str, float]:
    us = np.array(samples) * 1e6
    return {"median_us": float(np.median(us)), "p95_us": float(np.percentile(us, 95)),
            "mean_us": float(us.mean())}


def bench(cars: int, steps: int, warmup: int, dt: float, seed: int) -> dict[str, object]:
    config, sensor = BeliefConfig(), SensorConfig()
    tracker = BeliefTracker(config, sensor)
    update_s, predict_s = [], []
    for k, obs in enumerate(observations(cars, steps + warmup, dt, sensor, seed)):
        t0 = time.perf_counter()
        belief = tracker.update(obs, dt if k else 0.0)
        t1 = time.perf_counter()
        predict_tracks(belief, config)
        t2 = time.perf_counter()
        if k >= warmup:
            update_s.append(t1 - t0)
            predict_s.append(t2 - t1)
    return {"cars": cars, "updates": steps, "dt": dt, "update": microseconds(update_s),
            "predict_tracks": microseconds(predict_s), "python": platform.python_version(),
            "machine": platform.machine()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cars", type=int, default=6)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--dt", type=float, default=0.25)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    result = bench(args.cars, args.steps, args.warmup, args.dt, args.seed)
    if args.json:
        print(json.dumps(result))
        return
    print(f"{result['cars']} tracks, {result['updates']} timed updates, dt = {result['dt']} s")
    for name in ("update", "predict_tracks"):
        r = result[name]
        print(f"  {name:<15} median {r['median_us']:8.1f} us   p95 {r['p95_us']:8.1f} us")


if __name__ == "__main__":
    main()
