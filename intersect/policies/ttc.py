"""Time-to-collision threshold policy (Section IV-C, Fig. 3).

Waiting phase: for every measured car, TTC = d_i / V_i, with d_i its distance to the line through
the ego along the ego's heading and V_i its closing speed towards that line. Cars moving away have
infinite TTC. When the smallest TTC exceeds the threshold for `consecutive` decisions in a row, the
ego enters the crossing phase for good and follows the IDM along its path. It reads the noisy
measurements, as the paper's did, not the belief.
"""

from __future__ import annotations

import math

import numpy as np

from intersect import kinematics
from intersect.config import EpisodeConfig
from intersect.geometry import EgoPath
from intersect.policies.base import Decision
from intersect.state import Belief, EgoState, Measurement, Observation


def time_to_line(ego: EgoState, car: Measurement) -> float:
    """Seconds until the car's centre reaches the line through the ego along its heading (inf if
    never): kinematics.time_to_line without clearance, as the paper's rule measures it."""
    ux, uy = math.cos(ego.heading), math.sin(ego.heading)
    dx, dy = car.x - ego.x, car.y - ego.y
    signed_distance = ux * dy - uy * dx  # positive: car left of the line
    lateral_speed = car.speed * (ux * math.sin(car.heading) - uy * math.cos(car.heading))
    return kinematics.time_to_line(signed_distance, lateral_speed, 0.0)


# The IDM the ego follows once it crosses (Section IV-C gives no values): maximum acceleration
# (m/s^2, the largest action), comfortable deceleration (m/s^2), time headway (s), standstill gap
# (m), exponent. Constants, not keys: the rule's one setting is its threshold.
EGO_IDM = (2.0, 4.0, 1.0, 2.0, 4.0)


def idm_accel(speed: float, gap: float, leader_speed: float, v0: float) -> float:
    """The ego's IDM acceleration while crossing (kinematics.idm_accel with EGO_IDM); gap=inf
    means free road."""
    return kinematics.idm_accel(speed, v0, gap, leader_speed, *EGO_IDM)


def leader_on_path(path: EgoPath, ego: EgoState, cars: tuple[Measurement, ...],
                   lateral_tolerance: float = 1.5) -> tuple[float, float]:
    """(bumper gap, speed) of the nearest car ahead on the ego's path, or (inf, 0)."""
    best_gap, best_speed = math.inf, 0.0
    for car in cars:
        d2 = (path.x - car.x) ** 2 + (path.y - car.y) ** 2
        i = int(np.argmin(d2))
        if d2[i] > lateral_tolerance**2 or path.s[i] <= ego.s:
            continue
        gap = path.s[i] - car.length / 2 - ego.s
        if gap < best_gap:
            best_gap, best_speed = gap, car.speed
    return best_gap, best_speed


class TTCPolicy:
    def __init__(self, config: EpisodeConfig) -> None:
        self.cfg = config.ttc
        self.period = config.ttc.period
        self.v0 = config.world.speed_limit
        self.accel_bounds = (min(config.actions), max(config.actions))
        self.path: EgoPath | None = None
        self.crossing = False
        self.clear_count = 0

    def reset(self, path: EgoPath, rng: np.random.Generator) -> None:
        self.path = path
        self.crossing = False
        self.clear_count = 0

    def decide(self, belief: Belief, observation: Observation) -> Decision:
        assert self.path is not None, "reset() before decide()"
        ego = observation.ego
        ttcs = {m.id: time_to_line(ego, m) for m in observation.measurements}
        min_ttc = min(ttcs.values(), default=math.inf)
        if not self.crossing:
            self.clear_count = self.clear_count + 1 if min_ttc > self.cfg.threshold else 0
            self.crossing = self.clear_count >= self.cfg.consecutive
        if self.crossing:
            gap, leader_speed = leader_on_path(self.path, ego, observation.measurements)
            accel = idm_accel(ego.speed, gap, leader_speed, self.v0)
        else:
            accel = 0.0 if ego.speed <= 0.0 else self.accel_bounds[0]
        accel = float(np.clip(accel, *self.accel_bounds))
        info = {"phase": "crossing" if self.crossing else "waiting",
                "min_ttc": min_ttc if math.isfinite(min_ttc) else None,
                "ttc": {k: (v if math.isfinite(v) else None) for k, v in sorted(ttcs.items())}}
        return Decision(accel, info)
