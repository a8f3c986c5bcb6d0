"""Creep-and-go: the rule a careful engineer writes for an occluded junction (the baseline of
Isele et al., ICRA 2018, whose agent could creep, against a TTC rule that could not).

Creeping phase: while some main-road lane is out of sight nearer than a car at the speed limit
covers in (TTC threshold + view margin) seconds, the ego creeps forward at `creep_speed`, but no
further than `creep_limit` metres past the stop line (short of the near lane). Waiting phase: the
TTC rule (intersect.policies.ttc) over the cars it measures, the tracks it keeps of cars that went
out of sight, and, on each lane whose view ends short of the sensor's range, a car imagined at
the occlusion's edge at the speed limit. Crossing phase, for good once the smallest TTC exceeds
the threshold for `consecutive` decisions: IDM along the path, as the TTC rule.
"""

from __future__ import annotations

import math

import numpy as np

from intersect.config import EpisodeConfig
from intersect.policies.base import Decision
from intersect.policies.ttc import TTCPolicy, idm_accel, leader_on_path, time_to_line
from intersect.sight import edge_phantoms
from intersect.state import Belief, EgoState, Measurement, Observation, Visibility

CREEP_DECEL = 1.0  # m/s^2: the creep slows to a stop at creep_limit at this rate


def edge_cars(visibility: Visibility | None, lane_width: float, speed: float, length: float,
              width: float) -> tuple[Measurement, ...]:
    """A car at each lane's occlusion edge, driving at `speed` towards the junction."""
    if visibility is None:
        return ()
    return tuple(Measurement(f"edge:{p.lane}", p.x, p.y, p.heading, p.speed, length, width)
                 for p in edge_phantoms(visibility, lane_width, speed))


def kept_tracks(belief: Belief, observation: Observation) -> tuple[Measurement, ...]:
    """The belief's tracks of cars not measured now (out of sight, predicted on), as measurements."""
    measured = {m.id for m in observation.measurements}
    out = []
    for k in belief.tracks:
        if k.id in measured:
            continue
        vx, vy = float(k.mean[1]), float(k.mean[4])
        out.append(Measurement(k.id, float(k.mean[0]), float(k.mean[3]), k.heading, math.hypot(vx, vy), k.length,
                               k.width))
    return tuple(out)


class CreepPolicy(TTCPolicy):
    """The TTC rule's state and crossing phase, with a creeping phase before it."""

    def __init__(self, config: EpisodeConfig) -> None:
        super().__init__(config)
        self.occ = config.occlusion
        self.lane_width = config.world.lane_width
        self.speed_limit = config.world.speed_limit
        self.car_size = (config.world.idm.length, config.world.idm.width)
        self.needed_view = config.world.speed_limit * (config.ttc.threshold + config.occlusion.view_margin)

    def view_ok(self, visibility: Visibility | None) -> bool:
        """Whether every lane is in sight as far as the TTC rule needs (always, on an open junction)."""
        if visibility is None:
            return True
        return all(d >= self.needed_view for d in visibility.visible_distance.values())

    def creep_accel(self, ego: EgoState) -> float:
        """Towards creep_speed, slowing to rest at creep_limit."""
        room = max(self.occ.creep_limit - ego.s, 0.0)
        target = min(self.occ.creep_speed, math.sqrt(2.0 * CREEP_DECEL * room))
        return (target - ego.speed) / self.period

    def decide(self, belief: Belief, observation: Observation) -> Decision:
        assert self.path is not None, "reset() before decide()"
        ego, visibility = observation.ego, observation.visibility
        imagined = edge_cars(visibility, self.lane_width, self.speed_limit, *self.car_size)
        considered = observation.measurements + kept_tracks(belief, observation) + imagined
        ttcs = {m.id: time_to_line(ego, m) for m in considered}
        min_ttc = min(ttcs.values(), default=math.inf)
        if not self.crossing:
            self.clear_count = self.clear_count + 1 if min_ttc > self.cfg.threshold else 0
            self.crossing = self.clear_count >= self.cfg.consecutive
        looking = not self.crossing and not self.view_ok(visibility) and ego.s < self.occ.creep_limit
        if self.crossing:
            gap, leader_speed = leader_on_path(self.path, ego, observation.measurements)
            accel, phase = idm_accel(ego.speed, gap, leader_speed, self.v0), "crossing"
        elif looking:
            accel, phase = self.creep_accel(ego), "creeping"
        else:
            accel, phase = (0.0 if ego.speed <= 0.0 else -ego.speed / self.period), "waiting"
        accel = float(np.clip(accel, *self.accel_bounds))
        info = {"phase": phase, "min_ttc": min_ttc if math.isfinite(min_ttc) else None,
                "ttc": {k: (v if math.isfinite(v) else None) for k, v in sorted(ttcs.items())}}
        if visibility is not None:
            info["visible_distance"] = dict(sorted(visibility.visible_distance.items()))
        return Decision(accel, info)
