"""Prediction errors of the belief: a ledger that pairs each decision's predicted positions with the
truth when their time comes (what an episode records on /prediction_error), and the replay of the
tracker over true trajectories that `intersect fit-belief` scores (docs/prediction.md)."""

from __future__ import annotations

import heapq
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from intersect.belief import BeliefTracker, predict_positions
from intersect.config import BeliefConfig, SensorConfig
from intersect.state import EgoState, Measurement, Observation

# ----------------------------------------------------------------------------------------------
# Prediction error
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PredictionError:
    """One realised prediction error: made at t_made for t_made + horizon * prediction_dt."""

    t_made: float
    track_id: str
    horizon: int  # 1..H
    pred_x: float
    pred_y: float
    true_x: float
    true_y: float
    error_m: float


@dataclass
class PredictionLedger:
    """Holds predictions until their time comes, then pairs them with the truth.

    Call `add` at each decision and `observe` at every time the truth is known (every SUMO step):
    a prediction for t_due is paired with the first truth within `tolerance` of t_due, and is
    forgotten if that time passes unobserved or its car is gone.
    """

    prediction_dt: float = 0.25
    tolerance: float = 0.025  # s, half a SUMO step
    _pending: list[tuple[float, float, str, int, float, float]] = field(default_factory=list)

    def add(self, t: float, predictions: Mapping[str, np.ndarray]) -> None:
        for track_id, xy in predictions.items():
            for k, (px, py) in enumerate(np.asarray(xy, dtype=float), start=1):
                entry = (t + k * self.prediction_dt, t, track_id, k, float(px), float(py))
                heapq.heappush(self._pending, entry)

    def observe(self, t: float, truth: Mapping[str, tuple[float, float]]) -> list[PredictionError]:
        while self._pending and self._pending[0][0] < t - self.tolerance:
            heapq.heappop(self._pending)  # its time passed unobserved
        errors = []
        while self._pending and self._pending[0][0] <= t + self.tolerance:
            _, t_made, track_id, k, px, py = heapq.heappop(self._pending)
            if track_id in truth:
                tx, ty = (float(v) for v in truth[track_id])
                errors.append(PredictionError(t_made, track_id, k, px, py, tx, ty,
                                              math.hypot(px - tx, py - ty)))
        return errors

    def __len__(self) -> int:
        return len(self._pending)


# ----------------------------------------------------------------------------------------------
# Replay on true trajectories (for fitting sigma_cv, sigma_ca, p_stay by measurement)
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PredictionScore:
    """Error against horizon over replayed trajectories: mean and RMS Euclidean error (m)."""

    mean: np.ndarray  # (horizons,)
    rmse: np.ndarray  # (horizons,)
    count: np.ndarray  # (horizons,) pairs per horizon


_NO_EGO = EgoState(s=0.0, x=0.0, y=0.0, heading=0.0, speed=0.0, accel=0.0, length=0.0, width=0.0)


def _noisy(row: np.ndarray, sensor: SensorConfig, rng: np.random.Generator) -> Measurement:
    _, x, y, heading, speed = row
    return Measurement(id="car", x=x + rng.normal(0.0, sensor.sigma_p),
                       y=y + rng.normal(0.0, sensor.sigma_p), heading=heading,
                       speed=speed + rng.normal(0.0, sensor.sigma_v), length=0.0, width=0.0)


def _replay(traj: np.ndarray, config: BeliefConfig, horizons: int, sensor: SensorConfig,
            period: float, rng: np.random.Generator) -> list[PredictionError]:
    tracker = BeliefTracker(config, sensor)
    ledger = PredictionLedger(prediction_dt=config.prediction_dt)
    errors: list[PredictionError] = []
    t0, t_last = float(traj[0, 0]), None
    for row in traj:
        t = float(row[0])
        errors += ledger.observe(t, {"car": (float(row[1]), float(row[2]))})
        ticks = (t - t0) / period
        if abs(ticks - round(ticks)) * period > 1e-6:
            continue
        obs = Observation(t=t, step=0, ego=_NO_EGO, measurements=(_noisy(row, sensor, rng),))
        belief = tracker.update(obs, 0.0 if t_last is None else t - t_last)
        t_last = t
        track = belief.tracks[0]
        ledger.add(t, {"car": predict_positions(track, horizons, config.prediction_dt, config)})
    return errors


def prediction_rmse(trajectories: Sequence[np.ndarray], config: BeliefConfig, horizons: int,
                    sensor: SensorConfig | None = None, period: float | None = None,
                    seed: int = 0) -> PredictionScore:
    """Replay the tracker over true trajectories with synthetic sensor noise; error per horizon.

    Each trajectory is (T, 5): t, x, y, heading, speed of one car, sampled on a grid that contains
    the decision times (for example every SUMO step). The car is measured every `period` seconds
    (default prediction_dt) from its first row, and from each belief its position is predicted at
    k prediction_dt, k = 1..horizons, and compared with the truth when that time is in the data.
    """
    sensor = sensor or SensorConfig()
    period = period or config.prediction_dt
    rng = np.random.default_rng(seed)
    errors = [e for traj in trajectories
              for e in _replay(np.asarray(traj, dtype=float), config, horizons, sensor, period, rng)]
    by_k = [np.array([e.error_m for e in errors if e.horizon == k]) for k in range(1, horizons + 1)]
    return PredictionScore(
        mean=np.array([e.mean() if e.size else np.nan for e in by_k]),
        rmse=np.array([math.sqrt((e**2).mean()) if e.size else np.nan for e in by_k]),
        count=np.array([e.size for e in by_k]),
    )
